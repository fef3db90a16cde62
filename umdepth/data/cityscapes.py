"""Cityscapes: on-disk layout, camera json, 16-bit disparity, the sequence dataset and the GT export.

Layout (``<split>`` is ``train``/``val``/``test``, names are ``<city>_<seq:06d>_<frame:06d>``)::

    <root>/leftImg8bit_sequence/<split>/<city>/<name>_leftImg8bit.png   (30-frame snippets)
    <root>/camera/<split>/<city>/<name>_camera.json
        {"extrinsic": {"baseline", ...}, "intrinsic": {"fx", "fy", "u0", "v0"}}
    <root>/disparity/<split>/<city>/<name>_disparity.png   uint16 p: disparity = (p - 1) / 256 for p > 0, 0 = invalid

The annotated frame of each snippet (its 20th frame, ``_000019`` for the first snippets of a city)
carries ``camera`` and ``disparity`` in the real dataset; other frames use their snippet's camera file.

ManyDepth protocol (paper-notes): images cropped to the top 3/4 before resizing (the ego car);
K normalised by the raw width and the cropped height (2048 and 768 for real data); lookup frame = frame
number - 2 (frame id -1 with ``frame_stride=2``: Cityscapes runs at 17 Hz, SfMLearner's triplets take
every second frame); GT depth = baseline · fx / disparity.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Hashable, Sequence

import numpy as np
import torch

from umdepth.atomic import write_json
from umdepth.data.augment import AugmentConfig, ItemAugmentation
from umdepth.data.depth_gt import save_depth_gt
from umdepth.data.images import read_png_uint16, read_rgb, write_image
from umdepth.data.kitti_calib import normalise_intrinsics
from umdepth.data.kitti_raw import MissingNeighbour, MonoSequenceDataset, flip_map, load_truth_keys
from umdepth.data.splits import CityscapesSplitLine, read_cityscapes_split
from umdepth.data.synthetic.truth import cityscapes_truth_path

__all__ = [
    "CityscapesError",
    "CityscapesCamera",
    "image_path",
    "camera_path",
    "disparity_path",
    "read_camera",
    "write_camera",
    "encode_disparity",
    "decode_disparity",
    "write_disparity",
    "read_disparity",
    "disparity_to_depth",
    "read_gt_depth",
    "list_sequences",
    "CityscapesDataset",
    "export_cityscapes_gt",
]

_IMAGE_NAME = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")


class CityscapesError(ValueError):
    """A Cityscapes file is missing or malformed; the message names the file."""


@dataclass(frozen=True)
class CityscapesCamera:
    """The fields of a ``_camera.json`` the protocol uses (the rest of ``extrinsic`` kept as is)."""

    fx: float
    fy: float
    u0: float
    v0: float
    baseline: float
    extrinsic: dict[str, float] = field(default_factory=dict)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.u0], [0.0, self.fy, self.v0], [0.0, 0.0, 1.0]])


def _name(line: CityscapesSplitLine) -> str:
    return line.name


def image_path(root: str | os.PathLike[str], split: str, line: CityscapesSplitLine) -> Path:
    return Path(root) / "leftImg8bit_sequence" / split / line.city / f"{_name(line)}_leftImg8bit.png"


def camera_path(root: str | os.PathLike[str], split: str, line: CityscapesSplitLine) -> Path:
    return Path(root) / "camera" / split / line.city / f"{_name(line)}_camera.json"


def disparity_path(root: str | os.PathLike[str], split: str, line: CityscapesSplitLine) -> Path:
    return Path(root) / "disparity" / split / line.city / f"{_name(line)}_disparity.png"


def read_camera(path: str | os.PathLike[str]) -> CityscapesCamera:
    """Read a Cityscapes ``_camera.json``."""
    path = Path(path)
    if not path.is_file():
        raise CityscapesError(f"{path}: camera file not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        intr, extr = data["intrinsic"], data["extrinsic"]
        return CityscapesCamera(
            fx=float(intr["fx"]), fy=float(intr["fy"]), u0=float(intr["u0"]), v0=float(intr["v0"]),
            baseline=float(extr["baseline"]), extrinsic={k: float(v) for k, v in extr.items()},
        )  # fmt: skip
    except json.JSONDecodeError as exc:
        raise CityscapesError(f"{path}: not valid JSON ({exc})") from None
    except KeyError as exc:
        raise CityscapesError(
            f"{path}: camera file lacks key {exc} (expected intrinsic.fx/fy/u0/v0 and extrinsic.baseline)"
        ) from None
    except (TypeError, ValueError) as exc:
        raise CityscapesError(f"{path}: camera values must be numbers ({exc})") from None


def write_camera(path: str | os.PathLike[str], camera: CityscapesCamera) -> None:
    """Write a ``_camera.json`` in the real file's structure, atomically."""
    extrinsic = dict(camera.extrinsic)
    extrinsic["baseline"] = camera.baseline
    write_json(
        path,
        {"extrinsic": extrinsic, "intrinsic": {"fx": camera.fx, "fy": camera.fy, "u0": camera.u0, "v0": camera.v0}},
        indent=4,
    )


def encode_disparity(disparity: np.ndarray) -> np.ndarray:
    """uint16 Cityscapes encoding ``p = round(d · 256) + 1`` for d > 0 (clipped to 65535); 0 = invalid."""
    d = np.asarray(disparity, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    p = np.zeros(d.shape, dtype=np.uint16)
    p[valid] = np.clip(np.round(d[valid] * 256.0) + 1.0, 1, 65535).astype(np.uint16)
    return p


def decode_disparity(p: np.ndarray) -> np.ndarray:
    """float32 disparity ``(p - 1) / 256`` for p > 0, 0 where p == 0 (invalid)."""
    p = np.asarray(p)
    return np.where(p > 0, (p.astype(np.float32) - 1.0) / 256.0, 0.0).astype(np.float32)


def write_disparity(path: str | os.PathLike[str], disparity: np.ndarray) -> None:
    write_image(path, encode_disparity(disparity))


def read_disparity(path: str | os.PathLike[str]) -> np.ndarray:
    """(H, W) float32 disparity in pixels (0 = invalid) of a Cityscapes ``_disparity.png``."""
    if not Path(path).is_file():
        raise CityscapesError(f"{path}: disparity file not found")
    return decode_disparity(read_png_uint16(path))


def disparity_to_depth(disparity: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """Depth ``baseline · fx / d`` where d > 0, else 0 (no GT). (H, W) float32."""
    d = np.asarray(disparity, dtype=np.float64)
    with np.errstate(divide="ignore"):
        depth = np.where(d > 0, baseline * fx / np.where(d > 0, d, 1.0), 0.0)
    return depth.astype(np.float32)


def read_gt_depth(root: str | os.PathLike[str], split: str, line: CityscapesSplitLine) -> np.ndarray:
    """Full-size (H, W) float32 GT depth of one frame from its disparity and camera files."""
    disparity = read_disparity(disparity_path(root, split, line))
    cam = read_camera(camera_path(root, split, line))
    return disparity_to_depth(disparity, cam.fx, cam.baseline)


def list_sequences(root: str | os.PathLike[str], split: str) -> dict[tuple[str, int], list[int]]:
    """(city, seq) -> sorted frame numbers found under ``leftImg8bit_sequence/<split>``."""
    base = Path(root) / "leftImg8bit_sequence" / split
    if not base.is_dir():
        raise FileNotFoundError(f"{base}: Cityscapes sequence folder not found")
    seqs: dict[tuple[str, int], list[int]] = {}
    for path in base.glob("*/*_leftImg8bit.png"):
        m = _IMAGE_NAME.match(path.name)
        if m is None or m["city"] != path.parent.name:
            continue
        seqs.setdefault((m["city"], int(m["seq"])), []).append(int(m["frame"]))
    return {k: sorted(v) for k, v in sorted(seqs.items())}


class CityscapesDataset(MonoSequenceDataset):
    """Cityscapes sequence items (the real dataset or the synthetic world alike).

    Args:
        root: Cityscapes root (holding ``leftImg8bit_sequence``, ``camera``, ``disparity``).
        split: ``train``, ``val`` or ``test`` (the folder name).
        height, width, frame_ids, num_scales, is_train: see :class:`MonoSequenceDataset`.
        split_lines: items to use (e.g. ManyDepth's ``test_files.txt``, parsed or its path); None: every
            frame of the split whose every frame id exists.
        frame_stride: file frames per frame-id step (2: frame id -1 is frame number - 2).
        crop_fraction: keep the top ``crop_fraction`` of every image (0.75) before resizing.
        load_gt: add ``"depth_gt"`` (1, crop_h, W) float32 from the disparity file (0 = no GT); None:
            when ``split_lines`` are given (evaluation lines name annotated frames), not otherwise.
        load_truth: add the synthetic sidecar truth when present (cropped like the image).
        augment, seed, missing_neighbour: see :class:`MonoSequenceDataset`.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str,
        height: int,
        width: int,
        frame_ids: Sequence[Hashable] = (0, -1, 1),
        num_scales: int = 4,
        is_train: bool = False,
        *,
        split_lines: Sequence[CityscapesSplitLine] | str | os.PathLike[str] | None = None,
        frame_stride: int = 2,
        crop_fraction: float = 0.75,
        load_gt: bool | None = None,
        load_truth: bool = True,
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
            raise ValueError("CityscapesDataset does not support the stereo frame id 's'")
        if not 0 < crop_fraction <= 1:
            raise ValueError(f"crop_fraction must be in (0, 1], got {crop_fraction}")
        self.root, self.split = Path(root), split
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: Cityscapes root folder not found")
        self.frame_stride, self.crop_fraction = int(frame_stride), float(crop_fraction)
        self.load_gt = load_gt if load_gt is not None else split_lines is not None
        self.load_truth = load_truth
        if split_lines is None:
            self.lines = []
            for (city, seq), frames in list_sequences(self.root, split).items():
                have = set(frames)
                self.lines += [
                    CityscapesSplitLine(city, seq, f)
                    for f in frames
                    if all(f + int(fid) * self.frame_stride in have for fid in self.frame_ids)
                ]
            if not self.lines:
                raise CityscapesError(
                    f"{self.root}: split {split!r} holds no frame with all of frame ids {self.frame_ids}"
                )
        else:
            self.lines = list(
                read_cityscapes_split(split_lines) if isinstance(split_lines, (str, os.PathLike)) else split_lines
            )
            missing = [p for p in (image_path(self.root, split, ln) for ln in self.lines) if not p.is_file()]
            if missing:
                raise FileNotFoundError(
                    f"{missing[0]}: image named by the split not found ({len(missing)} of {len(self.lines)} lines)"
                )
        self._cameras: dict[tuple[str, int], CityscapesCamera] = {}

    def __len__(self) -> int:
        return len(self.lines)

    def _line(self, index: int, fid: Hashable = 0) -> CityscapesSplitLine:
        ln = self.lines[index]
        return CityscapesSplitLine(ln.city, ln.seq, ln.frame + int(fid) * self.frame_stride)  # type: ignore[call-overload]

    def camera(self, line: CityscapesSplitLine) -> CityscapesCamera:
        """The frame's camera file, else any camera file of its snippet (real data: the annotated frame)."""
        key = (line.city, line.seq)
        if key not in self._cameras:
            own = camera_path(self.root, self.split, line)
            if own.is_file():
                path = own
            else:
                found = sorted(own.parent.glob(f"{line.city}_{line.seq:06d}_*_camera.json"))
                if not found:
                    raise CityscapesError(
                        f"{own}: camera file not found (nor any of its snippet {line.city}_{line.seq:06d})"
                    )
                path = found[0]
            self._cameras[key] = read_camera(path)
        return self._cameras[key]

    def read_frame(self, path: Path) -> np.ndarray:
        img = read_rgb(path)
        return img[: int(img.shape[0] * self.crop_fraction)]

    def frame_path(self, index: int, fid: Hashable) -> Path:
        return image_path(self.root, self.split, self._line(index, fid))

    def intrinsics(self, index: int, image_size: tuple[int, int]) -> np.ndarray:
        # image_size is the cropped frame: K normalised by the raw width and the cropped height.
        h, w = image_size
        return normalise_intrinsics(self.camera(self._line(index)).K, w, h)

    def item_name(self, index: int) -> str:
        return self._line(index).name

    def extras(self, index: int, augmentation: ItemAugmentation) -> dict[Any, Any]:
        ln = self._line(index)
        out: dict[Any, Any] = {"name": ln.name}
        if self.load_gt:
            depth = read_gt_depth(self.root, self.split, ln)
            depth = depth[: int(depth.shape[0] * self.crop_fraction)]
            out["depth_gt"] = torch.from_numpy(flip_map(depth, augmentation.flip)[None].copy())
        if self.load_truth:
            keys = load_truth_keys(cityscapes_truth_path(self.root, self.split, ln), augmentation.flip, None)
            for k, v in keys.items():
                out[k] = v[:, : int(v.shape[1] * self.crop_fraction)].contiguous()
        return out


def export_cityscapes_gt(
    root: str | os.PathLike[str],
    split: str,
    split_lines: Sequence[CityscapesSplitLine],
    out_path: str | os.PathLike[str],
) -> None:
    """Export the full-size GT depth of every line (as ManyDepth's ``gt_depths/*_depth.npy``) into one artifact.

    Maps are *not* cropped: the evaluator crops the top 3/4 and then ``[256:, 192:1856]`` (in 2048x1024
    units), as ManyDepth's ``evaluate_depth``. Names are ``<city>_<seq>_<frame>``.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: Cityscapes root folder not found")
    save_depth_gt(out_path, [read_gt_depth(root, split, ln) for ln in split_lines], [ln.name for ln in split_lines])
