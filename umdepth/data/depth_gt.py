"""Storage of ground-truth depth maps for evaluation (one artifact per split).

KITTI GT maps are sparse (about 5% of the pixels of a 375x1242 image carry a LiDAR return) and
differ in size per date, so a dense ``(N, H, W)`` array does not fit them. The artifact is one
``.npz`` holding every map in sparse form, pickle-free:

- ``names``  (N,) str: the split line of each map (``<folder> <frame> <side>``), in split order;
- ``shapes`` (N, 2) int64: (height, width) of each map;
- ``offsets`` (N + 1,) int64: map i owns ``index[offsets[i]:offsets[i+1]]``;
- ``index``  (M,) int64: flat pixel index (row * width + col) of each valid pixel;
- ``depth``  (M,) float32: depth in metres at that pixel (> 0).

Pixels not listed have no ground truth (depth 0 once densified), as in monodepth2's maps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from umdepth.atomic import save_npz

__all__ = ["DepthGT", "save_depth_gt", "load_depth_gt", "DepthGTError"]

_KEYS = ("names", "shapes", "offsets", "index", "depth")


class DepthGTError(ValueError):
    """A GT artifact is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class DepthGT:
    """All GT maps of one split, stored sparsely; index it to get a dense (H, W) float32 map."""

    names: tuple[str, ...]
    shapes: np.ndarray
    offsets: np.ndarray
    index: np.ndarray
    depth: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> np.ndarray:
        h, w = (int(v) for v in self.shapes[i])
        lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
        dense = np.zeros(h * w, dtype=np.float32)
        dense[self.index[lo:hi]] = self.depth[lo:hi]
        return dense.reshape(h, w)

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[i] for i in range(len(self)))

    def sparse(self, i: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        """(flat index, depth, (H, W)) of map ``i`` without densifying."""
        lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
        h, w = (int(v) for v in self.shapes[i])
        return self.index[lo:hi], self.depth[lo:hi], (h, w)


def save_depth_gt(path: str | os.PathLike[str], maps: Sequence[np.ndarray], names: Sequence[str]) -> None:
    """Write dense GT maps (0 = no ground truth) to ``path`` atomically in the sparse format."""
    if len(maps) != len(names):
        raise DepthGTError(f"{path}: {len(maps)} maps but {len(names)} names")
    shapes, offsets, indices, depths = [], [0], [], []
    for name, m in zip(names, maps):
        m = np.asarray(m)
        if m.ndim != 2:
            raise DepthGTError(f"{path}: GT map for {name!r} must be 2-D (H, W), got shape {m.shape}")
        flat = m.reshape(-1)
        idx = np.flatnonzero(flat > 0)
        shapes.append(m.shape)
        indices.append(idx.astype(np.int64))
        depths.append(flat[idx].astype(np.float32))
        offsets.append(offsets[-1] + idx.size)
    save_npz(
        path,
        names=np.asarray(list(names), dtype=str),
        shapes=np.asarray(shapes, dtype=np.int64).reshape(-1, 2),
        offsets=np.asarray(offsets, dtype=np.int64),
        index=np.concatenate(indices) if indices else np.zeros(0, np.int64),
        depth=np.concatenate(depths) if depths else np.zeros(0, np.float32),
    )


def load_depth_gt(path: str | os.PathLike[str]) -> DepthGT:
    """Read a GT artifact written by :func:`save_depth_gt`, checking its internal consistency."""
    path = Path(path)
    if not path.is_file():
        raise DepthGTError(f"{path}: GT artifact not found (run the prepare stage first)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _KEYS if k not in z.files]
            if missing:
                raise DepthGTError(f"{path}: not a umdepth GT artifact, missing arrays {missing}")
            arrays = {k: z[k] for k in _KEYS}
    except DepthGTError:
        raise
    except Exception as exc:  # zipfile/bad header errors come in many types
        raise DepthGTError(f"{path}: cannot read GT artifact ({exc})") from exc
    n = len(arrays["names"])
    if arrays["shapes"].shape != (n, 2) or arrays["offsets"].shape != (n + 1,):
        raise DepthGTError(
            f"{path}: inconsistent GT artifact (names {n}, shapes {arrays['shapes'].shape}, "
            f"offsets {arrays['offsets'].shape})"
        )
    if int(arrays["offsets"][-1]) != arrays["index"].size or arrays["index"].size != arrays["depth"].size:
        raise DepthGTError(
            f"{path}: inconsistent GT artifact (offsets end {int(arrays['offsets'][-1])}, "
            f"index {arrays['index'].size}, depth {arrays['depth'].size})"
        )
    return DepthGT(
        names=tuple(str(s) for s in arrays["names"]),
        shapes=arrays["shapes"],
        offsets=arrays["offsets"],
        index=arrays["index"],
        depth=arrays["depth"],
    )
