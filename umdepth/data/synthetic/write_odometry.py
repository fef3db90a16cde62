"""Write the synthetic world in the KITTI Odometry layout (sequences 00-10 with GT poses).

Sequences 00-08 have ``train_frames`` frames, 09 and 10 ``test_frames`` (the paper trains on 00-08 and
tests on 09/10). The GT poses are written as the devkit's: camera-0-to-world of the rectified grey
camera 0, re-based so that the first pose is identity; the images are those of ``image_2`` (colour,
~6 cm to the side of camera 0). See :mod:`umdepth.data.kitti_odometry` for the layout.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from umdepth.data.images import write_image
from umdepth.data.kitti_calib import OdometryCalib, write_odometry_calib
from umdepth.data.kitti_odometry import odometry_image_path, poses_path, sequence_dir, write_times
from umdepth.data.kitti_poses import write_kitti_poses
from umdepth.data.synthetic.config import SyntheticOdometryConfig
from umdepth.data.synthetic.write_kitti_raw import (
    GREY_BASELINE,
    PNG_LEVEL,
    FrameTask,
    LayoutError,
    WriteSummary,
    check_manifest,
    render_frames,
    write_manifest,
)
from umdepth.schema import to_dict
from umdepth.seeding import derive_seed

__all__ = ["SEQUENCES", "TEST_SEQUENCES", "odometry_calib_from_rig", "camera0_poses", "write_odometry"]

SEQUENCES = tuple(range(11))
TEST_SEQUENCES = (9, 10)


def odometry_calib_from_rig(rig: Any) -> OdometryCalib:
    """``calib.txt`` of a rig: P0/P1 grey (``K [I | 0]``, ``K [I | -b 0 0]``), P2/P3 colour.

    Tr = velo -> rectified cam 0.
    """
    K = rig.K
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = K @ np.hstack([np.eye(3), np.array([[-GREY_BASELINE], [0.0], [0.0]])])
    Tr = np.eye(4)
    Tr[:3, :3] = rig.R_rect_00
    Tr = Tr @ np.asarray(rig.T_cam0_velo)
    return OdometryCalib(P=(P0, P1, np.asarray(rig.P_rect_02), np.asarray(rig.P_rect_03)), Tr=Tr)


def camera0_poses(poses_cam2: np.ndarray, calib: OdometryCalib) -> np.ndarray:
    """(N, 4, 4) devkit poses: ``T_world_from_cam0`` re-based to identity, from image_2 poses."""
    T_w_c0 = np.asarray(poses_cam2, dtype=np.float64) @ calib.T_cam_cam0(2)
    return np.linalg.inv(T_w_c0[0]) @ T_w_c0


def _path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def _render_odometry_frame(drive: Any, i: int, outputs: dict[str, Path]) -> int:
    for kind, path in outputs.items():
        write_image(
            path, drive.render(i, camera="image_02" if kind == "image_2" else "image_03").rgb, png_compression=PNG_LEVEL
        )
    return len(outputs)


def _frame_outputs(root: Path, seq: int, i: int, stereo: bool) -> list[tuple[str, Path]]:
    out = [("image_2", odometry_image_path(root, seq, i, "l"))]
    if stereo:
        out.append(("image_3", odometry_image_path(root, seq, i, "r")))
    return out


def write_odometry(
    root: str | os.PathLike[str],
    config: SyntheticOdometryConfig,
    scene: Any,
    *,
    seed: int,
    workers: int = 2,
    progress: bool = True,
) -> WriteSummary:
    """Render sequences 00-10 into ``root`` (``sequences/NN/...``, ``poses/NN.txt``).

    Raises:
        LayoutError: ``root`` holds another config's output, or sequence 09/10 drives less than
            ``min_test_path_m`` (checked from the trajectory before anything is rendered).
    """
    from umdepth.data.synthetic import Rig, make_drive

    t0 = time.perf_counter()
    root = Path(root)
    manifest_config = {"seed": seed, "scene": to_dict(scene), "odometry": to_dict(config)}
    lengths = {seq: config.test_frames if seq in TEST_SEQUENCES else config.train_frames for seq in SEQUENCES}
    total = sum(lengths.values())

    def expected() -> list[Path]:
        files = []
        for seq, n in lengths.items():
            d = sequence_dir(root, seq)
            files += [d / "calib.txt", d / "times.txt", poses_path(root, seq)]
            files += [p for i in range(n) for _, p in _frame_outputs(root, seq, i, config.stereo)]
        return files

    if check_manifest(root, "kitti_odometry", manifest_config) and all(p.is_file() for p in expected()):
        return WriteSummary(root, total, 0, 0, time.perf_counter() - t0)

    rig = Rig.kitti_like(config.width, config.height)
    calib = odometry_calib_from_rig(rig)
    drives = {
        seq: make_drive(scene, rig, n, derive_seed(seed, "odometry", seq), fps=config.fps) for seq, n in lengths.items()
    }
    for seq in TEST_SEQUENCES:
        length = _path_length(np.asarray(drives[seq].poses))
        if length < config.min_test_path_m:
            raise LayoutError(
                f"odometry.test_frames: sequence {seq:02d} drives {length:.0f} m in {lengths[seq]} frames, less than "
                f"min_test_path_m = {config.min_test_path_m:.0f} m (the devkit's shortest segment is 100 m); "
                "raise test_frames"
            )
    root.mkdir(parents=True, exist_ok=True)
    write_manifest(root, "kitti_odometry", manifest_config, complete=False)

    written = 0
    tasks: list[FrameTask] = []
    for seq, drive in drives.items():
        d = sequence_dir(root, seq)
        if not (d / "calib.txt").is_file():
            write_odometry_calib(d / "calib.txt", calib)
            written += 1
        if not (d / "times.txt").is_file():
            write_times(d / "times.txt", np.asarray(drive.timestamps, dtype=np.float64) - float(drive.timestamps[0]))
            written += 1
        if not poses_path(root, seq).is_file():
            write_kitti_poses(poses_path(root, seq), camera0_poses(np.asarray(drive.poses), calib))
            written += 1
        for i in range(lengths[seq]):
            outs = tuple((k, p) for k, p in _frame_outputs(root, seq, i, config.stereo) if not p.is_file())
            if outs:
                tasks.append(FrameTask(_render_odometry_frame, f"{seq:02d}", i, outs))
    written += render_frames(
        tasks,
        {f"{s:02d}": d for s, d in drives.items()},
        workers=workers,
        progress=progress,
        desc="render KITTI odometry",
    )
    write_manifest(root, "kitti_odometry", manifest_config, complete=True)
    return WriteSummary(root, total, len(tasks), written, time.perf_counter() - t0)
