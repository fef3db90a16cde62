"""Velodyne scans (``.bin``) and the community KITTI ground-truth depth export.

A KITTI velodyne scan is a flat little-endian float32 array, four numbers per point: x (forward),
y (left), z (up) in metres in the velodyne frame, and reflectance in [0, 1].

The GT export reproduces, behaviour for behaviour, the Eigen-split export every KITTI depth paper
uses (monodepth2's ``generate_depth_map``; paper-notes "Evaluation protocols"):

1. ``P = P_rect_0c · R_rect_00 · [R|T]`` (cam-to-cam and velo-to-cam files of the date);
2. drop points with velodyne ``x < 0`` (behind the sensor; points at ``x == 0`` are kept);
3. project, divide by the third coordinate; pixel = ``round(u) - 1``, ``round(v) - 1`` (numpy
   round-half-to-even), keep ``0 <= col < W`` and ``0 <= row < H`` with ``(H, W)`` from ``S_rect``;
4. depth = velodyne forward ``x`` (``vel_depth=True``) or the projective camera z;
5. several points on one pixel keep the minimum depth; negative depths become 0.

monodepth2 finds duplicate pixels with ``sub2ind(shape, r, c) = r * (W - 1) + c - 1``, which also
merges pixel ``(r, W - 1)`` with ``(r + 1, 0)``. ``duplicates="monodepth2"`` (default) reproduces that
exactly, so the maps equal the published ``gt_depths.npz`` bit for bit; ``"min"`` keys duplicates by the
true pixel. The two differ only in the first and last image column, outside the Garg crop, so the
Eigen metrics are the same either way (see docs/decisions.md, data section).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Literal, Sequence

import numpy as np

from umdepth.atomic import atomic_open
from umdepth.data.depth_gt import save_depth_gt
from umdepth.data.kitti_calib import KittiRawCalib, read_kitti_raw_calib
from umdepth.data.splits import SplitLine, format_split_line

__all__ = [
    "VelodyneError",
    "read_velodyne_bin",
    "write_velodyne_bin",
    "velodyne_path",
    "project_velodyne",
    "generate_depth_map",
    "export_kitti_gt",
]

DepthKind = Literal["velodyne_x", "camera_z"]
DuplicateRule = Literal["monodepth2", "min"]


class VelodyneError(ValueError):
    """A velodyne scan is missing or not a whole number of float32 (x, y, z, r) points."""


def read_velodyne_bin(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI velodyne scan.

    Returns:
        (N, 4) float32 points: x, y, z (metres, velodyne frame), reflectance.

    Raises:
        VelodyneError: the file is missing or its size is not a multiple of 16 bytes.
    """
    path = Path(path)
    if not path.is_file():
        raise VelodyneError(f"{path}: velodyne scan not found")
    size = path.stat().st_size
    if size % 16:
        raise VelodyneError(
            f"{path}: {size} bytes is not a multiple of 16 (4 float32 x, y, z, reflectance per point); "
            "the scan is truncated or not a KITTI .bin"
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def write_velodyne_bin(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write (N, 4) points as a KITTI ``.bin`` (little-endian float32), atomically."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise VelodyneError(f"{path}: points must be (N, 4) x, y, z, reflectance, got shape {pts.shape}")
    with atomic_open(path, "wb") as fh:
        fh.write(np.ascontiguousarray(pts, dtype="<f4").tobytes())


def velodyne_path(root: str | os.PathLike[str], folder: str, frame: int) -> Path:
    """``<root>/<folder>/velodyne_points/data/<10 digits>.bin``."""
    return Path(root) / folder / "velodyne_points" / "data" / f"{frame:010d}.bin"


def _last_index_per_key(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique keys and, for each, the index of its last occurrence in ``keys``."""
    uniq, first_in_reversed = np.unique(keys[::-1], return_index=True)
    return uniq, keys.size - 1 - first_in_reversed


def project_velodyne(
    points: np.ndarray,
    velo_to_image: np.ndarray,
    image_size: tuple[int, int],
    *,
    depth: DepthKind = "velodyne_x",
    duplicates: DuplicateRule = "monodepth2",
    pixel_offset: int = 1,
) -> np.ndarray:
    """Sparse depth map of a velodyne scan (the community GT export; see the module docstring).

    Args:
        points: (N, 3+) velodyne points (x forward, y left, z up); extra columns are ignored.
        velo_to_image: (3, 4) ``P_rect_0c · R_rect_00 · [R|T]``.
        image_size: (H, W) of the map.
        depth: ``"velodyne_x"`` (the protocol) or ``"camera_z"`` (projective depth, for analysis; points
            with camera z <= 0 are also dropped).
        duplicates: ``"monodepth2"`` (bit-exact with its sub2ind) or ``"min"`` (per true pixel).
        pixel_offset: subtracted after rounding; 1 in the protocol, 0 to index pixels as projected.

    Returns:
        (H, W) float32 depth, 0 where no point lands.
    """
    if depth not in ("velodyne_x", "camera_z"):
        raise ValueError(f"depth must be 'velodyne_x' or 'camera_z', got {depth!r}")
    if duplicates not in ("monodepth2", "min"):
        raise ValueError(f"duplicates must be 'monodepth2' or 'min', got {duplicates!r}")
    h, w = (int(v) for v in image_size)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise VelodyneError(f"points must be (N, >=3), got shape {pts.shape}")
    P = np.asarray(velo_to_image, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"velo_to_image must be (3, 4), got {P.shape}")

    pts = pts[pts[:, 0] >= 0]
    homo = np.ones((pts.shape[0], 4), dtype=np.float64)
    homo[:, :3] = pts[:, :3]
    proj = homo @ P.T  # (N, 3): u·z, v·z, z
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = proj[:, :2] / proj[:, 2:3]
    value = pts[:, 0].astype(np.float64) if depth == "velodyne_x" else proj[:, 2]
    col = np.round(uv[:, 0]) - pixel_offset
    row = np.round(uv[:, 1]) - pixel_offset
    keep = (col >= 0) & (row >= 0) & (col < w) & (row < h)
    if depth == "camera_z":
        keep &= proj[:, 2] > 0
    col, row, value = col[keep].astype(np.int64), row[keep].astype(np.int64), value[keep]

    out = np.zeros(h * w, dtype=np.float64)
    pixel = row * w + col
    if duplicates == "min":
        out[:] = np.inf
        np.minimum.at(out, pixel, value)
        out[np.isinf(out)] = 0.0
    else:
        # Fancy assignment writes the last point of each pixel; then every sub2ind group with more
        # than one point gets its minimum, written at the pixel of its first point.
        uniq_pix, last = _last_index_per_key(pixel)
        out[uniq_pix] = value[last]
        key = row * (w - 1) + col - 1
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
        starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
        counts = np.diff(np.r_[starts, sorted_key.size])
        group_min = np.minimum.reduceat(value[order], starts) if starts.size else np.zeros(0)
        dup = counts > 1
        first_point = order[starts[dup]]  # stable sort: the first point of the group in scan order
        out[pixel[first_point]] = group_min[dup]
    out[out < 0] = 0.0
    return out.reshape(h, w).astype(np.float32)


def generate_depth_map(
    calib_dir: str | os.PathLike[str] | KittiRawCalib,
    velo_path: str | os.PathLike[str],
    cam: int = 2,
    vel_depth: bool = True,
    *,
    duplicates: DuplicateRule = "monodepth2",
    pixel_offset: int = 1,
) -> np.ndarray:
    """GT depth map of one KITTI raw frame (the community protocol).

    Args:
        calib_dir: the date folder holding the calibration files, or its parsed calibration.
        velo_path: the velodyne ``.bin`` of the frame.
        cam: rectified camera, 2 (``image_02``, split side ``l``) or 3 (``image_03``, side ``r``).
        vel_depth: depth = velodyne forward x (True, the protocol) or camera z (False).
        duplicates, pixel_offset: see :func:`project_velodyne`.

    Returns:
        (H, W) float32 sparse depth map, ``(H, W)`` from ``S_rect_0c`` of the date.
    """
    calib = calib_dir if isinstance(calib_dir, KittiRawCalib) else read_kitti_raw_calib(calib_dir, imu=False)
    points = read_velodyne_bin(velo_path)
    return project_velodyne(
        points,
        calib.velo_to_image(cam),
        calib.image_size(cam),
        depth="velodyne_x" if vel_depth else "camera_z",
        duplicates=duplicates,
        pixel_offset=pixel_offset,
    )


def export_kitti_gt(
    root: str | os.PathLike[str],
    split_lines: Sequence[SplitLine],
    out_path: str | os.PathLike[str],
    *,
    vel_depth: bool = True,
    duplicates: DuplicateRule = "monodepth2",
    pixel_offset: int = 1,
    progress: bool = False,
) -> None:
    """Export the GT map of every split line into one artifact (:func:`umdepth.data.depth_gt.save_depth_gt`).

    Each map is named by its canonical split line (frame as 10 digits, as ``eigen/test_files.txt``).
    Side ``l`` uses camera 2 and ``r`` camera 3 (monodepth2 always uses camera 2; the Eigen test split
    is all ``l``, so the maps are the same).

    Raises:
        VelodyneError, CalibError: a scan or calibration file named by a line is missing or malformed.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: KITTI raw root folder not found")
    calibs: dict[str, KittiRawCalib] = {}
    maps, names = [], []
    lines: Iterable[SplitLine] = split_lines
    if progress:
        from tqdm import tqdm

        lines = tqdm(split_lines, desc="export KITTI GT", unit="map")
    for line in lines:
        date = line.folder.split("/")[0]
        if date not in calibs:
            calibs[date] = read_kitti_raw_calib(root / date, imu=False)
        maps.append(
            generate_depth_map(
                calibs[date],
                velodyne_path(root, line.folder, line.frame),
                cam=2 if line.side == "l" else 3,
                vel_depth=vel_depth,
                duplicates=duplicates,
                pixel_offset=pixel_offset,
            )
        )
        names.append(format_split_line(line, frame_digits=10))
    save_depth_gt(out_path, maps, names)
