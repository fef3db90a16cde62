"""A training step in its own process, for :mod:`benchmarks.bench_step_settings` (OpenMP reads its settings once
per process).

``python -m benchmarks.step_worker MODEL [--size embedded|paper|tiny] [--before] [--bf16-cl] [--default-malloc]``
builds the loop step of ``MODEL`` (:func:`benchmarks.bench_training.build_setup`: the embedded size of params.yaml,
1 x 192 x 640 with the paper profile, or tiny networks at 1 x 64 x 64; fp32 contiguous, or with ``--bf16-cl`` the loop's
``precision: bf16`` + ``channels_last: true``), prints ``ready``, then answers each ``step`` line on
stdin with ``done <seconds>`` after one loop step; it exits on ``quit`` or at the end of stdin (so it
never outlives the bench). ``--default-malloc``: ``train.retain_freed_memory: false`` (:mod:`umdepth.allocator`).

``--before`` puts back, in this process only, the earlier kernel-level forms of the step
(docs/decisions.md, performance section): torch's NaN fill of uninitialised memory, the refiner's dilated depthwise
conv as ``F.conv2d(dilation=d)``, SSIM's box filter on contiguous tensors and Adam's per-tensor loop
(``train.adam_impl: for_loop``; computing automask's identity errors once per step is not undone). Its allocator is
glibc's default (``--before`` implies ``--default-malloc``). The OpenMP side is the
environment the bench starts the worker with.
"""

from __future__ import annotations

import dataclasses
import sys
import time


def _restore_earlier_kernels() -> None:
    """The refiner's dilated conv and SSIM's contiguous box filter as before (the NaN fill:
    ``LoopStep(nan_fill=True)``)."""
    import torch
    import torch.nn.functional as F

    import umdepth.losses.photometric as photometric
    import umdepth.models.refine as refine
    from benchmarks.bench_kernels import dilated_conv_before

    def box3(t: torch.Tensor) -> torch.Tensor:
        c = t.shape[1]
        kernel = torch.full((c, 1, 3, 3), 1.0 / 9.0, dtype=t.dtype, device=t.device)
        return F.conv2d(F.pad(t, (1, 1, 1, 1), mode="reflect"), kernel, groups=c)

    refine.dilated_depthwise_conv3x3 = dilated_conv_before  # SeparableConv looks the function up at call time
    photometric._box3 = box3


def main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m benchmarks.step_worker")
    parser.add_argument("model")
    parser.add_argument("--size", choices=("embedded", "paper", "tiny"), default="embedded")
    parser.add_argument("--before", action="store_true")
    parser.add_argument("--bf16-cl", action="store_true", help="train.precision bf16 + train.channels_last")
    parser.add_argument("--default-malloc", action="store_true", help="train.retain_freed_memory: false")
    args = parser.parse_args(argv)
    from benchmarks.bench_training import LoopStep, build_setup, embedded_params, paper_params

    if args.before:
        _restore_earlier_kernels()
    if args.size == "paper":
        setup = build_setup(paper_params(), args.model, height=192, width=640, batch_size=1)
    elif args.size == "tiny":
        setup = build_setup(embedded_params(), args.model, height=64, width=64, batch_size=1, tiny=True)
    else:
        setup = build_setup(embedded_params(), args.model)
    if args.before:  # the baseline's Adam: torch's per-tensor loop
        setup = dataclasses.replace(setup, train=dataclasses.replace(setup.train, adam_impl="for_loop"))
    if args.before or args.default_malloc:
        setup = dataclasses.replace(setup, train=dataclasses.replace(setup.train, retain_freed_memory=False))
    step = LoopStep(
        setup, precision="bf16" if args.bf16_cl else "fp32", channels_last=args.bf16_cl, nan_fill=args.before
    )
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() != "step":
            break
        t0 = time.perf_counter()
        step()
        print(f"done {time.perf_counter() - t0:.6f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
