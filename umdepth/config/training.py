"""The training sections: one run's schedule, the student step, matching and item augmentation, validation,
flow cache.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from umdepth.config.evaluation import PROTOCOLS
from umdepth.config.schema import ConfigError, spec

__all__ = [
    "TrainConfig",
    "FlowCacheConfig",
    "MatchingAugmentationConfig",
    "StudentStepConfig",
    "ValidationConfig",
    "AugmentConfig",
]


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
    steps_per_epoch: int | None = spec(
        None, min=1, doc="optimiser steps per epoch; null = len(train set) // global batch (batch_size x processes)"
    )
    max_steps: int | None = spec(
        None, min=1, doc="cap on the total steps (smoke runs); the schedule fractions scale with the capped length"
    )
    batch_size: int = spec(
        4,
        min=1,
        max=4096,
        doc="images per step PER PROCESS (paper: 12); under torchrun the global batch is batch_size x WORLD_SIZE",
    )
    lr: float = spec(1e-4, min=0.0, min_exclusive=True, max=1.0, doc="Adam learning rate (paper: 1e-4)")
    teacher_lr: float | None = spec(
        None,
        min=0.0,
        min_exclusive=True,
        max=1.0,
        doc="Adam lr of the freeze_groups (teacher + pose) while they train; null = lr (ManyDepth: one lr for all)",
    )
    betas: tuple[float, float] = spec((0.9, 0.999), min=0.0, max=1.0, doc="Adam betas")
    weight_decay: float = spec(0.0, min=0.0, max=1.0, doc="Adam L2 weight decay (ManyDepth: 0)")
    adam_impl: Literal["fused", "for_loop"] = spec(
        "fused",
        doc="Adam's implementation: fused (one kernel per parameter; 3x faster on CPU) or for_loop (torch's per-tensor "
        "loop, as earlier runs; rounding differs by ~1 ulp)",
    )
    lr_decay_factor: float = spec(
        0.1, min=0.0, min_exclusive=True, max=1.0, doc="lr multiplier for the final part of the run (paper: 0.1)"
    )
    lr_decay_at: float = spec(
        0.75,
        min=0.0,
        max=1.0,
        doc="fraction of the run after which lr is multiplied by lr_decay_factor (paper: last 5 of 20 epochs = 0.75; 1 "
        "= never)",
    )
    freeze_at: float | None = spec(
        0.75,
        min=0.0,
        max=1.0,
        doc="fraction of the run from which the freeze_groups (teacher + pose) stop training (ManyDepth: epoch 15 of "
        "20); null = never",
    )
    freeze_groups: tuple[str, ...] = spec(("teacher", "pose"), doc="parameter groups frozen at freeze_at")
    checkpoint_every: int = spec(100, min=1, doc="steps between checkpoints (one is always written at the end)")
    keep_last: int = spec(
        3, min=1, max=1000, doc="checkpoints kept; older ones are deleted after a newer one is complete"
    )
    seed: int = spec(
        0, min=0, max=2**62, doc="seed of weights init, data order, augmentation and every other random draw"
    )
    threads: int = spec(
        2, min=1, max=512, doc="torch intra-op threads; a run is bit-identical on CPU for the same seed and threads"
    )
    deterministic: bool = spec(
        True, doc="torch.use_deterministic_algorithms (strict on CPU, warn-only on CUDA) and cuDNN determinism"
    )
    device: Literal["auto", "cpu", "cuda"] = spec("auto", doc="auto = cuda when available")
    precision: Literal["fp32", "bf16"] = spec(
        "fp32", doc="bf16 = autocast of the forward pass and loss (weights and optimiser stay fp32)"
    )
    channels_last: bool = spec(False, doc="channels-last memory format for the model and the 4-D inputs")
    retain_freed_memory: bool = spec(
        True,
        doc="keep freed CPU memory for reuse (glibc: no mmap per large tensor; the 192x640 student step 1.07-1.36x "
        "faster on CPU, no change at the embedded size; results unchanged)",
    )
    num_workers: int = spec(0, min=0, max=128, doc="DataLoader worker processes (results do not depend on it)")
    grad_clip: float | None = spec(
        None, min=0.0, min_exclusive=True, doc="max global gradient norm; null = no clipping"
    )
    log_every: int = spec(10, min=1, doc="steps between metric logs (loss/<term>, lr, images_per_s)")
    val_every: int | None = spec(None, min=1, doc="steps between validations; null = only at the end")
    progress: bool = spec(True, doc="tqdm bar on a terminal (never under CI); false: plain lines there too")
    progress_every_s: float | None = spec(
        10.0,
        min=0.0,
        min_exclusive=True,
        doc="longest silence between plain progress lines (no bar: a pipe, CI, DVC's log, progress false), seconds; "
        "the last step always gets one; null = no lines",
    )
    sync_batchnorm: bool = spec(
        False,
        doc="under torchrun with >1 process: BatchNorm statistics over the global batch (SyncBatchNorm, CUDA only); "
        "false = per process, as monodepth2/ManyDepth",
    )
    find_unused_parameters: bool = spec(
        False,
        doc="under torchrun: let DDP skip trainable parameters unused in a step (needed e.g. with "
        "student_step.teacher_loss: false); the teacher freeze needs no such switch",
    )
    dist_timeout_s: float = spec(
        1800.0,
        min=10.0,
        max=86_400.0,
        doc="under torchrun: how long a process waits for the others (process 0 validates and writes checkpoints "
        "meanwhile)",
    )

    def validate(self) -> None:
        """Cross-field checks (called by :func:`umdepth.schema.from_dict` and by the loop)."""
        if self.freeze_at is not None and not self.freeze_groups:
            raise ConfigError("freeze_groups: expected at least one group name when freeze_at is set, got []")
        if len(set(self.freeze_groups)) != len(self.freeze_groups):
            raise ConfigError(f"freeze_groups: expected distinct names, got {list(self.freeze_groups)}")
        if any(not g for g in self.freeze_groups):
            raise ConfigError(f"freeze_groups: expected non-empty names, got {list(self.freeze_groups)}")


@dataclass(frozen=True)
class FlowCacheConfig:
    """How the flow cache of the training pairs is computed (the ``prepare_flow`` stage's section)."""

    source_ids: tuple[int, ...] = spec((-1,), doc="source frame ids per item (eq. (10): t -> t-1)")
    dtype: Literal["float16", "float32"] = spec(
        "float16", doc="stored precision (float16: 0.06 px steps at 100 px, half the disk)"
    )
    resolution: Literal["train", "native"] = spec(
        "native", doc="train: flow of the height x width frames; native: of the frames as read, resized"
    )
    workers: int = spec(
        0,
        min=0,
        max=64,
        doc="DataLoader processes that read and resize the frames (the provider runs in the main process)",
    )

    def validate(self) -> None:
        if not self.source_ids or 0 in self.source_ids or len(set(self.source_ids)) != len(self.source_ids):
            raise ConfigError(f"source_ids: expected distinct non-zero frame offsets, got {list(self.source_ids)}")


@dataclasses.dataclass(frozen=True)
class MatchingAugmentationConfig:
    """ManyDepth's matching augmentation, one draw per item (exclusive events)."""

    static_camera_prob: float = spec(
        0.25, min=0.0, max=1.0, doc="P(lookup := current frame) per item (ManyDepth: 0.25)"
    )
    zero_cost_volume_prob: float = spec(
        0.25, min=0.0, max=1.0, doc="P(zero cost volume) per item (ManyDepth: 0.25, the zeroed pose)"
    )

    def validate(self) -> None:
        if self.static_camera_prob + self.zero_cost_volume_prob > 1.0:
            raise ConfigError(
                "zero_cost_volume_prob: the two exclusive probabilities must sum to <= 1, got "
                f"{self.static_camera_prob} + {self.zero_cost_volume_prob}"
            )


@dataclasses.dataclass(frozen=True)
class StudentStepConfig:
    """The student step's own knobs (the objective's are in :class:`umdepth.losses.ObjectiveConfig`)."""

    source_ids: tuple[int, ...] = spec((-1, 1), doc="source frames of the photometric loss (ManyDepth: -1, +1)")
    lookup_id: int = spec(
        -1, doc="frame id of the cost volume's lookup frame (ManyDepth: -1; Cityscapes: -1 with frame_stride 2)"
    )
    flow_source: int = spec(-1, doc="frame id of the cached flow and rigid flow of eqs. (10)-(12) (paper: t -> t-1)")
    motion_min_threshold: float | None = spec(
        None, min=0.0, doc="absolute floor (pixels) on tau of eq. (12); null = the paper's per-image mean"
    )
    motion_threshold: Literal["paper", "relative"] = spec(
        "relative",
        doc="tau of eq. (12): paper = per-image mean of ||F - F_hat||; "
        "relative (extension) = ||F - F_hat|| / (||F_hat|| + 1) > mean + k std",
    )
    motion_relative_stds: float = spec(
        1.0, min=0.0, max=10.0, doc="k of the relative rule's tau = mean + k std (measured best: 1; docs/decisions.md)"
    )
    triplet_scales: tuple[int, ...] = spec(
        (1, 2, 3), min=0, max=3, doc="decoder scales whose features enter eq. (15) (TriDepth: H/2, H/4, H/8)"
    )
    teacher_loss: bool = spec(
        True,
        doc="train teacher + pose on their own objective until the freeze "
        "(ManyDepth: yes; off: they get no gradient, the student's loss never trains them)",
    )

    def validate(self) -> None:
        if not self.source_ids or 0 in self.source_ids or len(set(self.source_ids)) != len(self.source_ids):
            raise ConfigError(f"source_ids: expected distinct non-zero frame offsets, got {list(self.source_ids)}")
        if self.lookup_id == 0:
            raise ConfigError("lookup_id: expected a non-zero frame offset (the lookup is another frame), got 0")
        if self.flow_source not in self.source_ids:
            raise ConfigError(
                f"flow_source: expected one of source_ids {list(self.source_ids)} "
                f"(its pose gives the rigid flow), got {self.flow_source}"
            )
        if not self.triplet_scales:
            raise ConfigError("triplet_scales: expected at least one scale")


@dataclasses.dataclass(frozen=True)
class ValidationConfig:
    """How the val split is scored during training."""

    protocol: Literal["eigen", "eigen_benchmark", "cityscapes", "dense"] = spec(
        "eigen", doc="evaluation preset (umdepth.evaluation.depth_eval_config); synthetic dense truth: dense"
    )
    gt_key: Literal["depth_gt", "truth_depth"] = spec(
        "depth_gt", doc="item key of the GT map (truth_depth: the synthetic sidecar)"
    )
    median_scaling: bool = spec(True, doc="per-image median scaling (monocular models)")
    max_items: int | None = spec(None, min=1, doc="score this many items, evenly spaced over the split (null: all)")
    batch_size: int = spec(4, min=1, doc="images per forward pass")
    network: Literal["student", "teacher"] = spec("student", doc="which depth network of the system is scored")
    lookup_id: int = spec(-1, doc="the student's lookup frame id (the val items must carry it)")

    def validate(self) -> None:
        if self.protocol not in PROTOCOLS:  # pragma: no cover - Literal already checks
            raise ConfigError(f"protocol: expected one of {PROTOCOLS}, got {self.protocol!r}")
        if self.lookup_id == 0:
            raise ConfigError("lookup_id: expected a non-zero frame offset, got 0")


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentation knobs (monodepth2 defaults)."""

    colour_prob: float = spec(0.5, min=0.0, max=1.0, doc="probability of colour jitter per item")
    flip_prob: float = spec(0.5, min=0.0, max=1.0, doc="probability of a horizontal flip per item")
    brightness: float = spec(0.2, min=0.0, max=1.0, doc="brightness factor drawn from [1-b, 1+b]")
    contrast: float = spec(0.2, min=0.0, max=1.0, doc="contrast factor drawn from [1-c, 1+c]")
    saturation: float = spec(0.2, min=0.0, max=1.0, doc="saturation factor drawn from [1-s, 1+s]")
    hue: float = spec(0.1, min=0.0, max=0.5, doc="hue shift drawn from [-h, h] (fraction of the circle)")
