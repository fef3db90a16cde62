"""Fault injection on the smoke graph, as a user would do it: nothing trained is lost, nothing stale comes back.

One copy of the repository (a git repository with one commit, the smoke profile applied) is shared by
the scenarios, which run in file order:

- a code change (the photometric loss) under ``dvc repro`` retrains the teacher from step 0, says why,
  and gives other weights;
- ``dvc repro -f`` retrains (every step), and the same code gives bit-identical ``model.pt`` bytes, so
  nothing downstream is invalidated;
- a run killed with SIGKILL resumes from its checkpoint and ends with the weights of an uninterrupted run;
- a params typo fails in one line and leaves ``model.pt``, ``metrics.json`` and the train log as they were;
- an experiment (``dvc exp run --temp``) that changes an evaluation knob only re-runs evaluation:
  the trained weights come back from the DVC cache.

Slow (``make test-slow``): each scenario runs DVC and a training stage.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time

import pytest

from tests.repo_copy import BIN, copy_repo, run, stage_env, try_run

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

TEACHER = "artifacts/train_teacher"


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _commit(root, message: str) -> None:
    """Commit the lock (queued and --temp experiments start from the last commit, not the workspace)."""
    run(["git", "add", "-A"], root)
    if try_run(["git", "diff", "--cached", "--quiet"], root).returncode:
        run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", message], root)


def _ran(out: str) -> set[str]:
    return {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    pytest.importorskip("dvc")
    root = tmp_path_factory.mktemp("faults")
    copy_repo(root)
    run([str(BIN / "python"), "-m", "umdepth.cli", "config", "apply-profile", "smoke"], root)
    for cmd in (
        ["git", "init", "-q"],
        ["git", "add", "-A"],
        ["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "smoke"],
    ):
        run(cmd, root)
    run(["dvc", "repro", "train_teacher"], root)
    return root


def test_a_code_change_retrains_from_step_0_and_says_why(repo):
    before = _sha(repo / TEACHER / "model.pt")
    loss = repo / "umdepth" / "losses" / "photometric.py"
    text = loss.read_text()
    # the issue's own injection: the photometric error becomes the L1 term alone
    edited = text.replace("def photometric_error(", "def _unused_photometric_error(", 1)
    assert edited != text, "photometric.py no longer defines photometric_error: update this test"
    edited += (
        "\n\ndef photometric_error(pred, target, *args, **kwargs):\n"
        "    return (pred - target).abs().mean(1, keepdim=True)\n"
    )
    loss.write_text(edited)
    try:
        out = run(["dvc", "repro", "train_teacher"], repo)
        assert "train_teacher" in _ran(out)
        assert (
            "code changed since the checkpoint: umdepth/losses (photometric.py)" in out
            and "starting from step 0" in out
        )
        metrics = json.loads((repo / TEACHER / "metrics.json").read_text())
        assert metrics["resumed_from"] is None and metrics["steps_trained"] == metrics["step"]
        assert _sha(repo / TEACHER / "model.pt") != before
    finally:
        loss.write_text(text)
    run(["dvc", "repro", "train_teacher"], repo)
    assert _sha(repo / TEACHER / "model.pt") == before  # the original code gives the original weights again


def test_force_retrains_and_identical_weights_keep_their_bytes(repo):
    before = _sha(repo / TEACHER / "model.pt")
    out = run(["dvc", "repro", "-f", "train_teacher"], repo)
    assert "train_teacher" in _ran(out) and "starting from step 0" in out
    metrics = json.loads((repo / TEACHER / "metrics.json").read_text())
    assert metrics["steps_trained"] == metrics["step"] > 0
    assert _sha(repo / TEACHER / "model.pt") == before
    assert "Running stage" not in run(["dvc", "repro", "train_teacher"], repo)


def test_a_killed_run_resumes_to_the_weights_of_an_uninterrupted_run(repo):
    before = _sha(repo / TEACHER / "model.pt")
    ckpts = repo / TEACHER / "checkpoints"
    proc = subprocess.Popen(
        ["dvc", "repro", "-f", "train_teacher"],
        cwd=repo,
        env=stage_env(repo),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 600
        # the fresh run deletes the old checkpoints first; wait for its first one (step 2 of 3)
        while time.monotonic() < deadline and proc.poll() is None:
            if (ckpts / "step_000002.pt").is_file() and not (ckpts / "step_000003.pt").exists():
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    if (ckpts / "step_000003.pt").exists():
        pytest.skip("the run finished before it could be killed")
    out = run(["dvc", "repro", "train_teacher"], repo)
    assert "resuming the interrupted run from step 2" in out
    assert _sha(repo / TEACHER / "model.pt") == before


def test_a_params_typo_fails_in_one_line_and_loses_nothing(repo):
    files = ["model.pt", "model.json", "metrics.json", "train_log.jsonl", "train_log.csv"]
    before = {f: _sha(repo / TEACHER / f) for f in files}
    params = repo / "params.yaml"
    text = params.read_text()
    bad = text.replace("      max_steps: 3", "      max_steps: three", 1)
    assert bad != text
    params.write_text(bad)
    try:
        proc = try_run(["dvc", "repro", "train_teacher"], repo)
        assert proc.returncode != 0
        errors = [line for line in proc.stderr.splitlines() if line.startswith("train_teacher: error:")]
        assert len(errors) == 1 and "max_steps" in errors[0] and "Traceback" not in proc.stderr
        assert {f: _sha(repo / TEACHER / f) for f in files} == before
    finally:
        params.write_text(text)


def test_an_evaluation_only_experiment_restores_the_weights_instead_of_training(repo):
    run(["dvc", "repro", "evaluate@teacher"], repo)
    _commit(repo, "lock")
    out = run(["dvc", "exp", "run", "--temp", "-S", "evaluation.batch_size=1", "evaluate@teacher"], repo)
    ran = _ran(out)
    assert ran == {"evaluate@teacher"}, ran


def test_two_queued_evaluation_only_experiments_run_no_training_stage(repo):
    run(["dvc", "repro", "evaluate@teacher"], repo)
    _commit(repo, "lock")
    for value in ("1", "3"):  # the smoke profile's evaluation.batch_size is 2
        run(["dvc", "exp", "run", "--queue", "-S", f"evaluation.batch_size={value}", "evaluate@teacher"], repo)
    run(["dvc", "queue", "start", "-j", "1"], repo)
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline:
        status = run(["dvc", "queue", "status"], repo)
        if "Queued" not in status and "Running" not in status:
            break
        time.sleep(2)
    status = run(["dvc", "queue", "status"], repo)
    assert status.count("Success") == 2, status
    names = [line.split()[0] for line in status.splitlines() if "Success" in line]
    for name in names:
        logs = run(["dvc", "queue", "logs", name], repo)
        assert _ran(logs) == {"evaluate@teacher"}, logs[-3000:]


def test_a_missing_neighbour_fails_naming_the_file_and_loses_nothing(repo):
    before = _sha(repo / TEACHER / "model.pt")
    split = (repo / "artifacts/prepare_kitti_raw/splits/train_files.txt").read_text().split()
    folder, frame, side = split[0], int(split[1]), split[2]
    manifest = json.loads((repo / "artifacts/prepare_kitti_raw/manifest.json").read_text())
    root = repo / "artifacts/prepare_kitti_raw" / manifest["dataset_root"]
    image = root / folder / {"l": "image_02", "r": "image_03"}[side] / "data" / f"{frame + 1:010d}.png"
    assert image.is_file(), image
    saved = image.read_bytes()
    params = repo / "params.yaml"
    text = params.read_text()
    whole_epoch = text.replace("      max_steps: 3", "      max_steps: null", 1)  # every training item is read
    assert whole_epoch != text
    image.unlink()
    params.write_text(whole_epoch)
    try:
        # -s: this stage alone (DVC would otherwise re-run prepare_kitti_raw, whose output changed)
        proc = try_run(["dvc", "repro", "-f", "-s", "train_teacher"], repo)
        assert proc.returncode != 0
        errors = [line for line in proc.stderr.splitlines() if line.startswith("train_teacher: error:")]
        # the file is named whichever check meets it first (the split's own images, or an item's neighbour)
        assert len(errors) == 1 and image.name in errors[0] and "not found" in errors[0], proc.stderr[-2000:]
        assert _sha(repo / TEACHER / "model.pt") == before
    finally:
        image.write_bytes(saved)
        params.write_text(text)
