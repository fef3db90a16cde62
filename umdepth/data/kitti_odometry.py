"""KITTI Odometry: on-disk layout and the sequence dataset with ground-truth relative poses.

Layout::

    <root>/sequences/<NN>/image_2/<6 digits>.png   (left colour; image_3 = right)
    <root>/sequences/<NN>/calib.txt                (P0..P3, Tr: 12 numbers each)
    <root>/sequences/<NN>/times.txt                (seconds, one line per frame, "%e")
    <root>/poses/<NN>.txt                          (sequences 00-10: camera-0-to-world, first = identity)

The devkit's poses are those of the rectified grey camera 0; the colour camera 2 sits a pure
translation ``K⁻¹ P2[:, 3]`` away (same orientation). :meth:`KittiOdometryDataset.gt_poses` converts to
the camera that the images come from (``image_2`` by default) and re-bases to identity.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Hashable, Literal, Sequence

import numpy as np
import torch

from umdepth.atomic import write_text
from umdepth.data.augment import AugmentConfig, ItemAugmentation
from umdepth.data.kitti_calib import KITTI_NORMALISED_K, OdometryCalib, normalise_intrinsics, read_odometry_calib
from umdepth.data.kitti_poses import read_kitti_poses
from umdepth.data.kitti_raw import MissingNeighbour, MonoSequenceDataset

__all__ = [
    "OdometryError",
    "sequence_dir",
    "odometry_image_path",
    "poses_path",
    "read_times",
    "write_times",
    "rebase_poses",
    "KittiOdometryDataset",
]

_SIDE_FOLDER = {"l": "image_2", "r": "image_3"}


class OdometryError(ValueError):
    """A sequence folder, its times or its poses are missing or inconsistent."""


def sequence_dir(root: str | os.PathLike[str], seq: int) -> Path:
    return Path(root) / "sequences" / f"{seq:02d}"


def odometry_image_path(root: str | os.PathLike[str], seq: int, frame: int, side: str = "l", ext: str = "png") -> Path:
    """``<root>/sequences/<NN>/image_{2,3}/<6 digits>.<ext>``."""
    return sequence_dir(root, seq) / _SIDE_FOLDER[side] / f"{frame:06d}.{ext.lstrip('.')}"


def poses_path(root: str | os.PathLike[str], seq: int) -> Path:
    return Path(root) / "poses" / f"{seq:02d}.txt"


def read_times(path: str | os.PathLike[str]) -> np.ndarray:
    """(N,) float64 seconds of an odometry ``times.txt``."""
    path = Path(path)
    if not path.is_file():
        raise OdometryError(f"{path}: times file not found")
    values = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            if line.strip():
                try:
                    values.append(float(line))
                except ValueError:
                    raise OdometryError(
                        f"{path}:{lineno}: expected a number of seconds, got {line.strip()[:40]!r}"
                    ) from None
    return np.asarray(values, dtype=np.float64)


def write_times(path: str | os.PathLike[str], seconds: Sequence[float] | np.ndarray) -> None:
    """Write ``times.txt`` as the devkit does (``%e``, one line per frame), atomically."""
    write_text(path, "".join(f"{float(t):e}\n" for t in seconds))


def rebase_poses(poses: np.ndarray, T_cam_cam0: np.ndarray | None = None) -> np.ndarray:
    """Poses of another rigidly attached camera, re-based so the first is identity.

    Args:
        poses: (N, 4, 4) ``T_world_from_cam0``.
        T_cam_cam0: (4, 4) camera 0 -> the wanted camera; None keeps camera 0.

    Returns:
        (N, 4, 4) ``T_first_from_cam_i`` of the wanted camera.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if T_cam_cam0 is not None:
        poses = poses @ np.linalg.inv(T_cam_cam0)
    return np.linalg.inv(poses[0]) @ poses


class KittiOdometryDataset(MonoSequenceDataset):
    """Items of KITTI Odometry sequences (monodepth2's ``KITTIOdomDataset`` layout), with GT poses.

    Args:
        root: odometry root (holding ``sequences/`` and ``poses/``).
        sequences: sequence numbers (e.g. 0..8 to train, 9 and 10 to test).
        height, width, frame_ids, num_scales, is_train: see :class:`MonoSequenceDataset`.
        img_ext: image suffix.
        side: ``"l"`` (``image_2``) or ``"r"`` (``image_3``).
        intrinsics: ``"fixed"`` (monodepth2's KITTI K, its default for odometry too) or ``"calib"``
            (``P2``/``P3`` of ``calib.txt`` normalised by the image size).
        edge_frames: ``"skip"``: only frames whose every frame id exists in the sequence (for training);
            ``"keep"``: every frame (missing neighbours handled by ``missing_neighbour``).
        augment, seed, missing_neighbour: see :class:`MonoSequenceDataset`.

    Items also hold ``"name"`` (``"<NN> <6 digits>"``) and, where ``poses/<NN>.txt`` exists,
    ``("pose_gt", f)``: (4, 4) float32 ``T_0_from_f`` of the image camera for every integer ``f != 0``
    whose frame exists (mirrored with the image when flipped: ``F T F``, ``F = diag(-1, 1, 1, 1)``).
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        sequences: Sequence[int],
        height: int,
        width: int,
        frame_ids: Sequence[Hashable] = (0, -1, 1),
        num_scales: int = 4,
        is_train: bool = False,
        img_ext: str = "png",
        *,
        side: Literal["l", "r"] = "l",
        intrinsics: Literal["fixed", "calib"] = "fixed",
        edge_frames: Literal["skip", "keep"] = "skip",
        augment: AugmentConfig = AugmentConfig(),
        seed: int | None = None,
        missing_neighbour: MissingNeighbour = "error",
    ) -> None:
        super().__init__(
            height,
            width,
            frame_ids,
            num_scales,
            is_train,
            augment=augment,
            seed=seed,
            missing_neighbour=missing_neighbour,
        )
        if "s" in self.frame_ids:
            raise ValueError("KittiOdometryDataset does not support the stereo frame id 's'")
        self.root = Path(root)
        if not (self.root / "sequences").is_dir():
            raise FileNotFoundError(f"{self.root / 'sequences'}: KITTI odometry sequences folder not found")
        if side not in _SIDE_FOLDER:
            raise ValueError(f"side must be 'l' or 'r', got {side!r}")
        self.side, self.img_ext, self.intrinsics_source = side, img_ext.lstrip("."), intrinsics
        self.sequences = tuple(int(s) for s in sequences)
        self._calib: dict[int, OdometryCalib] = {}
        self._poses: dict[int, np.ndarray | None] = {}
        offsets = [int(f) for f in self.frame_ids]
        lo, hi = min(offsets), max(offsets)
        self.items: list[tuple[int, int]] = []
        for seq in self.sequences:
            n = self.num_frames(seq)
            first, last = (-lo, n - 1 - hi) if edge_frames == "skip" else (0, n - 1)
            self.items += [(seq, i) for i in range(max(first, 0), last + 1)]
        if not self.items:
            raise OdometryError(
                f"{self.root}: sequences {self.sequences} hold no frame with all of frame ids {self.frame_ids}"
            )

    def num_frames(self, seq: int) -> int:
        """Frames of a sequence (lines of ``times.txt``), checked against the image folder."""
        d = sequence_dir(self.root, seq)
        if not d.is_dir():
            raise FileNotFoundError(f"{d}: odometry sequence folder not found")
        n = len(read_times(d / "times.txt"))
        last = odometry_image_path(self.root, seq, n - 1, self.side, self.img_ext)
        if not last.is_file():
            raise FileNotFoundError(f"{last}: last image of the {n} frames of times.txt not found")
        return n

    def __len__(self) -> int:
        return len(self.items)

    def calib(self, seq: int) -> OdometryCalib:
        if seq not in self._calib:
            self._calib[seq] = read_odometry_calib(sequence_dir(self.root, seq) / "calib.txt")
        return self._calib[seq]

    def gt_poses(self, seq: int, camera: Literal["image_2", "image_3", "cam0"] = "image_2") -> np.ndarray:
        """(N, 4, 4) float64 GT poses of sequence ``seq`` (first = identity) for ``camera``.

        Raises:
            OdometryError: no ``poses/<NN>.txt`` (real sequences 11-21), or its length differs from
                ``times.txt``.
        """
        path = poses_path(self.root, seq)
        if not path.is_file():
            raise OdometryError(f"{path}: no ground-truth poses for sequence {seq:02d}")
        poses = read_kitti_poses(path)
        n = len(read_times(sequence_dir(self.root, seq) / "times.txt"))
        if len(poses) != n:
            raise OdometryError(f"{path}: {len(poses)} poses but times.txt has {n} frames")
        if camera == "cam0":
            return rebase_poses(poses)
        return rebase_poses(poses, self.calib(seq).T_cam_cam0(2 if camera == "image_2" else 3))

    def _poses_of(self, seq: int) -> np.ndarray | None:
        if seq not in self._poses:
            has = poses_path(self.root, seq).is_file()
            self._poses[seq] = self.gt_poses(seq, "image_2" if self.side == "l" else "image_3") if has else None
        return self._poses[seq]

    def frame_path(self, index: int, fid: Hashable) -> Path:
        seq, frame = self.items[index]
        return odometry_image_path(self.root, seq, frame + int(fid), self.side, self.img_ext)  # type: ignore[call-overload]

    def intrinsics(self, index: int, image_size: tuple[int, int]) -> np.ndarray:
        if self.intrinsics_source == "fixed":
            return KITTI_NORMALISED_K.copy()
        h, w = image_size
        return normalise_intrinsics(self.calib(self.items[index][0]).K(2 if self.side == "l" else 3), w, h)

    def item_name(self, index: int) -> str:
        seq, frame = self.items[index]
        return f"{seq:02d} {frame:06d}"

    def extras(self, index: int, augmentation: ItemAugmentation) -> dict[Any, Any]:
        seq, frame = self.items[index]
        out: dict[Any, Any] = {"name": self.item_name(index)}
        poses = self._poses_of(seq)
        if poses is None:
            return out
        mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
        for fid in self.frame_ids:
            j = frame + int(fid)
            if fid == 0 or not 0 <= j < len(poses):
                continue
            T = np.linalg.inv(poses[frame]) @ poses[j]  # T_0_from_f
            if augmentation.flip:
                T = mirror @ T @ mirror
            out[("pose_gt", fid)] = torch.from_numpy(T.astype(np.float32))
        return out
