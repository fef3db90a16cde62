"""KITTI odometry pose files: one pose per line, 12 numbers (the top 3x4 of a 4x4 matrix, row-major).

Each pose is camera-to-world, ``T_world_from_cam_i`` (the devkit's ``poses/XX.txt`` convention: the
pose of frame i expressed in the frame of camera 0). Numbers may be separated by any whitespace
(spaces, tabs, repeated blanks); blank lines are ignored. The bottom row ``[0, 0, 0, 1]`` is implied.
The rotation block of every pose must be a rotation (orthonormal within :data:`ROTATION_TOLERANCE`,
determinant +1): a scaled, sheared or transposed-by-mistake file would otherwise be scored.

The frame-index variant that kitti-odom-eval reads and many published VO results come in has 13
numbers a line: the frame index, then the 12 of the pose. Frames may be skipped (a VO system that
lost tracking, or one that ran on every other frame). :func:`read_pose_file` reads either form
(all lines alike) and returns the frame indices with the poses; the indices must be non-negative
integers (written ``12`` or ``12.0``) in increasing order. :func:`read_kitti_poses` wants every frame
and takes a frame-index file only when it holds frames ``0 .. N-1``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from umdepth.atomic import atomic_open

__all__ = ["PoseFileError", "ROTATION_TOLERANCE", "PoseFile", "read_pose_file", "read_kitti_poses", "write_kitti_poses"]

#: Largest ``max |R^T R - I|`` (entrywise) a pose's rotation block may have. The devkit's
#: ``poses/XX.txt`` print 7 significant digits, which leaves about 1e-6; 1e-3 still refuses a
#: block scaled by 1.0005 or sheared by 2e-3.
ROTATION_TOLERANCE = 1e-3


class PoseFileError(ValueError):
    """A pose file is missing, a line of it is not 12 (or 13) numbers, or its rotation block is no rotation."""


@dataclass(frozen=True)
class PoseFile:
    """The poses of a pose file and the frames they belong to.

    Attributes:
        frames: (M,) int64 increasing frame indices (``0 .. M-1`` for a 12-number file).
        poses: (M, 4, 4) float64 camera-to-world poses.
        indexed: whether the file gave the frame indices (13 numbers a line).
    """

    frames: np.ndarray
    poses: np.ndarray
    indexed: bool


def _frame_index(value: float, path: Path, lineno: int, text: str) -> int:
    if not (value >= 0 and float(value).is_integer()):
        raise PoseFileError(
            f"{path}:{lineno}: the frame index {text} is not a non-negative integer "
            f"(expected 13 numbers: frame index, then r11 r12 r13 tx r21 ... tz)"
        )
    return int(value)


def read_pose_file(path: str | os.PathLike[str]) -> PoseFile:
    """Read a KITTI pose file, 12 numbers a line, or kitti-odom-eval's frame-index form, 13 a line.

    Raises:
        PoseFileError: the file is missing or empty, a line holds another count of numbers than the
            first line (12 or 13), a non-finite or non-numeric value, a frame index that is not a
            non-negative integer or not above the previous one, or a rotation block that is not
            orthonormal (``max |R^T R - I| > ROTATION_TOLERANCE``) or is a reflection. The message
            names the file and the 1-based line number.
    """
    path = Path(path)
    if not path.is_file():
        raise PoseFileError(f"{path}: pose file not found")
    rows: list[list[float]] = []
    frames: list[int] = []
    width: int | None = None
    first_line = 0
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            fields = line.split()
            if not fields:
                continue
            if width is None and len(fields) in (12, 13):
                width, first_line = len(fields), lineno
            if len(fields) != (width or 12):
                what = "13 numbers (a frame index and a 3x4 pose" if width == 13 else "12 numbers (a 3x4 pose"
                seen = f", as line {first_line})" if width else "; or 13, a frame index first)"
                raise PoseFileError(f"{path}:{lineno}: expected {what}{seen}, got {len(fields)}: {line.strip()[:80]!r}")
            try:
                values = [float(f) for f in fields]
            except ValueError:
                raise PoseFileError(
                    f"{path}:{lineno}: expected {width} numbers, got non-numeric text: {line.strip()[:80]!r}"
                ) from None
            if not all(np.isfinite(values)):
                raise PoseFileError(f"{path}:{lineno}: pose holds a non-finite value (nan/inf): {line.strip()[:80]!r}")
            if width == 13:
                frame = _frame_index(values[0], path, lineno, fields[0])
                if frames and frame <= frames[-1]:
                    raise PoseFileError(
                        f"{path}:{lineno}: frame {frame} after frame {frames[-1]}: frame indices must increase"
                    )
                frames.append(frame)
                values = values[1:]
            R = np.asarray(values, dtype=np.float64).reshape(3, 4)[:, :3]
            off = float(np.abs(R.T @ R - np.eye(3)).max())
            if off > ROTATION_TOLERANCE:
                raise PoseFileError(
                    f"{path}:{lineno}: the pose's rotation block is not orthonormal "
                    f"(max |R^T R - I| = {off:.3g} > {ROTATION_TOLERANCE:g}): "
                    f"expected 12 numbers r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz of a rigid camera-to-world pose"
                )
            if np.linalg.det(R) < 0:
                raise PoseFileError(
                    f"{path}:{lineno}: the pose's rotation block is a reflection (det {np.linalg.det(R):.3f}), "
                    "not a rotation"
                )
            rows.append(values)
    if not rows:
        raise PoseFileError(f"{path}: pose file holds no poses")
    n = len(rows)
    poses = np.zeros((n, 4, 4), dtype=np.float64)
    poses[:, :3, :] = np.asarray(rows, dtype=np.float64).reshape(n, 3, 4)
    poses[:, 3, 3] = 1.0
    indexed = width == 13
    return PoseFile(np.asarray(frames if indexed else range(n), dtype=np.int64), poses, indexed)


def read_kitti_poses(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI pose file holding every frame of a sequence.

    Args:
        path: text file, one pose per line as 12 whitespace-separated numbers (r11 r12 r13 tx r21 ...);
            a frame-index file (13 numbers a line) is taken when it holds frames ``0 .. N-1``.

    Returns:
        (N, 4, 4) float64 camera-to-world poses.

    Raises:
        PoseFileError: as :func:`read_pose_file`, and for a frame-index file that skips frames.
    """
    pf = read_pose_file(path)
    if pf.indexed and not np.array_equal(pf.frames, np.arange(len(pf.frames))):
        missing = np.setdiff1d(np.arange(pf.frames[-1] + 1), pf.frames)
        first = int(missing[0])
        breaks = np.flatnonzero(np.diff(missing) != 1)
        run_end = int(missing[breaks[0]] if breaks.size else missing[-1])
        gap = f"frame {first}" if run_end == first else f"frames {first}-{run_end}"
        raise PoseFileError(
            f"{path}: frame-index pose file without {gap} ({len(missing)} frames missing); "
            f"this reader needs every frame (a trajectory to evaluate may skip frames: read_pose_file)"
        )
    return pf.poses


def write_kitti_poses(path: str | os.PathLike[str], poses: np.ndarray, frames: np.ndarray | None = None) -> None:
    """Write camera-to-world poses as a KITTI pose file, atomically.

    Args:
        path: destination text file.
        poses: (N, 4, 4) or (N, 3, 4) array; only the top 3x4 of each pose is written, 12 numbers per
            line, each the shortest decimal that reads back as the same float64 (``repr``), so
            :func:`read_pose_file` round-trips it bit for bit.
        frames: (N,) increasing non-negative frame indices: the frame-index form (13 numbers a line,
            the index first, as kitti-odom-eval reads it); None: the 12-number form.

    Raises:
        PoseFileError: ``poses`` has the wrong shape or holds non-finite values, or ``frames`` does not
            fit them.
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)):
        raise PoseFileError(f"{path}: poses must be (N, 4, 4) or (N, 3, 4), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise PoseFileError(f"{path}: poses hold non-finite values")
    index: list[str] | None = None
    if frames is not None:
        f = np.asarray(frames)
        if (
            f.shape != (arr.shape[0],)
            or not np.issubdtype(f.dtype, np.integer)
            or (f.size and (f[0] < 0 or np.any(np.diff(f) <= 0)))
        ):
            raise PoseFileError(
                f"{path}: frames must be {arr.shape[0]} increasing non-negative integers, one per pose; "
                f"got {f.dtype} {f.shape}"
            )
        index = [f"{int(i)} " for i in f]
    flat = arr[:, :3, :].reshape(-1, 12)
    with atomic_open(path, "w") as fh:
        for k, row in enumerate(flat):
            fh.write(("" if index is None else index[k]) + " ".join(repr(float(v)) for v in row) + "\n")
