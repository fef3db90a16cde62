"""Data loading vs consumption: images/s of the training DataLoader vs images/s of the training step.

Target: the loader delivers at least 3x what the step consumes. One case per run
(``teacher``, ``student``) at the size and batch of ``training.<run>`` in ``/work/main/params.yaml``:

- ``loader nw=0`` (baseline) and ``loader nw=2``: the loop's own loader
  (:func:`umdepth.training.data_order.make_train_loader`) over the run's own training items --
  :func:`umdepth.stages.common.train_dataset` (KITTI raw, the run's flip / colour augmentation), for
  the student wrapped in :class:`~umdepth.training.student_step.StudentItems` (matching flags and
  the cached DIS flow, read from a flow cache computed like ``prepare_flow``'s);
- ``step fp32`` and ``step bf16+cl``: the loop step of :mod:`benchmarks.bench_training` on a
  pre-collated batch of the same shape (what the loader has to keep up with).

Every call handles the same number of images (:data:`STEPS_PER_CALL` batches), so ``x baseline`` of a
step variant is its images/s over the single-process loader's. A loader call builds a fresh loader
(its worker processes start inside the call: a real run starts them once, so the median is
pessimistic for ``nw=2``); ``info.images_per_s`` is the steady rate, from the first batch's arrival
to the last (worker start excluded), and ``info.images_per_s_incl_start`` the rate over the call.

The data: a small synthetic KITTI raw world rendered on the fly by the real prepare stage
(:func:`umdepth.data.prepare.prepare_kitti_raw`, native size and scene of the params) into a temp
folder (removed at exit), laid out as ``artifacts/prepare_kitti_raw`` so that ``train_dataset`` reads
its manifest as in a run. Nothing outside the temp folder is read.

Run: ``OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m benchmarks --only loader`` (``--quick``: a few
frames at 64 x 64, tiny networks).
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmarks.bench_training import LoopStep, build_setup, embedded_params
from benchmarks.harness import Case, Variant
from umdepth.config import Params

__all__ = ["STEPS_PER_CALL", "synthetic_kitti_world", "training_items", "cases"]

#: batches per timed call (loader) = steps per timed call (step)
STEPS_PER_CALL = 3
_WORLD: dict[str, Path] = {}


@contextlib.contextmanager
def _cwd(path: Path) -> Iterator[None]:
    # The stages resolve artifacts/ against the working directory (umdepth.stages.runs.ARTIFACTS).
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def synthetic_kitti_world(
    params: Params, *, frames_per_drive: int = 10, drives: int = 3, height: int | None = None, width: int | None = None
) -> Path:
    """Render a small synthetic KITTI raw set with the real prepare stage into a temp folder (cached).

    Returns:
        The temp folder, holding ``artifacts/prepare_kitti_raw`` (manifest, splits, GT, dataset).
    """
    syn = params.data.synthetic
    raw = dataclasses.replace(
        syn.kitti_raw, dates=syn.kitti_raw.dates[:1], drives_per_date=drives, frames_per_drive=frames_per_drive,
        test_drives=1, stereo=False, truth_flow=False, height=height or syn.kitti_raw.height,
        width=width or syn.kitti_raw.width,
    )  # fmt: skip
    key = repr(raw)
    if key in _WORLD:
        return _WORLD[key]
    from umdepth.data.prepare import prepare_kitti_raw
    from umdepth.stages.runs import prepare_dir

    base = Path(tempfile.mkdtemp(prefix="umdepth_bench_loader_"))
    atexit.register(shutil.rmtree, base, True)
    data = dataclasses.replace(
        params.data,
        kitti_raw=dataclasses.replace(params.data.kitti_raw, source="synthetic"),
        synthetic=dataclasses.replace(syn, kitti_raw=raw, workers=0),
    )
    with _cwd(base):
        prepare_kitti_raw(data, prepare_dir("kitti_raw"), progress=False)
    _WORLD[key] = base
    return base


def training_items(params: Params, run: str, world: Path, *, height: int, width: int) -> Any:
    """The items the ``train_<run>`` stage trains on, built as ``umdepth/stages/train.py`` builds them."""
    from umdepth.models.flow import build_flow_provider
    from umdepth.stages.common import frame_ids_of, train_dataset
    from umdepth.stages.runs import flow_dir
    from umdepth.training.flow_cache import compute_flow_cache
    from umdepth.training.student_step import StudentItems

    cfg = params.training.teacher if run == "teacher" else params.training.student
    with _cwd(world):
        items = train_dataset("kitti_raw", cfg, height=height, width=width, is_train=True, seed=cfg.train.seed)
        if run == "teacher":
            return items
        cache = None
        if "triplet" in cfg.objective.terms:
            cache = (world / flow_dir("kitti", width, height)).resolve()
            raw = train_dataset(
                "kitti_raw",
                cfg,
                height=height,
                width=width,
                is_train=False,
                seed=None,
                frame_ids=frame_ids_of(cfg, extra=params.flow_cache.source_ids),
            )
            compute_flow_cache(
                raw, build_flow_provider(params.models.flow), cache, config=params.flow_cache, progress=False
            )
        return StudentItems(items, cache, seed=cfg.train.seed, matching=cfg.matching)


def _loader_variant(items: Any, batch: int, workers: int, seed: int, name: str) -> Variant:
    from umdepth.training.data_order import make_train_loader

    n_items = len(items)
    per_epoch = max(n_items // batch, 1)
    info: dict[str, Any] = {"num_workers": workers, "images_per_call": batch * STEPS_PER_CALL, "items": n_items}
    steady: list[float] = []
    whole: list[float] = []
    calls = [0]

    def run(_: Any) -> None:
        # a fresh loader at another start step each call (not the same items every time)
        start = (calls[0] * STEPS_PER_CALL) % (per_epoch * 4)
        calls[0] += 1
        t0 = time.perf_counter()
        loader = make_train_loader(
            items,
            batch_size=batch,
            samples_per_epoch=per_epoch * batch,
            seed=seed,
            start_step=start,
            total_steps=start + STEPS_PER_CALL,
            num_workers=workers,
        )
        got = 0
        t_first = t0
        for i, b in enumerate(loader):
            if i == 0:
                t_first = time.perf_counter()
            got += 1
        t1 = time.perf_counter()
        if got != STEPS_PER_CALL:
            raise RuntimeError(f"bench_loader: expected {STEPS_PER_CALL} batches, got {got}")
        whole.append(t1 - t0)
        if got > 1:
            steady.append((t1 - t_first) / (got - 1))
        info["images_per_s_incl_start"] = round(batch * STEPS_PER_CALL / statistics.median(whole), 2)
        if steady:
            info["images_per_s"] = round(batch / statistics.median(steady), 2)

    return Variant(name=name, fn=run, info=info)


def _step_variant(
    params: Params,
    run: str,
    height: int,
    width: int,
    batch: int,
    precision: str,
    channels_last: bool,
    name: str,
    tiny: bool,
) -> Variant:
    info: dict[str, Any] = {
        "precision": precision,
        "channels_last": channels_last,
        "images_per_call": batch * STEPS_PER_CALL,
    }
    times: list[float] = []

    def setup() -> LoopStep:
        return LoopStep(
            build_setup(params, run, height=height, width=width, batch_size=batch, tiny=tiny),
            precision=precision,
            channels_last=channels_last,
        )

    def call(step: LoopStep) -> None:
        for _ in range(STEPS_PER_CALL):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        timed = times[STEPS_PER_CALL:] or times  # the first call (warm-up) initialises Adam's state
        info["images_per_s"] = round(batch / statistics.median(timed), 2)
        if step.non_finite is not None:
            info["non_finite"] = step.non_finite
        if step.grads_sanitized:
            info["steps_with_non_finite_grads"] = step.grads_sanitized

    return Variant(name=name, fn=call, setup=setup, info=info)


def loader_case(
    params: Params,
    run: str,
    *,
    world: Path,
    height: int,
    width: int,
    batch: int,
    tiny: bool = False,
    repeats: int = 3,
    workers: tuple[int, ...] = (0, 2),
) -> Case:
    items = training_items(params, run, world, height=height, width=width)
    seed = (params.training.teacher if run == "teacher" else params.training.student).train.seed
    variants = [_loader_variant(items, batch, w, seed, f"loader nw={w}") for w in workers]
    variants += [
        _step_variant(params, run, height, width, batch, "fp32", False, "step fp32", tiny),
        _step_variant(params, run, height, width, batch, "bf16", True, "step bf16+cl", tiny),
    ]
    info = {
        "input": [batch, 3, height, width],
        "items": len(items),
        "steps_per_call": STEPS_PER_CALL,
        "profile": params.profile,
        "note": "x baseline of a step variant = its images/s / the nw=0 loader's (equal images per call)",
    }
    return Case(
        name=f"loader {run} {params.profile} {batch}x{height}x{width}",
        variants=variants,
        repeats=repeats,
        warmup=1,
        info=info,
        target="loader images/s >= 3x step images/s",
    )


def cases(quick: bool) -> list[Case]:
    params = embedded_params()
    if quick:
        world = synthetic_kitti_world(params, frames_per_drive=4, drives=2, height=64, width=64)
        return [
            loader_case(params, run, world=world, height=64, width=64, batch=1, tiny=True, repeats=1)
            for run in ("teacher", "student")
        ]
    world = synthetic_kitti_world(params)
    out = []
    for run in ("teacher", "student"):
        cfg = params.training.teacher if run == "teacher" else params.training.student
        out.append(
            loader_case(
                params, run, world=world, height=cfg.height, width=cfg.width, batch=cfg.train.batch_size, repeats=3
            )
        )
    return out
