"""The one training loop every stage uses: :func:`train`.

Read top to bottom, one step is::

    batch  = next item of the seeded, resumable data stream       (data_order)
    freeze teacher + pose if this is the freeze step               (schedule)
    total, terms = step_fn(batch, ctx)      # under bf16 autocast when precision == "bf16"
    stop with NonFiniteLossError if any term is NaN/inf
    backward, optional gradient clipping, Adam step, lr scheduler step
    log loss/<term>, lr, images_per_s every log_every steps        (tracker, progress)
    validate every val_every steps (and at the end)                (val/<metric>)
    checkpoint every checkpoint_every steps (and at the end)       (checkpoint)

The step function owns the model's forward pass and the objective; the loop owns everything that
must be the same for every run: optimiser, schedule, freeze, precision, determinism, checkpoints,
resume, logging. A run killed at any moment (``kill -9``) and started again with the same params
resumes from its newest complete checkpoint and ends with the same weights as an uninterrupted
run (bit-identical on CPU for the same seed and thread count).

Model contract (all optional, duck-typed):

- ``model.param_groups() -> {name: parameters}``: named groups (e.g. ``teacher``, ``pose``,
  ``student``); ``cfg.freeze_groups`` names the ones frozen at ``cfg.freeze_at``. Without it (and
  without ``param_groups=``) all trainable parameters form one group ``"all"``.
- ``model.freeze_teacher()``: called once at the freeze step (and again when a run resumes past
  it) BEFORE the loop takes the frozen groups out of the update; e.g. to put the teacher in eval
  mode or stop an EMA. It must be idempotent. Per-module train/eval modes are preserved across
  validation, so a teacher put in eval mode stays so.

Under ``torchrun`` (``WORLD_SIZE > 1``, :mod:`umdepth.training.distributed`) the same loop runs in
every process: the step function runs inside DistributedDataParallel (gradients averaged; the
wrapper is rebuilt at the freeze so the frozen groups are left out), each process takes its slice
of every global step of the one data stream (``cfg.batch_size`` is per process), the logged loss
terms are means over the processes, and process 0 alone validates, logs, shows progress and
writes checkpoints, ``model.pt`` and ``metrics.json``. Every process resumes from the checkpoint
process 0 picked (each process's RNG state is in it). Callbacks run in every process.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn
from torch.utils.data import Dataset

from umdepth.atomic import write_json
from umdepth.schema import to_dict
from umdepth.tracking import git_commit, params_hash
from umdepth.training import checkpoint as ckpt
from umdepth.training import distributed
from umdepth.training.config import TrainConfig
from umdepth.training.data_order import make_train_loader
from umdepth.training.determinism import capture_rng, configure, derive_seed, restore_rng, rng_fork, seed_everything
from umdepth.training.precision import bf16_support
from umdepth.training.progress import Progress, Throughput
from umdepth.training.schedule import (
    Schedule,
    build_optimizer,
    build_scheduler,
    freeze_groups,
    group_lrs,
    resolve_param_groups,
    run_length,
)

__all__ = [
    "StepContext",
    "StepEnd",
    "TrainResult",
    "NonFiniteLossError",
    "StepFn",
    "ValidateFn",
    "train",
    "resolve_device",
    "to_device",
    "CHECKPOINT_DIR",
    "WEIGHTS_FILE",
    "METRICS_FILE",
]

log = logging.getLogger(__name__)

CHECKPOINT_DIR = "checkpoints"
WEIGHTS_FILE = "model.pt"
METRICS_FILE = "metrics.json"


@dataclass(frozen=True)
class StepContext:
    """What a step function may need to know about where the run is.

    Attributes:
        step: 0-based index of the optimiser step being computed.
        epoch: the epoch it belongs to.
        total_steps: steps of the whole run.
        teacher_frozen: whether ``cfg.freeze_groups`` are frozen (no gradient) at this step.
        device: where the batch and the model are.
    """

    step: int
    epoch: int
    total_steps: int
    teacher_frozen: bool
    device: torch.device


@dataclass(frozen=True)
class StepEnd:
    """Passed to each callback after a step (and after that step's validation and checkpoint)."""

    step: int  # steps completed
    epoch: int
    total_steps: int
    loss: float
    terms: dict[str, float]
    model: nn.Module
    optimizer: torch.optim.Optimizer


@dataclass(frozen=True)
class TrainResult:
    """What a finished run leaves behind."""

    steps: int
    resumed_from: int | None
    val_metrics: dict[str, float]
    train_terms: dict[str, float]
    checkpoint: Path
    weights: Path
    metrics: Path
    params_hash: str


class NonFiniteLossError(FloatingPointError):
    """A loss term (or the gradient norm) became NaN or infinite; the run stops at once."""

    def __init__(self, message: str, *, step: int, terms: Sequence[str]):
        super().__init__(message)
        self.step, self.terms = step, tuple(terms)


StepFn = Callable[[Any, StepContext], "tuple[torch.Tensor, Mapping[str, torch.Tensor | float]]"]
ValidateFn = Callable[[nn.Module, int], Mapping[str, float]]


class _NullTracker:
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None: ...
    def log_params(self, params: Mapping[str, Any]) -> None: ...
    def set_tags(self, tags: Mapping[str, Any]) -> None: ...
    def log_artifact(self, path: Any, artifact_path: str | None = None) -> None: ...


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when available, else cpu; ``cuda`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError('train.device: "cuda" requested but torch sees no CUDA device (use "auto" or "cpu")')
    return torch.device(name)


def to_device(batch: Any, device: torch.device, *, channels_last: bool = False, non_blocking: bool = False) -> Any:
    """Move every tensor of a (nested dict/list/tuple) batch to ``device``; keys are kept."""
    if isinstance(batch, torch.Tensor):
        t = batch.to(device, non_blocking=non_blocking)
        if channels_last and t.dim() == 4 and t.is_floating_point():
            t = t.contiguous(memory_format=torch.channels_last)
        return t
    if isinstance(batch, Mapping):
        return {
            k: to_device(v, device, channels_last=channels_last, non_blocking=non_blocking) for k, v in batch.items()
        }
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device, channels_last=channels_last, non_blocking=non_blocking) for v in batch)
    return batch


def _finite_values(
    total: torch.Tensor,
    terms: Mapping[str, torch.Tensor | float],
    *,
    step: int,
    epoch: int,
    stage: str,
    last_checkpoint: Path | None,
    processes: int = 1,
) -> tuple[float, dict[str, float]]:
    """All loss values as floats (one device sync); raise on a NaN/inf term.

    With ``processes > 1`` the values are means over the processes (one all-reduce), so every
    process logs the same numbers and stops at the same step when any of them sees a NaN.
    """
    if not isinstance(total, torch.Tensor) or total.dim() != 0:
        raise TypeError(
            "step_fn: expected a scalar loss tensor as the first return value, "
            f"got {type(total).__name__} {getattr(total, 'shape', '')}"
        )
    if "total" in terms:
        raise ValueError("step_fn: the term name 'total' is reserved (the loop logs the total as loss/total)")
    names = list(terms)
    stacked = torch.stack(
        [total.detach().float().reshape(())]
        + [torch.as_tensor(terms[n]).detach().float().reshape(()).to(total.device) for n in names]
    )
    if processes > 1:
        stacked = distributed.all_reduce_mean(stacked)
    values = stacked.tolist()
    bad = [n for n, v in zip(["total", *names], values) if not math.isfinite(v)]
    if bad:
        shown = ", ".join(f"{n}={v}" for n, v in zip(["total", *names], values))
        where = f"the last good checkpoint is {last_checkpoint}" if last_checkpoint else "no checkpoint was written yet"
        over = f" (means over {processes} processes)" if processes > 1 else ""
        raise NonFiniteLossError(
            f"stage {stage}: non-finite loss at step {step} (epoch {epoch}) "
            f"in term(s) {', '.join(bad)} ({shown}){over}; "
            f"the run stopped before applying it, {where}",
            step=step,
            terms=bad,
        )
    return values[0], dict(zip(names, values[1:]))


def _validate(validate: ValidateFn, model: nn.Module, step: int) -> dict[str, float]:
    # Per-module modes are restored (not model.train()), so parts a freeze hook put in eval mode
    # stay there; rng_fork keeps validation from changing training's random draws.
    modes = [(m, m.training) for m in model.modules()]
    model.eval()
    try:
        with rng_fork(), torch.no_grad():
            metrics = validate(model, step)
    finally:
        for m, mode in modes:
            m.training = mode
    if not isinstance(metrics, Mapping):
        raise TypeError(f"validate: expected a mapping of metric name to float, got {type(metrics).__name__}")
    return {str(k): float(v) for k, v in metrics.items()}


def _resume_point(
    ckpt_dir: Path, resume: bool | Literal["auto"], *, phash: str, stage: str, force: bool
) -> ckpt.LoadedCheckpoint | None:
    if resume is False:
        old = ckpt.list_checkpoints(ckpt_dir)
        if old:
            warnings.warn(
                f"{ckpt_dir}: resume=False, removing {len(old)} existing checkpoint(s) and starting over",
                UserWarning,
                stacklevel=3,
            )
            for _s, p in old:
                p.unlink(missing_ok=True)
        return None
    if resume not in (True, "auto"):
        raise ValueError(f'resume: expected True, False or "auto", got {resume!r}')
    latest = ckpt.find_latest(ckpt_dir)
    if latest is None:
        if resume is True:
            raise FileNotFoundError(f"{ckpt_dir}: resume=True but there is no complete checkpoint to resume from")
        return None
    ckpt.check_compatible(latest, params_hash=phash, stage=stage, force=force)
    return latest


def _run_length(cfg: TrainConfig, items: int, world: distributed.World) -> tuple[int, int]:
    """:func:`run_length` with the global batch (per-process batch x processes)."""
    if not world.distributed:
        return run_length(cfg, items)
    try:
        return run_length(dataclasses.replace(cfg, batch_size=cfg.batch_size * world.world_size), items)
    except ValueError as exc:
        raise ValueError(
            f"{exc} (under torchrun this is the global batch: train.batch_size {cfg.batch_size} per process "
            f"x {world.world_size} processes)"
        ) from None


def _ddp_step(wrapped: nn.Module, batch: Any, ctx: StepContext, stage: str) -> Any:
    try:
        return wrapped(batch, ctx)
    except RuntimeError as exc:
        if "find_unused_parameters" not in str(exc):
            raise
        raise RuntimeError(
            f"stage {stage}, step {ctx.step + 1}: a trainable parameter took no part in the previous step, so DDP "
            "cannot finish its gradient reduction; set train.find_unused_parameters: true (DDP's message follows)\n"
            f"{exc}"
        ) from exc


def _pick_checkpoint(
    ckpt_dir: Path, resume: bool | Literal["auto"], *, phash: str, stage: str, force: bool, world: distributed.World
) -> ckpt.LoadedCheckpoint | None:
    """The checkpoint to resume from. Process 0 picks it (and alone deletes old ones with resume=False);
    the others load the file it picked, so every process starts from the same state."""
    picked: list[ckpt.LoadedCheckpoint | None] = [None]

    def lookup() -> str | None:
        picked[0] = _resume_point(ckpt_dir, resume, phash=phash, stage=stage, force=force)
        return None if picked[0] is None else str(picked[0].path)

    path = distributed.on_main(lookup, "the lookup of the checkpoint to resume from")
    if path is None or picked[0] is not None:
        return picked[0]
    try:
        return ckpt.LoadedCheckpoint(Path(path), ckpt.load_checkpoint(path))
    except ckpt.CheckpointError as exc:
        raise ckpt.CheckpointError(
            f"{exc} (process {world.rank}: every process loads the checkpoint process 0 picked, "
            "so out_dir must be on a file system all processes see)"
        ) from exc


@dataclass
class _Run:
    """What a checkpoint and the final outputs of one run are made of."""

    stage: str
    model: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: Any
    cfg: TrainConfig
    world: distributed.World
    ckpt_dir: Path
    items: int
    per_epoch: int
    total: int
    run_params: dict[str, Any]
    phash: str
    commit: str
    identity: Callable[[], Mapping[str, Any]] | None
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)  # what the loop keeps across a resume

    @property
    def global_batch(self) -> int:
        return self.cfg.batch_size * self.world.world_size

    def payload(self, step: int) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "step": step,
            "epoch": step // self.per_epoch,
            "total_steps": self.total,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": capture_rng(),
            "data_order": {
                "seed": self.cfg.seed,
                "items": self.items,
                "samples_per_epoch": self.per_epoch * self.global_batch,
                "next_sample": step * self.global_batch,
                "world_size": self.world.world_size,
            },
            "config": self.run_params,
            "params_hash": self.phash,
            "git_commit": self.commit,
            "identity": dict(self.identity()) if self.identity is not None else None,
            "torch_version": str(torch.__version__),
            "extra": self.extra,
        }

    def save(self, step: int) -> Path:
        """Write the checkpoint of ``step`` (process 0; every process's RNG state goes into its file)."""
        ranks_rng = distributed.all_gather_object(capture_rng()) if self.world.distributed else None

        def write() -> Path:
            data = self.payload(step)
            if ranks_rng is not None:
                data["rng_ranks"] = ranks_rng
            return ckpt.save_checkpoint(self.ckpt_dir, data, keep_last=self.cfg.keep_last)

        return distributed.on_main(write, f"writing the checkpoint of step {step}")

    def write_outputs(
        self,
        weights: Path,
        metrics_path: Path,
        val_metrics: Mapping[str, float],
        last_terms: Mapping[str, float],
        tracker: Any,
    ) -> None:
        # model.pt's bytes are a function of the weights and the architecture alone (a re-run with the
        # same weights leaves it, and every stage downstream, unchanged); provenance goes to model.json.
        meta: dict[str, Any] = {"stage": self.stage}
        if "model" in self.run_params:
            meta["config"] = {"model": self.run_params["model"]}
        ckpt.save_weights(
            weights,
            self.model.state_dict(),
            meta,
            provenance={
                "stage": self.stage,
                "step": self.total,
                "config": self.run_params,
                "params_hash": self.phash,
                "git_commit": self.commit,
                "world_size": self.world.world_size,
                "global_batch_size": self.global_batch,
            },
        )
        write_json(
            metrics_path, {"stage": self.stage, "step": self.total, "val": dict(val_metrics), "train": dict(last_terms)}
        )
        tracker.log_artifact(metrics_path)


def _restore(
    latest: ckpt.LoadedCheckpoint, run: _Run, schedule: Schedule, frozen_names: tuple[str, ...], *, force: bool
) -> int:
    """Load ``latest`` into the run (weights, optimiser, schedule, RNG, the loop's extras); returns its step.

    Raises:
        ParamsMismatchError: another process count, or another training set (without ``force``).
    """
    p, world, cfg = latest.payload, run.world, run.cfg
    run.model.load_state_dict(p["model"])
    run.optimizer.load_state_dict(p["optimizer"])
    run.scheduler.load_state_dict(p["scheduler"])
    start = int(p["step"])
    order = p.get("data_order", {})
    then_world = int(order.get("world_size", 1))
    message = None
    if then_world != world.world_size:
        message = (
            f"{latest.path}: written by a run of {then_world} process(es) "
            f"(global batch {then_world * cfg.batch_size}), "
            f"this run has {world.world_size} (global batch {run.global_batch}); the data order, the epoch length and "
            f"the schedule depend on the global batch: launch with torchrun --nproc_per_node {then_world}"
        )
        hint = " (or pass force=True to resume anyway)"
    elif order.get("items") != run.items or order.get("samples_per_epoch") != run.per_epoch * run.global_batch:
        message = (
            f"{latest.path}: the training set changed since the checkpoint "
            f"({order.get('items')} items, {order.get('samples_per_epoch')} samples/epoch then; "
            f"{run.items} items, {run.per_epoch * run.global_batch} now)"
        )
        hint = "; pass force=True to resume anyway"
    if message is not None:
        if not force:
            raise ckpt.ParamsMismatchError(message + hint)
        warnings.warn(message, UserWarning, stacklevel=3)
    # The lr of each group is a pure function of the step: set it from the current schedule.
    for g in run.optimizer.param_groups:
        g["lr"] = g["initial_lr"] * schedule.lr_factor(start, frozen_group=g["name"] in frozen_names)
    ranks_rng = p.get("rng_ranks") or []
    restore_rng(ranks_rng[world.rank] if world.distributed and world.rank < len(ranks_rng) else p["rng"])
    run.extra = dict(p.get("extra", {}))
    return start


class _Freeze:
    """The freeze of ``cfg.freeze_groups`` and, under torchrun, the DDP wrapper of the step it rebuilds."""

    def __init__(
        self,
        model: nn.Module,
        step_fn: StepFn,
        optimizer: torch.optim.Optimizer,
        frozen_names: tuple[str, ...],
        cfg: TrainConfig,
        stage: str,
    ) -> None:
        self.model, self.step_fn, self.optimizer, self.frozen_names, self.cfg, self.stage = (
            model,
            step_fn,
            optimizer,
            frozen_names,
            cfg,
            stage,
        )
        self.frozen = False
        self.wrapped: nn.Module | None = None  # the DDP wrapper of the step under torchrun

    def rewrap(self) -> None:
        # DDP waits for a gradient of every parameter that required one when it was built: after
        # the freeze a new wrapper over the still-trainable parameters replaces the old one (whose
        # hooks fire no more: it never runs another forward).
        self.wrapped = None
        self.wrapped = distributed.wrap(
            self.model, self.step_fn, find_unused_parameters=self.cfg.find_unused_parameters
        )

    def apply(self) -> None:
        hook = getattr(self.model, "freeze_teacher", None)
        if callable(hook):
            hook()
        freeze_groups(self.optimizer, self.frozen_names)
        self.frozen = True
        if self.wrapped is not None:
            self.rewrap()

    def step(self, batch: Any, ctx: StepContext) -> Any:
        return self.step_fn(batch, ctx) if self.wrapped is None else _ddp_step(self.wrapped, batch, ctx, self.stage)


def _optimise(
    loss: torch.Tensor,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    cfg: TrainConfig,
    *,
    stage: str,
    step: int,
    epoch: int,
    last_checkpoint: Path | None,
) -> float | None:
    """Backward, optional gradient clipping, Adam and lr steps; returns the gradient norm when clipping."""
    optimizer.zero_grad(set_to_none=True)  # None (not 0) keeps frozen params out of Adam
    loss.backward()
    grad_norm = None
    if cfg.grad_clip is not None:
        trainable = [q for g in optimizer.param_groups for q in g["params"] if q.grad is not None]
        grad_norm = float(torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip))
        if not math.isfinite(grad_norm):
            raise NonFiniteLossError(
                f"stage {stage}: non-finite gradient norm ({grad_norm}) at step {step} (epoch {epoch}); "
                f"the run stopped before applying it, last good checkpoint: {last_checkpoint or 'none yet'}",
                step=step,
                terms=["grad_norm"],
            )
    optimizer.step()
    scheduler.step()
    return grad_norm


def _step_metrics(
    terms: Mapping[str, float],
    lrs: Mapping[str, float],
    frozen_names: tuple[str, ...],
    rate: float,
    epoch: int,
    grad_norm: float | None,
) -> dict[str, float]:
    """One logged step: the loss terms, the student's lr (and every group's), throughput, epoch, gradient norm."""
    student_lr = next((v for k, v in lrs.items() if k not in frozen_names), next(iter(lrs.values())))
    metrics = {
        **terms,
        "lr": student_lr,
        **{f"lr/{k}": v for k, v in lrs.items()},
        "images_per_s": rate,
        "epoch": float(epoch),
    }
    if grad_norm is not None:
        metrics["grad_norm"] = grad_norm
    return metrics


def train(
    model: nn.Module,
    step_fn: StepFn,
    train_set: Dataset,
    cfg: TrainConfig,
    out_dir: str | Path,
    *,
    stage: str,
    params: Mapping[str, Any] | None = None,
    tracker: Any | None = None,
    validate: ValidateFn | None = None,
    param_groups: Mapping[str, Iterable[nn.Parameter]] | None = None,
    resume: bool | Literal["auto"] = "auto",
    force: bool = False,
    callbacks: Sequence[Callable[[StepEnd], None]] = (),
    collate_fn: Callable[[Sequence[Any]], Any] | None = None,
    identity: Callable[[], Mapping[str, Any]] | None = None,
) -> TrainResult:
    """Train ``model`` with ``step_fn`` over ``train_set``; resumable, deterministic, tracked.

    Args:
        model: every learnable part of the run (its ``state_dict`` is what is checkpointed).
            Build it after :func:`umdepth.training.determinism.seed_everything` for a
            reproducible init.
        step_fn: ``(batch, ctx) -> (total_loss, {"photometric": ..., ...})``; the batch is the
            collated items of ``train_set`` already on the device.
        train_set: a map-style dataset (the loop owns the sampler: that is what makes the data
            order resumable).
        cfg: the run's :class:`TrainConfig`.
        out_dir: the stage's output folder: ``checkpoints/``, ``model.pt``, ``metrics.json``.
        stage: the stage name (stored in checkpoints; a checkpoint of another stage is refused).
        params: the params mapping whose hash identifies the run (default: ``cfg`` as a dict).
            Pass everything that changes the result (model, loss, data, train sections).
        tracker: a :class:`umdepth.tracking.Tracker` (or None).
        validate: ``(model, step) -> {metric: value}``, called in eval mode under ``no_grad``
            every ``cfg.val_every`` steps and at the end; logged as ``val/<metric>``.
        param_groups: named parameter groups (default: ``model.param_groups()`` or one group).
        resume: ``"auto"``: continue from the newest complete checkpoint in
            ``out_dir/checkpoints`` if there is one; ``True``: the same but a missing checkpoint
            is an error; ``False``: delete existing checkpoints and start over.
        force: resume even from a checkpoint of another params hash or stage (warns).
        callbacks: called with a :class:`StepEnd` after every step (in every process under
            torchrun: check :func:`umdepth.training.distributed.is_main` before writing files).
        collate_fn: batch collation (default: torch's ``default_collate``).
        identity: called at every checkpoint; what it returns (the code and data the run read,
            :func:`umdepth.stages.identity.run_identity`) is stored as the checkpoint's ``identity``,
            so a caller can refuse to resume a run whose code or data changed since.

    Returns:
        A :class:`TrainResult`.

    Raises:
        NonFiniteLossError: a loss term or the gradient norm is NaN/inf (names step and terms;
            nothing is saved, the previous checkpoint stays).
        umdepth.training.checkpoint.ParamsMismatchError: the newest checkpoint belongs to other
            params or another stage (without ``force``).
        FileNotFoundError: ``resume=True`` and no checkpoint exists.
    """
    cfg.validate()
    device = resolve_device(cfg.device)
    world = distributed.init(device, timeout_s=cfg.dist_timeout_s)  # a no-op outside torchrun
    device = distributed.local_device(device)
    tracker = tracker if tracker is not None and world.is_main else _NullTracker()
    out = Path(out_dir)
    ckpt_dir = out / CHECKPOINT_DIR
    settings = configure(
        threads=cfg.threads, deterministic=cfg.deterministic, device=device, retain_freed_memory=cfg.retain_freed_memory
    )
    for line in settings.advice:
        log.warning("determinism: %s", line)
    if cfg.precision == "bf16":
        support = bf16_support(device)
        tracker.set_tags(support.tags())
        if not support.native:
            warnings.warn(
                f"stage {stage}: train.precision is bf16, but this {support.device} has no native bf16 "
                f"({support.detail}): "
                "PyTorch emulates it, which is slower than fp32 here; set train.precision: fp32 (e.g. the embedded "
                "or paper-fp32 profile) for the fastest run on this machine",
                UserWarning,
                stacklevel=2,
            )
    if world.is_main:
        ckpt.remove_stale_temporaries(ckpt_dir)

    run_params = dict(params) if params is not None else to_dict(cfg)
    try:  # fail now, not at the first checkpoint, if the params cannot be stored in one
        ckpt.payload_digest({"config": run_params})
    except TypeError as exc:
        raise TypeError(
            f"params: {exc}; pass plain YAML-like values (umdepth.schema.to_dict of the sections)"
        ) from None
    phash, commit = params_hash(run_params), git_commit()
    global_batch = cfg.batch_size * world.world_size  # cfg.batch_size is per process
    per_epoch, total = _run_length(cfg, len(train_set), world)  # type: ignore[arg-type]
    schedule = Schedule.from_config(cfg, total)
    frozen_names = tuple(cfg.freeze_groups) if schedule.freeze_step is not None else ()

    model.to(device)
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    if cfg.sync_batchnorm and world.distributed:  # same Parameter objects: param groups stay valid
        distributed.convert_sync_batchnorm(model, device)
    groups = resolve_param_groups(model, param_groups)
    optimizer = build_optimizer(groups, cfg)
    scheduler = build_scheduler(optimizer, schedule, frozen_names)

    latest = _pick_checkpoint(ckpt_dir, resume, phash=phash, stage=stage, force=force, world=world)
    run = _Run(
        stage=stage,
        model=model,
        optimizer=optimizer,
        scheduler=scheduler,
        cfg=cfg,
        world=world,
        ckpt_dir=ckpt_dir,
        items=len(train_set),
        per_epoch=per_epoch,
        total=total,
        run_params=run_params,
        phash=phash,
        commit=commit,
        identity=identity,
    )  # type: ignore[arg-type]
    start = 0 if latest is None else _restore(latest, run, schedule, frozen_names, force=force)
    if latest is None:
        # Process 0 draws what a single-process run draws; the others their own streams (their
        # dropout masks and tie-break noise must not repeat process 0's).
        seed_everything(
            derive_seed(cfg.seed, "train") if world.rank == 0 else derive_seed(cfg.seed, "train", "rank", world.rank)
        )
    else:
        log.info("%s: resuming from %s (step %d of %d)", stage, latest.path, start, total)
    if world.distributed:
        log.info(
            "%s: process %d of %d, batch %d per process, global batch %d",
            stage,
            world.rank,
            world.world_size,
            cfg.batch_size,
            global_batch,
        )
    tracker.set_tags(
        {
            "umdepth.resumed_from_step": start,
            "umdepth.total_steps": total,
            "umdepth.params_hash": phash,
            "umdepth.world_size": world.world_size,
            "umdepth.global_batch_size": global_batch,
        }
    )

    model.train()
    freeze = _Freeze(model, step_fn, optimizer, frozen_names, cfg, stage)
    if schedule.is_frozen(start):
        freeze.apply()
    if world.distributed:
        freeze.rewrap()

    def run_validation(step: int) -> dict[str, float]:
        assert validate is not None
        return distributed.on_main(lambda: _validate(validate, model, step), f"the validation at step {step}")

    last_path = latest.path if latest is not None else None
    last_saved = latest.step if latest is not None else None
    last_terms: dict[str, float] = dict(run.extra.get("last_terms", {}))
    val_metrics: dict[str, float] = dict(run.extra.get("last_val", {}))
    val_step = run.extra.get("last_val_step")
    autocast = cfg.precision == "bf16"
    bar = Progress(total, start, enabled=world.is_main, bar=cfg.progress, every_s=cfg.progress_every_s, desc=stage)
    meter = Throughput()
    loader = make_train_loader(
        train_set,
        batch_size=cfg.batch_size,
        samples_per_epoch=per_epoch * global_batch,
        seed=cfg.seed,
        start_step=start,
        total_steps=total,
        num_workers=cfg.num_workers,
        collate_fn=collate_fn,
        pin_memory=device.type == "cuda",
        rank=world.rank,
        world_size=world.world_size,
    )
    step = start
    try:
        for batch in loader:
            if schedule.is_frozen(step) and not freeze.frozen:
                freeze.apply()
            epoch = step // per_epoch
            ctx = StepContext(step, epoch, total, freeze.frozen, device)
            batch = to_device(batch, device, channels_last=cfg.channels_last, non_blocking=device.type == "cuda")
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
                loss, terms = freeze.step(batch, ctx)
            loss_value, term_values = _finite_values(
                loss,
                terms,
                step=step + 1,
                epoch=epoch,
                stage=stage,
                last_checkpoint=last_path,
                processes=world.world_size,
            )
            if not loss.requires_grad:
                raise RuntimeError(
                    f"stage {stage}: the loss at step {step + 1} does not depend on any trainable parameter"
                )
            lrs = group_lrs(optimizer)  # the lr this step is taken with
            grad_norm = _optimise(
                loss, optimizer, scheduler, cfg, stage=stage, step=step + 1, epoch=epoch, last_checkpoint=last_path
            )
            step += 1
            meter.add(global_batch)
            last_terms = {f"loss/{k}": v for k, v in term_values.items()} | {"loss/total": loss_value}

            shown = None
            if step % cfg.log_every == 0 or step == total:
                metrics = _step_metrics(last_terms, lrs, frozen_names, meter.rate(), epoch, grad_norm)
                tracker.log_metrics(metrics, step=step)
                shown = {"loss": loss_value, **term_values, "lr": metrics["lr"], "img/s": metrics["images_per_s"]}
            if validate is not None and ((cfg.val_every and step % cfg.val_every == 0) or step == total):
                with meter.paused():
                    val_metrics, val_step = run_validation(step), step
                tracker.log_metrics({f"val/{k}": v for k, v in val_metrics.items()}, step=step)
                bar.write(f"{stage} step {step}: " + ", ".join(f"val/{k} {v:.4g}" for k, v in val_metrics.items()))
            if step % cfg.checkpoint_every == 0 or step == total:
                run.extra = {"last_terms": last_terms, "last_val": val_metrics, "last_val_step": val_step}
                with meter.paused():
                    last_path = run.save(step)
                last_saved = step
            bar.update(step, shown, epoch=epoch)
            for cb in callbacks:
                cb(StepEnd(step, epoch, total, loss_value, dict(term_values), model, optimizer))
    finally:
        bar.close()
    freeze.wrapped = None
    distributed.sync_buffers(model)  # the last forward left each process with its own BatchNorm statistics

    # ---- the end: the final checkpoint was written at step == total; weights and metrics -----
    if step != total or last_saved != total or last_path is None:
        raise RuntimeError(
            f"stage {stage}: the data stream ended at step {step} of {total} (last checkpoint at step {last_saved})"
        )
    if validate is not None and val_step != total:
        val_metrics = run_validation(total)
        tracker.log_metrics({f"val/{k}": v for k, v in val_metrics.items()}, step=total)
    weights, metrics_path = out / WEIGHTS_FILE, out / METRICS_FILE
    distributed.on_main(
        lambda: run.write_outputs(weights, metrics_path, val_metrics, last_terms, tracker),
        "writing model.pt and metrics.json",
    )  # the others wait until the files exist
    return TrainResult(
        total, start if latest is not None else None, val_metrics, last_terms, last_path, weights, metrics_path, phash
    )
