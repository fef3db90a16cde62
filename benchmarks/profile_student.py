"""Where one training step of the UM-Depth student (or the ManyDepth-like baseline) goes, by module:
``python -m benchmarks.profile_student``.

Builds the model's loop step as its stage does (:func:`benchmarks.bench_training.build_setup`), runs
``--warmup`` untimed steps, then times ``--steps`` steps with forward and backward hooks on the networks'
parts (teacher and pose nets, the student's GroupMamba encoder, its PBU-HRNet decoder by part, the matching
cost volume) as ``record_function`` ranges of the PyTorch profiler, the whole backward pass and Adam, scaled
from the profiled step to the unprofiled one. "rest" is the forward of the objective's terms (photometric,
consistency, triplet, uncertainty), the warps and the glue. Prints a table (ms per step and share) and writes JSON.
On CPU a module's forward and backward run in the calling thread, so the hook times add up.

``--ops N`` also prints the N operators of largest self CPU time of the step (forward and backward alike, the
profiler's ``key_averages``), and with ``--official`` the same for the official ManyDepth training step (its
``Trainer``, as :mod:`benchmarks.bench_peers` times it; needs the peers): where the two steps spend their time
operator by operator.

``--memory`` also reports, per part, the activations the step's forward saved for its backward (the bulk of a
training step's peak memory): every tensor autograd packs (``torch.autograd.graph.saved_tensors_hooks``) is
counted once per storage and charged to the innermost part running when it was first saved; the networks'
parameters are left out.

Usage: ``python -m benchmarks.profile_student [--model student|manydepth] [--size embedded|paper] [--steps N]
[--ops N] [--official] [--memory] [--json PATH]``.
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
#: The ManyDepth-like baseline's parts: a ResNet18 encoder around the cost volume and monodepth2's decoder.
_BASELINE_PARTS = {
    "teacher (ResNet18 + decoder) fwd": ("teacher", "forward"),
    "pose net fwd": ("pose", "forward"),
    "student encoder (ResNet18) fwd": ("student.encoder", ("forward_until", "forward_after")),
    "student decoder (monodepth2) fwd": ("student.decoder", "forward"),
}
_COST_VOLUME = "cost volume (eq. (1)) fwd"
_HEADS = "student decoder heads (bins, prompt, sigma^2, refine) fwd"
_FEATURES = "student decoder features (PBU-HRNet) fwd"


def _wrap(obj, method: str, label: str, record) -> None:
    inner = getattr(obj, method)

    def wrapped(*args, **kwargs):
        with record(label):
            return inner(*args, **kwargs)

    setattr(obj, method, wrapped)


def _top_ops(prof, steps: int, n: int) -> list[dict]:
    """The ``n`` operators of largest self CPU time per step (``aten::`` and the like, not our ranges)."""
    ops = [
        e
        for e in prof.key_averages()
        if not e.key.startswith(("autograd::engine", "Optimizer.")) and "fwd" not in e.key
    ]
    ops.sort(key=lambda e: -e.self_cpu_time_total)
    return [{"op": e.key, "self_s": e.self_cpu_time_total / 1e6 / steps, "calls": e.count // steps} for e in ops[:n]]


def _size_args(size: str) -> dict:
    return {"height": 192, "width": 640, "batch_size": 1} if size == "paper" else {}


def _install_parts(system, model: str, record) -> dict:
    """Wrap each part's methods in ``record(label)``; returns the parts used."""
    import umdepth.models.student as student_module

    forward_parts = _FORWARD_PARTS if model == "student" else _BASELINE_PARTS
    for label, (path, methods) in forward_parts.items():
        obj = system
        for attr in path.split("."):
            obj = getattr(obj, attr)
        for method in (methods,) if isinstance(methods, str) else methods:
            _wrap(obj, method, label, record)
    _wrap(student_module, "matching_cost_volume", _COST_VOLUME, record)
    return forward_parts


def saved_memory(size: str, model: str = "student") -> dict:
    """Bytes saved for backward by one training step, per part (the innermost part running when a storage was
    first packed; "rest" outside every part), parameters excluded."""
    import contextlib

    import torch

    from benchmarks.bench_training import LoopStep, build_setup, embedded_params, paper_params
    from benchmarks.harness import peak_rss_mb

    params = paper_params() if size == "paper" else embedded_params()
    setup = build_setup(params, model, **_size_args(size))
    step = LoopStep(setup, precision="fp32", channels_last=False)
    stack: list[str] = []

    @contextlib.contextmanager
    def record(label: str):
        stack.append(label.removesuffix(" fwd"))
        try:
            yield
        finally:
            stack.pop()

    _install_parts(setup.system, model, record)
    step()  # warm-up: lazily built buffers are not activations
    weights = {p.untyped_storage().data_ptr() for p in setup.system.parameters()}
    seen: dict[int, tuple[str, int]] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        key = storage.data_ptr()
        if key not in weights and key not in seen:
            seen[key] = (stack[-1] if stack else "rest (objective terms, warps, glue)", storage.nbytes())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        step()
    parts: dict[str, float] = defaultdict(float)
    for label, nbytes in seen.values():
        parts[label] += nbytes / 2**20
    rows = sorted(parts.items(), key=lambda kv: -kv[1])
    return {
        "model": model,
        "size": size,
        "batch": setup.images_per_step,
        "saved_mb": dict(rows),
        "saved_total_mb": sum(parts.values()),
        "peak_rss_mb": peak_rss_mb(),
    }


def profile(size: str, steps: int, warmup: int, model: str = "student", ops: int = 0) -> dict:
    """Forward time per part (``record_function`` ranges around the parts' methods), the backward pass, Adam."""
    import torch
    from torch.profiler import ProfilerActivity, record_function

    from benchmarks.bench_training import LoopStep, build_setup, embedded_params, paper_params

    params = paper_params() if size == "paper" else embedded_params()
    setup = build_setup(params, model, **_size_args(size))
    step = LoopStep(setup, precision="fp32", channels_last=False)
    forward_parts = _install_parts(setup.system, model, record_function)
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
    labels = {*forward_parts, _COST_VOLUME}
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
    if _HEADS in parts:  # the heads' range holds the features' one (decode_features is called from forward)
        parts[_HEADS] -= parts.get(_FEATURES, 0.0)
    rows = sorted(((k, v * wall / profiled) for k, v in parts.items()), key=lambda kv: -kv[1])
    return {
        "model": model,
        "size": size,
        "batch": setup.images_per_step,
        "steps": steps,
        "threads": setup.train.threads,
        "step_s": wall,
        "parts_s": dict(rows),
        "rest_s": wall - sum(v for _, v in rows),
        "profiled_step_s": profiled,
        "top_ops": _top_ops(prof, steps, ops) if ops else [],
    }


def profile_official(size: str, steps: int, warmup: int, ops: int, threads: int) -> dict:
    """The official ManyDepth training step's wall time and its top operators (the profiler, as above)."""
    import tempfile

    import torch
    from torch.profiler import ProfilerActivity

    from benchmarks.bench_peers import _official_step

    b, h, w = (1, 192, 640) if size == "paper" else (4, 64, 192)
    with tempfile.TemporaryDirectory() as work:
        step, _ = _official_step(b, h, w, work)
        torch.set_num_threads(threads)  # after the peer's import, which sets OMP_NUM_THREADS=1 for its loaders
        for _ in range(warmup):
            step()
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        wall = (time.perf_counter() - t0) / steps
        with torch.profiler.profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(steps):
                step()
    return {
        "model": "official ManyDepth",
        "size": size,
        "batch": b,
        "step_s": wall,
        "top_ops": _top_ops(prof, steps, ops),
    }


def _print_ops(title: str, result: dict) -> None:
    print(f"{title}: {result['step_s'] * 1e3:.0f} ms per step; operators by self CPU time")
    print(f"{'operator':<48} {'ms':>8} {'calls':>6}")
    for op in result["top_ops"]:
        print(f"{op['op'][:48]:<48} {op['self_s'] * 1e3:8.1f} {op['calls']:6d}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.profile_student", description=__doc__)
    parser.add_argument("--model", choices=("student", "manydepth"), default="student")
    parser.add_argument("--size", choices=("embedded", "paper"), default="embedded")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--ops", type=int, default=0, help="also list the N operators of largest self CPU time")
    parser.add_argument("--official", action="store_true", help="and those of the official ManyDepth step")
    parser.add_argument("--memory", action="store_true", help="also the activations saved for backward, by part")
    parser.add_argument("--json", default=None, help="default: reports/benchmarks-profile-<model>.json")
    args = parser.parse_args(argv)
    # first, so that its peak RSS is one model's (the timing below builds a second one)
    memory = saved_memory(args.size, args.model) if args.memory else None
    result = profile(args.size, args.steps, args.warmup, args.model, args.ops)
    from benchmarks.harness import environment

    result["environment"] = environment()
    wall = result["step_s"]
    print(f"{args.model} step ({args.size}, batch {result['batch']}): {wall * 1e3:.0f} ms")
    print(f"{'part':<48} {'ms':>8} {'share':>7}")
    for key, value in [
        *result["parts_s"].items(),
        ("rest (objective terms, warps, glue)", result["rest_s"]),
    ]:
        print(f"{key:<48} {value * 1e3:8.1f} {value / wall:7.1%}")
    if args.ops:
        _print_ops(f"ours ({args.model})", result)
    if args.official:
        result["official"] = profile_official(args.size, args.steps, args.warmup, args.ops or 15, result["threads"])
        _print_ops("official ManyDepth", result["official"])
    if memory is not None:
        mem = result["memory"] = memory
        print(f"saved for backward by one step: {mem['saved_total_mb']:.0f} MB (peak RSS {mem['peak_rss_mb']:.0f} MB)")
        print(f"{'part':<48} {'MB':>8} {'share':>7}")
        for key, value in mem["saved_mb"].items():
            print(f"{key:<48} {value:8.0f} {value / mem['saved_total_mb']:7.1%}")
    path = Path(args.json or f"reports/benchmarks-profile-{args.model}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
