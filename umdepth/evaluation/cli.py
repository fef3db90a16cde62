"""``umdepth evaluate odometry|depth``: score stored predictions, write a metrics JSON (a DVC metric).

File formats:

- **Depth predictions** (``--pred``): ``.npz`` with ``disp`` (N, h, w) float32 disparities (the network's
  0.01 + 9.99·sigmoid output, monodepth2's ``pred_disps``) *or* ``depth`` (N, h, w) depths, optional
  ``names`` (N,) str (the GT's split lines, checked in order when both carry them) and optional
  ``uncert`` (N, h', w') predicted variance (adds AUSE/AURG). A plain ``.npy`` (N, h, w) holds
  disparities (``--pred-kind depth`` says otherwise). Write it with :func:`save_predictions`.
  A prediction whose aspect ratio is more than 1 % off its GT's is refused (a transposed or foreign
  array would otherwise be resized and scored); ``--allow-resize`` resizes it as monodepth2 does.
- **Depth GT** (``--gt``): the sparse artifact of :mod:`umdepth.data.depth_gt` (``.npz``) or a dense
  ``.npy`` (N, H, W) (0 = no GT).
- **Poses** (``--gt``/``--pred`` for odometry): KITTI pose files (:mod:`umdepth.data.kitti_poses`);
  ``--pred`` may also be kitti-odom-eval's frame-index form (13 numbers a line, frames may be
  skipped), which is scored on the frames it holds.

Metrics JSON: flat keys, NaN written as ``null``; written atomically.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from umdepth.atomic import save_npz, write_json, write_text
from umdepth.data.depth_gt import DepthGT, DepthGTError, load_depth_gt
from umdepth.data.kitti_poses import PoseFileError, read_kitti_poses, read_pose_file
from umdepth.evaluation.depth_metrics import METRIC_NAMES
from umdepth.evaluation.depth_protocol import (
    PROTOCOLS,
    EvaluationInputError,
    as_prediction_stack,
    check_prediction_shapes,
    depth_eval_config,
    evaluate_depth,
)
from umdepth.evaluation.odometry import DEVKIT_SEGMENT_LENGTHS, OdometryEvalConfig, evaluate_odometry
from umdepth.schema import ConfigError, from_dict

__all__ = ["register", "save_predictions", "load_predictions", "load_gt", "json_ready"]

_USER_ERRORS = (EvaluationInputError, PoseFileError, DepthGTError, ConfigError, FileNotFoundError)


def json_ready(obj: Any) -> Any:
    """Replace non-finite floats by None (strict JSON), recursively; numpy scalars become Python."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def save_predictions(
    path: str | os.PathLike[str],
    disp: np.ndarray | None = None,
    *,
    depth: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    uncert: np.ndarray | None = None,
) -> None:
    """Write the predictions file (atomic ``.npz``): exactly one of ``disp`` / ``depth``, (N, h, w)."""
    if (disp is None) == (depth is None):
        raise EvaluationInputError(f"{path}: give exactly one of disp or depth")
    arrays: dict[str, np.ndarray] = {}
    key, arr = ("disp", disp) if disp is not None else ("depth", depth)
    arr = np.asarray(arr, dtype=np.float32)
    if arr.ndim == 4 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 3:
        raise EvaluationInputError(f"{path}: {key} must be (N, h, w), got {arr.shape}")
    arrays[key] = arr
    if names is not None:
        if len(names) != arr.shape[0]:
            raise EvaluationInputError(f"{path}: {len(names)} names for {arr.shape[0]} predictions")
        arrays["names"] = np.asarray(list(names), dtype=str)
    if uncert is not None:
        u = np.asarray(uncert, dtype=np.float32)
        if u.ndim == 4 and u.shape[1] == 1:
            u = u[:, 0]
        if u.ndim != 3 or u.shape[0] != arr.shape[0]:
            raise EvaluationInputError(f"{path}: uncert must be (N, h, w) with N = {arr.shape[0]}, got {u.shape}")
        arrays["uncert"] = u
    save_npz(path, **arrays)


def load_predictions(path: str | os.PathLike[str], pred_kind: str | None = None) -> dict[str, Any]:
    """Read a predictions file; returns ``{"pred", "kind", "names" (tuple|None), "uncert" (array|None)}``."""
    path = Path(path)
    if not path.is_file():
        raise EvaluationInputError(f"{path}: predictions file not found")
    try:
        if path.suffix == ".npy":
            pred = np.load(path, allow_pickle=False)
            out = {"pred": pred, "kind": pred_kind or "disparity", "names": None, "uncert": None}
        else:
            with np.load(path, allow_pickle=False) as z:
                if "disp" in z.files:
                    out = {"pred": z["disp"], "kind": "disparity"}
                elif "depth" in z.files:
                    out = {"pred": z["depth"], "kind": "depth"}
                else:
                    raise EvaluationInputError(
                        f"{path}: expected an array 'disp' (or 'depth') of shape (N, h, w); found {sorted(z.files)}"
                    )
                out["names"] = tuple(str(s) for s in z["names"]) if "names" in z.files else None
                out["uncert"] = z["uncert"] if "uncert" in z.files else None
                if pred_kind is not None and pred_kind != out["kind"]:
                    held = "disp" if out["kind"] == "disparity" else "depth"
                    raise EvaluationInputError(f"{path}: --pred-kind {pred_kind} but the file holds '{held}'")
    except EvaluationInputError:
        raise
    except Exception as exc:  # bad zip / header / pickle-only arrays
        raise EvaluationInputError(f"{path}: cannot read predictions ({exc})") from exc
    if out["pred"].ndim == 4 and out["pred"].shape[1] == 1:
        out["pred"] = out["pred"][:, 0]
    if out["pred"].ndim != 3:
        raise EvaluationInputError(f"{path}: predictions must be (N, h, w), got shape {out['pred'].shape}")
    return out


def load_gt(path: str | os.PathLike[str]) -> DepthGT | np.ndarray:
    """The sparse GT artifact (``.npz``) or a dense (N, H, W) ``.npy``."""
    path = Path(path)
    if path.suffix == ".npy":
        if not path.is_file():
            raise EvaluationInputError(f"{path}: GT file not found")
        arr = np.load(path, allow_pickle=False)
        if arr.ndim != 3:
            raise EvaluationInputError(f"{path}: dense GT must be (N, H, W), got {arr.shape}")
        return arr
    return load_depth_gt(path)


def _emit(metrics: dict[str, Any], args: argparse.Namespace, text: str) -> None:
    clean = json_ready(metrics)
    if args.out:
        write_json(args.out, clean)
    print(json.dumps(clean, sort_keys=True) if args.json else text)


def run_odometry(args: argparse.Namespace) -> int:
    """Handler of ``evaluate odometry``."""
    gt = read_kitti_poses(args.gt)
    est = read_pose_file(args.pred)
    pred = est.poses
    if not est.indexed and gt.shape[0] != pred.shape[0]:
        raise EvaluationInputError(
            f"{args.pred} has {pred.shape[0]} poses but {args.gt} has {gt.shape[0]}: "
            "trajectories must have equal length"
        )
    if est.indexed and est.frames[-1] >= gt.shape[0]:
        raise EvaluationInputError(
            f"{args.pred} holds frame {int(est.frames[-1])} but {args.gt} has {gt.shape[0]} poses "
            f"(frames 0-{gt.shape[0] - 1})"
        )
    cfg = from_dict(
        OdometryEvalConfig,
        {"align": args.align, "segment_lengths": list(args.lengths), "step_frames": args.step},
        "odometry",
    )
    m = evaluate_odometry(gt, pred, cfg, frames=est.frames if est.indexed else None)
    frames = (
        f"{m['n_frames']} frames"
        if m["n_frames"] == m["n_gt_frames"]
        else f"{m['n_frames']} of {m['n_gt_frames']} frames"
    )
    text = (
        f"{Path(args.pred).name} vs {Path(args.gt).name} ({frames}, {m['gt_path_length']:.1f} m, "
        f"align {m['align']}, scale {m['scale']:.4f})\n"
        f"  t_err {m['t_err']:.2f} %   r_err {m['r_err']:.2f} deg/100m   ATE {m['ate']:.2f} m   "
        f"RPE {m['rpe_trans']:.4f} m, {m['rpe_rot']:.4f} deg   "
        f"5-frame ATE {m['ate_5frame']:.4f} ± {m['ate_5frame_std']:.4f} m"
        + "".join(f"\n  warning: {w}" for w in m["warnings"])
    )
    _emit(m, args, text)
    return 0


def run_depth(args: argparse.Namespace) -> int:
    """Handler of ``evaluate depth``."""
    gt = load_gt(args.gt)
    preds = load_predictions(args.pred, args.pred_kind)
    n_gt = len(gt)
    if preds["pred"].shape[0] != n_gt:
        raise EvaluationInputError(
            f"{args.pred} holds {preds['pred'].shape[0]} predictions but {args.gt} holds {n_gt} GT maps"
        )
    if preds["names"] is not None and isinstance(gt, DepthGT) and preds["names"] != gt.names:
        i = next(k for k, (a, b) in enumerate(zip(preds["names"], gt.names)) if a != b)
        raise EvaluationInputError(
            f"{args.pred}: names differ from {args.gt} at index {i}: {preds['names'][i]!r} vs {gt.names[i]!r}"
        )
    overrides: dict[str, Any] = {"pred_kind": preds["kind"]}
    if args.median_scaling is not None:
        overrides["median_scaling"] = args.median_scaling
    if args.scale_factor is not None:
        overrides["pred_depth_scale_factor"] = args.scale_factor
    cfg = depth_eval_config(args.protocol, **overrides)
    allow_resize = bool(getattr(args, "allow_resize", False))
    result = evaluate_depth(gt, preds["pred"], cfg, allow_resize=allow_resize, name=str(args.pred))
    metrics = result.to_dict()
    if preds["uncert"] is not None:
        from umdepth.evaluation.uncertainty import evaluate_uncertainty

        check_prediction_shapes(
            gt,
            as_prediction_stack(preds["uncert"], f"{args.pred} uncert"),
            cfg,
            allow_resize=allow_resize,
            name=f"{args.pred} uncert",
        )

        unc = evaluate_uncertainty(gt, preds["pred"], preds["uncert"], cfg)
        metrics.update({k: v for k, v in unc.items() if k.startswith(("ause_", "aurg_"))})
    if args.per_image:
        names = gt.names if isinstance(gt, DepthGT) else tuple(str(i) for i in range(n_gt))
        lines = ["name," + ",".join(METRIC_NAMES) + ",ratio,n_valid"]
        for name, row, ratio, nv in zip(names, result.per_image, result.ratios, result.n_valid):
            lines.append(f"{name}," + ",".join(f"{v:.6g}" for v in row) + f",{ratio:.6g},{int(nv)}")
        write_text(args.per_image, "\n".join(lines) + "\n")
    _emit(metrics, args, f"{Path(args.pred).name} ({cfg.protocol}, {result.n_images} images)\n{result.summary_line()}")
    return 0


def _guard(handler: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except _USER_ERRORS as exc:
            print(f"umdepth evaluate {args.evaluate_command}: error: {exc}", file=sys.stderr)
            return 2

    run.__doc__ = handler.__doc__
    return run


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` with subcommands ``odometry`` and ``depth`` (each sets ``args.func``)."""
    ev = subparsers.add_parser(
        "evaluate", help="score stored predictions (depth maps or trajectories), write a metrics JSON"
    )
    sub = ev.add_subparsers(dest="evaluate_command", required=True, metavar="WHAT")

    od = sub.add_parser("odometry", help="KITTI devkit t_err/r_err, ATE, RPE, 5-frame ATE of one sequence")
    od.add_argument("--gt", required=True, help="GT poses, KITTI format (12 numbers per line, camera-to-world)")
    od.add_argument(
        "--pred",
        required=True,
        help="estimated poses, same format and length; or 13 numbers a line, the frame index first "
        "(kitti-odom-eval; frames may be skipped: scored on the frames it holds)",
    )
    od.add_argument(
        "--align",
        choices=("7dof", "scale", "6dof", "none"),
        default="7dof",
        help="alignment before the errors (default 7dof Umeyama Sim(3))",
    )
    od.add_argument(
        "--lengths",
        type=float,
        nargs="+",
        default=list(DEVKIT_SEGMENT_LENGTHS),
        metavar="M",
        help="segment lengths in metres (default: devkit 100..800)",
    )
    od.add_argument("--step", type=int, default=10, help="a segment starts every STEP frames (default 10)")
    od.add_argument("--json", action="store_true", help="print the metrics as one JSON line")
    od.add_argument("--out", help="write the metrics JSON here (atomic)")
    od.set_defaults(func=_guard(run_odometry))

    dp = sub.add_parser("depth", help="Eigen / Eigen-benchmark / Cityscapes depth errors")
    dp.add_argument("--gt", required=True, help="GT artifact .npz (umdepth.data.depth_gt) or dense (N,H,W) .npy")
    dp.add_argument(
        "--pred", required=True, help="predictions .npz (disp|depth [, names, uncert]) or (N,h,w) disparity .npy"
    )
    dp.add_argument("--protocol", choices=PROTOCOLS, default="eigen", help="protocol preset (default eigen)")
    dp.add_argument(
        "--median-scaling",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="per-image median scaling (default: on, the preset's)",
    )
    dp.add_argument(
        "--scale-factor", type=float, default=None, help="fixed depth factor applied first (5.4 for stereo models)"
    )
    dp.add_argument(
        "--pred-kind",
        choices=("disparity", "depth"),
        default=None,
        help="what a .npy prediction holds (default disparity)",
    )
    dp.add_argument(
        "--allow-resize",
        action="store_true",
        help=(
            "resize predictions whose aspect ratio is more than 1%% off the GT's "
            "(e.g. 1024x320, or 416x128 for Cityscapes) instead of refusing them"
        ),
    )
    dp.add_argument("--per-image", metavar="CSV", help="also write per-image errors as CSV")
    dp.add_argument("--json", action="store_true", help="print the metrics as one JSON line")
    dp.add_argument("--out", help="write the metrics JSON here (atomic)")
    dp.set_defaults(func=_guard(run_depth))
