"""The official ManyDepth training step next to ours, each variant in its own worker process.

Variants (each a worker process holding one model, all alive during the case, steps alternated
round-robin by the harness; the official step is the baseline):

- ``official ManyDepth``: ManyDepth's own ``Trainer`` (the ``manydepth`` registry package, imported and
  called through :mod:`umdepth.peers`) at its default options -- ResNet18 everywhere, 96 linear depth bins,
  teacher and pose trained jointly, Adam lr 1e-4 -- except ``--no_cuda``, ``--weights_init scratch`` (no
  ImageNet weights here) and ``--no_matching_augmentation``: its random static-camera / zero-pose
  augmentation skips the matching for a quarter of the items, ours is off in the bench batch, so both do the
  same work every step. One timed call is its loop body: ``process_batch`` (poses, teacher, cost volume,
  student, both losses, the adaptive bins) + ``zero_grad`` + ``backward`` + Adam;
- ``ours ManyDepth-like`` and ``ours UM-Depth student``: our loop step of ``baselines.manydepth`` and of the
  full student (:class:`benchmarks.bench_training.LoopStep`, as :mod:`benchmarks.bench_step_settings`
  runs it), with the paper profile's widths (the like-for-like comparison: full-width ResNet18s) and, at
  4 x 64 x 192, also with the embedded profile's (what the embedded pipeline trains). The paper-width
  variants run in fp32 and in the loop's other settings (:data:`SETTINGS`): fp32 + ``channels_last``
  always, bf16 autocast + ``channels_last`` only where the CPU computes bf16 natively
  (:func:`umdepth.training.precision.bf16_support`; elsewhere it is emulated and left out, with the reason
  in the case info).

Cases: 4 x 64 x 192 (the embedded training size) and 1 x 192 x 640 (the paper's). All variants get the same
synthetic frames (:func:`benchmarks.bench_training.synthetic_batch`), the harness's thread count and
umdepth's allocator setting (:func:`umdepth.allocator.retain_freed_memory`; ours through its
``train.retain_freed_memory``). Reported per variant: its parameters (all, and those that received a
gradient: ManyDepth's encoders keep torchvision's unused ImageNet classifier), the step time the worker
measured, and the paired ratio ``official / ours`` of each round, median [q25-q75] (> 1: ours is faster).
The case info records the CPU's bf16 support (``cpu_bf16``) and, under ``targets``, each model's fp32
ratio and its fastest measured setting against the step-time targets (:data:`TARGETS`).

Run: ``.venv/bin/python -m benchmarks --only peers`` (``--quick``: 1 x 64 x 64, ours with tiny networks;
the official networks cannot shrink). Needs the peers (``make setup``).
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.harness import Case, Variant, peak_rss_mb, stop_worker

REPO = Path(__file__).resolve().parents[1]
OFFICIAL = "official ManyDepth"
#: ManyDepth options changed from its defaults, besides the size (see the module docstring)
OFFICIAL_OPTIONS = ("--no_matching_augmentation",)
#: frames of ManyDepth's default run: sources -1, +1; lookup -1
FRAME_IDS = (-1, 0, 1)
#: our step's settings: name -> (train.precision, train.channels_last, label)
SETTINGS = {
    "fp32": ("fp32", False, "fp32"),
    "fp32-cl": ("fp32", True, "fp32 + channels_last"),
    "bf16-cl": ("bf16", True, "bf16 + channels_last"),
}
#: step-time targets as the least paired ratio official / ours: (model, settings it applies to, ratio)
TARGETS = (
    ("manydepth", "fp32", 2.0),  # ManyDepth-like fp32 <= 0.5x the official step
    ("manydepth", "fastest", 3.0),  # ... <= 0.33x with the fastest measured setting
    ("student", "fastest", 1.0),  # UM-Depth student with the fastest setting <= 1.0x
)


# ------------------------------------------------------------------------- worker side ----
def _official_step(
    batch_size: int, height: int, width: int, workdir: str, *, cuda: bool = False
) -> tuple[Any, dict[str, Any]]:
    from benchmarks.bench_training import synthetic_batch
    from umdepth.allocator import retain_freed_memory
    from umdepth.peers import build_manydepth_trainer, manydepth_inputs, manydepth_train_step

    retain_freed_memory()
    trainer = build_manydepth_trainer(height, width, batch_size, workdir, options=OFFICIAL_OPTIONS, cuda=cuda)
    batch = synthetic_batch(batch_size, height, width, FRAME_IDS)
    inputs = manydepth_inputs(
        {f: batch[("color", f, 0)] for f in FRAME_IDS},
        {f: batch[("color_aug", f, 0)] for f in FRAME_IDS},
        batch[("K", 0)],
        scales=tuple(trainer.opt.scales),
    )
    modules = list(trainer.models.values())
    info = {
        "options": list(OFFICIAL_OPTIONS),
        "weights_init": trainer.opt.weights_init,
        "num_depth_bins": trainer.opt.num_depth_bins,
    }
    # a copy per step: process_batch moves the dict's tensors to its device in place, and each step should
    # pay that copy as training from a loader does (on the CPU it is a no-op)
    return (lambda: manydepth_train_step(trainer, dict(inputs))), {"modules": modules, **info}


def _our_step(
    model: str, profile: str, batch_size: int, height: int, width: int, settings: str = "fp32"
) -> tuple[Any, dict[str, Any]]:
    from benchmarks.bench_training import LoopStep, build_setup, embedded_params, paper_params

    params = paper_params() if profile == "paper" else embedded_params()
    setup = build_setup(params, model, height=height, width=width, batch_size=batch_size, tiny=profile == "tiny")
    precision, channels_last, _ = SETTINGS[settings]
    step = LoopStep(setup, precision=precision, channels_last=channels_last)
    return step, {
        "modules": [setup.system],
        "profile": params.profile if profile != "tiny" else "tiny",
        "deterministic": setup.train.deterministic,
        "settings": settings,
    }


def _trained_parameters(modules: list[Any]) -> int:
    return sum(p.numel() for m in modules for p in m.parameters() if p.grad is not None)


def worker_main(argv: list[str]) -> int:
    """``python -m benchmarks.bench_peers --worker IMPL ...``: build one step, print ``ready {json}``, then
    answer each ``step`` line with ``done <seconds> <loss> <parameters that got a gradient> <peak RSS in MB>``."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_peers")
    parser.add_argument("--worker", required=True, choices=("official", "manydepth", "student"))
    parser.add_argument("--profile", choices=("paper", "embedded", "tiny"), default="paper")
    parser.add_argument("--size", required=True, help="BxHxW")
    parser.add_argument("--threads", type=int, required=True)
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--settings", choices=tuple(SETTINGS), default="fp32", help="ours only")
    args = parser.parse_args(argv)
    import torch

    b, h, w = (int(v) for v in args.size.split("x"))
    if args.worker == "official":
        step, info = _official_step(b, h, w, args.workdir)
    else:
        step, info = _our_step(args.worker, args.profile, b, h, w, args.settings)
    torch.set_num_threads(args.threads)  # after the peer's import, which sets OMP_NUM_THREADS=1 for its loaders
    modules = info.pop("modules")
    # requires_grad: ManyDepth's geometry layers hold their pixel grids as frozen nn.Parameters
    info.update(
        parameters=sum(p.numel() for m in modules for p in m.parameters() if p.requires_grad),
        threads=torch.get_num_threads(),
    )
    print("ready " + json.dumps(info), flush=True)
    trained = 0
    for line in sys.stdin:
        if line.strip() != "step":
            break
        t0 = time.perf_counter()
        loss = step()
        elapsed = time.perf_counter() - t0
        trained = trained or _trained_parameters(modules)
        print(f"done {elapsed:.6f} {float(loss):.6g} {trained} {peak_rss_mb():.1f}", flush=True)
    return 0


# ------------------------------------------------------------------------- bench side ----
def _worker_cmd(impl: str, profile: str, size: str, threads: int, workdir: str, settings: str = "fp32") -> list[str]:
    """The command of one :func:`worker_main` process (the official worker ignores ``profile`` and ``settings``)."""
    return [sys.executable, "-m", "benchmarks.bench_peers", "--worker", impl, "--profile", profile,
            "--size", size, "--threads", str(threads), "--workdir", workdir, "--settings", settings]  # fmt: skip


class _Worker:
    def __init__(self, name: str, cmd: list[str]) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        self.name, self.cmd = name, cmd
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=str(REPO)
        )
        atexit.register(self.close)
        self.info: dict[str, Any] = {}
        self.peak_rss_mb = 0.0

    def _read(self) -> str:
        assert self.proc.stdout is not None
        return self.proc.stdout.readline().strip()

    def wait_ready(self) -> None:
        line = self._read()
        if not line.startswith("ready "):
            raise RuntimeError(
                f"bench_peers: worker {self.name!r} ({' '.join(self.cmd)}) did not start "
                f"(said {line!r}; its stderr is above)"
            )
        self.info.update(json.loads(line[len("ready ") :]))

    def step(self) -> tuple[float, float, int]:
        assert self.proc.stdin is not None
        self.proc.stdin.write("step\n")
        self.proc.stdin.flush()
        line = self._read()
        if not line.startswith("done "):
            raise RuntimeError(f"bench_peers: worker {self.name!r} failed a step (said {line!r}; its stderr is above)")
        _, secs, loss, trained, peak = line.split()
        self.peak_rss_mb = float(peak)
        return float(secs), float(loss), int(trained)

    def close(self) -> None:
        stop_worker(self.proc, 60)


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) < 2:
        v = values[0] if values else float("nan")
        return v, v, v
    q25, q50, q75 = statistics.quantiles(values, n=4, method="inclusive")
    return q50, q25, q75


class _Pool:
    """The workers of one case: started together (their start-up overlaps), closed together."""

    def __init__(
        self,
        case: Case,
        specs: list[tuple[str, list[str]]],
        workdir: str,
        ours: dict[str, tuple[str, str, str]] | None = None,
    ) -> None:
        self.case, self.specs, self.workdir = case, specs, workdir
        self.ours = ours or {}  # variant name -> (model, profile, settings)
        self.workers: dict[str, _Worker] = {}
        self.times: dict[str, list[float]] = {name: [] for name, _ in specs}
        self.closed: set[str] = set()

    def worker(self, name: str) -> _Worker:
        if not self.workers:
            self.workers = {n: _Worker(n, cmd) for n, cmd in self.specs}
            try:
                for w in self.workers.values():
                    w.wait_ready()
            except BaseException:
                self._close_all()
                raise
        return self.workers[name]

    def _close_all(self) -> None:
        for w in self.workers.values():
            w.close()
        shutil.rmtree(self.workdir, ignore_errors=True)

    def close(self, name: str) -> None:
        worker = self.workers.get(name)
        if worker is not None:
            worker.close()
        self.closed.add(name)
        if self.closed >= set(self.times):
            if self.workers:
                self._summarise()
            self._close_all()

    def _summarise(self) -> None:
        """Paired ratios over the timed rounds (the last ``repeats`` calls), into the case info and printed."""
        repeats = self.case.repeats
        base = self.times[OFFICIAL][-repeats:]
        rows = []
        for name, times in self.times.items():
            timed = times[-repeats:]
            info = self.workers[name].info
            row: dict[str, Any] = {
                "variant": name,
                "parameters": info.get("parameters"),
                "trained_parameters": info.get("trained_parameters"),
                "median_step_s": statistics.median(timed) if timed else None,
            }
            if name != OFFICIAL and timed:
                ratios = [b / t for b, t in zip(base, timed)]
                med, q25, q75 = _quartiles(ratios)
                row.update(paired_ratio_official_over_ours={"median": med, "q25": q25, "q75": q75, "rounds": ratios})
            rows.append(row)
        self.case.info["summary"] = rows
        self.case.info["targets"] = target_verdicts(rows, self.ours)
        print(f"[bench] {self.case.name}: paired ratio = official step / ours per round (> 1: ours faster)")
        for r in rows:
            ratio = r.get("paired_ratio_official_over_ours")
            text = f"{ratio['median']:.2f} [{ratio['q25']:.2f}-{ratio['q75']:.2f}]" if ratio else "baseline"
            print(
                f"  {r['variant']:<42} params {r['parameters'] or 0:>11,} "
                f"(trained {r['trained_parameters'] or 0:>11,})  "
                f"step {r['median_step_s'] or float('nan'):8.3f} s  ratio {text}"
            )
        for t in self.case.info["targets"]:
            print(
                f"  target: {t['model']} {t['settings']} step <= {1 / t['least_ratio']:.2f}x official: "
                f"{t['variant']} {t['ratio']:.2f} -> {'met' if t['met'] else 'not met'}"
            )


def target_verdicts(rows: list[dict[str, Any]], ours: dict[str, tuple[str, str, str]]) -> list[dict[str, Any]]:
    """Each :data:`TARGETS` entry against the paper-width rows: the fp32 row or, for ``fastest``, the row of
    the model's highest median ratio (the fastest setting measured here). Empty where no paper-width row ran."""
    out = []
    for model, which, least in TARGETS:
        cands = [
            r
            for r in rows
            if r["variant"] in ours
            and ours[r["variant"]][:2] == (model, "paper")
            and (which == "fastest" or ours[r["variant"]][2] == which)
            and "paired_ratio_official_over_ours" in r
        ]
        if not cands:
            continue
        best = max(cands, key=lambda r: r["paired_ratio_official_over_ours"]["median"])
        ratio = best["paired_ratio_official_over_ours"]["median"]
        out.append(
            {
                "model": model,
                "settings": which,
                "least_ratio": least,
                "variant": best["variant"],
                "ratio": ratio,
                "met": ratio >= least,
            }
        )
    return out


class _Handle:
    """A variant's state: its worker in the case's pool (the harness closes every state after the case)."""

    def __init__(self, pool: _Pool, name: str) -> None:
        self.pool, self.name = pool, name
        self.worker = pool.worker(name)

    def close(self) -> None:
        self.pool.close(self.name)


def cpu_bf16_support() -> dict[str, Any]:
    """What this CPU offers for bf16: the cpuinfo flags and torch's own checks."""
    import torch

    flags: set[str] = set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags.update(line.split(":", 1)[1].split())
                break
    except OSError:
        pass
    checks = {}
    for name, fn in (
        ("torch_avx512_bf16", "_is_avx512_bf16_supported"),
        ("torch_amx_tile", "_is_amx_tile_supported"),
        ("torch_avx512", "_is_avx512_supported"),
    ):
        probe = getattr(torch.cpu, fn, None)
        checks[name] = bool(probe()) if callable(probe) else None
    try:
        checks["mkldnn_bf16"] = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        checks["mkldnn_bf16"] = None
    return {
        "cpu_flags": {f: f in flags for f in ("avx512_bf16", "amx_bf16", "amx_tile", "avx512f", "avx2")},
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        **checks,
    }


#: an ``ours`` variant of a case: (variant name, model, profile, settings)
Ours = tuple[str, str, str, str]


def peers_case(size: tuple[int, int, int], ours: list[Ours], *, repeats: int, warmup: int) -> Case:
    """One size: the official step (baseline) and ``ours`` = [(variant name, model, profile, settings)]."""
    import tempfile

    import torch

    b, h, w = size
    threads = torch.get_num_threads()
    workdir = tempfile.mkdtemp(prefix="bench_peers_")
    size = f"{b}x{h}x{w}"
    specs = [(OFFICIAL, _worker_cmd("official", "paper", size, threads, workdir))]
    specs += [(name, _worker_cmd(model, profile, size, threads, workdir, st)) for name, model, profile, st in ours]
    case = Case(
        name=f"peers train step {b}x{h}x{w}",
        variants=[],
        repeats=repeats,
        warmup=warmup,
        info={
            "input": [b, 3, h, w],
            "threads": threads,
            "pass": "training step: forward + losses + backward + Adam, a worker process per variant",
            "official_options": list(OFFICIAL_OPTIONS),
            "cpu_bf16": cpu_bf16_support(),
        },
        target="ratios only (shared machine); paired ratio official / ours > 1 means ours is faster",
    )
    pool = _Pool(case, specs, workdir, {name: (model, profile, st) for name, model, profile, st in ours})

    def variant(name: str) -> Variant:
        info: dict[str, Any] = {"worker_step_s": [], "loss": []}

        def run(handle: _Handle) -> None:
            secs, loss, trained = handle.worker.step()
            pool.times[name].append(secs)
            info["worker_step_s"].append(round(secs, 6))
            info["loss"].append(loss)
            info.update({k: v for k, v in handle.worker.info.items()}, trained_parameters=trained)
            handle.worker.info["trained_parameters"] = trained

        return Variant(name=name, fn=run, setup=lambda: _Handle(pool, name), info=info)

    case.variants = [variant(name) for name, _ in specs]
    return case


def settings_here() -> tuple[list[str], str]:
    """The settings our paper-width variants run with on this machine, and why any is left out."""
    from umdepth.training.precision import bf16_support

    support = bf16_support("cpu")
    if support.native:
        return list(SETTINGS), ""
    return [k for k, (precision, _, _) in SETTINGS.items() if precision != "bf16"], (
        f"bf16 left out: not native on this CPU ({support.detail}), so autocast would emulate it"
    )


def _paper_variants(settings: list[str]) -> list[Ours]:
    names = {"manydepth": "ours ManyDepth-like", "student": "ours UM-Depth student"}
    return [
        (f"{label} (paper widths{'' if st == 'fp32' else ', ' + SETTINGS[st][2]})", model, "paper", st)
        for model, label in names.items()
        for st in settings
    ]


def cases(quick: bool) -> list[Case]:
    from umdepth.peers import peers_missing

    missing = peers_missing()
    if missing:
        raise RuntimeError(
            f"bench_peers: the official {', '.join(missing)} not installed; `make setup` installs the peers extra"
        )
    if quick:
        return [
            peers_case(
                (1, 64, 64),
                [
                    ("ours ManyDepth-like (tiny)", "manydepth", "tiny", "fp32"),
                    ("ours UM-Depth student (tiny)", "student", "tiny", "fp32"),
                ],
                repeats=1,
                warmup=0,
            )
        ]
    settings, left_out = settings_here()
    paper = _paper_variants(settings)
    embedded: list[Ours] = [
        ("ours ManyDepth-like (embedded profile)", "manydepth", "embedded", "fp32"),
        ("ours UM-Depth student (embedded profile)", "student", "embedded", "fp32"),
    ]
    out = [
        peers_case((4, 64, 192), paper + embedded, repeats=6, warmup=2),
        peers_case((1, 192, 640), paper, repeats=6, warmup=2),
    ]
    for case in out:
        case.info["settings"] = [SETTINGS[st][2] for st in settings]
        if left_out:
            case.info["settings_left_out"] = left_out
    return out


#: memory table variants: (name, worker, profile); the paper profile's widths for ours (like for like)
MEMORY_VARIANTS = ((OFFICIAL, "official", "paper"), ("ours ManyDepth-like", "manydepth", "paper"),
                   ("ours UM-Depth student", "student", "paper"))  # fmt: skip


def memory_main(argv: list[str]) -> int:
    """``python -m benchmarks.bench_peers --memory``: peak RSS of one training step of each variant at
    192 x 640, batch 1 and 4, each in a fresh worker (two steps: the second reuses the first's buffers), and a
    linear estimate for the paper's batch 12 (``rss(1) + 11 * (rss(4) - rss(1)) / 3``)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_peers --memory")
    parser.add_argument("--memory", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", default="reports/benchmarks-peers-memory.json")
    args = parser.parse_args(argv)
    import tempfile

    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="umdepth-peers-") as workdir:
        for name, impl, profile in MEMORY_VARIANTS:
            for batch in (1, 4):
                worker = _Worker(name, _worker_cmd(impl, profile, f"{batch}x192x640", args.threads, workdir))
                worker.wait_ready()
                for _ in range(2):
                    worker.step()
                rows.setdefault(name, {})[f"batch{batch}_mb"] = worker.peak_rss_mb
                worker.close()
            r = rows[name]
            r["batch12_estimate_mb"] = r["batch1_mb"] + 11.0 * (r["batch4_mb"] - r["batch1_mb"]) / 3.0
    print(f"{'peak RSS of one step at 192x640 (MB)':<40} {'batch 1':>9} {'batch 4':>9} {'batch 12 (est.)':>16}")
    for name, r in rows.items():
        print(f"{name:<40} {r['batch1_mb']:9.0f} {r['batch4_mb']:9.0f} {r['batch12_estimate_mb']:16.0f}")
    from benchmarks.harness import environment

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"rows": rows, "environment": environment()}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(memory_main(sys.argv[1:]) if "--memory" in sys.argv[1:] else worker_main(sys.argv[1:]))
