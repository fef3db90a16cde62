"""Multi-process training under torchrun (2 CPU processes, gloo) in the one training loop.

One ``python -m torch.distributed.run --nproc_per_node 2 --standalone`` launch runs a worker script
(written to tmp_path) that trains tiny stand-in models several times and dumps what each process
saw; the tests check it against a single-process run in this process:

- the 2-process run equals a 1-process run over the union batch (DDP averaged the gradients,
  each process had its half of every global step), model without BatchNorm, float tolerance;
- both processes end with identical weights and buffers (with BatchNorm, too);
- only process 0 wrote checkpoints / model.pt / metrics.json, logged, validated, showed progress;
- a 2-process run stopped mid-way and resumed is bit-identical to the uninterrupted one (with
  per-process random draws and a teacher freeze in between, so the DDP wrapper is rebuilt);
- a params mismatch found by process 0 and a NaN in process 1 alone stop both processes at the
  same point; SyncBatchNorm on CPU is refused in every process; a 1-process resume of a
  2-process checkpoint is refused;
- ``find_unused_parameters`` lets an unused trainable layer sit out.

The sampler sharding and the torchrun environment parsing are tested in this process. The full
UM-Depth student under torchrun is a ``slow`` test (about 12 s).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from umdepth.training import checkpoint as ckpt
from umdepth.training import distributed
from umdepth.training.config import TrainConfig
from umdepth.training.data_order import TrainSampler, make_train_loader
from umdepth.training.determinism import configure, restore_settings, seed_everything
from umdepth.training.loop import train

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- stand-ins ----
class PairSet(torch.utils.data.Dataset):
    """16 random (image, target, vec) items; no augmentation (the union-batch comparison is exact)."""

    def __init__(self, n: int = 16):
        g = torch.Generator().manual_seed(5)
        self.x, self.vec = torch.rand(n, 3, 4, 4, generator=g), torch.rand(n, 6, generator=g)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict:
        return {"image": self.x[i], "target": self.x[i].mean(0, keepdim=True) ** 2, "vec": self.vec[i]}


class Net(nn.Module):
    """teacher / pose / student groups; ``bn`` adds a BatchNorm to the student, ``unused`` a
    trainable layer of the pose group that no step uses."""

    def __init__(self, bn: bool = False, unused: bool = False):
        super().__init__()
        self.teacher = nn.Conv2d(3, 1, 3, padding=1)
        self.pose = nn.Linear(6, 6)
        if unused:
            self.pose.unused = nn.Linear(2, 2)  # nn.Linear.forward never calls it
        self.student = nn.Sequential(
            nn.Conv2d(3, 4, 3, padding=1), *([nn.BatchNorm2d(4)] if bn else []), nn.Tanh(), nn.Conv2d(4, 1, 1)
        )

    def param_groups(self):
        return {
            "teacher": list(self.teacher.parameters()),
            "pose": list(self.pose.parameters()),
            "student": list(self.student.parameters()),
        }

    def freeze_teacher(self):
        self.teacher.eval()
        self.pose.eval()


def make_step(model: Net, noise: bool = False, nan_at: int | None = None):
    def step(batch, ctx):
        x, y = batch["image"], batch["target"]
        if noise:  # a draw from the (per-process) global generator
            x = x + 0.05 * torch.randn_like(x)
        student = ((model.student(x) - y) ** 2).mean()
        if nan_at is not None and ctx.step + 1 == nan_at:
            student = student * float("nan")
        teacher = ((model.teacher(x) - y) ** 2).mean() + model.pose(batch["vec"]).pow(2).mean()
        return student + teacher, {"student": student, "teacher": teacher.detach()}

    return step


def validate(model, step):
    x = torch.linspace(0, 1, 48).reshape(1, 3, 4, 4)
    return {"out": model.student(x).mean().item(), "step": float(step)}


def cfg(**kw) -> TrainConfig:
    # 16 items, global batch 4: 4 steps per epoch, 12 steps; freeze at 6, decay at 9.
    base = dict(
        epochs=3,
        batch_size=2,
        lr=1e-2,
        lr_decay_at=0.75,
        freeze_at=0.5,
        checkpoint_every=4,
        keep_last=5,
        seed=3,
        threads=1,
        device="cpu",
        log_every=2,
        val_every=3,
        progress=False,
    )
    return TrainConfig(**{**base, **kw})


class Tracker:
    def __init__(self):
        self.metrics: list = []
        self.artifacts: list = []

    def log_metrics(self, metrics, step=None):
        self.metrics.append((step, dict(metrics)))

    def log_params(self, params): ...
    def set_tags(self, tags): ...

    def log_artifact(self, path, artifact_path=None):
        self.artifacts.append(str(path))


# ---------------------------------------------------------------------- the worker script ----
WORKER = """
import json, os, sys
from pathlib import Path
import torch
sys.path.insert(0, {tests!r})
import test_training_ddp as T
import umdepth.training.checkpoint as ckpt_module
import umdepth.training.loop as loop_module
from umdepth.schema import ConfigError
from umdepth.training import distributed
from umdepth.training.loop import NonFiniteLossError
from umdepth.training.determinism import seed_everything

out = Path(sys.argv[1])
rank = int(os.environ["RANK"])
writes, progress = [], []

def spy(module, name):
    real = getattr(module, name)
    def wrapper(path, *a, **k):
        writes.append(os.path.relpath(path, out))
        return real(path, *a, **k)
    setattr(module, name, wrapper)

spy(ckpt_module, "torch_save")  # checkpoints and model.pt
spy(loop_module, "write_json")  # metrics.json
real_progress = loop_module.Progress
def recording_progress(*a, **k):
    progress.append(k.get("enabled"))
    return real_progress(*a, **k)
loop_module.Progress = recording_progress

class Stop(Exception):
    pass

def run(name, *, bn, noise, stop_at=None, unused=False, nan_at=None, **kw):
    seed_everything(7)
    model = T.Net(bn=bn, unused=unused)
    tracker, val_calls = T.Tracker(), []
    def validate(m, step):
        val_calls.append(step)
        return T.validate(m, step)
    def stop(end):
        if end.step == stop_at:
            raise Stop()
    try:
        res = loop_module.train(model, T.make_step(model, noise, nan_at), T.PairSet(), T.cfg(**kw), out / name,
                                stage="train_ddp", tracker=tracker, validate=validate, callbacks=[stop])
    except Stop:
        return None
    torch.save(model.state_dict(), out / f"{{name}}_rank{{rank}}.pt")
    return {{"val": res.val_metrics, "train": res.train_terms, "resumed_from": res.resumed_from, "val_calls": val_calls,
            "logged_steps": [s for s, _ in tracker.metrics], "artifacts": tracker.artifacts}}

report = {{"world_before": distributed.world_size(), "main_before": distributed.is_main()}}
report["plain"] = run("plain", bn=False, noise=False, progress=True)
report["noisy"] = run("noisy", bn=True, noise=True)
assert run("resumed", bn=True, noise=True, stop_at=7) is None
report["resumed"] = run("resumed", bn=True, noise=True)
report["unused"] = run("unused", bn=False, noise=True, unused=True, find_unused_parameters=True)
try:
    run("syncbn", bn=True, noise=False, sync_batchnorm=True)
except ConfigError as exc:
    report["syncbn_error"] = str(exc)
try:  # process 0 finds the checkpoints of other params: every process stops with its message
    run("plain", bn=False, noise=False, lr=5e-3)
except Exception as exc:
    report["mismatch_error"] = f"{{type(exc).__name__}}: {{exc}}"
try:  # a NaN in process 1 only: both stop at that step
    run("nan", bn=False, noise=False, nan_at=3 if rank == 1 else None)
except NonFiniteLossError as exc:
    report["nan_error"] = [exc.step, list(exc.terms), str(exc)]
report["writes"], report["progress"], report["world"] = writes, progress, distributed.world_size()
(out / f"report_rank{{rank}}.json").write_text(json.dumps(report))
"""


@pytest.fixture(scope="module")
def launched(tmp_path_factory):
    """One torchrun launch of 2 gloo processes; returns the output folder."""
    out = tmp_path_factory.mktemp("ddp")
    script = out / "worker.py"
    script.write_text(WORKER.format(tests=str(REPO / "tests")))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE", "PYTHONPATH": str(REPO)}
    for var in distributed.ENV_VARS:
        env.pop(var, None)
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--standalone",
        str(script),
        str(out),
    ]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def reports(out: Path) -> list[dict]:
    return [json.loads((out / f"report_rank{r}.json").read_text()) for r in (0, 1)]


def state(out: Path, name: str, rank: int) -> dict:
    return torch.load(out / f"{name}_rank{rank}.pt", weights_only=True)


@pytest.fixture(scope="module", autouse=True)
def _restore_process_settings():
    before = configure(threads=torch.get_num_threads(), deterministic=torch.are_deterministic_algorithms_enabled())
    yield
    restore_settings(before)


# ------------------------------------------------------------------------ the 2-process run ----
def test_two_processes_equal_one_process_over_the_union_batch(launched, tmp_path):
    seed_everything(7)
    model = Net()
    res = train(model, make_step(model), PairSet(), cfg(batch_size=4), tmp_path, stage="train_ddp", validate=validate)
    ddp = state(launched, "plain", 0)
    assert ddp.keys() == model.state_dict().keys()
    for k, v in model.state_dict().items():
        torch.testing.assert_close(ddp[k], v, rtol=1e-5, atol=1e-6, msg=f"{k} differs from the union-batch run")
    r0 = reports(launched)[0]["plain"]
    assert r0["val"] == pytest.approx(res.val_metrics, rel=1e-5)
    assert r0["train"] == pytest.approx(res.train_terms, rel=1e-5)  # logged terms are means over processes


def test_single_process_reference_really_trains(tmp_path):
    # Guards the comparison above against a run where nothing moves (e.g. lr 0 or every group frozen).
    seed_everything(7)
    model, init = Net(), None
    init = {k: v.clone() for k, v in model.state_dict().items()}
    train(model, make_step(model), PairSet(), cfg(batch_size=4, val_every=None), tmp_path, stage="train_ddp")
    final = model.state_dict()
    assert not torch.equal(final["student.0.weight"], init["student.0.weight"])
    assert not torch.equal(final["teacher.weight"], init["teacher.weight"])


def test_both_processes_end_with_identical_weights_and_buffers(launched):
    for name in ("plain", "noisy", "resumed", "unused"):
        a, b = state(launched, name, 0), state(launched, name, 1)
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), f"{name}: {k} differs between the processes"
    assert "student.1.running_mean" in state(launched, "noisy", 0)  # the BatchNorm statistics were synced too
    r0, r1 = reports(launched)
    assert r0["world"] == r1["world"] == 2  # train() joined the group torchrun prepared
    assert (r0["world_before"], r0["main_before"], r1["main_before"]) == (1, True, False)  # is_main() works before it
    assert r0["plain"]["val"] == r1["plain"]["val"] and r0["plain"]["train"] == r1["plain"]["train"]


def test_only_process_zero_writes_logs_validates_and_shows_progress(launched):
    r0, r1 = reports(launched)
    assert (
        r1["writes"] == []
        and r1["plain"]["logged_steps"] == []
        and r1["plain"]["val_calls"] == []
        and r1["plain"]["artifacts"] == []
    )
    plain = sorted(w for w in r0["writes"] if w.startswith("plain"))
    assert plain == [
        "plain/checkpoints/step_000004.pt",
        "plain/checkpoints/step_000008.pt",
        "plain/checkpoints/step_000012.pt",
        "plain/metrics.json",
        "plain/model.pt",
    ]
    assert r0["plain"]["val_calls"] == [3, 6, 9, 12] and r0["plain"]["logged_steps"][:3] == [2, 3, 4]
    assert r0["plain"]["artifacts"] == [str(launched / "plain" / "metrics.json")]
    assert r0["progress"][0] is True and r1["progress"][0] is False  # cfg.progress=True in the first run
    metrics = json.loads((launched / "plain" / "metrics.json").read_text())
    assert metrics["step"] == 12 and metrics["val"] == r0["plain"]["val"]


def test_checkpoint_holds_every_process_rng_and_the_world_size(launched):
    data = ckpt.load_checkpoint(launched / "noisy" / "checkpoints" / "step_000008.pt")
    assert data["data_order"]["world_size"] == 2 and data["data_order"]["next_sample"] == 8 * 4
    assert len(data["rng_ranks"]) == 2 and not torch.equal(data["rng_ranks"][0]["torch"], data["rng_ranks"][1]["torch"])
    assert torch.equal(data["rng"]["torch"], data["rng_ranks"][0]["torch"])
    weights = ckpt.load_weights(launched / "noisy" / "model.pt")
    assert (weights["world_size"], weights["global_batch_size"]) == (2, 4)


def test_stopped_and_resumed_two_process_run_is_bit_identical(launched):
    r0, r1 = reports(launched)
    assert r0["resumed"]["resumed_from"] == r1["resumed"]["resumed_from"] == 4  # stopped at 7: steps 5-7 redone
    for rank in (0, 1):
        a, b = state(launched, "noisy", rank), state(launched, "resumed", rank)
        for k in a:
            assert torch.equal(a[k], b[k]), f"rank {rank}: {k} differs after resume"
    assert r0["resumed"]["val"] == r0["noisy"]["val"] and r0["resumed"]["train"] == r0["noisy"]["train"]


def test_find_unused_parameters_lets_a_parameter_sit_out(launched):
    # Without the switch DDP stops at the second step (it waits for the unused layer's gradient).
    assert reports(launched)[0]["unused"]["resumed_from"] is None
    seed_everything(7)
    init = Net(unused=True).state_dict()
    final = state(launched, "unused", 0)
    assert torch.equal(final["pose.unused.weight"], init["pose.unused.weight"])  # grad None: Adam skipped it
    assert not torch.equal(final["pose.weight"], init["pose.weight"])


def test_errors_stop_every_process_at_the_same_point(launched):
    r0, r1 = reports(launched)
    assert (
        r0["mismatch_error"].startswith("ParamsMismatchError: ")
        and "cannot resume: its params hash is" in r0["mismatch_error"]
    )
    assert (
        r1["mismatch_error"]
        == "DistributedError: the lookup of the checkpoint to resume from failed in process 0: " + r0["mismatch_error"]
    )
    for r in (r0, r1):
        step, terms, message = r["nan_error"]
        assert (
            step == 3
            and terms == ["total", "student"]
            and "(means over 2 processes)" in message
            and "no checkpoint was written yet" in message
        )


def test_sync_batchnorm_on_cpu_is_refused_in_every_process(launched):
    for r in reports(launched):
        assert "train.sync_batchnorm: torch's SyncBatchNorm runs on CUDA devices only" in r["syncbn_error"]


def test_one_process_resume_of_a_two_process_checkpoint_is_refused(launched, tmp_path):
    import shutil

    shutil.copytree(launched / "noisy", tmp_path / "run")
    seed_everything(7)
    model = Net(bn=True)
    with pytest.raises(
        ckpt.ParamsMismatchError,
        match=r"step_000012\.pt: written by a run of 2 process\(es\) \(global batch 4\), this run has 1",
    ):
        train(model, make_step(model, True), PairSet(), cfg(), tmp_path / "run", stage="train_ddp")


# ------------------------------------------------------------------ sampler and environment ----
def test_sharded_sampler_gives_each_process_a_disjoint_slice_of_each_global_step():
    n, per_epoch, batch, world = 10, 12, 2, 3  # 2 global steps of 6 per epoch
    single = list(TrainSampler(n, per_epoch, seed=1, start=0, stop=36))
    shards = [
        list(TrainSampler(n, per_epoch, seed=1, start=0, stop=36, rank=r, num_replicas=world, block=batch))
        for r in range(world)
    ]
    assert [len(s) for s in shards] == [12, 12, 12]
    for step in range(6):  # the union of the slices of a step is the single-process batch of that step, in rank order
        union = [item for r in range(world) for item in shards[r][step * batch : (step + 1) * batch]]
        assert union == single[step * 6 : (step + 1) * 6]
    # resuming at global step 4 keeps each process's order
    resumed = list(TrainSampler(n, per_epoch, seed=1, start=24, stop=36, rank=1, num_replicas=world, block=batch))
    assert resumed == shards[1][8:]
    with pytest.raises(ValueError, match=r"multiples of num_replicas \* block = 6"):
        TrainSampler(n, per_epoch, seed=1, start=2, stop=36, rank=0, num_replicas=world, block=batch)
    with pytest.raises(ValueError, match="0 <= rank < num_replicas"):
        TrainSampler(n, per_epoch, seed=1, start=0, stop=36, rank=3, num_replicas=world, block=batch)
    loaders = [
        make_train_loader(
            PairSet(), batch_size=2, samples_per_epoch=16, seed=1, start_step=1, total_steps=4, rank=r, world_size=2
        )
        for r in (0, 1)
    ]
    one = make_train_loader(PairSet(), batch_size=4, samples_per_epoch=16, seed=1, start_step=1, total_steps=4)
    for a, b, u in zip(*loaders, one):
        assert torch.equal(torch.cat([a["image"], b["image"]]), u["image"])


def test_world_from_env_reads_torchrun_variables_and_names_bad_ones():
    env = {"RANK": "1", "WORLD_SIZE": "4", "LOCAL_RANK": "1", "MASTER_ADDR": "node0", "MASTER_PORT": "29500"}
    world = distributed.world_from_env(env)
    assert (world.rank, world.world_size, world.local_rank, world.is_main, world.distributed) == (1, 4, 1, False, True)
    assert (
        distributed.world_from_env({}) == distributed.World()
        and distributed.world_from_env({"WORLD_SIZE": "1"}).is_main
    )
    with pytest.raises(distributed.DistributedError, match=r"WORLD_SIZE: expected an integer, got 'four'"):
        distributed.world_from_env({**env, "WORLD_SIZE": "four"})
    with pytest.raises(
        distributed.DistributedError, match=r"RANK: torchrun sets it in every worker, but it is missing"
    ):
        distributed.world_from_env({k: v for k, v in env.items() if k != "RANK"})
    with pytest.raises(distributed.DistributedError, match=r"RANK: expected an integer below WORLD_SIZE=4, got 4"):
        distributed.world_from_env({**env, "RANK": "4"})
    with pytest.raises(distributed.DistributedError, match=r"MASTER_PORT: needed to reach process 0"):
        distributed.world_from_env({**env, "MASTER_PORT": ""})
    assert distributed.backend_for("cuda") == "nccl" and distributed.backend_for(torch.device("cpu")) == "gloo"


def test_collectives_are_identities_in_a_single_process():
    t = torch.tensor([1.0, 2.0])
    assert distributed.all_reduce_mean(t) is t and distributed.broadcast_object({"a": 1}) == {"a": 1}
    assert distributed.all_gather_object(3) == [3] and distributed.on_main(lambda: 5) == 5
    assert distributed.world_size() == 1 and distributed.rank() == 0 and distributed.is_main()
    with pytest.raises(ZeroDivisionError):
        distributed.on_main(lambda: 1 / 0)


# ------------------------------------------------------------- the real student under DDP ----
STUDENT_WORKER = """
import sys
from pathlib import Path
import torch
sys.path.insert(0, {tests!r})
import test_student_step as S
from umdepth.data.splits import read_split
from umdepth.training import distributed
from umdepth.training.loop import train
from umdepth.training.student_step import make_student_step

base = Path(sys.argv[1])
items = S.train_items((base, None, read_split(base / "splits" / "train_files.txt")), is_train=True)
system = S.tiny_system()
cfg = S.run_cfg(epochs=2, steps_per_epoch=2, freeze_at=0.5, checkpoint_every=2)
res = train(system, make_student_step(system, S.run_objective("full")), items, cfg, base / "out", stage="train_student")
torch.save(system.state_dict(), base / f"final_rank{{distributed.rank()}}.pt")
"""


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_full_student_system_trains_under_torchrun(tmp_path):
    """The UM-Depth student (GroupMamba + PBU-HRNet, teacher, pose, cost volume, cached flow) for 4 steps
    on 2 gloo processes, across the freeze: every parameter takes part (no find_unused_parameters)."""
    from tests import test_student_step as S
    from umdepth.data.kitti_raw import KittiRawDataset
    from umdepth.data.splits import read_split
    from umdepth.data.synthetic.scene_config import SceneConfig
    from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw
    from umdepth.training.flow_cache import compute_flow_cache

    write_kitti_raw(tmp_path / "kitti", tmp_path / "splits", S.RAW, SceneConfig(), seed=3, workers=0, progress=False)
    lines = read_split(tmp_path / "splits" / "train_files.txt")
    compute_flow_cache(
        KittiRawDataset(tmp_path / "kitti", lines, S.H, S.W, frame_ids=(0, -1, 1), load_truth=False),
        S.CountingDIS(),
        tmp_path / "flow",
        progress=False,
    )
    script = tmp_path / "student_worker.py"
    script.write_text(STUDENT_WORKER.format(tests=str(REPO / "tests")))
    env = {
        **{k: v for k, v in os.environ.items() if k not in distributed.ENV_VARS},
        "OMP_NUM_THREADS": "1",
        "OMP_WAIT_POLICY": "PASSIVE",
        "PYTHONPATH": str(REPO),
    }
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--standalone",
        str(script),
        str(tmp_path),
    ]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    a, b = (torch.load(tmp_path / f"final_rank{r}.pt", weights_only=True) for r in (0, 1))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert sorted(p.name for p in (tmp_path / "out" / "checkpoints").iterdir()) == ["step_000002.pt", "step_000004.pt"]
    assert ckpt.load_weights(tmp_path / "out" / "model.pt")["world_size"] == 2
