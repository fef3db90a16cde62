"""The training data stream: which item comes at which step, with which random augmentation.

Both are pure functions of ``(seed, epoch, position)``, never of a generator's history, so a run
resumed at step ``s`` sees exactly the items and augmentations the uninterrupted run saw, for any
number of DataLoader workers:

- :class:`TrainSampler` yields ``(epoch, index)`` pairs. Epoch ``e`` is a permutation of the
  training set drawn from ``derive_seed(seed, "order", e, r)`` (``r`` counts the permutations
  concatenated when an epoch is longer than the set); resuming skips to the sample position
  ``s * batch_size`` without loading any item. Under torchrun each process takes its own slice of
  every global step of that one stream (``num_replicas``, ``rank``): the processes see disjoint
  items, their union at step ``s`` is the batch a single process with the global batch size sees,
  and resuming keeps the order;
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
    """Yields ``(epoch, index)`` for the global sample positions ``start .. stop - 1`` (this replica's share).

    With ``num_replicas > 1`` the global stream is cut into chunks of ``num_replicas * block``
    consecutive positions (one global step when ``block`` is the per-process batch size) and
    replica ``rank`` takes positions ``rank * block .. (rank + 1) * block - 1`` of each chunk.

    Args:
        num_items: size of the training set.
        samples_per_epoch: ``steps_per_epoch * batch_size * num_replicas`` (global).
        seed: the run's seed.
        start: first global sample position (``resume_step * global batch``).
        stop: one past the last position (``total_steps * global batch``).
        rank: this replica (process), ``0 .. num_replicas - 1``.
        num_replicas: processes sharing the stream.
        block: consecutive positions a replica takes per chunk (its batch size).

    Raises:
        ValueError: bad sizes, or (with several replicas) ``start``/``stop`` not on a chunk
            boundary (every replica must get the same number of items, else they would take
            different numbers of steps).
    """

    def __init__(
        self,
        num_items: int,
        samples_per_epoch: int,
        seed: int,
        start: int,
        stop: int,
        *,
        rank: int = 0,
        num_replicas: int = 1,
        block: int = 1,
    ):
        if num_items < 1:
            raise ValueError(f"num_items: expected a non-empty training set, got {num_items} items")
        if samples_per_epoch < 1 or not 0 <= start <= stop:
            raise ValueError(
                f"expected samples_per_epoch >= 1 and 0 <= start <= stop, got {samples_per_epoch}, {start}, {stop}"
            )
        if num_replicas < 1 or block < 1 or not 0 <= rank < num_replicas:
            raise ValueError(
                "expected num_replicas >= 1, block >= 1 and 0 <= rank < num_replicas, "
                f"got {num_replicas}, {block}, {rank}"
            )
        chunk = num_replicas * block
        if num_replicas > 1 and (start % chunk or stop % chunk):
            raise ValueError(
                f"start, stop: expected multiples of num_replicas * block = {chunk} (whole global steps), "
                f"got {start}, {stop}"
            )
        self.num_items, self.samples_per_epoch, self.seed = num_items, samples_per_epoch, seed
        self.start, self.stop = start, stop
        self.rank, self.num_replicas, self.block = rank, num_replicas, block

    def __len__(self) -> int:
        return (self.stop - self.start) // self.num_replicas

    def _stream(self) -> Iterator[tuple[int, int]]:
        # The global stream: identical in every replica (a function of seed, epoch, position only).
        pos = self.start
        while pos < self.stop:
            epoch, offset = divmod(pos, self.samples_per_epoch)
            order = epoch_order(self.num_items, self.samples_per_epoch, self.seed, epoch)
            end = min(self.samples_per_epoch, offset + self.stop - pos)
            for index in order[offset:end].tolist():
                yield epoch, index
            pos += end - offset

    def __iter__(self) -> Iterator[tuple[int, int]]:
        if self.num_replicas == 1:
            yield from self._stream()
            return
        chunk, lo, hi = self.num_replicas * self.block, self.rank * self.block, (self.rank + 1) * self.block
        for pos, item in enumerate(self._stream(), start=self.start):
            if lo <= pos % chunk < hi:
                yield item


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
    rank: int = 0,
    world_size: int = 1,
) -> DataLoader:
    """The DataLoader of steps ``start_step .. total_steps - 1`` (one batch per step).

    ``batch_size`` is this process's; ``samples_per_epoch`` is global (``steps_per_epoch *
    batch_size * world_size``); process ``rank`` of ``world_size`` gets its slice of each step.
    The loader's own ``generator`` only seeds the worker processes (torch would otherwise draw
    that seed from the global generator, changing the training step's random draws).
    """
    step_items = batch_size * world_size
    sampler = TrainSampler(
        len(dataset),
        samples_per_epoch,
        seed,
        start_step * step_items,
        total_steps * step_items,  # type: ignore[arg-type]
        rank=rank,
        num_replicas=world_size,
        block=batch_size,
    )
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
