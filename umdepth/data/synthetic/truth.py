"""Sidecar truth of the synthetic world (what real datasets lack) and the split truth artifact.

Per rendered frame, next to the real layout (readers of real data never need it):

- KITTI raw: ``<drive>/umdepth_truth/<camera>/<10 digits>.npz``;
- Cityscapes: ``<root>/umdepth_truth/<split>/<city>/<city>_<seq>_<frame>_truth.npz``.

A sidecar holds ``depth`` (H, W) float32 camera-z metres (``inf`` = sky), ``sky``, ``dynamic``,
``textureless`` (H, W) bool, ``instance`` (H, W) int32, ``hood`` (H, W) bool where the renderer gives one
(the ego car's bonnet, Cityscapes-like rigs) and, except for a sequence's first frame, ``flow``
(H, W, 2) float32 to the previous frame with ``flow_valid`` (H, W) bool.

:func:`gather_truth` collects the sidecars of a split into one evaluation artifact ``truth.npz``:
``names`` (N,), ``depth`` (N, H, W) float32 (0 where there is no depth, i.e. sky), ``dynamic``,
``sky``, ``textureless`` (N, H, W) bool.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from umdepth.atomic import save_npz
from umdepth.data.kitti_calib import read_kitti_raw_calib
from umdepth.data.splits import SIDE_TO_CAMERA, CityscapesSplitLine, SplitLine, format_split_line
from umdepth.data.velodyne import generate_depth_map, velodyne_path

__all__ = [
    "TRUTH_DIRNAME",
    "TruthError",
    "FrameTruth",
    "save_frame_truth",
    "load_frame_truth",
    "kitti_truth_path",
    "cityscapes_truth_path",
    "gather_truth",
    "gather_kitti_truth",
    "gather_cityscapes_truth",
    "load_truth_artifact",
    "lidar_gt_agreement",
]

TRUTH_DIRNAME = "umdepth_truth"
_MAPS = ("depth", "sky", "dynamic", "textureless", "instance")
_ARTIFACT_KEYS = ("names", "depth", "dynamic", "sky", "textureless")


class TruthError(ValueError):
    """A truth sidecar or artifact is missing or malformed."""


@dataclass(frozen=True)
class FrameTruth:
    """Dense truth of one rendered frame (see the module docstring for shapes)."""

    depth: np.ndarray
    sky: np.ndarray
    dynamic: np.ndarray
    textureless: np.ndarray
    instance: np.ndarray
    flow: np.ndarray | None = None
    flow_valid: np.ndarray | None = None
    hood: np.ndarray | None = None


def save_frame_truth(
    path: str | os.PathLike[str], frame: Any, flow: np.ndarray | None = None, flow_valid: np.ndarray | None = None
) -> None:
    """Write the sidecar of one frame atomically.

    Args:
        frame: a rendered frame with attributes ``depth``, ``sky``, ``dynamic``, ``textureless``,
            ``instance`` and optionally ``hood`` (the renderer's ``Frame``).
        flow, flow_valid: flow to the previous frame and its validity, or None.
    """
    arrays = {
        "depth": np.asarray(frame.depth, dtype=np.float32),
        "sky": np.asarray(frame.sky, dtype=bool),
        "dynamic": np.asarray(frame.dynamic, dtype=bool),
        "textureless": np.asarray(frame.textureless, dtype=bool),
        "instance": np.asarray(frame.instance, dtype=np.int32),
    }
    if getattr(frame, "hood", None) is not None:
        arrays["hood"] = np.asarray(frame.hood, dtype=bool)
    if (flow is None) != (flow_valid is None):
        raise TruthError(f"{path}: flow and flow_valid must be given together")
    if flow is not None:
        arrays["flow"] = np.asarray(flow, dtype=np.float32)
        arrays["flow_valid"] = np.asarray(flow_valid, dtype=bool)
    save_npz(path, **arrays)


def load_frame_truth(path: str | os.PathLike[str]) -> FrameTruth:
    """Read a sidecar written by :func:`save_frame_truth`."""
    path = Path(path)
    if not path.is_file():
        raise TruthError(f"{path}: truth sidecar not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _MAPS if k not in z.files]
            if missing:
                raise TruthError(f"{path}: truth sidecar lacks arrays {missing}")
            maps = {k: z[k] for k in _MAPS}
            flow = z["flow"] if "flow" in z.files else None
            flow_valid = z["flow_valid"] if "flow_valid" in z.files else None
            hood = z["hood"] if "hood" in z.files else None
    except TruthError:
        raise
    except Exception as exc:  # zip / header errors come in many types
        raise TruthError(f"{path}: cannot read truth sidecar ({exc})") from exc
    shape = maps["depth"].shape
    bad = [k for k in _MAPS if maps[k].shape != shape]
    if len(shape) != 2 or bad:
        raise TruthError(f"{path}: truth maps must share one (H, W) shape; depth is {shape}, mismatched: {bad}")
    return FrameTruth(**maps, flow=flow, flow_valid=flow_valid, hood=hood)


def kitti_truth_path(root: str | os.PathLike[str], folder: str, frame: int, camera: str = "image_02") -> Path:
    """``<root>/<folder>/umdepth_truth/<camera>/<10 digits>.npz``."""
    return Path(root) / folder / TRUTH_DIRNAME / camera / f"{frame:010d}.npz"


def cityscapes_truth_path(root: str | os.PathLike[str], split: str, line: CityscapesSplitLine) -> Path:
    """``<root>/umdepth_truth/<split>/<city>/<city>_<seq>_<frame>_truth.npz``."""
    return Path(root) / TRUTH_DIRNAME / split / line.city / f"{line.name}_truth.npz"


def gather_truth(items: Sequence[tuple[str, str | os.PathLike[str]]], out_path: str | os.PathLike[str]) -> None:
    """Collect sidecars into one ``truth.npz`` artifact, written atomically.

    Args:
        items: (name, sidecar path) per evaluated image, in split order.
        out_path: the artifact.

    Raises:
        TruthError: a sidecar is missing/malformed or the maps differ in size.
    """
    if not items:
        raise TruthError(f"{out_path}: no items to gather")
    names, depth, dynamic, sky, textureless = [], [], [], [], []
    for name, path in items:
        t = load_frame_truth(path)
        if depth and t.depth.shape != depth[0].shape:
            raise TruthError(f"{path}: truth map is {t.depth.shape}, the first of the split is {depth[0].shape}")
        names.append(name)
        depth.append(np.where(np.isfinite(t.depth) & ~t.sky, t.depth, 0.0).astype(np.float32))
        dynamic.append(t.dynamic)
        sky.append(t.sky)
        textureless.append(t.textureless)
    save_npz(
        out_path,
        names=np.asarray(names, dtype=str),
        depth=np.stack(depth),
        dynamic=np.stack(dynamic),
        sky=np.stack(sky),
        textureless=np.stack(textureless),
    )


def gather_kitti_truth(
    root: str | os.PathLike[str], split_lines: Sequence[SplitLine], out_path: str | os.PathLike[str]
) -> None:
    """``truth.npz`` of a KITTI-raw split; names are the canonical split lines (10-digit frames)."""
    gather_truth(
        [
            (format_split_line(ln, 10), kitti_truth_path(root, ln.folder, ln.frame, SIDE_TO_CAMERA[ln.side]))
            for ln in split_lines
        ],
        out_path,
    )


def gather_cityscapes_truth(
    root: str | os.PathLike[str],
    split: str,
    split_lines: Sequence[CityscapesSplitLine],
    out_path: str | os.PathLike[str],
) -> None:
    """``truth.npz`` of a Cityscapes split; names are ``<city>_<seq>_<frame>``."""
    gather_truth([(ln.name, cityscapes_truth_path(root, split, ln)) for ln in split_lines], out_path)


def load_truth_artifact(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a ``truth.npz`` written by :func:`gather_truth` (all arrays loaded)."""
    path = Path(path)
    if not path.is_file():
        raise TruthError(f"{path}: truth artifact not found (run the prepare stage first)")
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in _ARTIFACT_KEYS if k not in z.files]
        if missing:
            raise TruthError(f"{path}: not a truth artifact, missing arrays {missing}")
        return {k: z[k] for k in _ARTIFACT_KEYS}


def lidar_gt_agreement(root: str | os.PathLike[str], split_lines: Sequence[SplitLine]) -> dict[str, float]:
    """How the LiDAR GT export relates to the dense truth of a synthetic KITTI-raw split.

    For every line, three GT maps are made from the frame's scan: the protocol's (velodyne x,
    ``round - 1`` pixels), camera z at the protocol's pixels, and camera z at the nearest pixel
    (no ``- 1``). Each is compared with the sidecar's dense camera-z depth at the same pixels.

    Returns:
        ``points``; ``<variant>_median_abs_m``, ``<variant>_median_rel``, ``<variant>_within_1pct`` for
        variants ``protocol``, ``camz_protocol_pixels``, ``camz_nearest_pixel``; and
        ``velx_minus_camz_median_m`` / ``velx_minus_camz_median_rel``: the bias of the protocol's
        velodyne-x depth against camera z (same pixels).
    """
    root = Path(root)
    variants = {"protocol": (True, 1), "camz_protocol_pixels": (False, 1), "camz_nearest_pixel": (False, 0)}
    abs_err: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    rel_err: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    bias, bias_rel = [], []
    calibs: dict[str, Any] = {}
    for ln in split_lines:
        date = ln.folder.split("/")[0]
        calibs.setdefault(date, read_kitti_raw_calib(root / date, imu=False))
        cam = 2 if ln.side == "l" else 3
        dense = load_frame_truth(kitti_truth_path(root, ln.folder, ln.frame, SIDE_TO_CAMERA[ln.side])).depth
        maps = {
            k: generate_depth_map(calibs[date], velodyne_path(root, ln.folder, ln.frame), cam, vel, pixel_offset=off)
            for k, (vel, off) in variants.items()
        }
        for k, m in maps.items():
            on = (m > 0) & np.isfinite(dense)
            abs_err[k].append(np.abs(m[on] - dense[on]))
            rel_err[k].append(np.abs(m[on] - dense[on]) / dense[on])
        both = (maps["protocol"] > 0) & (maps["camz_protocol_pixels"] > 0)
        diff = maps["protocol"][both] - maps["camz_protocol_pixels"][both]
        bias.append(diff)
        bias_rel.append(diff / maps["camz_protocol_pixels"][both])
    out: dict[str, float] = {"points": float(sum(a.size for a in abs_err["protocol"]))}
    for k in variants:
        a, r = np.concatenate(abs_err[k]), np.concatenate(rel_err[k])
        out[f"{k}_median_abs_m"] = float(np.median(a))
        out[f"{k}_median_rel"] = float(np.median(r))
        out[f"{k}_within_1pct"] = float(np.mean(r < 0.01))
    out["velx_minus_camz_median_m"] = float(np.median(np.concatenate(bias)))
    out["velx_minus_camz_median_rel"] = float(np.median(np.concatenate(bias_rel)))
    return out
