"""Optimiser, learning-rate schedule and the teacher freeze, as one consistent step function.

The recipe (paper, Implementation Details; ManyDepth): Adam at ``lr``; ``lr x lr_decay_factor``
for the final part of the run (paper: the last 5 of 20 epochs); the teacher and pose networks stop
training at ``freeze_at`` (ManyDepth: epoch 15 of 20). Both events are fractions of the run,
turned into step boundaries by :class:`Schedule`.

Why one optimiser and one scheduler for the whole run: ManyDepth rebuilds its optimiser and its
StepLR at the freeze, which restarts the scheduler's step count, so the decay never happens (the
rebuilt StepLR would need another 15 epochs). Here the schedule is a pure function of the global
step and is never rebuilt; at the freeze the frozen groups are taken out of the update by

1. ``requires_grad = False`` and ``grad = None`` (Adam skips a parameter whose grad is None; a
   *zero* grad would not be enough: Adam's momentum keeps moving it), and
2. a per-group lr factor of 0 from the freeze step on (belt and braces: nothing can move them even
   if some code re-enables their gradients).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from umdepth.schema import ConfigError
from umdepth.training.config import TrainConfig

__all__ = [
    "Schedule",
    "run_length",
    "step_boundary",
    "resolve_param_groups",
    "build_optimizer",
    "build_scheduler",
    "freeze_groups",
    "group_lrs",
]


def step_boundary(fraction: float, total_steps: int) -> int:
    """The first 0-based step of the part of the run after ``fraction`` (rounded half up).

    ``step_boundary(0.75, 20 * E) == 15 * E``: with 20 epochs of E steps, steps from epoch 15 on.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction: expected a value in [0, 1], got {fraction}")
    return int(math.floor(fraction * total_steps + 0.5))


def run_length(cfg: TrainConfig, train_items: int) -> tuple[int, int]:
    """``(steps_per_epoch, total_steps)`` of a run over a training set of ``train_items`` items.

    Raises:
        ValueError: if an epoch would be empty (fewer items than one batch and no explicit
            ``steps_per_epoch``).
    """
    if cfg.steps_per_epoch is not None:
        per_epoch = cfg.steps_per_epoch
    else:
        per_epoch = train_items // cfg.batch_size
        if per_epoch == 0:
            raise ValueError(
                f"train.batch_size: {cfg.batch_size} is larger than the training set ({train_items} items), "
                "so an epoch has no full batch; lower batch_size or set steps_per_epoch"
            )
    total = cfg.epochs * per_epoch
    if cfg.max_steps is not None:
        total = min(total, cfg.max_steps)
    return per_epoch, total


@dataclass(frozen=True)
class Schedule:
    """The piecewise-constant lr factor of every parameter group as a function of the step.

    Attributes:
        total_steps: optimiser steps of the whole run.
        decay_step: first step whose lr is ``lr * decay_factor``.
        freeze_step: first step at which the frozen groups no longer train (None: never).
        decay_factor: the lr multiplier after ``decay_step``.
    """

    total_steps: int
    decay_step: int
    freeze_step: int | None
    decay_factor: float

    @classmethod
    def from_config(cls, cfg: TrainConfig, total_steps: int) -> "Schedule":
        freeze = None if cfg.freeze_at is None else step_boundary(cfg.freeze_at, total_steps)
        return cls(total_steps, step_boundary(cfg.lr_decay_at, total_steps), freeze, cfg.lr_decay_factor)

    def is_frozen(self, step: int) -> bool:
        """Whether the frozen groups are frozen when step ``step`` (0-based) is computed."""
        return self.freeze_step is not None and step >= self.freeze_step

    def lr_factor(self, step: int, *, frozen_group: bool = False) -> float:
        """Multiplier of the base lr at 0-based step ``step``; 0 for a frozen group after the freeze."""
        if frozen_group and self.is_frozen(step):
            return 0.0
        return self.decay_factor if step >= self.decay_step else 1.0


def resolve_param_groups(
    model: nn.Module, groups: Mapping[str, Iterable[nn.Parameter]] | None = None
) -> dict[str, list[nn.Parameter]]:
    """Named parameter groups of ``model``, checked to cover its trainable parameters exactly once.

    Args:
        model: the module holding every learnable part of the run (teacher, pose, student).
        groups: ``{name: parameters}``; None: ``model.param_groups()`` if the model defines it,
            else one group ``"all"`` with every parameter that requires a gradient.

    Raises:
        ValueError: a parameter in two groups, a group parameter that is not the model's, or a
            trainable model parameter in no group (named).
    """
    if groups is None:
        hook = getattr(model, "param_groups", None)
        groups = hook() if callable(hook) else {"all": [p for p in model.parameters() if p.requires_grad]}
    names = {id(p): n for n, p in model.named_parameters()}
    seen: dict[int, str] = {}
    out: dict[str, list[nn.Parameter]] = {}
    for group, params in groups.items():
        out[group] = []
        for p in params:
            if id(p) not in names:
                raise ValueError(
                    f"param_groups[{group!r}]: holds a parameter (shape {tuple(p.shape)}) "
                    "that is not a parameter of the model"
                )
            if id(p) in seen:
                raise ValueError(f"param_groups: {names[id(p)]} is in both {seen[id(p)]!r} and {group!r}")
            seen[id(p)] = group
            out[group].append(p)
    missing = [n for n, p in model.named_parameters() if p.requires_grad and id(p) not in seen]
    if missing:
        shown = ", ".join(missing[:5]) + (f", ... ({len(missing)} in all)" if len(missing) > 5 else "")
        raise ValueError(f"param_groups: trainable parameters in no group would never train: {shown}")
    return out


def build_optimizer(groups: Mapping[str, Sequence[nn.Parameter]], cfg: TrainConfig) -> torch.optim.Adam:
    """One Adam over all groups (each optimiser param group carries its ``name``).

    ``cfg.teacher_lr`` (when set) is the base lr of the ``cfg.freeze_groups``: a short student run that
    fine-tunes a trained teacher and pose net before the freeze can give the student a larger lr
    without destroying them (docs/decisions.md, training section). The schedule's factors apply to
    every group's own base lr.
    """
    frozen = set(cfg.freeze_groups)
    param_groups = []
    for name, ps in groups.items():
        if len(ps) > 0:
            group: dict[str, object] = {"params": list(ps), "name": name}
            if cfg.teacher_lr is not None and name in frozen:
                group["lr"] = cfg.teacher_lr
            param_groups.append(group)
    if not param_groups:
        raise ValueError("param_groups: the model has no trainable parameters")
    # fused: the update as one kernel per parameter instead of ~10 tensor ops each (the student's 672 tensors:
    # 39.5 -> 11.7 ms per step on 2 cores; docs/decisions.md). A resumed run keeps the implementation its
    # checkpoint was written with (Adam's state dict carries it).
    impl: dict[str, bool] = {"fused": True} if cfg.adam_impl == "fused" else {"foreach": False}
    return torch.optim.Adam(param_groups, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay, **impl)


def _check_freeze_groups(optimizer: torch.optim.Optimizer, schedule: Schedule, frozen: Sequence[str]) -> None:
    if schedule.freeze_step is None:
        return
    present = [g["name"] for g in optimizer.param_groups]
    absent = [f for f in frozen if f not in present]
    if absent:
        raise ConfigError(
            f"train.freeze_groups: {absent} are not parameter groups of the model (it has {present}); "
            "name existing groups or set train.freeze_at: null for a run without a teacher freeze"
        )
    if all(name in frozen for name in present):
        raise ConfigError(
            f"train.freeze_groups: {list(frozen)} cover every parameter group of the model ({present}), so nothing "
            "would train after the freeze; set train.freeze_at: null (e.g. for the teacher stage)"
        )


def build_scheduler(
    optimizer: torch.optim.Optimizer, schedule: Schedule, frozen: Sequence[str] = ()
) -> torch.optim.lr_scheduler.LambdaLR:
    """A LambdaLR that follows ``schedule`` for every group; stepped once per optimiser step.

    The lambdas are closures (LambdaLR saves only callable *objects* in its state), so a resumed
    run always uses the schedule of its current config.
    """
    _check_freeze_groups(optimizer, schedule, frozen)

    def factor(is_frozen_group: bool):
        return lambda step: schedule.lr_factor(step, frozen_group=is_frozen_group)

    lambdas = [factor(g["name"] in frozen) for g in optimizer.param_groups]
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lr_lambda=lambdas)


def freeze_groups(optimizer: torch.optim.Optimizer, names: Sequence[str]) -> list[nn.Parameter]:
    """Take the named groups out of training: no gradient is computed or applied any more.

    The groups stay in the optimiser (its state and the scheduler are untouched, so the lr
    schedule of the other groups continues); the returned parameters are the frozen ones.
    """
    frozen: list[nn.Parameter] = []
    for group in optimizer.param_groups:
        if group["name"] in names:
            for p in group["params"]:
                p.requires_grad_(False)
                p.grad = None  # None, not zero: Adam skips it instead of applying its momentum
                frozen.append(p)
    return frozen


def group_lrs(optimizer: torch.optim.Optimizer) -> dict[str, float]:
    """The current lr of each named group."""
    return {g["name"]: float(g["lr"]) for g in optimizer.param_groups}
