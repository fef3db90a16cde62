"""Synthetic world: camera frames and LiDAR scans per second (render only, and render + LiDAR).

Each timed call renders ONE new frame (the drive's geometry cache never hits: frame indices cycle
over more frames than it holds), so ``1 / median`` is frames per second on this machine; each
variant's info also holds the per-call process CPU time (``cpu_ms_median``), which a busy shared
machine inflates less than the wall time. The
embedded default renders ~1,500-2,500 frames at 416x128 plus ~300 scans: the case info carries
that estimate, and the LiDAR-vs-render depth agreement of one frame (the rig check of the tests).

Run: ``.venv/bin/python -m benchmarks --only render``.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from benchmarks.harness import Case, Variant
from umdepth.data.synthetic import Rig, SceneConfig, make_drive

_FRAMES = 120


def _drive(width: int, height: int, supersample: int = 1):
    return make_drive(SceneConfig(supersample=supersample), Rig.kitti_like(width, height), _FRAMES, seed=7)


def _state(width: int, height: int, supersample: int = 1):
    def setup():
        drive = _drive(width, height, supersample)
        return drive, itertools.cycle(range(0, _FRAMES, 3))

    return setup


def _render(drive, i: int) -> None:
    drive.render(i)


def _lidar(drive, i: int) -> None:
    drive.lidar(i)


def _render_lidar(drive, i: int) -> None:
    drive.render(i)
    drive.lidar(i)


def _variant(name: str, work, width: int, height: int, supersample: int = 1) -> Variant:
    """A variant that also records the process CPU time of each call into its ``info`` (the wall
    time the harness reports includes whatever else the shared machine is running)."""
    info: dict = {"cpu_ms": []}
    setup = _state(width, height, supersample)

    def fn(state) -> None:
        drive, it = state
        t0 = time.process_time()
        work(drive, next(it))
        info["cpu_ms"].append(round(1e3 * (time.process_time() - t0), 2))
        info["cpu_ms_median"] = float(np.median(info["cpu_ms"]))

    return Variant(name, fn, setup, info)


def _agreement(width: int, height: int) -> dict[str, float]:
    """LiDAR points projected with P_rect_02 R_rect_00 T_cam0_velo vs the rendered depth of frame 30."""
    from umdepth.data.synthetic.flow import bilinear

    drive = _drive(width, height)
    rig = drive.rig
    pts = drive.lidar(30).astype(np.float64)
    homo = np.c_[pts[:, :3], np.ones(len(pts))]
    rect = np.eye(4)
    rect[:3, :3] = rig.R_rect_00
    uvz = (rig.P_rect_02 @ rect @ rig.T_cam0_velo @ homo.T).T
    z = (rig.T_cam_velo("image_02") @ homo.T)[2]
    u, v = uvz[:, 0] / uvz[:, 2], uvz[:, 1] / uvz[:, 2]
    ok = (z > 1.0) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
    depth = drive.render(30).depth.astype(np.float64)
    nearest = depth[np.rint(v[ok]).astype(int), np.rint(u[ok]).astype(int)]
    inv = np.where(np.isfinite(depth), 1.0 / depth, 0.0)
    interp = 1.0 / np.maximum(bilinear(inv, u[ok], v[ok]), 1e-12)
    rel_n = np.abs(nearest - z[ok]) / z[ok]
    rel_i = np.abs(interp - z[ok]) / z[ok]
    return {
        "lidar_points_in_view": int(ok.sum()),
        "median_abs_dz_nearest_pixel_m": round(float(np.median(np.abs(nearest - z[ok]))), 4),
        "pct_within_1pct_nearest_pixel": round(100 * float(np.mean(rel_n < 0.01)), 2),
        "pct_within_1pct_bilinear_inverse_depth": round(100 * float(np.mean(rel_i < 0.01)), 2),
    }


def cases(quick: bool) -> list[Case]:
    sizes = [(104, 32)] if quick else [(416, 128), (640, 192)]
    out = []
    for k, (w, h) in enumerate(sizes):
        variants = [_variant("render", _render, w, h)]
        if k == 0:
            variants.append(_variant("render supersample=2", _render, w, h, 2))
        variants += [_variant("lidar scan", _lidar, w, h), _variant("render + lidar", _render_lidar, w, h)]
        info = {
            "size": f"{w}x{h}",
            "unit": "one frame per call: fps = 1 / median",
            "scene": "SceneConfig() defaults",
            "lidar_azimuth_step_deg": SceneConfig().lidar_azimuth_step_deg,
        }
        if k == 0 and not quick:
            info["lidar_vs_render"] = _agreement(w, h)
        out.append(
            Case(
                name=f"synthetic_world {w}x{h}",
                variants=variants,
                repeats=3 if quick else 21,
                warmup=2,
                info=info,
                target=">= 30 frames/s per core at 416x128 (render), a LiDAR scan similar",
            )
        )
    return out
