"""A checkpoint is resumed only by a run of the same identity: params, code and data (umdepth.stages.identity)."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

from tests.test_training_infra import Tiny, TinySet, cfg, make_step, validate
from umdepth.stages.identity import code_digests, identity_changes, run_identity, tree_digest
from umdepth.stages.runs import RunRef
from umdepth.stages.train import FINISHED_MARKER, _resume_mode
from umdepth.training import checkpoint as ckpt
from umdepth.training.determinism import seed_everything
from umdepth.training.loop import StepEnd, train

REPO = Path(__file__).resolve().parents[1]


def test_code_digests_are_the_imported_modules_of_ours_by_relative_path():
    digests = code_digests()
    own = (REPO / "umdepth" / "stages" / "identity.py").read_bytes()
    assert digests["umdepth/stages/identity.py"] == hashlib.sha256(own).hexdigest()
    assert all(k.startswith(("umdepth/", "pipelines/")) and k.endswith(".py") for k in digests)
    only = code_digests({"m": sys.modules["umdepth.stages.identity"], "t": sys.modules["torch"]})
    assert list(only) == ["umdepth/stages/identity.py"]


def test_tree_digest_follows_content_and_names(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.png").write_bytes(b"1234")
    first = tree_digest(tmp_path)
    (tmp_path / "a" / "x.png").write_bytes(b"1235")  # a repaired image
    assert tree_digest(tmp_path) != first
    (tmp_path / "a" / "x.png").write_bytes(b"1234")
    assert tree_digest(tmp_path) == first
    (tmp_path / "a" / "x.png").rename(tmp_path / "a" / "y.png")
    assert tree_digest(tmp_path) != first
    with pytest.raises(FileNotFoundError, match="missing_dir: a data folder of this run does not exist"):
        tree_digest(tmp_path / "missing_dir")


def test_identity_changes_name_the_changed_code_folder_and_data():
    code = code_digests()
    old = {"code": dict(code), "data": {"prepare_kitti_raw": "aa"}}
    assert identity_changes(old, {"code": dict(code), "data": {"prepare_kitti_raw": "aa"}}) == []
    edited = dict(code, **{"umdepth/stages/identity.py": "0" * 64})
    reasons = identity_changes(old, {"code": edited, "data": {"prepare_kitti_raw": "bb"}})
    assert reasons == [
        "code changed since the checkpoint: umdepth/stages (identity.py)",
        "data changed since the checkpoint: prepare_kitti_raw",
    ]
    # a file the old run imported but this one has not (yet): its file on disk decides
    lazily = {k: v for k, v in code.items() if k != "umdepth/stages/identity.py"}
    assert identity_changes(old, {"code": lazily, "data": {"prepare_kitti_raw": "aa"}}) == []
    stale = {"code": dict(code, **{"umdepth/stages/identity.py": "0" * 64}), "data": {"prepare_kitti_raw": "aa"}}
    assert identity_changes(stale, {"code": lazily, "data": {"prepare_kitti_raw": "aa"}}) == [
        "code changed since the checkpoint: umdepth/stages (identity.py)"
    ]
    assert identity_changes(None, old) == ["the checkpoint records no code or data identity"]


def _interrupted_run(out: Path, identity) -> None:
    def crash(end: StepEnd):
        if end.step == 10:
            raise KeyboardInterrupt("simulated kill")

    seed_everything(7)
    model = Tiny()
    with pytest.raises(KeyboardInterrupt):
        train(
            model,
            make_step(model),
            TinySet(),
            cfg(),
            out,
            stage="train_test",
            validate=validate,
            callbacks=[crash],
            identity=identity,
        )


def test_resume_only_an_interrupted_run_of_the_same_identity(tmp_path, capsys):
    data = tmp_path / "prepared"
    data.mkdir()
    (data / "img.png").write_bytes(b"frame")
    run = RunRef("train_test", tmp_path / "run")
    identity = run_identity({"prepare": data})
    phash = "p" * 16
    _interrupted_run(run.directory, lambda: identity)
    latest = ckpt.find_latest(run.directory / "checkpoints")
    assert latest.step == 8 and latest.payload["identity"] == identity
    # the checkpoint's params hash is the loop's; use it as "the same params"
    phash = latest.payload["params_hash"]
    assert _resume_mode(run, phash, identity) == ("auto", 8)
    assert "resuming the interrupted run from step 8" in capsys.readouterr().out

    edited = {"code": dict(identity["code"], **{"umdepth/stages/identity.py": "0" * 64}), "data": identity["data"]}
    assert _resume_mode(run, phash, edited) == (False, None)
    assert (
        "code changed since the checkpoint: umdepth/stages (identity.py); starting from step 0"
        in capsys.readouterr().out
    )

    (data / "img.png").write_bytes(b"repaired frame")
    assert _resume_mode(run, phash, run_identity({"prepare": data})) == (False, None)
    assert "data changed since the checkpoint: prepare; starting from step 0" in capsys.readouterr().out

    assert _resume_mode(run, "other", identity) == (False, None)
    assert "params changed since the checkpoint" in capsys.readouterr().out


def test_a_finished_run_is_never_resumed(tmp_path, capsys):
    run = RunRef("train_test", tmp_path / "run")
    identity = run_identity({})
    seed_everything(7)
    model = Tiny()
    res = train(
        model,
        make_step(model),
        TinySet(),
        cfg(),
        run.directory,
        stage="train_test",
        validate=validate,
        identity=lambda: identity,
    )
    (run.directory / "checkpoints" / FINISHED_MARKER).write_text(json.dumps({"step": res.steps}))
    assert _resume_mode(run, res.params_hash, identity) == (False, None)
    out = capsys.readouterr().out
    assert (
        "finished at step 15 and the stage runs again: none of its params, code or data changed" in out
        and "starting from step 0" in out
    )
    assert not (run.directory / "checkpoints" / FINISHED_MARKER).exists()  # the new run is not finished


def test_model_pt_bytes_depend_on_the_weights_only_and_provenance_goes_to_the_sidecar(tmp_path):
    outs = []
    for name, lr in (("a", 1e-2), ("b", 1e-2)):
        seed_everything(7)
        model = Tiny()
        train(
            model,
            make_step(model),
            TinySet(),
            cfg(lr=lr),
            tmp_path / name,
            stage="train_test",
            params={"model": {"network": "tiny"}, "train": {"lr": lr}, "note": name},
        )
        outs.append(tmp_path / name)
    a, b = ((o / "model.pt").read_bytes() for o in outs)
    assert a == b  # other params (note), same weights and architecture: the same bytes
    side = json.loads((outs[1] / "model.json").read_text())
    assert side["config"]["note"] == "b" and side["step"] == 15 and "git_commit" in side and "params_hash" in side
    merged = ckpt.load_weights(outs[1] / "model.pt")
    assert (
        merged["config"]["note"] == "b"
        and merged["config"]["model"] == {"network": "tiny"}
        and merged["params_hash"] == side["params_hash"]
    )
