"""KITTI raw: on-disk layout and the monodepth2/ManyDepth-style training/evaluation dataset.

Layout (``<root>`` is the raw root holding the date folders)::

    <root>/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
    <root>/<date>/<date>_drive_<NNNN>_sync/image_02/data/<10 digits>.png   (and image_03)
                                          /image_02/timestamps.txt
                                          /velodyne_points/data/<10 digits>.bin
                                          /velodyne_points/timestamps{,_start,_end}.txt
                                          /oxts/data/<10 digits>.txt, oxts/dataformat.txt, oxts/timestamps.txt
                                          /umdepth_truth/image_02/<10 digits>.npz   (synthetic only)

:class:`MonoSequenceDataset` is the shared item machinery (also used by the odometry and Cityscapes
loaders): item keys follow the package docstring; ``("valid", f)`` says whether frame ``f`` was
found. A missing neighbour is an error unless ``missing_neighbour`` asks for a blank image
(ManyDepth's fill) or a copy of frame 0; either substitute warns once per missing file.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any, Hashable, Literal, Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from umdepth.data.augment import NO_AUGMENTATION, AugmentConfig, ItemAugmentation, build_item, sample_augmentation
from umdepth.data.depth_gt import DepthGT, load_depth_gt
from umdepth.data.images import read_rgb
from umdepth.data.kitti_calib import KITTI_NORMALISED_K, KittiRawCalib, normalise_intrinsics, read_kitti_raw_calib
from umdepth.data.splits import SIDE_TO_CAMERA, SplitLine, format_split_line, read_split
from umdepth.data.synthetic.truth import kitti_truth_path, load_frame_truth
from umdepth.data.velodyne import generate_depth_map, velodyne_path

__all__ = [
    "MissingNeighbour",
    "MonoSequenceDataset",
    "KittiRawDataset",
    "image_path",
    "drive_dir",
    "item_generator",
    "resize_nearest",
    "load_truth_keys",
    "flip_map",
]

MissingNeighbour = Literal["blank", "current", "error"]

#: (path, policy) of the missing neighbours already warned about: once per file and process, however
#: many items, epochs or dataset copies (evaluation builds one per model) read it.
_WARNED_MISSING: set[tuple[Path, str]] = set()
IntrinsicsSource = Literal["fixed", "calib"]


def drive_dir(root: str | os.PathLike[str], date: str, drive: int) -> Path:
    """``<root>/<date>/<date>_drive_<NNNN>_sync``."""
    return Path(root) / date / f"{date}_drive_{drive:04d}_sync"


def image_path(root: str | os.PathLike[str], folder: str, frame: int, side: str, ext: str = "png") -> Path:
    """``<root>/<folder>/image_0{2,3}/data/<10 digits>.<ext>`` for side ``l`` / ``r``."""
    return Path(root) / folder / SIDE_TO_CAMERA[side] / "data" / f"{frame:010d}.{ext.lstrip('.')}"


def item_generator(seed: int, epoch: int, index: int) -> torch.Generator:
    """A generator seeded from (seed, epoch, index): the item's augmentation no matter which worker loads it."""
    state = np.random.SeedSequence([seed, epoch, index]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def resize_nearest(m: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """Nearest-neighbour resize of an (H, W) map to ``size`` (H, W).

    None keeps it (as monodepth2's order-0 GT resize).
    """
    if size is None or tuple(m.shape[:2]) == tuple(size):
        return m
    src = m.astype(np.uint8) if m.dtype == bool else m
    out = cv2.resize(src, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
    return out.astype(bool) if m.dtype == bool else out


class MonoSequenceDataset(Dataset):
    """Shared item machinery of the sequence datasets (subclasses say where frames live).

    Subclasses implement ``__len__``, :meth:`frame_path` (path of frame ``fid`` of item ``index``),
    :meth:`intrinsics` (normalised K of the item, given the size of frame 0 as read) and may override
    :meth:`read_frame` (e.g. a crop) and :meth:`extras` (GT, poses, truth).

    Args:
        height, width: size of scale 0.
        frame_ids: frame offsets of the item (0 first), ``"s"`` for the stereo partner where supported.
        num_scales: scales 0 .. num_scales-1.
        is_train: sample a flip and colour jitter per item (``augment``).
        augment: augmentation probabilities and ranges.
        seed: with a seed, item ``i`` of epoch ``e`` always gets the same augmentation
            (:meth:`set_epoch`); without, torch's global generator is used (seeded per DataLoader worker).
        missing_neighbour: what a non-zero frame id whose image is missing becomes: an error naming the
            path and the item (``"error"``, default: a deleted or mis-copied frame would otherwise change
            the training signal unseen), a blank (zeros) image (``"blank"``, ManyDepth's fill, e.g. for
            evaluation lists that name the first frame of a drive) or a copy of frame 0 (``"current"``, a
            static camera). The substitutes warn once per missing file and process (not once per access).
    """

    def __init__(
        self,
        height: int,
        width: int,
        frame_ids: Sequence[Hashable] = (0, -1, 1),
        num_scales: int = 4,
        is_train: bool = False,
        *,
        augment: AugmentConfig = AugmentConfig(),
        seed: int | None = None,
        missing_neighbour: MissingNeighbour = "error",
    ) -> None:
        if height % (2 ** (num_scales - 1)) or width % (2 ** (num_scales - 1)):
            raise ValueError(
                f"height {height} and width {width} must be divisible by 2**(num_scales-1) = {2 ** (num_scales - 1)}"
            )
        if not frame_ids or frame_ids[0] != 0:
            raise ValueError(f"frame_ids must start with 0 (the target frame), got {tuple(frame_ids)}")
        if missing_neighbour not in ("blank", "current", "error"):
            raise ValueError(f"missing_neighbour must be 'blank', 'current' or 'error', got {missing_neighbour!r}")
        self.height, self.width = int(height), int(width)
        self.frame_ids = tuple(frame_ids)
        self.num_scales = int(num_scales)
        self.is_train = bool(is_train)
        self.augment = augment
        self.seed = seed
        self.epoch = 0
        self.missing_neighbour = missing_neighbour

    # ------------------------------------------------------------------ subclass hooks
    def frame_path(self, index: int, fid: Hashable) -> Path:
        raise NotImplementedError

    def intrinsics(self, index: int, image_size: tuple[int, int]) -> np.ndarray:
        """(4, 4) normalised K of item ``index``; ``image_size`` is frame 0 as read (H, W)."""
        raise NotImplementedError

    def read_frame(self, path: Path) -> np.ndarray:
        return read_rgb(path)

    def extras(self, index: int, augmentation: ItemAugmentation) -> dict[Any, Any]:
        return {}

    def item_name(self, index: int) -> str:
        """The item's ``"name"`` (its split line or frame id), without reading any file."""
        return str(index)

    # ------------------------------------------------------------------ machinery
    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation stream (only matters with a ``seed``)."""
        self.epoch = int(epoch)

    def augmentation(self, index: int) -> ItemAugmentation:
        if not self.is_train:
            return NO_AUGMENTATION
        gen = item_generator(self.seed, self.epoch, index) if self.seed is not None else None
        return sample_augmentation(self.augment, gen)

    def load_frames(self, index: int) -> tuple[dict[Hashable, np.ndarray | None], dict[Hashable, bool]]:
        """Raw frames of item ``index`` and whether each was found (see ``missing_neighbour``)."""
        frames: dict[Hashable, np.ndarray | None] = {}
        found: dict[Hashable, bool] = {}
        for fid in self.frame_ids:
            path = self.frame_path(index, fid)
            try:
                frames[fid], found[fid] = self.read_frame(path), True
            except FileNotFoundError:
                what = f"{path}: image of frame {fid!r} of item {index} ({self.item_name(index)}) not found"
                if fid == 0:
                    raise FileNotFoundError(what) from None
                if self.missing_neighbour == "error":
                    raise FileNotFoundError(
                        f"{what}; pass missing_neighbour='blank' (ManyDepth's zeros image) or 'current' "
                        f"(a copy of frame 0) to accept missing neighbours"
                    ) from None
                if (path, self.missing_neighbour) not in _WARNED_MISSING:
                    _WARNED_MISSING.add((path, self.missing_neighbour))
                    fill = "a blank (zeros) image" if self.missing_neighbour == "blank" else "a copy of frame 0"
                    warnings.warn(
                        f"{what}; using {fill} (missing_neighbour={self.missing_neighbour!r})",
                        UserWarning,
                        stacklevel=2,
                    )
                frames[fid], found[fid] = (None if self.missing_neighbour == "blank" else frames[0]), False
        return frames, found

    def __getitem__(self, index: int) -> dict[Any, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"item {index} out of range for {len(self)} items")
        augmentation = self.augmentation(index)
        frames, found = self.load_frames(index)
        image_size = frames[0].shape[:2]  # type: ignore[union-attr]
        item = build_item(
            frames,
            self.intrinsics(index, image_size),
            self.height,
            self.width,
            self.num_scales,
            augmentation,
            valid=found,
        )
        item.update(self.extras(index, augmentation))
        return item

    def __len__(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError


def flip_map(m: np.ndarray, flip: bool) -> np.ndarray:
    """Mirror an (H, W) map left-right when ``flip`` (a contiguous copy), else return it."""
    return np.ascontiguousarray(m[:, ::-1]) if flip else m


class KittiRawDataset(MonoSequenceDataset):
    """KITTI raw items from monodepth2 split lines (the real dataset or the synthetic world alike).

    Args:
        root: raw root holding the date folders.
        split_lines: parsed lines, or the path of a split file.
        height, width, frame_ids, num_scales, is_train: see :class:`MonoSequenceDataset`.
        img_ext: image file suffix (``png``; monodepth2's converted copies use ``jpg``).
        intrinsics: ``"fixed"``: monodepth2's normalised K ``[[0.58, 0, 0.5], [0, 1.92, 0.5]]`` for every
            date (default, as monodepth2/ManyDepth); ``"calib"``: the date's ``P_rect_0c`` normalised by
            ``S_rect``.
        depth_gt: ``None``; ``"velodyne"``: project the frame's scan on the fly (monodepth2's
            ``get_depth``); or a GT artifact (:class:`DepthGT` or its path) indexed by the canonical
            split line. Gives ``"depth_gt"`` (1, H, W) float32 (0 = no GT).
        gt_size: (H, W) to resize ``depth_gt`` / truth to (nearest); None keeps the native size.
        load_truth: add the synthetic sidecar truth when the file exists: ``"truth_depth"`` (1, H, W)
            float32 (0 = sky), ``"truth_sky"``, ``"truth_dynamic"``, ``"truth_textureless"`` (1, H, W) bool.
        stereo_baseline: nominal baseline of ``"stereo_T"`` for frame id ``"s"`` (monodepth2: 0.1).
        check_files: verify at construction that every line's frame-0 image exists.
        augment, seed, missing_neighbour: see :class:`MonoSequenceDataset`.

    Raises:
        FileNotFoundError: the root is missing, or a split line names a missing image (path named).
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split_lines: Sequence[SplitLine] | str | os.PathLike[str],
        height: int,
        width: int,
        frame_ids: Sequence[Hashable] = (0, -1, 1),
        num_scales: int = 4,
        is_train: bool = False,
        img_ext: str = "png",
        *,
        intrinsics: IntrinsicsSource = "fixed",
        depth_gt: None | Literal["velodyne"] | DepthGT | str | os.PathLike[str] = None,
        gt_size: tuple[int, int] | None = None,
        load_truth: bool = True,
        stereo_baseline: float = 0.1,
        check_files: bool = True,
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
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: KITTI raw root folder not found")
        self.lines = list(read_split(split_lines) if isinstance(split_lines, (str, os.PathLike)) else split_lines)
        if intrinsics not in ("fixed", "calib"):
            raise ValueError(f"intrinsics must be 'fixed' or 'calib', got {intrinsics!r}")
        self.intrinsics_source = intrinsics
        self.img_ext = img_ext.lstrip(".")
        self.gt_size = gt_size
        self.load_truth = load_truth
        self.stereo_baseline = stereo_baseline
        self._calibs: dict[str, KittiRawCalib] = {}
        self._gt: DepthGT | None = None
        self._gt_index: dict[str, int] = {}
        self._gt_mode = None
        if isinstance(depth_gt, str) and depth_gt == "velodyne":
            self._gt_mode = "velodyne"
        elif depth_gt is not None:
            self._gt = depth_gt if isinstance(depth_gt, DepthGT) else load_depth_gt(depth_gt)
            self._gt_index = {name: i for i, name in enumerate(self._gt.names)}
            self._gt_mode = "artifact"
        if check_files:
            missing = [
                p
                for p in (image_path(self.root, ln.folder, ln.frame, ln.side, self.img_ext) for ln in self.lines)
                if not p.is_file()
            ]
            if missing:
                raise FileNotFoundError(
                    f"{missing[0]}: image named by the split not found "
                    f"({len(missing)} of {len(self.lines)} split lines lack their image)"
                )

    def __len__(self) -> int:
        return len(self.lines)

    def calib(self, date: str) -> KittiRawCalib:
        if date not in self._calibs:
            self._calibs[date] = read_kitti_raw_calib(self.root / date, imu=False)
        return self._calibs[date]

    def frame_path(self, index: int, fid: Hashable) -> Path:
        ln = self.lines[index]
        if fid == "s":
            return image_path(self.root, ln.folder, ln.frame, {"l": "r", "r": "l"}[ln.side], self.img_ext)
        return image_path(self.root, ln.folder, ln.frame + int(fid), ln.side, self.img_ext)  # type: ignore[call-overload]

    def intrinsics(self, index: int, image_size: tuple[int, int]) -> np.ndarray:
        if self.intrinsics_source == "fixed":
            return KITTI_NORMALISED_K.copy()
        ln = self.lines[index]
        calib = self.calib(ln.folder.split("/")[0])
        cam = 2 if ln.side == "l" else 3
        h, w = calib.image_size(cam)
        return normalise_intrinsics(calib.K(cam), w, h)

    def item_name(self, index: int) -> str:
        return format_split_line(self.lines[index], 10)

    def extras(self, index: int, augmentation: ItemAugmentation) -> dict[Any, Any]:
        ln = self.lines[index]
        out: dict[Any, Any] = {"name": self.item_name(index)}
        flip = augmentation.flip
        if "s" in self.frame_ids:
            T = torch.eye(4)
            side_sign = -1.0 if ln.side == "l" else 1.0
            T[0, 3] = side_sign * (-1.0 if flip else 1.0) * self.stereo_baseline
            out["stereo_T"] = T
        gt = None
        if self._gt_mode == "velodyne":
            gt = generate_depth_map(
                self.calib(ln.folder.split("/")[0]),
                velodyne_path(self.root, ln.folder, ln.frame),
                cam=2 if ln.side == "l" else 3,
            )
        elif self._gt_mode == "artifact":
            name = format_split_line(ln, 10)
            if name not in self._gt_index:
                raise KeyError(f"GT artifact has no map for split line {name!r}")
            gt = self._gt[self._gt_index[name]]  # type: ignore[index]
        if gt is not None:
            out["depth_gt"] = torch.from_numpy(
                flip_map(resize_nearest(gt, self.gt_size), flip)[None].astype(np.float32)
            )
        if self.load_truth:
            out.update(
                load_truth_keys(
                    kitti_truth_path(self.root, ln.folder, ln.frame, SIDE_TO_CAMERA[ln.side]), flip, self.gt_size
                )
            )
        return out


def load_truth_keys(path: Path, flip: bool, size: tuple[int, int] | None) -> dict[str, torch.Tensor]:
    """Item keys of a synthetic truth sidecar (empty when the file does not exist, as for real data)."""
    if not path.is_file():
        return {}
    t = load_frame_truth(path)
    depth = np.where(np.isfinite(t.depth) & ~t.sky, t.depth, 0.0).astype(np.float32)
    maps = {"truth_depth": depth, "truth_sky": t.sky, "truth_dynamic": t.dynamic, "truth_textureless": t.textureless}
    return {k: torch.from_numpy(flip_map(resize_nearest(v, size), flip)[None].copy()) for k, v in maps.items()}
