r"""The on-disk optical-flow cache of the training pairs (eq. (10), computed once by the frozen teacher).

The flow teacher :math:`\theta_{flow}` never trains, so ``F_{t -> s} = theta_flow(I_t, I_s)`` of every
training pair is computed once (:func:`compute_flow_cache`, the ``prepare_flow`` stage) and read back
by the student's items (:class:`FlowCache`, used by
:class:`umdepth.training.student_step.StudentItems`) instead of running the flow network at each step.

Layout of a cache folder::

    <dir>/flow_cache.json                  manifest (below); "complete": true once every pair is written
    <dir>/<item name>.f<source id>.npy     (H, W, 2) flow t -> source, float16 or float32, one per pair

- **Pairs**: item ``i`` of the dataset (its target frame 0) and each source frame id (default ``-1``,
  the direction of the rigid flow of eq. (11): the motion mask of eq. (12) compares the two).
- **File names** come from the item's ``"name"`` (the split line / ``"<seq> <frame>"`` / Cityscapes
  name), with every character outside ``[A-Za-z0-9._-]`` replaced by ``_``; two names that would map
  to one file are an error. Names, not indices, key the cache, so a reordered split still finds its
  flow.
- **Direction and units** as :mod:`umdepth.models.flow.base`: ``I_t(p) ~ I_s(p + F(p))``, channel 0 = dx
  (columns), 1 = dy (rows), in pixels of the ``height x width`` training image (scale 0), computed on
  the **un-augmented** frames; a horizontally flipped training item mirrors its flow
  (:func:`flip_flow`).
- ``resolution: "train"`` (default) runs the provider on the frames resized to ``height x width`` (the
  images the loss compares); ``"native"`` runs it on the frames as read (e.g. full KITTI size, or the
  Cityscapes top-3/4 crop) and resizes the flow (bilinear, vectors scaled by the size ratios).
- Pairs whose source frame is missing (the loader substituted a blank or a copy) get no file; the
  manifest lists them under ``"invalid"`` and :meth:`FlowCache.load` returns ``None`` for them.
- Every file and the manifest are written atomically (:mod:`umdepth.atomic`). A killed computation
  resumes: existing pair files are kept (each is complete), a manifest of *other* settings is refused.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from torch.utils.data import DataLoader, Dataset

from umdepth.atomic import atomic_open, write_json
from umdepth.config.training import FlowCacheConfig
from umdepth.data.augment import NO_AUGMENTATION
from umdepth.data.images import resize_image

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST",
    "FlowCacheError",
    "FlowCacheConfig",
    "FlowCacheSummary",
    "FlowCache",
    "flow_file_name",
    "item_name",
    "flip_flow",
    "resize_flow",
    "compute_flow_cache",
]

FORMAT_VERSION = 1
MANIFEST = "flow_cache.json"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


class FlowCacheError(RuntimeError):
    """A flow cache is missing, incomplete, of other settings, or lacks a pair; the message names it."""


@dataclass(frozen=True)
class FlowCacheSummary:
    """What :func:`compute_flow_cache` did."""

    directory: Path
    pairs: int  # valid pairs in the cache
    computed: int  # provider calls of this run (0 when everything was cached)
    invalid: int  # pairs without a source frame (no file)


def flow_file_name(name: str, source_id: int) -> str:
    """The cache file of item ``name`` and source frame ``source_id``: ``<safe name>.f<id>.npy``."""
    if not isinstance(name, str) or not name:
        raise FlowCacheError(f"flow cache: expected a non-empty item name, got {name!r}")
    return f"{_UNSAFE.sub('_', name)}.f{int(source_id)}.npy"


def item_name(dataset: Any, index: int) -> str:
    """The ``"name"`` a dataset item carries, without loading its images.

    The sequence loaders (KITTI raw, KITTI Odometry, Cityscapes) put it in ``extras``; a dataset may
    instead define ``item_name(index)``.
    """
    own = getattr(dataset, "item_name", None)
    if callable(own):
        return str(own(index))
    extras = getattr(dataset, "extras", None)
    if not callable(extras):
        raise FlowCacheError(
            f"flow cache: {type(dataset).__name__} has neither item_name(index) nor extras(index, augmentation) "
            "giving a 'name'"
        )
    out = extras(index, NO_AUGMENTATION)
    if "name" not in out:
        raise FlowCacheError(f"flow cache: {type(dataset).__name__}.extras gives no 'name' for item {index}")
    return str(out["name"])


def flip_flow(flow: np.ndarray) -> np.ndarray:
    """The flow of the horizontally mirrored pair: ``F'(x, y) = (-u(W-1-x, y), v(W-1-x, y))``.

    Args:
        flow: (H, W, 2) flow (dx, dy).

    Returns:
        (H, W, 2) contiguous copy.
    """
    out = np.ascontiguousarray(flow[:, ::-1])
    out[..., 0] *= -1.0
    return out


def resize_flow(flow: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize an (h, w, 2) flow to (height, width): bilinear values, dx scaled by width / w, dy by height / h."""
    h, w = flow.shape[:2]
    if (h, w) == (height, width):
        return np.ascontiguousarray(flow, dtype=np.float32)
    out = cv2.resize(np.ascontiguousarray(flow, dtype=np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
    out[..., 0] *= width / w
    out[..., 1] *= height / h
    return out


def _settings(provider_name: str, height: int, width: int, cfg: FlowCacheConfig) -> dict[str, Any]:
    return {
        "format_version": FORMAT_VERSION,
        "provider": provider_name,
        "height": int(height),
        "width": int(width),
        "dtype": cfg.dtype,
        "resolution": cfg.resolution,
        "source_ids": [int(f) for f in cfg.source_ids],
    }


def _read_manifest(directory: Path) -> dict[str, Any] | None:
    path = directory / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise FlowCacheError(f"{path}: unreadable flow-cache manifest ({exc})") from None
    if not isinstance(data, dict) or data.get("format_version") != FORMAT_VERSION:
        raise FlowCacheError(f"{path}: not a flow-cache manifest of format version {FORMAT_VERSION}")
    return data


class _Pairs(Dataset):
    """Frames of the pairs still to compute: ``(position, {source id: (img_t, img_src) or None})``."""

    def __init__(
        self, dataset: Any, todo: Sequence[tuple[int, tuple[int, ...]]], height: int, width: int, resolution: str
    ) -> None:
        self.dataset, self.todo, self.height, self.width, self.resolution = (
            dataset,
            list(todo),
            height,
            width,
            resolution,
        )

    def __len__(self) -> int:
        return len(self.todo)

    def _prepare(self, img: np.ndarray) -> np.ndarray:
        # The same resize the item's ("color", f, 0) gets (build_item), so the flow matches the loss images.
        return np.ascontiguousarray(resize_image(img, self.height, self.width)) if self.resolution == "train" else img

    def __getitem__(self, position: int) -> tuple[int, dict[int, tuple[np.ndarray, np.ndarray] | None]]:
        index, fids = self.todo[position]
        frames, found = self.dataset.load_frames(index)
        target = self._prepare(frames[0])
        return position, {f: (target, self._prepare(frames[f])) if found[f] else None for f in fids}


def _identity(x: Any) -> Any:
    return x


def compute_flow_cache(
    dataset: Any,
    provider: Callable[..., np.ndarray],
    out_dir: str | os.PathLike[str],
    workers: int | None = None,
    *,
    config: FlowCacheConfig | None = None,
    frames_of: Callable[[int, int], tuple[int, int]] | None = None,
    progress: bool = True,
) -> FlowCacheSummary:
    """Compute (once) the flow of every training pair of ``dataset`` into ``out_dir``.

    Args:
        dataset: a :class:`umdepth.data.kitti_raw.MonoSequenceDataset` (KITTI raw, KITTI Odometry,
            Cityscapes) whose ``frame_ids`` include ``config.source_ids``; its ``height``/``width``
            are the training size. Augmentation plays no part (raw frames are read).
        provider: the frozen flow teacher, a :class:`umdepth.models.flow.FlowProvider`
            (``provider(img_t, img_src, frames=...) -> (H, W, 2)``).
        out_dir: the cache folder (created).
        workers: DataLoader processes reading the frames (default ``config.workers``).
        config: dtype, resolution, source ids.
        frames_of: optional ``(index, source_id) -> (t, s)`` frame numbers handed to the provider as
            ``frames=`` (the oracle provider reads its stored truth by them).
        progress: show a tqdm bar.

    Returns:
        :class:`FlowCacheSummary` (``computed`` = provider calls made by this call).

    Raises:
        FlowCacheError: the folder holds a cache of other settings, two item names map to one file,
            or the dataset's frame ids lack a source id.
    """
    from tqdm import tqdm

    cfg = config or FlowCacheConfig()
    cfg.validate()
    workers = cfg.workers if workers is None else int(workers)
    out = Path(out_dir)
    height, width = int(dataset.height), int(dataset.width)
    missing_ids = [f for f in cfg.source_ids if f not in tuple(dataset.frame_ids)]
    if missing_ids:
        raise FlowCacheError(
            f"flow cache: the dataset's frame_ids {tuple(dataset.frame_ids)} lack the source id(s) {missing_ids}"
        )
    settings = _settings(str(getattr(provider, "name", type(provider).__name__)), height, width, cfg)
    old = _read_manifest(out)
    if old is not None and {k: old.get(k) for k in settings} != settings:
        diff = {k: (old.get(k), v) for k, v in settings.items() if old.get(k) != v}
        raise FlowCacheError(
            f"{out / MANIFEST}: the folder holds a flow cache of other settings (was, now): {diff}; "
            "remove the folder to recompute"
        )

    names = [item_name(dataset, i) for i in range(len(dataset))]
    owner: dict[str, str] = {}
    for n in names:
        file = flow_file_name(n, cfg.source_ids[0])
        if owner.setdefault(file, n) != n:
            raise FlowCacheError(f"flow cache: item names {owner[file]!r} and {n!r} map to the same file {file}")
    invalid = {(str(a), int(b)) for a, b in (old or {}).get("invalid", [])}
    write_json(out / MANIFEST, {**settings, "complete": False, "items": len(names), "invalid": sorted(invalid)})

    todo: list[tuple[int, tuple[int, ...]]] = []
    seen: set[str] = set()
    for i, n in enumerate(names):
        if n in seen:  # the same target frame listed twice: one file serves both items
            continue
        seen.add(n)
        fids = tuple(f for f in cfg.source_ids if (n, f) not in invalid and not (out / flow_file_name(n, f)).is_file())
        if fids:
            todo.append((i, fids))

    dtype = np.float16 if cfg.dtype == "float16" else np.float32
    loader = DataLoader(
        _Pairs(dataset, todo, height, width, cfg.resolution),
        batch_size=None,
        shuffle=False,
        num_workers=workers,
        collate_fn=_identity,
    )
    computed = 0
    for position, pairs in tqdm(loader, total=len(todo), desc="flow cache", unit="item", disable=not progress):
        index = todo[position][0]
        for fid, pair in pairs.items():
            if pair is None:
                invalid.add((names[index], fid))
                continue
            kwargs = {"frames": frames_of(index, fid)} if frames_of is not None else {}
            flow = np.asarray(provider(pair[0], pair[1], **kwargs), dtype=np.float32)
            computed += 1
            if not np.isfinite(flow).all():
                raise FlowCacheError(
                    f"flow cache: the provider returned non-finite flow for item {names[index]!r}, source {fid}"
                )
            flow = resize_flow(flow, height, width)
            with atomic_open(out / flow_file_name(names[index], fid), "wb") as fh:
                np.save(fh, flow.astype(dtype), allow_pickle=False)

    valid = len(seen) * len(cfg.source_ids) - len(invalid)
    write_json(
        out / MANIFEST,
        {
            **settings,
            "complete": True,
            "items": len(names),
            "pairs": valid,
            "invalid": sorted([list(p) for p in invalid]),
        },
    )
    return FlowCacheSummary(out, valid, computed, len(invalid))


class FlowCache:
    """Reader of a complete flow cache.

    Args:
        directory: the folder :func:`compute_flow_cache` wrote.
        height, width: when given, the training size the cache must have been computed for.

    Raises:
        FlowCacheError: no manifest, an incomplete cache, or another size.
    """

    def __init__(
        self, directory: str | os.PathLike[str], *, height: int | None = None, width: int | None = None
    ) -> None:
        self.directory = Path(directory)
        manifest = _read_manifest(self.directory)
        if manifest is None:
            raise FlowCacheError(
                f"{self.directory / MANIFEST}: no flow cache here "
                "(run compute_flow_cache, the prepare_flow stage, first)"
            )
        if not manifest.get("complete"):
            raise FlowCacheError(
                f"{self.directory / MANIFEST}: the flow cache is incomplete (its computation was interrupted); "
                "run compute_flow_cache again to finish it"
            )
        self.manifest = manifest
        self.height, self.width = int(manifest["height"]), int(manifest["width"])
        if (height is not None and height != self.height) or (width is not None and width != self.width):
            raise FlowCacheError(
                f"{self.directory}: flow cached at {self.height}x{self.width}, the training images are {height}x{width}"
            )
        self.source_ids = tuple(int(f) for f in manifest["source_ids"])
        self.invalid = {(str(a), int(b)) for a, b in manifest.get("invalid", [])}
        self.reads = 0  # files read so far (tests and logs)

    def load(self, name: str, source_id: Hashable) -> np.ndarray | None:
        """(H, W, 2) float32 flow of item ``name`` to its frame ``source_id``; None when that frame was missing.

        Raises:
            FlowCacheError: the pair is not in the cache or its file is damaged.
        """
        fid = int(source_id)  # type: ignore[call-overload]
        if fid not in self.source_ids:
            raise FlowCacheError(f"{self.directory}: the cache holds source ids {list(self.source_ids)}, not {fid}")
        if (name, fid) in self.invalid:
            return None
        path = self.directory / flow_file_name(name, fid)
        try:
            flow = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise FlowCacheError(
                f"{path}: no cached flow for item {name!r}, source {fid} (was the cache computed for this split?)"
            ) from None
        except Exception as exc:
            raise FlowCacheError(f"{path}: unreadable cached flow ({type(exc).__name__}: {exc})") from exc
        if flow.shape != (self.height, self.width, 2):
            raise FlowCacheError(
                f"{path}: expected cached flow of shape ({self.height}, {self.width}, 2), got {flow.shape}"
            )
        self.reads += 1
        return flow.astype(np.float32)
