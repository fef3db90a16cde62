"""KITTI odometry pose files: one pose per line, 12 numbers (the top 3x4 of a 4x4 matrix, row-major).

Each pose is camera-to-world, ``T_world_from_cam_i`` (the devkit's ``poses/XX.txt`` convention: the
pose of frame i expressed in the frame of camera 0). Numbers may be separated by any whitespace
(spaces, tabs, repeated blanks); blank lines are ignored. The bottom row ``[0, 0, 0, 1]`` is implied.
The rotation block of every pose must be a rotation (orthonormal within :data:`ROTATION_TOLERANCE`,
determinant +1): a scaled, sheared or transposed-by-mistake file would otherwise be scored.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from umdepth.atomic import atomic_open

__all__ = ["PoseFileError", "ROTATION_TOLERANCE", "read_kitti_poses", "write_kitti_poses"]

#: Largest ``max |R^T R - I|`` (entrywise) a pose's rotation block may have. The devkit's
#: ``poses/XX.txt`` print 7 significant digits, which leaves about 1e-6; 1e-3 still refuses a
#: block scaled by 1.0005 or sheared by 2e-3.
ROTATION_TOLERANCE = 1e-3


class PoseFileError(ValueError):
    """A pose file is missing, a line of it is not 12 numbers, or its rotation block is no rotation."""


def read_kitti_poses(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI pose file.

    Args:
        path: text file, one pose per line as 12 whitespace-separated numbers (r11 r12 r13 tx r21 ...).

    Returns:
        (N, 4, 4) float64 camera-to-world poses.

    Raises:
        PoseFileError: the file is missing, empty, a line does not hold exactly 12 finite numbers, or
            its rotation block is not orthonormal (``max |R^T R - I| > ROTATION_TOLERANCE``) or is a
            reflection (the message names the file and the 1-based line number).
    """
    path = Path(path)
    if not path.is_file():
        raise PoseFileError(f"{path}: pose file not found")
    rows: list[list[float]] = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != 12:
                raise PoseFileError(f"{path}:{lineno}: expected 12 numbers (a 3x4 pose), got {len(fields)}: {line.strip()[:80]!r}")
            try:
                values = [float(f) for f in fields]
            except ValueError:
                raise PoseFileError(f"{path}:{lineno}: expected 12 numbers, got non-numeric text: {line.strip()[:80]!r}") from None
            if not all(np.isfinite(values)):
                raise PoseFileError(f"{path}:{lineno}: pose holds a non-finite value (nan/inf): {line.strip()[:80]!r}")
            R = np.asarray(values, dtype=np.float64).reshape(3, 4)[:, :3]
            off = float(np.abs(R.T @ R - np.eye(3)).max())
            if off > ROTATION_TOLERANCE:
                raise PoseFileError(f"{path}:{lineno}: the pose's rotation block is not orthonormal (max |R^T R - I| = {off:.3g} > {ROTATION_TOLERANCE:g}): "
                                    f"expected 12 numbers r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz of a rigid camera-to-world pose")
            if np.linalg.det(R) < 0:
                raise PoseFileError(f"{path}:{lineno}: the pose's rotation block is a reflection (det {np.linalg.det(R):.3f}), not a rotation")
            rows.append(values)
    if not rows:
        raise PoseFileError(f"{path}: pose file holds no poses")
    n = len(rows)
    poses = np.zeros((n, 4, 4), dtype=np.float64)
    poses[:, :3, :] = np.asarray(rows, dtype=np.float64).reshape(n, 3, 4)
    poses[:, 3, 3] = 1.0
    return poses


def write_kitti_poses(path: str | os.PathLike[str], poses: np.ndarray) -> None:
    """Write camera-to-world poses as a KITTI pose file, atomically.

    Args:
        path: destination text file.
        poses: (N, 4, 4) or (N, 3, 4) array; only the top 3x4 of each pose is written, 12 numbers per
            line, each the shortest decimal that reads back as the same float64 (``repr``), so
            :func:`read_kitti_poses` round-trips it bit for bit.

    Raises:
        PoseFileError: ``poses`` has the wrong shape or holds non-finite values.
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)):
        raise PoseFileError(f"{path}: poses must be (N, 4, 4) or (N, 3, 4), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise PoseFileError(f"{path}: poses hold non-finite values")
    flat = arr[:, :3, :].reshape(-1, 12)
    with atomic_open(path, "w") as fh:
        for row in flat:
            fh.write(" ".join(repr(float(v)) for v in row) + "\n")
