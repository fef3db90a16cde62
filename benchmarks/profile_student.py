"""Where one training step of the UM-Depth student goes, by module: ``python -m benchmarks.profile_student``.

Builds the student's loop step as its stage does (:func:`benchmarks.bench_training.build_setup`), runs
``--warmup`` untimed steps, then times ``--steps`` steps with forward and backward hooks on the networks'
parts (teacher and pose nets, the student's GroupMamba encoder, its PBU-HRNet decoder by part, the matching
cost volume) as ``record_function`` ranges of the PyTorch profiler, the whole backward pass and Adam, scaled
from the profiled step to the unprofiled one. "rest" is the forward of the objective's terms (photometric,
consistency, triplet, uncertainty), the warps and the glue. Prints a table (ms per step and share) and writes JSON.
On CPU a module's forward and backward run in the calling thread, so the hook times add up.

Usage: ``python -m benchmarks.profile_student [--size embedded|paper] [--steps N] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

_FORWARD_PARTS = {
    "teacher (ResNet18 + decoder) fwd": ("teacher", "forward"),
    "pose net fwd": ("pose", "forward"),
    "student encoder (GroupMamba) fwd": ("student.encoder", ("forward_until", "forward_after")),
    "student decoder features (PBU-HRNet) fwd": ("student.decoder", "decode_features"),
    "student decoder heads (bins, prompt, sigma^2, refine) fwd": ("student.decoder", "forward"),
}


def _wrap(obj, method: str, label: str, record) -> None:
    inner = getattr(obj, method)

    def wrapped(*args, **kwargs):
        with record(label):
            return inner(*args, **kwargs)

    setattr(obj, method, wrapped)


def profile(size: str, steps: int, warmup: int) -> dict:
    """Forward time per part (``record_function`` ranges around the parts' methods), the backward pass, Adam."""
    import torch
    from torch.profiler import ProfilerActivity, record_function

    import umdepth.models.student as student_module
    from benchmarks.bench_training import LoopStep, build_setup, embedded_params, paper_params

    if size == "paper":
        setup = build_setup(paper_params(), "student", height=192, width=640, batch_size=1)
    else:
        setup = build_setup(embedded_params(), "student")
    step = LoopStep(setup, precision="fp32", channels_last=False)
    system = setup.system
    for label, (path, methods) in _FORWARD_PARTS.items():
        obj = system
        for attr in path.split("."):
            obj = getattr(obj, attr)
        for method in (methods,) if isinstance(methods, str) else methods:
            _wrap(obj, method, label, record_function)
    _wrap(student_module, "matching_cost_volume", "cost volume (eq. (1)) fwd", record_function)
    torch.set_num_threads(setup.train.threads)
    for _ in range(warmup):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    wall = (time.perf_counter() - t0) / steps  # without the profiler, whose overhead the shares below carry
    t0 = time.perf_counter()
    with torch.profiler.profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    profiled = (time.perf_counter() - t0) / steps
    labels = {*_FORWARD_PARTS, "cost volume (eq. (1)) fwd"}
    parts: dict[str, float] = defaultdict(float)
    for event in prof.key_averages():
        name = event.key
        total = event.cpu_time_total / 1e6 / steps
        if name in labels:
            parts[name] += total
        elif name.startswith("autograd::engine::evaluate_function"):
            parts["backward (all parts)"] += total
        elif name.startswith("Optimizer.step"):
            parts["Adam"] += total
    # the heads' range holds the features' one (decode_features is called from forward): report them disjoint
    heads = "student decoder heads (bins, prompt, sigma^2, refine) fwd"
    parts[heads] -= parts.get("student decoder features (PBU-HRNet) fwd", 0.0)
    rows = sorted(((k, v * wall / profiled) for k, v in parts.items()), key=lambda kv: -kv[1])
    return {
        "size": size,
        "batch": setup.images_per_step,
        "steps": steps,
        "threads": setup.train.threads,
        "step_s": wall,
        "parts_s": dict(rows),
        "rest_s": wall - sum(v for _, v in rows),
        "profiled_step_s": profiled,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.profile_student", description=__doc__)
    parser.add_argument("--size", choices=("embedded", "paper"), default="embedded")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--json", default="reports/benchmarks-profile-student.json")
    args = parser.parse_args(argv)
    result = profile(args.size, args.steps, args.warmup)
    from benchmarks.harness import environment

    result["environment"] = environment()
    wall = result["step_s"]
    print(f"student step ({args.size}, batch {result['batch']}): {wall * 1e3:.0f} ms")
    print(f"{'part':<48} {'ms':>8} {'share':>7}")
    for key, value in [
        *result["parts_s"].items(),
        ("rest (objective terms, warps, glue)", result["rest_s"]),
    ]:
        print(f"{key:<48} {value * 1e3:8.1f} {value / wall:7.1%}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
