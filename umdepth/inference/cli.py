"""``umdepth predict``: depth maps of an image folder or a video with a trained checkpoint.

Registered by the top-level CLI (``umdepth/cli.py`` imports this module and calls
:func:`register`). User errors (missing checkpoint, empty folder, unreadable video, a checkpoint
without a model description) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def _run(args: argparse.Namespace) -> int:
    from umdepth.allocator import retain_freed_memory
    from umdepth.inference.predict import PredictError, run_predict
    from umdepth.schema import ConfigError
    from umdepth.training.checkpoint import CheckpointError

    retain_freed_memory()  # large maps reuse freed memory instead of page-faulting anew (umdepth.allocator)
    formats = None if args.format is None else tuple(args.format)
    try:
        summary = run_predict(
            args.input,
            args.out,
            args.checkpoint,
            network=args.network,
            formats=formats,
            preview=args.preview,
            device=args.device,
            height=args.height,
            width=args.width,
            depth_scale=args.scale,
            scale_from=args.scale_from,
            progress=not args.quiet,
            precision=args.precision,
            channels_last=args.channels_last,
        )
    except (PredictError, CheckpointError, ConfigError, FileNotFoundError) as exc:
        print(f"umdepth predict: error: {exc}", file=sys.stderr)
        return 2
    if summary.metric_scale is None:
        units = "relative depth (network units, not metres: --scale or --scale-from for metres)"
    else:
        source = f", from {args.scale_from}" if args.scale_from else ""
        units = f"metres (x {summary.metric_scale:.6g} per network unit{source})"
    print(
        f"{summary.frames} frame(s) with the {summary.network} network, {units} -> {summary.out_dir} "
        f"({len(summary.files)} files)"
    )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``predict`` subcommand (sets ``args.func``)."""
    p = subparsers.add_parser(
        "predict",
        help="depth of an image folder or a video with a trained checkpoint",
        description=(
            "Monocular self-supervised depth has no metric scale. By default writes <name>_depth_relative.npz "
            "(depth and disparity in the network's own units, [log_variance]) and <name>_preview.png "
            "(magma on disparity) per frame. With a metric scale (--scale, or --scale-from a depth evaluation's "
            "metrics.json) writes metres: <name>_depth.npz and <name>_depth.png (uint16, metres * 256, the KITTI "
            "convention)."
        ),
    )
    p.add_argument("input", help="a folder of images (sorted by name = frame order) or a video file")
    p.add_argument("--checkpoint", required=True, help="model.pt of a training stage (or a step_*.pt checkpoint)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument(
        "--network",
        choices=("auto", "teacher", "student"),
        default="auto",
        help="auto: as trained; student: multi-frame (uses the previous frame); teacher: single frame",
    )
    p.add_argument(
        "--format",
        choices=("png16", "npz"),
        nargs="+",
        default=None,
        help="depth outputs (default: npz; both with a metric scale; png16 needs one)",
    )
    p.add_argument(
        "--preview",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also write a colour preview (default: on)",
    )
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--height", type=int, default=None, help="network input height (default: the training height)")
    p.add_argument("--width", type=int, default=None, help="network input width (default: the training width)")
    p.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        default="fp32",
        help="fp32 (default, exact) or bf16: bfloat16 autocast of the networks; depth within about 1e-2 "
        "relative of fp32; the gain depends on the hardware (benchmarks/bench_predict.py)",
    )
    p.add_argument(
        "--channels-last",
        action="store_true",
        help="channels-last memory format for the networks and their inputs (default: off)",
    )
    scale = p.add_mutually_exclusive_group()
    scale.add_argument(
        "--scale",
        type=float,
        default=None,
        metavar="FACTOR",
        help="metres per network unit (e.g. a median ratio to LiDAR); the outputs are then metres",
    )
    scale.add_argument(
        "--scale-from",
        default=None,
        metavar="METRICS_JSON",
        help="the metric scale the model's depth evaluation measured: artifacts/evaluate/<model>/metrics.json "
        "(pred_depth_scale_factor * ratio_median)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
