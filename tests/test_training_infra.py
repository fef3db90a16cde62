"""Training infrastructure: schedule across the freeze, checkpoints, determinism, exact resume.

Everything runs on a tiny stand-in model (two small conv nets + a linear "pose") over a random
in-memory dataset whose items draw monodepth2-style augmentation from the global generators, and
whose step function draws from the global torch generator, so that every source of randomness a
real run has is exercised.
"""

from __future__ import annotations

import copy
import json
import os
import random
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from umdepth.schema import ConfigError, from_dict
from umdepth.training import checkpoint as ckpt
from umdepth.training.config import TrainConfig
from umdepth.training.data_order import SeededItems, TrainSampler, epoch_order, make_train_loader
from umdepth.training.determinism import (
    capture_rng,
    configure,
    cores_per_process,
    derive_seed,
    restore_rng,
    restore_settings,
    rng_fork,
    seed_everything,
)
from umdepth.training.loop import NonFiniteLossError, StepEnd, train
from umdepth.training.progress import Progress, Throughput
from umdepth.training.schedule import (
    Schedule,
    build_optimizer,
    build_scheduler,
    freeze_groups,
    run_length,
    step_boundary,
)

HERE = Path(__file__).resolve().parent


# ----------------------------------------------------------------------------- stand-ins ----
class TinySet(torch.utils.data.Dataset):
    """10 random items; augmentation from python random, numpy and torch global generators."""

    def __init__(self, n: int = 10):
        g = torch.Generator().manual_seed(123)
        self.images = torch.rand(n, 3, 8, 8, generator=g)
        self.vecs = torch.rand(n, 6, generator=g)

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int) -> dict:
        img = self.images[i]
        if random.random() > 0.5:
            img = img.flip(-1)
        img = img * float(np.random.uniform(0.8, 1.2)) + 0.01 * torch.rand(1)
        return {"image": img, "target": img.mean(0, keepdim=True), "vec": self.vecs[i], ("K", 0): torch.eye(4)}


class Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.teacher = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.ReLU(), nn.Conv2d(4, 1, 3, padding=1))
        self.pose = nn.Linear(6, 6)
        self.student = nn.Sequential(
            nn.Conv2d(3, 4, 3, padding=1), nn.BatchNorm2d(4), nn.ReLU(), nn.Conv2d(4, 1, 3, padding=1)
        )
        self.drop = nn.Dropout(0.2)
        self.freeze_calls = 0

    def param_groups(self):
        return {
            "teacher": list(self.teacher.parameters()),
            "pose": list(self.pose.parameters()),
            "student": list(self.student.parameters()),
        }

    def freeze_teacher(self):
        self.teacher.eval()
        self.pose.eval()
        self.freeze_calls += 1


def make_step(model: Tiny, nan_at: int | None = None):
    def step(batch, ctx):
        x, y = batch["image"], batch["target"]
        noise = 0.01 * torch.rand_like(y)  # a global-RNG draw inside the step
        photometric = ((model.student(model.drop(x)) - y - noise) ** 2).mean()
        teacher = ((model.teacher(x) - y) ** 2).mean() + model.pose(batch["vec"]).pow(2).mean()
        if nan_at is not None and ctx.step + 1 == nan_at:
            photometric = photometric * float("nan")
        return photometric + teacher, {"photometric": photometric, "teacher": teacher.detach()}

    return step


def validate(model, step):
    x = torch.linspace(0, 1, 3 * 8 * 8).reshape(1, 3, 8, 8)
    return {"abs_rel": model.student(x).abs().mean().item(), "teacher_out": model.teacher(x).mean().item()}


def cfg(**kw) -> TrainConfig:
    # 10 items / batch 2 = 5 steps per epoch, 3 epochs = 15 steps; freeze at step 9, decay at 12.
    base = dict(
        epochs=3,
        batch_size=2,
        lr=1e-2,
        lr_decay_at=0.8,
        freeze_at=0.6,
        checkpoint_every=4,
        keep_last=2,
        seed=7,
        threads=1,
        device="cpu",
        log_every=2,
        val_every=5,
        progress=False,
    )
    return TrainConfig(**{**base, **kw})


def run(out: Path, c: TrainConfig | None = None, **kw):
    seed_everything(c.seed if c else 7)
    model = Tiny()
    step_fn = make_step(model, kw.pop("nan_at", None))
    res = train(model, step_fn, TinySet(), c or cfg(), out, stage="train_test", validate=validate, **kw)
    return model, res


def assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"{k} differs"


class FakeTracker:
    def __init__(self):
        self.metrics: list[tuple[int, dict]] = []
        self.tags: dict = {}
        self.artifacts: list = []

    def log_metrics(self, metrics, step=None):
        self.metrics.append((step, dict(metrics)))

    def log_params(self, params):
        pass

    def set_tags(self, tags):
        self.tags.update(tags)

    def log_artifact(self, path, artifact_path=None):
        self.artifacts.append(Path(path))


@pytest.fixture(autouse=True, scope="module")
def _restore_process_settings():
    before = configure(threads=torch.get_num_threads(), deterministic=torch.are_deterministic_algorithms_enabled())
    yield
    restore_settings(before)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted 15-step run, shared by the resume tests."""
    out = tmp_path_factory.mktemp("reference")
    tracker = FakeTracker()
    lrs: list[dict] = []
    snaps: dict = {}

    def record(end: StepEnd):
        lrs.append({g["name"]: g["lr"] for g in end.optimizer.param_groups})
        if end.step == 9:  # the freeze step is 9: snapshot what must not change any more
            snaps["teacher"] = {k: v.clone() for k, v in end.model.teacher.state_dict().items()}
            snaps["student"] = {k: v.clone() for k, v in end.model.student.state_dict().items()}

    seed_everything(7)
    model = Tiny()
    seen_lr: list[dict] = []

    def step_fn(batch, ctx, _inner=make_step(model)):
        seen_lr.append({"step": ctx.step, "frozen": ctx.teacher_frozen})
        return _inner(batch, ctx)

    res = train(
        model,
        step_fn,
        TinySet(),
        cfg(),
        out,
        stage="train_test",
        validate=validate,
        tracker=tracker,
        callbacks=[record],
    )
    return {"out": out, "model": model, "res": res, "tracker": tracker, "lrs": lrs, "snaps": snaps, "ctx": seen_lr}


# ------------------------------------------------------------------------------ config ----
def test_config_defaults_and_errors():
    c = from_dict(TrainConfig, {})
    assert (c.lr, c.lr_decay_factor, c.lr_decay_at, c.freeze_at) == (1e-4, 0.1, 0.75, 0.75)
    with pytest.raises(ConfigError, match=r"train\.precision: expected one of"):
        from_dict(TrainConfig, {"precision": "fp16"}, "train")
    with pytest.raises(ConfigError, match=r"lr: expected float > 0.0"):
        from_dict(TrainConfig, {"lr": 0.0})
    with pytest.raises(ConfigError, match=r"keep_last: expected int >= 1"):
        from_dict(TrainConfig, {"keep_last": 0})
    with pytest.raises(ConfigError, match=r"train\.freeze_groups: expected at least one"):
        from_dict(TrainConfig, {"freeze_groups": []}, "train")
    assert from_dict(TrainConfig, {"freeze_groups": [], "freeze_at": None}).freeze_at is None


# ---------------------------------------------------------------------------- schedule ----
def test_step_boundaries_scale_with_run_length():
    assert step_boundary(0.75, 20 * 3700) == 15 * 3700  # paper: last 5 of 20 epochs
    assert step_boundary(0.75, 10) == 8  # 7.5 rounds up
    assert step_boundary(1.0, 10) == 10 and step_boundary(0.0, 10) == 0
    assert run_length(TrainConfig(epochs=20, batch_size=12), 39810) == (3317, 66340)
    assert run_length(TrainConfig(epochs=20, steps_per_epoch=7, max_steps=30), 5) == (7, 30)
    with pytest.raises(ValueError, match="batch_size: 12 is larger than the training set"):
        run_length(TrainConfig(batch_size=12), 5)


def test_lr_every_step_is_piecewise_and_decay_survives_the_freeze(reference):
    # Expected: student 1e-2 for steps 0..11, 1e-3 from 12 (decay AFTER the freeze at 9: the
    # ManyDepth bug would leave it at 1e-2); teacher/pose 1e-2 for 0..8 and 0 from 9 on.
    got = reference["lrs"]  # group lrs after each step = the lr of the NEXT step
    expected = [
        {"teacher": 1e-2 if s < 9 else 0.0, "pose": 1e-2 if s < 9 else 0.0, "student": 1e-2 if s < 12 else 1e-2 * 0.1}
        for s in range(1, 16)
    ]
    assert got == expected
    logged = {step: m["lr"] for step, m in reference["tracker"].metrics if "lr" in m}
    assert logged[2] == 1e-2 and logged[12] == 1e-2 and logged[14] == pytest.approx(1e-3)
    assert [c["frozen"] for c in reference["ctx"]] == [s >= 9 for s in range(15)]


def test_adam_moves_params_with_zero_grad_but_not_after_freeze():
    p, q = nn.Parameter(torch.ones(3)), nn.Parameter(torch.ones(3))
    opt = build_optimizer({"teacher": [p], "student": [q]}, TrainConfig(lr=0.1))
    for _ in range(3):
        opt.zero_grad()
        (p.sum() + q.sum()).backward()
        opt.step()
    # A zero gradient is not a freeze: Adam's momentum keeps moving the parameter.
    before = p.detach().clone()
    p.grad = torch.zeros_like(p)
    q.grad = torch.zeros_like(q)
    opt.step()
    assert not torch.equal(p.detach(), before)
    # The freeze: requires_grad off and grad None, so Adam skips it even with lr > 0.
    frozen = freeze_groups(opt, ["teacher"])
    assert frozen == [p] and not p.requires_grad and p.grad is None
    before, q_before = p.detach().clone(), q.detach().clone()
    opt.zero_grad(set_to_none=True)
    q.sum().backward()
    opt.step()
    assert torch.equal(p.detach(), before) and not torch.equal(q.detach(), q_before)


def test_teacher_lr_is_the_base_lr_of_the_freeze_groups_and_the_schedule_scales_it():
    p, q, r = (nn.Parameter(torch.ones(2)) for _ in range(3))
    cfg = TrainConfig(lr=1e-3, teacher_lr=1e-4, lr_decay_at=0.5, freeze_at=0.75)
    opt = build_optimizer({"teacher": [p], "pose": [q], "student": [r]}, cfg)
    assert {g["name"]: g["lr"] for g in opt.param_groups} == {"teacher": 1e-4, "pose": 1e-4, "student": 1e-3}
    sched = build_scheduler(opt, Schedule.from_config(cfg, 8), cfg.freeze_groups)
    lrs = []
    for _ in range(8):
        opt.step()
        sched.step()
        lrs.append({g["name"]: g["lr"] for g in opt.param_groups})
    assert lrs[2] == {"teacher": 1e-4, "pose": 1e-4, "student": 1e-3}
    assert lrs[4]["teacher"] == pytest.approx(1e-5) and lrs[4]["student"] == pytest.approx(1e-4)
    assert lrs[6]["teacher"] == 0.0 and lrs[6]["student"] == pytest.approx(1e-4)
    assert {
        g["name"]: g["lr"] for g in build_optimizer({"teacher": [p], "student": [r]}, TrainConfig(lr=0.1)).param_groups
    } == {"teacher": 0.1, "student": 0.1}


def test_frozen_params_do_not_change_after_freeze_in_the_loop(reference):
    model, snaps = reference["model"], reference["snaps"]
    assert_same_state(snaps["teacher"], model.teacher.state_dict())
    assert not torch.equal(snaps["student"]["0.weight"], model.student[0].weight)
    assert model.freeze_calls == 1 and not model.teacher.training  # eval mode survived validation


def test_fused_and_for_loop_adam_take_the_same_steps_and_skip_a_grad_of_none():
    torch.manual_seed(0)
    start = [torch.randn(7, 5), torch.randn(3)]
    grads = [[torch.randn_like(t) for t in start] for _ in range(6)]
    finals = {}
    for impl in ("fused", "for_loop"):
        ps = [nn.Parameter(t.clone()) for t in start]
        frozen = nn.Parameter(torch.ones(2))
        opt = build_optimizer(
            {"student": ps, "teacher": [frozen]}, TrainConfig(lr=1e-2, adam_impl=impl, weight_decay=1e-3)
        )
        assert opt.defaults["fused"] is (True if impl == "fused" else None)
        for g in grads:
            for p, gi in zip(ps, g):
                p.grad = gi.clone()
            frozen.grad = None  # a frozen group: Adam must leave it alone
            opt.step()
        assert torch.equal(frozen, torch.ones(2))
        finals[impl] = [p.detach() for p in ps]
    for a, b in zip(finals["fused"], finals["for_loop"]):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)  # the same update, rounded in another order


def test_scheduler_refuses_unknown_freeze_group():
    p = nn.Parameter(torch.ones(1))
    opt = build_optimizer({"all": [p]}, TrainConfig())
    with pytest.raises(
        ConfigError, match=r"train\.freeze_groups: \['teacher', 'pose'\] are not parameter groups.*\['all'\]"
    ):
        build_scheduler(opt, Schedule.from_config(TrainConfig(), 10), ("teacher", "pose"))


def test_param_groups_must_cover_the_model(tmp_path):
    model = Tiny()
    with pytest.raises(ValueError, match=r"trainable parameters in no group would never train: student\.0\.weight"):
        train(
            model,
            make_step(model),
            TinySet(),
            cfg(),
            tmp_path,
            stage="s",
            param_groups={"teacher": list(model.teacher.parameters()), "pose": list(model.pose.parameters())},
        )


# ------------------------------------------------------------------------- determinism ----
def test_derive_seed_and_rng_capture_restore():
    assert derive_seed(1, "a", 2) == derive_seed(1, "a", 2) != derive_seed(1, "a", 3)
    assert 0 <= derive_seed(2**62, "x") < 2**63
    seed_everything(3)
    state = capture_rng()
    first = (random.random(), np.random.rand(), torch.rand(2))
    restore_rng(state)
    again = (random.random(), np.random.rand(), torch.rand(2))
    assert first[:2] == again[:2] and torch.equal(first[2], again[2])
    restore_rng(state)
    with rng_fork():  # draws inside the fork do not shift the draws after it
        torch.rand(5), random.random(), np.random.rand()
    after = (random.random(), np.random.rand(), torch.rand(2))
    assert after[:2] == first[:2] and torch.equal(after[2], first[2])


def test_data_stream_resumes_exactly_and_is_worker_independent():
    full = list(TrainSampler(10, 12, seed=5, start=0, stop=36))
    assert list(TrainSampler(10, 12, seed=5, start=17, stop=36)) == full[17:]
    assert [e for e, _ in full] == [0] * 12 + [1] * 12 + [2] * 12
    first = epoch_order(10, 12, 5, 0).tolist()
    assert sorted(first[:10]) == list(range(10))  # an epoch longer than the set: permutation, then more
    assert first != epoch_order(10, 12, 5, 1).tolist()
    items = SeededItems(TinySet(), seed=5)
    torch.manual_seed(0)
    probe = (torch.rand(1),)
    torch.manual_seed(0)
    a = items[(1, 3)]["image"]
    assert torch.equal(probe[0], torch.rand(1))  # loading in the main process leaves its RNG alone
    b = items[(0, 4)]["image"], items[(1, 3)]["image"]
    assert torch.equal(a, b[1]) and not torch.equal(a, b[0])
    kw = dict(batch_size=2, samples_per_epoch=10, seed=5, start_step=2, total_steps=6)
    serial = [bt["image"] for bt in make_train_loader(TinySet(), num_workers=0, **kw)]
    parallel = [bt["image"] for bt in make_train_loader(TinySet(), num_workers=2, **kw)]
    assert len(serial) == 4 and all(torch.equal(x, y) for x, y in zip(serial, parallel))


# -------------------------------------------------------------------------- checkpoints ----
def _payload(step: int) -> dict:
    return {
        "stage": "s",
        "step": step,
        "model": {"w": torch.full((4,), step + 0.5123)},
        "params_hash": "abc",
        "rng": capture_rng(),
    }


def test_checkpoint_round_trip_keep_last_and_atomic_failure(tmp_path, monkeypatch):
    for s in (1, 2, 3):
        ckpt.save_checkpoint(tmp_path, _payload(s), keep_last=2)
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path)] == [2, 3]
    data = ckpt.load_checkpoint(ckpt.checkpoint_path(tmp_path, 3))
    assert data["format_version"] == ckpt.FORMAT_VERSION and torch.equal(data["model"]["w"], torch.full((4,), 3.5123))
    restore_rng(data["rng"])  # survives weights_only loading

    def broken_save(obj, fh):
        fh.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_checkpoint(tmp_path, _payload(4), keep_last=1)
    monkeypatch.undo()
    # Nothing was pruned and no temporary is left: the failed save changed nothing.
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path)] == [2, 3]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000002.pt", "step_000003.pt"]


def test_find_latest_skips_truncated_damaged_and_empty_files(tmp_path):
    good = ckpt.save_checkpoint(tmp_path, _payload(5), keep_last=5)
    raw = good.read_bytes()
    ckpt.checkpoint_path(tmp_path, 9).write_bytes(raw[: len(raw) // 2])  # a user's interrupted copy
    flipped = bytearray(raw)
    flipped[raw.index(np.float32(5.5123).tobytes())] ^= 0x01  # inside the tensor: torch.load reads it fine
    ckpt.checkpoint_path(tmp_path, 8).write_bytes(bytes(flipped))
    ckpt.checkpoint_path(tmp_path, 7).write_bytes(b"")
    with pytest.warns(UserWarning) as rec:
        latest = ckpt.find_latest(tmp_path)
    assert latest is not None and latest.path == good and latest.step == 5
    text = " ".join(str(w.message) for w in rec)
    assert (
        "step_000009.pt: unreadable" in text
        and "step_000008.pt: content digest mismatch" in text
        and "step_000007.pt" in text
    )
    # A later save never counts the damaged higher-step files among those it keeps.
    ckpt.save_checkpoint(tmp_path, _payload(6), keep_last=1)
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path)] == [6, 7, 8, 9]


def test_a_damaged_checkpoint_is_warned_about_once_per_file(tmp_path):
    good = ckpt.save_checkpoint(tmp_path, _payload(5), keep_last=5)
    damaged = ckpt.checkpoint_path(tmp_path, 9)
    damaged.write_bytes(good.read_bytes()[:100])
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")  # the default filter's per-line dedup would hide a second caller's copy
        for _ in range(3):  # a stage run asks for the resume point from more than one place
            assert ckpt.find_latest(tmp_path).step == 5
    assert [str(w.message).count("step_000009.pt") for w in rec] == [1]
    damaged.write_bytes(good.read_bytes()[:200])  # damaged anew: a new warning
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        assert ckpt.find_latest(tmp_path).step == 5
    assert len(rec) == 1 and "step_000009.pt: unreadable" in str(rec[0].message)


def test_params_mismatch_names_both_hashes_and_file(tmp_path):
    path = ckpt.save_checkpoint(tmp_path, _payload(2), keep_last=1)
    loaded = ckpt.find_latest(tmp_path)
    with pytest.raises(ckpt.ParamsMismatchError, match=rf"{path}.*params hash is abc, the current params hash is def"):
        ckpt.check_compatible(loaded, params_hash="def", stage="s")
    with pytest.warns(UserWarning, match="resuming anyway"):
        ckpt.check_compatible(loaded, params_hash="def", stage="s", force=True)
    with pytest.raises(ckpt.ParamsMismatchError, match="written by stage 's', this is stage 't'"):
        ckpt.check_compatible(loaded, params_hash="abc", stage="t")


# ------------------------------------------------------------------------------- loop ----
def test_outputs_logging_and_metrics_json(reference):
    out, res, tracker = reference["out"], reference["res"], reference["tracker"]
    assert [s for s, _ in ckpt.list_checkpoints(out / "checkpoints")] == [12, 15]  # 4, 8 pruned
    metrics = json.loads((out / "metrics.json").read_text())
    assert (
        metrics["step"] == 15
        and metrics["val"] == res.val_metrics
        and set(metrics["val"]) == {"abs_rel", "teacher_out"}
    )
    assert metrics["val"] == validate(copy.deepcopy(reference["model"]).eval(), 15)
    train_logs = {s: m for s, m in tracker.metrics if "lr" in m}
    assert sorted(train_logs) == [2, 4, 6, 8, 10, 12, 14, 15]
    assert {"loss/photometric", "loss/teacher", "loss/total", "lr", "images_per_s"} <= set(train_logs[2])
    assert train_logs[2]["images_per_s"] > 0
    val_logs = [s for s, m in tracker.metrics if "val/abs_rel" in m]
    assert val_logs == [5, 10, 15]
    weights = ckpt.load_weights(out / "model.pt")
    assert_same_state(weights["model"], reference["model"].state_dict())
    assert tracker.artifacts == [out / "metrics.json"] and tracker.tags["umdepth.total_steps"] == 15


def test_crash_in_callback_then_resume_is_bit_identical(reference, tmp_path):
    def crash(end: StepEnd):
        if end.step == 10:  # between checkpoints 8 and 12: steps 9-10 are redone after resume
            raise KeyboardInterrupt("simulated crash")

    with pytest.raises(KeyboardInterrupt):
        run(tmp_path, callbacks=[crash])
    assert ckpt.find_latest(tmp_path / "checkpoints").step == 8
    model, res = run(tmp_path, resume=True)
    assert res.resumed_from == 8 and model.freeze_calls == 1
    assert_same_state(model.state_dict(), reference["model"].state_dict())
    assert res.val_metrics == reference["res"].val_metrics and res.train_terms == reference["res"].train_terms
    a = ckpt.load_checkpoint(res.checkpoint)["optimizer"]
    b = ckpt.load_checkpoint(reference["res"].checkpoint)["optimizer"]
    assert ckpt.payload_digest({"o": a}) == ckpt.payload_digest({"o": b})


def test_rerun_of_a_finished_stage_resumes_automatically_and_param_change_is_refused(reference, tmp_path):
    import shutil

    shutil.copytree(reference["out"], tmp_path / "run")
    calls = []
    seed_everything(7)
    model = Tiny()
    res = train(
        model, lambda b, c: calls.append(1), TinySet(), cfg(), tmp_path / "run", stage="train_test", validate=validate
    )
    assert calls == [] and res.resumed_from == 15 and res.val_metrics == reference["res"].val_metrics
    assert model.freeze_calls == 1 and not any(p.requires_grad for p in model.teacher.parameters())  # freeze re-applied
    with pytest.raises(
        ckpt.ParamsMismatchError,
        match=r"step_000015\.pt: cannot resume: its params hash is \w+, the current params hash is \w+",
    ):
        run(tmp_path / "run", cfg(lr=5e-3))
    with pytest.warns(UserWarning, match="removing 2 existing checkpoint"):
        _, fresh = run(tmp_path / "run", cfg(lr=5e-3, max_steps=3), resume=False)
    assert fresh.resumed_from is None and [s for s, _ in ckpt.list_checkpoints(tmp_path / "run" / "checkpoints")] == [3]
    with pytest.raises(FileNotFoundError, match="resume=True but there is no complete checkpoint"):
        run(tmp_path / "empty", resume=True)


def test_nan_loss_stops_with_step_and_term_and_keeps_last_checkpoint(tmp_path):
    with pytest.raises(
        NonFiniteLossError,
        match=r"non-finite loss at step 7 \(epoch 1\) in term\(s\) total, photometric .*step_000004\.pt",
    ) as exc:
        run(tmp_path, nan_at=7)
    assert exc.value.step == 7 and exc.value.terms == ("total", "photometric")
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path / "checkpoints")] == [4]
    assert ckpt.load_checkpoint(ckpt.checkpoint_path(tmp_path / "checkpoints", 4))["step"] == 4
    assert not (tmp_path / "metrics.json").exists()


def test_bf16_autocast_and_channels_last_reach_the_step(tmp_path):
    seen = []
    seed_everything(0)
    model = Tiny()
    inner = make_step(model)

    def step_fn(batch, ctx):
        seen.append((torch.is_autocast_enabled("cpu"), batch["image"].is_contiguous(memory_format=torch.channels_last)))
        return inner(batch, ctx)

    res = train(
        model,
        step_fn,
        TinySet(),
        cfg(precision="bf16", channels_last=True, max_steps=3, freeze_at=None),
        tmp_path,
        stage="s",
    )
    assert seen == [(True, True)] * 3 and np.isfinite(res.train_terms["loss/total"])
    assert model.student[0].weight.dtype == torch.float32


def test_progress_lines_and_throughput_excludes_paused_time(capsys):
    import io

    stream = io.StringIO()
    p = Progress(4, 2, stream=stream, desc="train_x", interactive=False)
    p.update(3)
    p.update(4, {"loss": 0.5, "lr": 1e-4}, epoch=0)
    p.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("train_x step 4/4 | epoch 0 | loss 0.5 | lr 0.0001 | ETA ")
    now = [0.0]
    t = Throughput(clock=lambda: now[0])
    t.add(12)
    now[0] = 1.0
    with t.paused():
        now[0] = 4.0
    now[0] = 5.0
    assert t.rate() == pytest.approx(12 / 2.0)


# ------------------------------------------------------------- kill -9 in a subprocess ----
CHILD = """
import os, signal, sys, time, torch
sys.path.insert(0, {tests!r})
import test_training_infra as T
mode, out = sys.argv[1], sys.argv[2]
if mode == "kill_in_write":
    real, calls = torch.save, [0]
    def dying_save(obj, fh):
        calls[0] += 1
        if calls[0] == 2:  # the step-8 checkpoint: half written, then SIGKILL
            import io
            buf = io.BytesIO(); real(obj, buf); fh.write(buf.getvalue()[: len(buf.getvalue()) // 2]); fh.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        real(obj, fh)
    torch.save = dying_save
def report(end):
    print("step", end.step, flush=True)
    time.sleep(0.05)  # leaves the parent time to kill before the run can finish
T.run(__import__("pathlib").Path(out), callbacks=[report])
"""


def _child(tmp_path: Path, mode: str) -> subprocess.Popen:
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(tests=str(HERE)))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    return subprocess.Popen(
        [sys.executable, str(script), mode, str(tmp_path / "run")], stdout=subprocess.PIPE, text=True, env=env
    )


@pytest.mark.timeout(180)
def test_sigkill_mid_run_then_resume_is_bit_identical(reference, tmp_path):
    proc = _child(tmp_path, "plain")
    try:
        for line in proc.stdout:  # kill as soon as step 6 is reported: somewhere inside step 7
            if line.strip() == "step 6":
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "run" / "metrics.json").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the resume must find a clean checkpoint, no damaged file
        model, res = run(tmp_path / "run")
    assert res.resumed_from in (4, 8)  # 8 only if the kill came after the step-8 save
    assert_same_state(model.state_dict(), reference["model"].state_dict())
    assert json.loads((tmp_path / "run" / "metrics.json").read_text()) == json.loads(
        (reference["out"] / "metrics.json").read_text()
    )


@pytest.mark.timeout(180)
def test_sigkill_while_writing_a_checkpoint_then_resume(reference, tmp_path):
    proc = _child(tmp_path, "kill_in_write")
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    ckdir = tmp_path / "run" / "checkpoints"
    assert [p.name for p in ckdir.glob(".step_000008.pt.*.tmp")] and [s for s, _ in ckpt.list_checkpoints(ckdir)] == [4]
    model, res = run(tmp_path / "run")
    assert res.resumed_from == 4 and not list(ckdir.glob(".*.tmp"))
    assert_same_state(model.state_dict(), reference["model"].state_dict())


# ------------------------------------------------------------------------- teacher step ----
class ShiftedTexture(torch.utils.data.Dataset):
    """Frames -1, 0, +1 are crops of one smooth texture, 2 px apart: a sideways-moving camera."""

    def __init__(self, n: int = 2, h: int = 64, w: int = 128):
        g = torch.Generator().manual_seed(0)
        self.tex = nn.functional.interpolate(
            torch.rand(1, 3, h // 4, w // 4 + 4, generator=g), size=(h, w + 16), mode="bilinear"
        )[0]
        self.n, self.w = n, w
        self.K = torch.tensor([[0.58 * w, 0, 0.5 * w, 0], [0, 1.92 * h, 0.5 * h, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        item = {("K", 0): self.K, ("inv_K", 0): torch.linalg.inv(self.K)}
        for f in (-1, 0, 1):
            item[("color", f, 0)] = item[("color_aug", f, 0)] = self.tex[:, :, 8 + 2 * f : 8 + 2 * f + self.w]
        return item


def test_teacher_step_lowers_the_loss_in_20_steps(tmp_path):
    from umdepth.models.build import PoseConfig, TeacherConfig, build_pose, build_teacher
    from umdepth.models.encoders import EncoderConfig
    from umdepth.training.teacher_step import TeacherSystem, make_teacher_step

    seed_everything(0)
    system = TeacherSystem(
        build_teacher(
            TeacherConfig(encoder=EncoderConfig(name="resnet18", width=0.0625), decoder_channels=(4, 4, 8, 8, 16))
        ),
        build_pose(
            PoseConfig(encoder=EncoderConfig(name="resnet18", width=0.0625, num_input_images=2), hidden_channels=8)
        ),
    )
    pose_before = [p.detach().clone() for p in system.pose.parameters()]
    with pytest.raises(ConfigError, match="nothing would train after the freeze"):  # the default freeze_at
        train(
            system,
            make_teacher_step(system),
            ShiftedTexture(),
            cfg(max_steps=1),
            tmp_path / "refused",
            stage="train_teacher",
        )
    losses: list[StepEnd] = []
    c = TrainConfig(
        epochs=20, batch_size=2, steps_per_epoch=1, lr=1e-3, freeze_at=None, threads=1, device="cpu", progress=False
    )
    train(
        system,
        make_teacher_step(system),
        ShiftedTexture(),
        c,
        tmp_path / "run",
        stage="train_teacher",
        callbacks=[losses.append],
    )
    photometric = [e.terms["photometric"] for e in losses]
    assert len(losses) == 20 and set(losses[0].terms) == {"photometric", "smoothness"}
    assert losses[-1].loss < 0.8 * losses[0].loss and photometric[-1] < 0.8 * photometric[0]
    assert any(not torch.equal(a, b) for a, b in zip(pose_before, system.pose.parameters()))  # the pose net trains too


def test_configure_sets_torchs_determinism_flag_without_importing_inductor():
    import subprocess
    import sys

    code = (
        "import sys, torch\nfrom umdepth.training.determinism import configure, restore_settings\n"
        "before = configure(threads=1, deterministic=True)\n"
        "assert torch.are_deterministic_algorithms_enabled()\n"
        "assert not torch.is_deterministic_algorithms_warn_only_enabled()\n"
        "assert not torch.utils.deterministic.fill_uninitialized_memory\n"  # the NaN fill of every torch.empty: off
        "restore_settings(before)\nassert not torch.are_deterministic_algorithms_enabled()\n"
        "assert torch.utils.deterministic.fill_uninitialized_memory\n"
        "print('torch._inductor.config' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"  # 1.4 s per stage saved: nothing here compiles


def test_configure_advises_fewer_threads_than_cores_per_process(monkeypatch):
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    cores = cores_per_process()
    before = configure(threads=cores + 1, deterministic=False)
    try:
        assert any(
            f"train.threads is {cores + 1}" in line and f"set train.threads: {cores}" in line for line in before.advice
        )
        assert not any("train.threads" in line for line in configure(threads=cores, deterministic=False).advice)
        monkeypatch.setenv("LOCAL_WORLD_SIZE", str(cores + 1))  # torchrun: more processes than cores, each gets 1
        assert cores_per_process() == 1
        assert any("set train.threads: 1" in line for line in configure(threads=2, deterministic=False).advice)
        monkeypatch.setenv("LOCAL_WORLD_SIZE", "not-a-number")  # a garbled launcher variable reads as one process
        assert cores_per_process() == cores
    finally:
        restore_settings(before)


_MMAPPED_BLOCKS = """
import ctypes, sys, torch
from umdepth.training.determinism import configure

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
                                               "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
if not hasattr(libc, "mallinfo2"):
    print("skip")
    sys.exit(0)
libc.mallinfo2.restype = MallInfo2
configure(threads=1, deterministic=False, retain_freed_memory=sys.argv[1] == "retain")
before = libc.mallinfo2().hblks
x = torch.empty(16 * 2**20)  # 64 MiB: above glibc's largest mmap threshold (32 MiB)
print(libc.mallinfo2().hblks - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_retain_freed_memory_serves_large_tensors_from_the_heap():
    """train.retain_freed_memory: a 64 MiB tensor is one more mmapped block with glibc's default allocator and
    none once freed memory is retained (so it reuses freed heap instead of page-faulting new pages in)."""
    import subprocess

    counts = {}
    for mode in ("default", "retain"):
        out = subprocess.run([sys.executable, "-c", _MMAPPED_BLOCKS, mode], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        if out.stdout.strip() == "skip":
            pytest.skip("C library without mallinfo2 (not glibc >= 2.33)")
        counts[mode] = int(out.stdout.strip())
    assert counts == {"default": 1, "retain": 0}


def test_configure_retains_freed_memory_only_when_asked(monkeypatch):
    import umdepth.allocator as allocator

    calls = []
    monkeypatch.setattr(allocator, "retain_freed_memory", lambda: calls.append(1) or True)
    restore_settings(configure(threads=1, deterministic=False))
    assert calls == []
    restore_settings(configure(threads=1, deterministic=False, retain_freed_memory=True))
    assert calls == [1]
    assert TrainConfig().retain_freed_memory  # the default of every profile


def test_bf16_support_reads_the_cpu_flags_and_the_loop_warns_when_emulated(tmp_path, monkeypatch):
    from umdepth.training import loop
    from umdepth.training.precision import Bf16Support, bf16_support

    amx = bf16_support("cpu", cpuinfo="processor: 0\nflags\t\t: fpu avx512f avx512_bf16 amx_bf16 amx_tile\n")
    assert amx.native and "amx_bf16" in amx.detail and amx.tags()["umdepth.bf16_native"] == "true"
    plain = bf16_support("cpu", cpuinfo="flags\t\t: fpu avx2 avx512f\n")
    assert not plain.native and "avx512f" in plain.detail
    monkeypatch.setattr(loop, "bf16_support", lambda device: Bf16Support("cpu", False, "CPU flags: avx2"))
    tracker = FakeTracker()
    with pytest.warns(UserWarning, match="has no native bf16 .*set train.precision: fp32"):
        run(tmp_path, cfg(precision="bf16", max_steps=1), tracker=tracker)
    assert tracker.tags["umdepth.bf16_native"] == "false"


# ------------------------------------------------------------------ progress: lines in time ----
class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _lines_at(step_s: float, steps: int, **kw) -> tuple[list[float], list[str]]:
    """(clock time of each line, the lines) of a line-mode run whose steps take ``step_s`` seconds."""
    import io

    clock, stream, times = FakeClock(), io.StringIO(), []
    p = Progress(steps, 0, stream=stream, desc="train_x", clock=clock, **{"interactive": False, "every_s": 10.0, **kw})
    for step in range(1, steps + 1):
        clock.t += step_s
        before = stream.getvalue().count("\n")
        p.update(step, {"loss": 1.0 / step} if step % 5 == 0 else None, epoch=step // 50)
        if stream.getvalue().count("\n") > before:
            times.append(clock.t)
    p.close()
    return times, stream.getvalue().splitlines()


def test_plain_lines_come_at_least_every_progress_every_s():
    times, lines = _lines_at(3.0, 100)  # 300 s of 3-s steps
    gaps = np.diff([0.0, *times])
    assert (
        gaps.max() <= 10.0 and gaps[:-1].min() >= 10.0 - 3.0
    )  # never silent for 10 s, never a line per step (but the last)
    assert times[-1] == 300.0 and lines[-1].startswith("train_x step 100/100 | epoch 2 | loss 0.01 | ETA 0:00:00")
    # the latest logged scalars ride on each line, whichever step logged them
    assert lines[0] == "train_x step 3/100 | epoch 0 | ETA 0:04:51"
    assert lines[1].startswith("train_x step 6/100 | epoch 0 | loss 0.2 | ETA ")
    # steps longer than the interval: a line after each one
    times, lines = _lines_at(15.0, 4)
    assert times == [15.0, 30.0, 45.0, 60.0]
    # a run shorter than the interval says where it ended
    times, lines = _lines_at(0.01, 20)
    assert len(lines) == 1 and lines[0].startswith("train_x step 20/20 ")


def test_progress_false_means_no_bar_but_lines_and_the_loop_prints_them(tmp_path, capsys):
    # progress: false on a terminal: lines, not a bar (the embedded profile's stages were silent for minutes)
    times, lines = _lines_at(3.0, 40, interactive=True, bar=False)
    assert len(lines) == 14 and all("\r" not in line for line in lines)  # every 9 s, and the end
    times, lines = _lines_at(3.0, 40, bar=False, every_s=None)  # no interval: nothing
    assert lines == []
    # the loop passes train.progress and train.progress_every_s on
    run(tmp_path / "a", cfg(progress=False, progress_every_s=1e-9, max_steps=3, val_every=None))
    err = capsys.readouterr().err
    assert [line.split(" | ")[0] for line in err.splitlines() if " | " in line] == [
        f"train_test step {k}/3" for k in (1, 2, 3)
    ]
    assert TrainConfig().progress_every_s == 10.0
