"""Evaluation speed: the full KITTI Eigen depth protocol and a 1,600-frame odometry evaluation.

Depth: 697 GT maps of 375x1242 (~5% valid pixels, sparse artifact, as the prepared KITTI GT) against
stored 192x640 disparities. Baseline: a literal monodepth2-style loop (densify each map, dense
boolean masks); variant: ``umdepth.evaluation.evaluate_depth`` on the sparse artifact.
Target: well under 10 s on 2 cores.

Odometry: a 1,600-frame, ~1.6 km trajectory, devkit lengths 100..800 m, 7-DoF alignment. Baseline:
the devkit's per-segment loops in Python (as kitti-odom-eval runs them); variants: the vectorised
segment errors and the whole ``evaluate_odometry`` (alignment, segments, ATE, RPE, snippet ATE).

Run: ``OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m benchmarks --only evaluation``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from benchmarks.harness import Case, Variant
from umdepth.data.depth_gt import DepthGT
from umdepth.evaluation.depth_metrics import compute_errors
from umdepth.evaluation.depth_protocol import evaluate_depth
from umdepth.evaluation.odometry import (
    chain_relative_poses,
    evaluate_odometry,
    rebase_to_first,
    segment_errors,
    trajectory_distances,
)


def _kitti_like_gt(n: int, h: int = 375, w: int = 1242, frac: float = 0.05, seed: int = 0) -> DepthGT:
    """Sparse GT with ~frac valid pixels, LiDAR-like: rows from ~30% of the height down."""
    rng = np.random.default_rng(seed)
    row0 = int(0.3 * h)
    per_map = int(frac * h * w)
    idx, depth, offsets = [], [], [0]
    for _ in range(n):
        flat = np.unique(rng.integers(row0 * w, h * w, int(per_map * 1.03)))[:per_map]
        idx.append(flat.astype(np.int64))
        depth.append(rng.uniform(2.0, 85.0, flat.size).astype(np.float32))
        offsets.append(offsets[-1] + flat.size)
    return DepthGT(
        names=tuple(f"synthetic {i:010d} l" for i in range(n)),
        shapes=np.tile(np.array([[h, w]], np.int64), (n, 1)),
        offsets=np.asarray(offsets, np.int64),
        index=np.concatenate(idx),
        depth=np.concatenate(depth),
    )


def _dense_reference(gt: DepthGT, disps: np.ndarray) -> np.ndarray:
    """monodepth2's evaluation loop on dense maps (the way a straight port would read the artifact)."""
    errors = []
    for i in range(disps.shape[0]):
        gt_depth = gt[i]
        gh, gw = gt_depth.shape
        pred_depth = 1.0 / cv2.resize(disps[i], (gw, gh))
        mask = (gt_depth > 1e-3) & (gt_depth < 80)
        crop = np.array([0.40810811 * gh, 0.99189189 * gh, 0.03594771 * gw, 0.96405229 * gw]).astype(np.int32)
        crop_mask = np.zeros(mask.shape, bool)
        crop_mask[crop[0] : crop[1], crop[2] : crop[3]] = True
        mask &= crop_mask
        p, g = pred_depth[mask], gt_depth[mask].astype(np.float64)
        p *= np.median(g) / np.median(p)
        np.clip(p, 1e-3, 80, out=p)
        errors.append(list(compute_errors(g, p).values()))
    return np.asarray(errors).mean(0)


def _depth_case(quick: bool) -> Case:
    n = 20 if quick else 697

    def setup():
        rng = np.random.default_rng(1)
        return _kitti_like_gt(n), rng.uniform(0.01, 0.5, (n, 192, 640)).astype(np.float32)

    state: dict[str, object] = {}

    def shared():
        if "data" not in state:
            state["data"] = setup()
        return state["data"]

    return Case(
        name=f"depth_eigen_{n}x375x1242_from_192x640",
        variants=[
            Variant("monodepth2_style_dense_loop", lambda s: _dense_reference(*s), shared),
            Variant("umdepth_evaluate_depth_sparse", lambda s: evaluate_depth(*s), shared),
        ],
        repeats=1 if quick else 3,
        info={"n_images": n, "gt": "375x1242, 5% valid, sparse artifact", "pred": "(N,192,640) float32 disparity"},
        target="full Eigen protocol well under 10 s on 2 cores",
    )


def _drive(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rel = np.tile(np.eye(4), (n - 1, 1, 1))
    yaw = 0.02 * np.sin(np.arange(n - 1) / 40.0) + 0.002 * rng.standard_normal(n - 1)
    rel[:, 0, 0] = rel[:, 2, 2] = np.cos(yaw)
    rel[:, 0, 2], rel[:, 2, 0] = np.sin(yaw), -np.sin(yaw)
    rel[:, 2, 3] = 1.0 + 0.1 * np.sin(np.arange(n - 1) / 25.0)
    return chain_relative_poses(rel)


def _devkit_loop(gt: np.ndarray, pred: np.ndarray) -> tuple[float, float]:
    """The devkit's calcSequenceErrors, loop by loop (kitti-odom-eval's Python form)."""
    dist = trajectory_distances(gt)
    t_errs, r_errs = [], []
    for first in range(0, len(gt), 10):
        for length in (100, 200, 300, 400, 500, 600, 700, 800):
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + length), -1)
            if last == -1:
                continue
            e = np.linalg.inv(np.linalg.inv(pred[first]) @ pred[last]) @ (np.linalg.inv(gt[first]) @ gt[last])
            t_errs.append(np.linalg.norm(e[:3, 3]) / length)
            r_errs.append(math.acos(max(min(0.5 * (np.trace(e[:3, :3]) - 1.0), 1.0), -1.0)) / length)
    return 100 * float(np.mean(t_errs)), float(np.degrees(np.mean(r_errs)) * 100)


def _odometry_case(quick: bool) -> Case:
    n = 300 if quick else 1600

    def setup():
        gt = _drive(n)
        noisy = _drive(n, seed=1)
        noisy[:, :3, 3] *= 0.3
        return rebase_to_first(gt), rebase_to_first(noisy)

    return Case(
        name=f"odometry_{n}_frames_devkit_lengths",
        variants=[
            Variant("devkit_python_loop_segments", lambda s: _devkit_loop(*s), setup),
            Variant("umdepth_segment_errors", lambda s: segment_errors(*s), setup),
            Variant("umdepth_evaluate_odometry_full", lambda s: evaluate_odometry(*s), setup),
        ],
        repeats=1 if quick else 5,
        info={"n_frames": n, "lengths_m": "100..800", "align": "7dof"},
        target="a 1,600-frame sequence in well under a second",
    )


def cases(quick: bool) -> list[Case]:
    return [_depth_case(quick), _odometry_case(quick)]
