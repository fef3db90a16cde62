"""Multi-process data-parallel training under ``torchrun``: the process group and its collectives.

``torchrun --nproc_per_node N <entry>.py`` starts N copies of the entry and sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT`` in each; nothing here starts or
watches processes (torchrun does: a failing worker makes it stop the others). The training loop
(:func:`umdepth.training.train`) calls :func:`init` itself, so a stage entry needs no change to
run under torchrun; without those variables (or with ``WORLD_SIZE=1``) every function here is a
no-op and the loop is the single-process one, bit for bit.

What the loop does with N > 1 processes (one per GPU, or CPU processes with gloo):

- each process computes the step on its own slice of the global batch
  (:class:`umdepth.training.data_order.TrainSampler` with ``num_replicas``); ``train.batch_size``
  is PER PROCESS, the global batch is ``batch_size x WORLD_SIZE``;
- the step runs inside :class:`~torch.nn.parallel.DistributedDataParallel` (:func:`wrap`), which
  averages the gradients over the processes, so one step equals a single-process step over the
  union batch (exactly so for a model without BatchNorm, up to float summation order);
- process 0 alone validates, logs, shows progress and writes checkpoints, ``model.pt`` and
  ``metrics.json``; the others get its results through :func:`on_main`.

Backends: ``nccl`` on CUDA (process ``r`` uses ``cuda:LOCAL_RANK``), ``gloo`` on CPU.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime
import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch import nn

from umdepth.schema import ConfigError

__all__ = [
    "ENV_VARS",
    "DistributedError",
    "World",
    "world_from_env",
    "backend_for",
    "init",
    "teardown",
    "session",
    "current",
    "is_initialized",
    "is_main",
    "rank",
    "world_size",
    "local_device",
    "barrier",
    "all_reduce_mean",
    "broadcast_object",
    "all_gather_object",
    "on_main",
    "sync_buffers",
    "convert_sync_batchnorm",
    "StepModule",
    "wrap",
]

#: The variables torchrun sets in each worker.
ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")

T = TypeVar("T")


class DistributedError(RuntimeError):
    """The launch environment is inconsistent, or another process of the group failed."""


@dataclass(frozen=True)
class World:
    """Where this process stands in the launch.

    Attributes:
        rank: global index of this process, 0 .. world_size - 1.
        world_size: number of processes.
        local_rank: index of this process on its machine (its CUDA device).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Whether this is process 0, the one that logs and writes files."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _env_int(environ: Mapping[str, str], name: str, *, minimum: int) -> int:
    raw = environ.get(name)
    if raw is None:
        raise DistributedError(
            f"{name}: torchrun sets it in every worker, but it is missing (WORLD_SIZE={environ.get('WORLD_SIZE')!r}); "
            "launch with torchrun, or unset WORLD_SIZE for a single-process run"
        )
    try:
        value = int(raw)
    except ValueError:
        raise DistributedError(f"{name}: expected an integer, got {raw!r}") from None
    if value < minimum:
        raise DistributedError(f"{name}: expected an integer >= {minimum}, got {value}")
    return value


def world_from_env(environ: Mapping[str, str] | None = None) -> World:
    """The :class:`World` described by torchrun's variables (``World()`` when ``WORLD_SIZE`` is unset).

    Raises:
        DistributedError: a variable is missing or not an integer, ``RANK`` is not below
            ``WORLD_SIZE``, or ``MASTER_ADDR`` / ``MASTER_PORT`` are missing with more than one
            process (each named).
    """
    env = os.environ if environ is None else environ
    if env.get("WORLD_SIZE") is None:
        return World()
    size = _env_int(env, "WORLD_SIZE", minimum=1)
    if size == 1:
        return World()
    rank_, local = _env_int(env, "RANK", minimum=0), _env_int(env, "LOCAL_RANK", minimum=0)
    if rank_ >= size:
        raise DistributedError(f"RANK: expected an integer below WORLD_SIZE={size}, got {rank_}")
    for name in ("MASTER_ADDR", "MASTER_PORT"):
        if not env.get(name):
            raise DistributedError(
                f"{name}: needed to reach process 0 with WORLD_SIZE={size}, but it is not set; launch with torchrun"
            )
    _env_int(env, "MASTER_PORT", minimum=1)
    return World(rank_, size, local)


def backend_for(device: torch.device | str) -> str:
    """``nccl`` for CUDA devices, ``gloo`` otherwise."""
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def is_initialized() -> bool:
    """Whether a process group of more than one process is up."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def current() -> World:
    """The world of the initialised process group; else what the environment says (``World()`` outside torchrun)."""
    if is_initialized():
        local = int(os.environ.get("LOCAL_RANK", "0") or 0)
        return World(dist.get_rank(), dist.get_world_size(), local)
    try:
        return world_from_env()
    except DistributedError:
        return World()


def rank() -> int:
    """Global rank of this process (0 outside a launch)."""
    return dist.get_rank() if is_initialized() else 0


def world_size() -> int:
    """Processes in the initialised group (1 when none is up)."""
    return dist.get_world_size() if is_initialized() else 1


def is_main() -> bool:
    """True in process 0 of a launch (read from ``RANK`` before :func:`init`) and in a single-process run.

    A stage entry uses it, e.g., to open its MLflow run in process 0 only.
    """
    return current().is_main


def local_device(device: torch.device) -> torch.device:
    """``device`` as this process uses it: ``cuda`` becomes ``cuda:LOCAL_RANK`` in a launch."""
    if device.type != "cuda":
        return device
    world = current()
    if not world.distributed:
        return device
    count = torch.cuda.device_count()
    if world.local_rank >= count:
        raise DistributedError(
            f"LOCAL_RANK={world.local_rank}, but this machine has {count} CUDA device(s): "
            "use --nproc_per_node <= the number of GPUs"
        )
    return torch.device("cuda", world.local_rank)


def init(device: torch.device | str = "cpu", *, timeout_s: float = 1800.0) -> World:
    """Join the process group torchrun prepared (idempotent; a no-op outside a launch).

    Args:
        device: the device type of the run (picks the backend; on CUDA also selects
            ``cuda:LOCAL_RANK`` as this process's current device).
        timeout_s: how long a collective may wait for the other processes (process 0 validates
            and writes checkpoints while the others wait).

    Returns:
        This process's :class:`World` (that of the process group when one is already up, e.g.
        joined by the caller).

    Raises:
        DistributedError: see :func:`world_from_env`.
    """
    if is_initialized():
        return current()
    world = world_from_env()
    if not world.distributed:
        return world
    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.set_device(local_device(torch.device("cuda")))
    dist.init_process_group(
        backend_for(dev),
        init_method="env://",
        rank=world.rank,
        world_size=world.world_size,
        timeout=datetime.timedelta(seconds=timeout_s),
    )
    atexit.register(teardown)
    return world


def teardown() -> None:
    """Leave the process group (safe to call twice, or without one)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


@contextlib.contextmanager
def session(device: torch.device | str = "cpu", *, timeout_s: float = 1800.0) -> Iterator[World]:
    """``with session("cuda") as world:`` — :func:`init` on entry, :func:`teardown` on exit."""
    world = init(device, timeout_s=timeout_s)
    try:
        yield world
    finally:
        teardown()


# ---------------------------------------------------------------------------- collectives ----
def barrier() -> None:
    """Wait until every process got here."""
    if is_initialized():
        dist.barrier()


def all_reduce_mean(tensor: torch.Tensor) -> torch.Tensor:
    """The mean of ``tensor`` over the processes (a new tensor; ``tensor`` itself when alone).

    A NaN on any process makes the mean NaN on all, so a check on the result stops every process
    at the same step.
    """
    if not is_initialized():
        return tensor
    out = tensor.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / dist.get_world_size()


def broadcast_object(obj: T, src: int = 0) -> T:
    """Process ``src``'s ``obj`` (any picklable value) in every process."""
    if not is_initialized():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def all_gather_object(obj: T) -> list[T]:
    """Every process's ``obj``, indexed by rank (``[obj]`` when alone)."""
    if not is_initialized():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def on_main(fn: Callable[[], T], what: str = "process 0") -> T:
    """Run ``fn`` in process 0 only and give its result to every process.

    If ``fn`` raises in process 0, the exception propagates there and the others raise a
    :class:`DistributedError` carrying its message, so that every process stops at the same point
    instead of waiting in the next collective.

    Args:
        fn: the work (validation, a checkpoint write, ...); its result must be picklable.
        what: named in the other processes' error message.
    """
    if not is_initialized():
        return fn()
    if dist.get_rank() == 0:
        try:
            result = fn()
        except BaseException as exc:
            broadcast_object(("error", f"{type(exc).__name__}: {exc}"))
            raise
        return broadcast_object(("ok", result))[1]
    status, value = broadcast_object(None)
    if status == "error":
        raise DistributedError(f"{what} failed in process 0: {value}")
    return value


def sync_buffers(module: nn.Module, src: int = 0) -> None:
    """Copy process ``src``'s buffers (BatchNorm statistics, EMA states) into every process.

    Needed at the end of a run: DDP broadcasts process 0's buffers at the start of each forward,
    but the last forward leaves each process with statistics of its own slice.
    """
    if not is_initialized():
        return
    for buf in module.buffers():
        dist.broadcast(buf.data, src=src)


def convert_sync_batchnorm(model: nn.Module, device: torch.device) -> nn.Module:
    """Replace every BatchNorm of ``model`` by :class:`~torch.nn.SyncBatchNorm` (in place; same parameters).

    Raises:
        ConfigError: on a CPU device (torch's SyncBatchNorm computes on GPUs only).
    """
    if device.type != "cuda":
        raise ConfigError(
            f"train.sync_batchnorm: torch's SyncBatchNorm runs on CUDA devices only, this run is on {device.type}; "
            "set train.sync_batchnorm: false (each process then normalises over its own slice, as monodepth2/ManyDepth)"
        )
    converted = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    if converted is not model:
        raise TypeError("sync_batchnorm: the model itself is a BatchNorm layer; wrap it in a module")
    return model


class StepModule(nn.Module):
    """``model`` with ``step_fn`` as its forward, so that DDP sees the whole step as one forward.

    DDP synchronises gradients only for a forward that ran through ``DDP.forward``, but a step
    function calls the model's parts directly (``system.teacher(...)``, ``system.student(...)``):
    wrapping the step function itself keeps the step-function contract unchanged.
    """

    def __init__(self, model: nn.Module, step_fn: Callable[[Any, Any], Any]) -> None:
        super().__init__()
        self.model = model
        self.step_fn = step_fn

    def forward(self, batch: Any, ctx: Any) -> Any:
        return self.step_fn(batch, ctx)


def wrap(model: nn.Module, step_fn: Callable[[Any, Any], Any], *, find_unused_parameters: bool = False) -> nn.Module:
    """A :class:`~torch.nn.parallel.DistributedDataParallel` over ``StepModule(model, step_fn)``.

    Only parameters that require a gradient NOW are synchronised: after the teacher freeze the
    loop calls this again (the frozen groups are then left out instead of waited for).

    Args:
        model: the module holding every learnable part (already on this process's device).
        step_fn: the step function; calling the result with ``(batch, ctx)`` runs it.
        find_unused_parameters: let DDP look for parameters that did not take part in a step
            (a graph traversal per step); needed only when a trainable parameter is unused in some
            step, e.g. the teacher with ``student_step.teacher_loss: false`` before the freeze.
    """
    return nn.parallel.DistributedDataParallel(
        StepModule(model, step_fn),
        device_ids=None,  # inputs are already on the device; None is valid for one-device modules
        # Buffers: the default (``broadcast_buffers`` before torch 2.13, ``forward_sync_buffers``
        # after) copies process 0's BatchNorm statistics into all at every forward; checkpoints
        # hold process 0's. Not passed: the argument's name depends on the torch version.
        find_unused_parameters=find_unused_parameters,
    )
