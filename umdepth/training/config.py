"""The knobs of one training run (:class:`TrainConfig`), shared by every training stage.

The defaults are the embedded CPU profile (a short run on 2 cores); the paper profile sets the
ManyDepth/UM-Depth recipe: Adam 1e-4, batch 12, 20 epochs (5 on Cityscapes), lr x0.1 for the last
5 of 20 epochs and the teacher + pose frozen from epoch 15 of 20. Both events are given as
*fractions of the run* (0.75) so that the same recipe scales to a 300-step smoke run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from umdepth.schema import ConfigError, spec

__all__ = ["TrainConfig"]


@dataclass(frozen=True)
class TrainConfig:
    """One training run: length, optimiser, schedule, checkpoints, determinism, logging.

    Length: ``total_steps = epochs * steps_per_epoch``, capped by ``max_steps``; with
    ``steps_per_epoch: null`` an epoch is one pass over the training set (``len // batch_size``,
    the last partial batch dropped, as monodepth2 does).

    Under ``torchrun`` (:mod:`umdepth.training.distributed`) ``batch_size`` is per process: a step
    consumes ``batch_size x WORLD_SIZE`` items (the global batch) and an epoch is
    ``len // (batch_size x WORLD_SIZE)`` steps; the lr is not rescaled.
    """

    epochs: int = spec(2, min=1, max=10_000, doc="passes over the schedule (paper: 20 KITTI, 5 Cityscapes)")
    steps_per_epoch: int | None = spec(None, min=1, doc="optimiser steps per epoch; null = len(train set) // global batch (batch_size x processes)")
    max_steps: int | None = spec(None, min=1, doc="cap on the total steps (smoke runs); the schedule fractions scale with the capped length")
    batch_size: int = spec(4, min=1, max=4096, doc="images per step PER PROCESS (paper: 12); under torchrun the global batch is batch_size x WORLD_SIZE")
    lr: float = spec(1e-4, min=0.0, min_exclusive=True, max=1.0, doc="Adam learning rate (paper: 1e-4)")
    teacher_lr: float | None = spec(
        None, min=0.0, min_exclusive=True, max=1.0,
        doc="Adam lr of the freeze_groups (teacher + pose) while they train; null = lr (ManyDepth: one lr for all)",
    )
    betas: tuple[float, float] = spec((0.9, 0.999), min=0.0, max=1.0, doc="Adam betas")
    weight_decay: float = spec(0.0, min=0.0, max=1.0, doc="Adam L2 weight decay (ManyDepth: 0)")
    adam_impl: Literal["fused", "for_loop"] = spec(
        "fused", doc="Adam's implementation: fused (one kernel per parameter; 3x faster on CPU) or for_loop (torch's per-tensor loop, as earlier runs; rounding differs by ~1 ulp)",
    )
    lr_decay_factor: float = spec(0.1, min=0.0, min_exclusive=True, max=1.0, doc="lr multiplier for the final part of the run (paper: 0.1)")
    lr_decay_at: float = spec(0.75, min=0.0, max=1.0, doc="fraction of the run after which lr is multiplied by lr_decay_factor (paper: last 5 of 20 epochs = 0.75; 1 = never)")
    freeze_at: float | None = spec(0.75, min=0.0, max=1.0, doc="fraction of the run from which the freeze_groups (teacher + pose) stop training (ManyDepth: epoch 15 of 20); null = never")
    freeze_groups: tuple[str, ...] = spec(("teacher", "pose"), doc="parameter groups frozen at freeze_at")
    checkpoint_every: int = spec(100, min=1, doc="steps between checkpoints (one is always written at the end)")
    keep_last: int = spec(3, min=1, max=1000, doc="checkpoints kept; older ones are deleted after a newer one is complete")
    seed: int = spec(0, min=0, max=2**62, doc="seed of weights init, data order, augmentation and every other random draw")
    threads: int = spec(2, min=1, max=512, doc="torch intra-op threads; a run is bit-identical on CPU for the same seed and threads")
    deterministic: bool = spec(True, doc="torch.use_deterministic_algorithms (strict on CPU, warn-only on CUDA) and cuDNN determinism")
    device: Literal["auto", "cpu", "cuda"] = spec("auto", doc="auto = cuda when available")
    precision: Literal["fp32", "bf16"] = spec("fp32", doc="bf16 = autocast of the forward pass and loss (weights and optimiser stay fp32)")
    channels_last: bool = spec(False, doc="channels-last memory format for the model and the 4-D inputs")
    retain_freed_memory: bool = spec(True, doc="keep freed CPU memory for reuse (glibc: no mmap per large tensor; the 192x640 student step 1.07-1.36x faster on CPU, no change at the embedded size; results unchanged)")
    num_workers: int = spec(0, min=0, max=128, doc="DataLoader worker processes (results do not depend on it)")
    grad_clip: float | None = spec(None, min=0.0, min_exclusive=True, doc="max global gradient norm; null = no clipping")
    log_every: int = spec(10, min=1, doc="steps between metric logs (loss/<term>, lr, images_per_s)")
    val_every: int | None = spec(None, min=1, doc="steps between validations; null = only at the end")
    progress: bool = spec(True, doc="tqdm bar on a terminal (never under CI); false: plain lines there too")
    progress_every_s: float | None = spec(10.0, min=0.0, min_exclusive=True, doc="longest silence between plain progress lines (no bar: a pipe, CI, DVC's log, progress false), seconds; the last step always gets one; null = no lines")
    sync_batchnorm: bool = spec(False, doc="under torchrun with >1 process: BatchNorm statistics over the global batch (SyncBatchNorm, CUDA only); false = per process, as monodepth2/ManyDepth")
    find_unused_parameters: bool = spec(False, doc="under torchrun: let DDP skip trainable parameters unused in a step (needed e.g. with student_step.teacher_loss: false); the teacher freeze needs no such switch")
    dist_timeout_s: float = spec(1800.0, min=10.0, max=86_400.0, doc="under torchrun: how long a process waits for the others (process 0 validates and writes checkpoints meanwhile)")

    def validate(self) -> None:
        """Cross-field checks (called by :func:`umdepth.schema.from_dict` and by the loop)."""
        if self.freeze_at is not None and not self.freeze_groups:
            raise ConfigError("freeze_groups: expected at least one group name when freeze_at is set, got []")
        if len(set(self.freeze_groups)) != len(self.freeze_groups):
            raise ConfigError(f"freeze_groups: expected distinct names, got {list(self.freeze_groups)}")
        if any(not g for g in self.freeze_groups):
            raise ConfigError(f"freeze_groups: expected non-empty names, got {list(self.freeze_groups)}")
