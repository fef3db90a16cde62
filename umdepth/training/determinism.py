"""Seeds, RNG state capture and the process settings that make a CPU run bit-identical.

Bit-identical means: the same seed, the same thread count, the same software and a CPU device give
the same weights after N steps, whether the run was interrupted and resumed or not. What that takes:

- every random generator seeded (:func:`seed_everything`), and its state saved in each checkpoint
  and restored on resume (:func:`capture_rng`, :func:`restore_rng`);
- a fixed intra-op thread count (reduction order depends on it), :func:`configure`;
- ``torch.use_deterministic_algorithms`` (on CPU nearly free: only a few scatter-type kernels have a
  slower deterministic variant); on CUDA it is warn-only, because some kernels this project uses
  (e.g. ``grid_sample`` backward) have no deterministic CUDA implementation. Its companion
  ``torch.utils.deterministic.fill_uninitialized_memory`` (default on: every ``torch.empty`` is filled
  with NaN, a debugging aid that cannot change the result of a correct program) is switched off:
  it was 8 % of an embedded teacher step (3,040 fills per step; docs/decisions.md);
- data order and augmentation independent of the worker processes: see
  :mod:`umdepth.training.data_order`, which derives each item's randomness from
  ``(seed, epoch, index)`` with :func:`derive_seed`.

OpenMP's wait policy does not change results but decides the speed: ``OMP_WAIT_POLICY=PASSIVE`` alone
puts idle threads to sleep at once, and every parallel op then waits for them to wake (an embedded
teacher step 2.3x slower on 2 quiet cores); ``GOMP_SPINCOUNT=10000`` lets them spin briefly first. Both
are read when OpenMP starts (before ``import torch``), so they can only be advised here
(:func:`configure` returns the advice); the Makefile exports both.
"""

from __future__ import annotations

import contextlib
import os
import random
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.utils.deterministic  # noqa: F401  (the fill_uninitialized_memory switch)

from umdepth import allocator
from umdepth.seeding import derive_seed

__all__ = [
    "derive_seed",
    "seed_everything",
    "DeterminismSettings",
    "available_cores",
    "cores_per_process",
    "configure",
    "restore_settings",
    "capture_rng",
    "restore_rng",
    "rng_fork",
    "worker_init_fn",
]


def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's global generator and torch (CPU and every CUDA device).

    Call it before building the model so the weight init is reproducible.
    """
    random.seed(seed)
    np.random.seed(seed % 2**32)  # numpy's legacy seed is 32-bit
    torch.manual_seed(seed)


@dataclass(frozen=True)
class DeterminismSettings:
    """The process-wide settings in force (returned by :func:`configure` to allow restoring them)."""

    threads: int
    deterministic: bool
    warn_only: bool
    cudnn_deterministic: bool
    cudnn_benchmark: bool
    fill_uninitialized_memory: bool = True
    advice: tuple[str, ...] = ()


def _current() -> DeterminismSettings:
    return DeterminismSettings(
        threads=torch.get_num_threads(),
        deterministic=torch.are_deterministic_algorithms_enabled(),
        warn_only=torch.is_deterministic_algorithms_warn_only_enabled(),
        cudnn_deterministic=torch.backends.cudnn.deterministic,
        cudnn_benchmark=torch.backends.cudnn.benchmark,
        fill_uninitialized_memory=_get_fill(),
    )


def _get_fill() -> bool:
    return bool(torch.utils.deterministic.fill_uninitialized_memory)


def _set_fill(mode: bool) -> None:
    torch.utils.deterministic.fill_uninitialized_memory = bool(mode)


def _set_deterministic(mode: bool, *, warn_only: bool) -> None:
    """``torch.use_deterministic_algorithms`` for eager mode, without importing torch._inductor.

    The public function first imports ``torch._inductor.config`` (which imports torch._dynamo: 1.4 s
    per process, measured) only to set inductor's own flag; nothing here compiles, so the eager flag is
    set directly where torch exposes it, and through the public function otherwise (and whenever the
    inductor config is already imported, so the two never disagree).
    """
    import sys

    setter = getattr(torch._C, "_set_deterministic_algorithms", None)
    if setter is None or "torch._inductor.config" in sys.modules:
        torch.use_deterministic_algorithms(mode, warn_only=warn_only)
        return
    setter(mode, warn_only=warn_only)


def available_cores() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, else ``os.cpu_count()``)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def cores_per_process() -> int:
    """:func:`available_cores` divided among the processes torchrun starts on this machine (``LOCAL_WORLD_SIZE``)."""
    try:
        processes = max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    except ValueError:
        processes = 1
    return max(1, available_cores() // processes)


def configure(
    *, threads: int, deterministic: bool, device: torch.device | str = "cpu", retain_freed_memory: bool = False
) -> DeterminismSettings:
    """Set the thread count and determinism flags for a run on ``device``.

    Args:
        threads: torch intra-op threads (results depend on it: reductions split across threads).
        deterministic: enable deterministic algorithms (strict on CPU, warn-only on CUDA) and
            cuDNN determinism (``benchmark`` off: its autotuner may pick different kernels per run).
        device: where the run computes.
        retain_freed_memory: :func:`umdepth.allocator.retain_freed_memory` (process-wide until exit, not
            undone by :func:`restore_settings`; it changes speed only, never a result).

    Returns:
        The settings that were in force BEFORE the call (pass them to :func:`restore_settings`),
        with ``advice`` listing environment variables worth setting before the next start.
    """
    if threads < 1:
        raise ValueError(f"threads: expected int >= 1, got {threads}")
    before = _current()
    dev = torch.device(device)
    torch.set_num_threads(threads)
    if retain_freed_memory:
        allocator.retain_freed_memory()
    if deterministic:
        if dev.type == "cuda":
            # cuBLAS reads this when its handle is created; set it for a deterministic matmul.
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        _set_deterministic(True, warn_only=dev.type != "cpu")
        _set_fill(False)
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False
    advice = []
    share = cores_per_process()
    if threads > share:
        advice.append(
            f"train.threads is {threads} but this process has {share} core(s) to itself: the threads share cores "
            "and wait for each other (bf16 weight gradients of the paper-size teacher 25x slower with 8 threads on "
            f"2 cores, measured); set train.threads: {share} (results depend on the thread count, so a resumed run "
            "keeps its value)"
        )
    if (
        threads > 1
        and os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE"
        and "GOMP_SPINCOUNT" not in os.environ
    ):
        advice.append(
            "set GOMP_SPINCOUNT=10000 before starting Python (with OMP_WAIT_POLICY=PASSIVE and no spin, every "
            "parallel op waits for sleeping threads to wake: a 2.3x slower step measured on 2 cores; "
            "the Makefile sets it)"
        )
    return DeterminismSettings(**{**before.__dict__, "advice": tuple(advice)})


def restore_settings(settings: DeterminismSettings) -> None:
    """Put back settings returned by :func:`configure` (used by tests sharing one process)."""
    torch.set_num_threads(settings.threads)
    _set_deterministic(settings.deterministic, warn_only=settings.warn_only)
    _set_fill(settings.fill_uninitialized_memory)
    torch.backends.cudnn.deterministic = settings.cudnn_deterministic
    torch.backends.cudnn.benchmark = settings.cudnn_benchmark


def capture_rng() -> dict[str, Any]:
    """The states of every global generator, in a form ``torch.load(weights_only=True)`` accepts."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else [],
    }
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Restore states written by :func:`capture_rng`.

    Raises:
        KeyError: if a generator's state is missing.
    """
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    npst = state["numpy"]
    np.random.set_state(
        (npst["kind"], npst["keys"].numpy().astype(np.uint32), npst["pos"], npst["has_gauss"], npst["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


@contextlib.contextmanager
def rng_fork() -> Iterator[None]:
    """Run a block without disturbing the global CPU generators (python, numpy, torch CPU).

    The training loop runs validation inside it, so validating (or not, or at other steps) never
    changes the random draws of training.
    """
    py, npst, th = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(py)
        np.random.set_state(npst)
        torch.set_rng_state(th)


def worker_init_fn(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: seed python and numpy from the worker's torch seed.

    Torch seeds each worker with ``base_seed + worker_id`` (``base_seed`` drawn from the loader's
    ``generator``), but leaves python ``random`` and numpy as forked from the parent (every worker
    would draw the same numbers). Items produced through
    :class:`umdepth.training.data_order.SeededItems` are reseeded per item anyway; this covers
    randomness outside ``__getitem__``.
    """
    seed = torch.initial_seed()
    random.seed(seed)
    np.random.seed(seed % 2**32)
