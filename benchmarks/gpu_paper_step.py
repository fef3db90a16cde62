"""The paper profile's training step on one GPU, next to the official ManyDepth step on the same card.

Variants: our teacher and UM-Depth student (the paper profile's networks, random init) at 640 x 192 and the
paper's batch of 12, each in fp32 and in bf16 autocast, and the official ManyDepth training step (its
``Trainer`` at default options, fp32: it has no mixed precision) at the same size and batch. Each variant runs
in its own process, so the CUDA context, cuDNN's autotuning and the peak-memory counter are its own: ``--warmup``
untimed steps, then ``--steps`` timed steps, each ended by ``torch.cuda.synchronize``. Reported per variant: the
median step, images/s, the peak memory allocated and reserved by torch's caching allocator
(``torch.cuda.max_memory_allocated`` / ``max_memory_reserved``; on the CPU the process's peak RSS), and its
parameters. The JSON also records the device, its compute capability and whether bf16 is native there
(:func:`umdepth.training.precision.bf16_support`).

Run on a GPU machine: ``python -m benchmarks.gpu_paper_step [--steps 50] [--json PATH]``. The quick check of
the same path runs on the CPU: ``--device cpu --tiny --steps 1 --warmup 0`` (1 x 64 x 64, tiny networks; the
official networks cannot shrink, so ``--models teacher,student`` leaves them out).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
#: (variant name, worker model, precision)
VARIANTS = (
    ("teacher fp32", "teacher", "fp32"),
    ("teacher bf16", "teacher", "bf16"),
    ("UM-Depth student fp32", "student", "fp32"),
    ("UM-Depth student bf16", "student", "bf16"),
    ("official ManyDepth fp32", "official", "fp32"),
)
#: the paper's training size (H, W) and batch
PAPER_SIZE = (192, 640, 12)
TINY_SIZE = (64, 64, 1)


def _peak_memory(device: Any) -> dict[str, float]:
    import torch

    from benchmarks.harness import peak_rss_mb

    if device.type == "cuda":
        return {
            "peak_allocated_mb": torch.cuda.max_memory_allocated(device) / 2**20,
            "peak_reserved_mb": torch.cuda.max_memory_reserved(device) / 2**20,
        }
    return {"peak_rss_mb": peak_rss_mb()}


def _sync(device: Any) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _our_step(model: str, precision: str, device: str, h: int, w: int, b: int, tiny: bool) -> tuple[Any, Any, list]:
    from benchmarks.bench_training import LoopStep, build_setup, embedded_params, paper_params

    params = embedded_params() if tiny else paper_params()
    setup = build_setup(params, model, height=h, width=w, batch_size=b, tiny=tiny)
    setup = dataclasses.replace(setup, train=dataclasses.replace(setup.train, device=device))
    step = LoopStep(setup, precision=precision, channels_last=False)
    return step, step.device, [setup.system]


def _official_step(device: str, h: int, w: int, b: int, workdir: str) -> tuple[Any, Any, list]:
    import torch

    from benchmarks.bench_peers import _official_step as official_step

    step, info = official_step(b, h, w, workdir, cuda=device == "cuda")
    return step, torch.device(device), info["modules"]


def worker_main(argv: list[str]) -> int:
    """One variant: build it, run the steps, print one ``result {json}`` line."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.gpu_paper_step --worker")
    parser.add_argument("--worker", required=True, choices=("teacher", "student", "official"))
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--size", required=True, help="BxHxW")
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--warmup", type=int, required=True)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--workdir", required=True)
    args = parser.parse_args(argv)
    b, h, w = (int(v) for v in args.size.split("x"))
    if args.worker == "official":
        if args.precision != "fp32":
            raise SystemExit("gpu_paper_step: the official ManyDepth step runs in fp32 only (it has no autocast)")
        step, device, modules = _official_step(args.device, h, w, b, args.workdir)
    else:
        step, device, modules = _our_step(args.worker, args.precision, args.device, h, w, b, args.tiny)
    for _ in range(args.warmup):
        step()
    _sync(device)
    times, losses = [], []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        loss = step()
        _sync(device)
        times.append(time.perf_counter() - t0)
        losses.append(float(loss))
    median = statistics.median(times)
    result = {
        "median_step_s": median,
        "images_per_s": b / median,
        "step_s": [round(t, 6) for t in times],
        "final_loss": losses[-1],
        "parameters": sum(p.numel() for m in modules for p in m.parameters() if p.requires_grad),
        **_peak_memory(device),
    }
    print("result " + json.dumps(result), flush=True)
    return 0


def _device_info(device: str) -> dict[str, Any]:
    import torch

    from umdepth.training.precision import bf16_support

    info: dict[str, Any] = {"device": device, "torch": torch.__version__}
    if device == "cuda":
        if not torch.cuda.is_available():
            raise SystemExit("gpu_paper_step: torch sees no CUDA device (`--device cpu --tiny` is the CPU check)")
        props = torch.cuda.get_device_properties(0)
        info.update(name=props.name, total_memory_mb=props.total_memory / 2**20, cuda=torch.version.cuda)
    support = bf16_support(device)
    info.update(bf16_native=support.native, bf16_support=support.detail)
    return info


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.gpu_paper_step", description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--tiny", action="store_true", help="1 x 64 x 64, tiny networks: checks the path runs")
    parser.add_argument("--models", default="teacher,student,official", help="comma-separated subset")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per variant")
    parser.add_argument("--json", default="reports/benchmarks-gpu-paper-step.json")
    args = parser.parse_args(argv)
    import tempfile

    from umdepth.atomic import write_json

    wanted = set(args.models.split(","))
    unknown = wanted - {m for _, m, _ in VARIANTS}
    if unknown:
        raise SystemExit(f"gpu_paper_step: --models: unknown {sorted(unknown)}; expected teacher, student, official")
    h, w, b = TINY_SIZE if args.tiny else PAPER_SIZE
    record: dict[str, Any] = {
        "size": {"batch": b, "height": h, "width": w},
        "steps": args.steps,
        "warmup": args.warmup,
        "environment": _device_info(args.device),
        "variants": [],
    }
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    with tempfile.TemporaryDirectory(prefix="umdepth-gpu-step-") as workdir:
        for name, model, precision in VARIANTS:
            if model not in wanted:
                continue
            cmd = [sys.executable, "-m", "benchmarks.gpu_paper_step", "--worker", model, "--precision", precision,
                   "--device", args.device, "--size", f"{b}x{h}x{w}", "--steps", str(args.steps),
                   "--warmup", str(args.warmup), "--workdir", workdir] + (["--tiny"] if args.tiny else [])  # fmt: skip
            print(f"[gpu step] {name} ...", file=sys.stderr, flush=True)
            row: dict[str, Any] = {"variant": name, "model": model, "precision": precision}
            try:
                proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=args.timeout)
            except subprocess.TimeoutExpired:
                row["error"] = f"timed out after {args.timeout:.0f} s"
            else:
                lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("result ")]
                if proc.returncode == 0 and lines:
                    row.update(json.loads(lines[-1][len("result ") :]))
                else:  # out of memory and the like: the row says so, the other variants still run
                    tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
                    row["error"] = f"exit {proc.returncode}: {tail}"
            record["variants"].append(row)
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            write_json(args.json, record)  # after every variant: a later failure keeps what was measured
    memory = "peak_allocated_mb" if args.device == "cuda" else "peak_rss_mb"
    print(f"{'variant':<26} {'step s':>8} {'images/s':>9} {memory:>18}")
    for r in record["variants"]:
        if "error" in r:
            print(f"{r['variant']:<26} {r['error']}")
        else:
            print(f"{r['variant']:<26} {r['median_step_s']:8.3f} {r['images_per_s']:9.1f} {r[memory]:18.0f}")
    print(f"[gpu step] wrote {args.json}", file=sys.stderr)
    return 0 if all("error" not in r for r in record["variants"]) else 1


if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1:]) if "--worker" in sys.argv[1:] else main(sys.argv[1:]))
