"""The training data stream: which item comes at which step, with which random augmentation.

Both are pure functions of ``(seed, epoch, position)``, never of a generator's history, so a run
resumed at step ``s`` sees exactly the items and augmentations the uninterrupted run saw, for any
number of DataLoader workers:

- :class:`TrainSampler` yields ``(epoch, index)`` pairs. Epoch ``e`` is a permutation of the
  training set drawn from ``derive_seed(seed, "order", e, r)`` (``r`` counts the permutations
  concatenated when an epoch is longer than the set); resuming skips to the sample position
  ``s * batch_size`` without loading any item;
- :class:`SeededItems` wraps the dataset: before ``dataset[index]`` it seeds python ``random``,
  numpy and the torch CPU generator from ``derive_seed(seed, "item", epoch, index)``, so a dataset
  that draws its augmentation from the global generators (monodepth2 style) becomes reproducible
  per item. In the main process (``num_workers = 0``) the global states are restored afterwards,
  so loading data never changes the training step's random draws. A dataset with its own seeded
  stream (``set_epoch(epoch)``, e.g. :class:`umdepth.data.kitti_raw.MonoSequenceDataset` built
  with ``seed=``) gets ``set_epoch`` called before each item, so its stream advances per epoch.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, get_worker_info

from umdepth.training.determinism import derive_seed, rng_fork, worker_init_fn

__all__ = ["TrainSampler", "SeededItems", "make_train_loader", "epoch_order"]


def epoch_order(num_items: int, samples_per_epoch: int, seed: int, epoch: int) -> torch.Tensor:
    """The item indices of epoch ``epoch`` (length ``samples_per_epoch``), int64."""
    chunks, have, r = [], 0, 0
    while have < samples_per_epoch:
        gen = torch.Generator().manual_seed(derive_seed(seed, "order", epoch, r))
        chunks.append(torch.randperm(num_items, generator=gen))
        have += num_items
        r += 1
    return torch.cat(chunks)[:samples_per_epoch]


class TrainSampler(torch.utils.data.Sampler):
    """Yields ``(epoch, index)`` for the global sample positions ``start .. stop - 1``.

    Args:
        num_items: size of the training set.
        samples_per_epoch: ``steps_per_epoch * batch_size``.
        seed: the run's seed.
        start: first global sample position (``resume_step * batch_size``).
        stop: one past the last position (``total_steps * batch_size``).
    """

    def __init__(self, num_items: int, samples_per_epoch: int, seed: int, start: int, stop: int):
        if num_items < 1:
            raise ValueError(f"num_items: expected a non-empty training set, got {num_items} items")
        if samples_per_epoch < 1 or not 0 <= start <= stop:
            raise ValueError(f"expected samples_per_epoch >= 1 and 0 <= start <= stop, got {samples_per_epoch}, {start}, {stop}")
        self.num_items, self.samples_per_epoch, self.seed = num_items, samples_per_epoch, seed
        self.start, self.stop = start, stop

    def __len__(self) -> int:
        return self.stop - self.start

    def __iter__(self) -> Iterator[tuple[int, int]]:
        pos = self.start
        while pos < self.stop:
            epoch, offset = divmod(pos, self.samples_per_epoch)
            order = epoch_order(self.num_items, self.samples_per_epoch, self.seed, epoch)
            end = min(self.samples_per_epoch, offset + self.stop - pos)
            for index in order[offset:end].tolist():
                yield epoch, index
            pos += end - offset


class SeededItems(Dataset):
    """``dataset`` indexed by ``(epoch, index)``, each item drawn with its own derived seed."""

    def __init__(self, dataset: Dataset, seed: int):
        self.dataset, self.seed = dataset, seed

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def _load(self, epoch: int, index: int) -> Any:
        s = derive_seed(self.seed, "item", epoch, index)
        random.seed(s)
        np.random.seed(s % 2**32)
        torch.default_generator.manual_seed(s)  # CPU only: CUDA generators belong to the model
        set_epoch = getattr(self.dataset, "set_epoch", None)
        if callable(set_epoch):  # datasets with their own seeded augmentation stream per epoch
            set_epoch(epoch)
        return self.dataset[index]

    def __getitem__(self, key: tuple[int, int]) -> Any:
        epoch, index = key
        if get_worker_info() is None:
            with rng_fork():
                return self._load(epoch, index)
        return self._load(epoch, index)


def make_train_loader(
    dataset: Dataset,
    *,
    batch_size: int,
    samples_per_epoch: int,
    seed: int,
    start_step: int,
    total_steps: int,
    num_workers: int = 0,
    collate_fn: Callable[[Sequence[Any]], Any] | None = None,
    pin_memory: bool = False,
) -> DataLoader:
    """The DataLoader of steps ``start_step .. total_steps - 1`` (one batch per step).

    The loader's own ``generator`` only seeds the worker processes (torch would otherwise draw
    that seed from the global generator, changing the training step's random draws).
    """
    sampler = TrainSampler(len(dataset), samples_per_epoch, seed, start_step * batch_size, total_steps * batch_size)  # type: ignore[arg-type]
    gen = torch.Generator().manual_seed(derive_seed(seed, "workers", start_step))
    return DataLoader(
        SeededItems(dataset, seed),
        batch_size=batch_size,
        sampler=sampler,
        drop_last=True,
        num_workers=num_workers,
        collate_fn=collate_fn,
        pin_memory=pin_memory,
        worker_init_fn=worker_init_fn if num_workers > 0 else None,
        generator=gen,
        persistent_workers=False,
    )
