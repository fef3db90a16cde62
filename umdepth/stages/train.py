"""The training stages: ``train_teacher``, ``train_student``, ``train_baseline``, ``train_ablation``,
``train_cityscapes`` (``train_odometry``: :mod:`umdepth.stages.train_odometry`) (+ ``train_cityscapes_baseline``
and the extra KITTI resolutions).

Every stage builds its networks and step from the params sections, calls the one training loop
(:func:`umdepth.training.train`) and leaves the run folder of :mod:`umdepth.stages.runs`. On top of
the loop, a stage:

- **resumes or starts over**: an interrupted run (killed, or failed) whose newest checkpoint has the
  run's whole identity (params hash, the code it imported, the data it reads:
  :mod:`umdepth.stages.identity`) resumes from it; anything else starts over and prints why ("code
  changed since the checkpoint: umdepth/losses (photometric.py); starting from step 0"). A finished
  run is never resumed: DVC re-runs it only when an input changed or under ``dvc repro -f``.
  ``checkpoints/`` is resume state, not a DVC output: DVC neither deletes nor caches it;
- **measures the untrained network**: the validator runs once on the initialised model (step 0, under
  the loop's own ``rng_fork`` rule, so training draws nothing differently); ``metrics.json`` gets
  ``val_untrained`` next to the loop's final ``val``;
- **writes** ``train_log.jsonl`` (+ CSV copies for ``dvc plots``) from a ``StepEnd`` callback, published
  only when the run finished (the outputs are ``persist: true``: a failing run leaves the previous
  run's files in place, and each is replaced atomically on success);
- **stores the model description** (``params["model"]``) so ``umdepth predict`` and ``evaluate``
  can rebuild the network from ``model.pt``;
- **logs** one MLflow run (params, per-step terms via the loop, final metrics, tags stage / profile /
  seed / model).

The params hash covers what changes the result: the data section of the dataset, the model
description, objective, step, matching, augmentation, validation and the train section without its
logging knobs, and the SHA-256 of the teacher weights the run starts from.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from umdepth.atomic import write_json
from umdepth.config import Params
from umdepth.schema import to_dict
from umdepth.stages.common import TrainLog, hashable_train, kitti_split_dataset, train_dataset
from umdepth.stages.runs import RunRef, cityscapes_run, flow_dir, prepare_dir, student_run, teacher_run
from umdepth.stages.sections import StudentRunConfig, TeacherRunConfig, VariantConfig, parse_resolution
from umdepth.tracking import params_hash, start_run

__all__ = [
    "run_train_teacher",
    "run_train_student",
    "run_train_cityscapes",
    "data_params",
    "file_digest",
    "untrained_metrics",
]


_DATA_KEYS = {"kitti_raw": "kitti_raw", "odometry": "odometry", "cityscapes": "cityscapes"}


def data_params(params: Params, dataset: str) -> dict[str, Any]:
    """The data params a run on ``dataset`` depends on (its source section; the world if synthetic)."""
    src = getattr(params.data, _DATA_KEYS[dataset])
    out: dict[str, Any] = {"source": to_dict(src)}
    if src.source == "synthetic":
        syn = params.data.synthetic
        out["synthetic"] = {"seed": syn.seed, "scene": to_dict(syn.scene), dataset: to_dict(getattr(syn, dataset))}
    return out


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file (the teacher weights a run starts from enter its params hash)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def untrained_metrics(validate: Callable[[nn.Module, int], Mapping[str, float]], model: nn.Module) -> dict[str, float]:
    """The validator on the untrained model: eval mode, no grad, the global RNG untouched (restored)."""
    from umdepth.training.determinism import rng_fork

    modes = [(m, m.training) for m in model.modules()]
    model.eval()
    try:
        with rng_fork(), torch.no_grad():
            return {str(k): float(v) for k, v in validate(model, 0).items()}
    finally:
        for m, mode in modes:
            m.training = mode


#: Written into ``checkpoints/`` once a run has left ``model.pt`` and ``metrics.json``: a finished run.
FINISHED_MARKER = "finished.json"


def _say(message: str) -> None:
    print(message, flush=True)


def _resume_mode(run: RunRef, phash: str, identity: Mapping[str, Any]) -> tuple[bool | str, int | None]:
    """``("auto", step)`` to resume the newest checkpoint; ``(False, None)`` to start over (and why, printed).

    A checkpoint is resumed only when it belongs to an interrupted run of the same identity: the same
    stage and params hash, the same code (every source file of ours the run imported) and the same
    data (:mod:`umdepth.stages.identity`). A run that finished is never resumed: DVC re-runs a
    finished stage only when one of its inputs changed or under ``dvc repro -f``, and both mean "train
    again", not "hand back the old weights".
    """
    from umdepth.stages.identity import identity_changes
    from umdepth.training import checkpoint as ckpt

    ckpt_dir = run.directory / "checkpoints"
    marker = ckpt_dir / FINISHED_MARKER
    latest = ckpt.find_latest(ckpt_dir)
    if latest is None:
        marker.unlink(missing_ok=True)
        return "auto", None
    reasons = []
    if latest.payload.get("stage") != run.stage:
        reasons.append(f"the checkpoint belongs to stage {latest.payload.get('stage')!r}")
    if latest.payload.get("params_hash") != phash:
        reasons.append(f"params changed since the checkpoint (hash {latest.payload.get('params_hash')}, now {phash})")
    reasons += identity_changes(latest.payload.get("identity"), identity)
    if marker.is_file():
        why = (
            "; ".join(reasons)
            if reasons
            else "none of its params, code or data changed (dvc repro -f, or another dependency)"
        )
        reasons = [f"the run in {run.directory} finished at step {latest.step} and the stage runs again: {why}"]
    if reasons:
        _say(f"{run.stage}: " + "; ".join(reasons) + "; starting from step 0")
        marker.unlink(missing_ok=True)
        return False, None
    _say(f"{run.stage}: resuming the interrupted run from step {latest.step} ({latest.path})")
    return "auto", int(latest.step)


def _fit(
    params: Params,
    run: RunRef,
    system: nn.Module,
    step_fn: Any,
    items: Any,
    train_cfg: Any,
    run_params: dict[str, Any],
    *,
    validate: Callable[[nn.Module, int], Mapping[str, float]] | None,
    tags: Mapping[str, Any],
    data: Mapping[str, Path],
) -> Any:
    """Train with resume / restart, the untrained validation, the train log and one MLflow run.

    ``data``: the folders the run reads (name -> path); their content digests are part of the run's
    identity, with the code it imported.
    """
    from umdepth.stages.identity import code_digests, tree_digest
    from umdepth.training import train
    from umdepth.training.determinism import configure
    from umdepth.training.loop import resolve_device

    run.directory.mkdir(parents=True, exist_ok=True)
    phash = params_hash(run_params)
    data_digests = {name: tree_digest(path) for name, path in sorted(data.items())}

    def identity() -> dict[str, Any]:
        return {"code": code_digests(), "data": data_digests}

    resume, resume_step = _resume_mode(run, phash, identity())
    device = resolve_device(train_cfg.device)
    configure(
        threads=train_cfg.threads,
        deterministic=train_cfg.deterministic,
        device=device,
        retain_freed_memory=train_cfg.retain_freed_memory,
    )
    tlog = TrainLog(run.directory, log_every=train_cfg.log_every, resume_step=resume_step)
    t0 = time.perf_counter()
    all_tags = {
        "umdepth.profile": params.profile,
        **({"umdepth.seed": run.seed} if run.seed is not None else {}),
        **tags,
    }
    with start_run(params.tracking, stage=run.stage, params=run_params, tags=all_tags) as tracker:
        untrained = None
        logged_validate = None
        if validate is not None:
            untrained = _previous_untrained(tlog) if resume_step is not None else None
            if untrained is None:
                untrained = untrained_metrics(validate, system.to(device))
                tlog.validation(0, untrained)
            tracker.log_metrics({f"val_untrained/{k}": v for k, v in untrained.items()}, step=0)

            def logged_validate(model: nn.Module, step: int) -> Mapping[str, float]:
                metrics = validate(model, step)
                tlog.validation(step, metrics)
                return metrics

        ok = False
        try:
            result = train(
                system,
                step_fn,
                items,
                train_cfg,
                run.directory,
                stage=run.stage,
                params=run_params,
                tracker=tracker,
                validate=logged_validate,
                resume=resume,
                callbacks=[tlog],
                identity=identity,
            )  # type: ignore[arg-type]
            ok = True
        finally:
            tlog.close(publish=ok)
        seconds = time.perf_counter() - t0
        metrics = json.loads(result.metrics.read_text(encoding="utf-8"))
        trained = result.steps - (result.resumed_from or 0)
        metrics.update(
            val_untrained=untrained,
            seconds=round(seconds, 2),
            resumed_from=result.resumed_from,
            params_hash=phash,
            seed=run.seed,
            profile=params.profile,
            steps_trained=trained,
        )
        write_json(result.metrics, metrics)
        write_json(run.directory / "checkpoints" / FINISHED_MARKER, {"step": result.steps, "params_hash": phash})
        tracker.log_metrics({"stage_seconds": seconds})
        tracker.log_artifact(tlog.path)
        tracker.log_model(result.weights)
    resumed = f" (resumed at step {result.resumed_from})" if result.resumed_from else ""
    print(
        f"{run.stage}: trained {trained} of {result.steps} steps{resumed} in {seconds:.1f} s -> {run.directory}"
        + (
            f"; val abs_rel untrained {untrained['abs_rel']:.4f}, "
            f"trained {result.val_metrics.get('abs_rel', float('nan')):.4f}"
            if untrained
            else ""
        )
    )
    return result


def _previous_untrained(tlog: TrainLog) -> dict[str, float] | None:
    for rec in tlog.records():
        if rec["step"] == 0 and any(k.startswith("val/") for k in rec):
            return {k[len("val/") :]: float(v) for k, v in rec.items() if k.startswith("val/") and v is not None}
    return None


def _sized(cfg: Any, resolution: str | None) -> Any:
    if resolution is None:
        return cfg
    w, h = parse_resolution(resolution, "report.extra_resolutions")
    return dataclasses.replace(cfg, height=h, width=w)


# ------------------------------------------------------------------------------ teacher ----
def run_train_teacher(params: Params, *, resolution: str | None = None) -> Any:
    """``train_teacher`` (or ``train_teacher_hires@<WxH>``): teacher + pose on KITTI raw."""
    from umdepth.losses import build_objective
    from umdepth.models.build import build_pose, build_teacher
    from umdepth.training.determinism import derive_seed, seed_everything
    from umdepth.training.student_system import model_description
    from umdepth.training.teacher_step import TeacherSystem, make_teacher_step
    from umdepth.training.validation import make_depth_validator

    cfg: TeacherRunConfig = _sized(params.training.teacher, resolution)
    run = teacher_run(resolution)
    models = params.models
    seed_everything(derive_seed(cfg.train.seed, "init"))  # the weight init is part of the seeded run
    system = TeacherSystem(build_teacher(models.teacher), build_pose(models.pose))
    items = train_dataset("kitti_raw", cfg, height=cfg.height, width=cfg.width, is_train=True, seed=cfg.train.seed)
    step = make_teacher_step(system, build_objective(cfg.objective), source_ids=cfg.source_ids)
    validate = None
    if cfg.validation is not None:
        validate = make_depth_validator(
            kitti_split_dataset("val", height=cfg.height, width=cfg.width, frame_ids=(0,)), cfg.validation
        )
    description = model_description(
        "teacher", teacher=models.teacher, pose=models.pose, height=cfg.height, width=cfg.width
    )
    run_params = {
        "stage": run.stage,
        "data": data_params(params, "kitti_raw"),
        "model": description,
        "objective": to_dict(cfg.objective),
        "source_ids": list(cfg.source_ids),
        "augment": to_dict(cfg.augment),
        "validation": to_dict(cfg.validation),
        "train": hashable_train(cfg.train),
    }
    return _fit(
        params,
        run,
        system,
        step,
        items,
        cfg.train,
        run_params,
        validate=validate,
        tags={"umdepth.model": "teacher"},
        data={"prepare_kitti_raw": prepare_dir("kitti_raw")},
    )


# ------------------------------------------------------------------------------ student ----
def _student_common(
    params: Params,
    run: RunRef,
    cfg: StudentRunConfig,
    dataset: str,
    flow_set: str,
    variant: VariantConfig | None,
    teacher_weights: Path | None,
    *,
    model_name: str,
    student_weights: Path | None = None,
) -> tuple[Any, Any, Any]:
    """Build, initialise and train one student-type run; returns (TrainResult, system, train set).

    ``student_weights``: a KITTI student-type run's ``model.pt`` to start the student from
    (``init_student_from_kitti``); its digest enters the params hash like the teacher's.
    """
    from umdepth.training.determinism import derive_seed, seed_everything
    from umdepth.training.student_step import StudentItems, make_student_step
    from umdepth.training.student_system import (
        build_student_system,
        calibrate_depth_range,
        init_from_teacher_run,
        init_student_from_run,
        model_description,
    )
    from umdepth.training.validation import make_depth_validator

    models = params.models
    student_cfg = variant.student_config(models.student) if variant is not None else models.student
    objective_cfg = variant.objective_config(cfg.objective) if variant is not None else cfg.objective
    seed_everything(derive_seed(cfg.train.seed, "init"))  # the init is part of the seeded run
    system = build_student_system(models.teacher, models.pose, student_cfg)
    teacher_ref = None
    if teacher_weights is not None:
        init_from_teacher_run(system, teacher_weights)
        teacher_ref = {"path": str(teacher_weights), "sha256": file_digest(teacher_weights)}
    student_ref = None
    if student_weights is not None:
        init_student_from_run(system, student_weights)
        student_ref = {"path": str(student_weights), "sha256": file_digest(student_weights)}
    train_set = train_dataset(dataset, cfg, height=cfg.height, width=cfg.width, is_train=True, seed=cfg.train.seed)
    if teacher_weights is not None or student_weights is not None:
        calibrate_depth_range(system, train_set)  # the range starts at the (trained) teacher's scale
    cache = flow_dir(flow_set, cfg.width, cfg.height) if "triplet" in objective_cfg.terms else None
    items = StudentItems(train_set, cache, seed=cfg.train.seed, matching=cfg.matching)
    step = make_student_step(system, objective_cfg, step_cfg=cfg.step)
    validate = None
    if cfg.validation is not None:
        if dataset != "kitti_raw":
            raise ValueError(
                f"training.{dataset}.validation: only the KITTI runs have a val split with depth GT; set it to null"
            )
        frames = (0, cfg.validation.lookup_id) if cfg.validation.network == "student" else (0,)
        validate = make_depth_validator(
            kitti_split_dataset("val", height=cfg.height, width=cfg.width, frame_ids=frames), cfg.validation
        )
    intrinsics = None
    if dataset == "cityscapes":  # the camera of the training images (KITTI's fixed K otherwise)
        frames, _ = train_set.load_frames(0)
        intrinsics = train_set.intrinsics(0, frames[0].shape[:2])
    description = model_description(
        "student",
        teacher=models.teacher,
        pose=models.pose,
        student=student_cfg,
        height=cfg.height,
        width=cfg.width,
        intrinsics=intrinsics,
        lookup_offset=cfg.step.lookup_id,
    )
    run_params = {
        "stage": run.stage,
        "data": data_params(params, dataset),
        "model": description,
        "objective": to_dict(objective_cfg),
        "student_step": to_dict(cfg.step),
        "matching": to_dict(cfg.matching),
        "augment": to_dict(cfg.augment),
        "validation": to_dict(cfg.validation),
        "train": hashable_train(cfg.train),
        "teacher_weights": teacher_ref,
        **({"student_weights": student_ref} if student_ref is not None else {}),
        "flow": None if cache is None else {"provider": to_dict(models.flow), "cache": to_dict(params.flow_cache)},
    }
    data = {f"prepare_{dataset}": prepare_dir(dataset)}
    if validate is not None and dataset != "kitti_raw":
        data["prepare_kitti_raw"] = prepare_dir("kitti_raw")
    if cache is not None:
        data["flow_cache"] = cache
    result = _fit(
        params,
        run,
        system,
        step,
        items,
        cfg.train,
        run_params,
        validate=validate,
        tags={"umdepth.model": model_name},
        data=data,
    )
    return result, system, train_set


def _seeded(cfg: StudentRunConfig, seed: int | None) -> StudentRunConfig:
    return cfg if seed is None else dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=int(seed)))


def run_train_student(
    params: Params, *, kind: str = "student", name: str = "student", seed: int, resolution: str | None = None
) -> Any:
    """``train_student@<seed>``, ``train_baseline@<name>-<seed>``, ``train_ablation@<row>-<seed>`` (+ hires).

    Args:
        kind: ``student`` (full UM-Depth), ``baseline`` (``baselines.<name>``) or ``ablation``
            (``ablations.<name>``).
        seed: replaces ``training.student.train.seed`` (one of ``report.seeds``).
        resolution: an extra KITTI resolution (``WxH``); teacher weights from ``train_teacher_hires@<WxH>``.
    """
    variant: VariantConfig | None = None
    if kind == "baseline":
        variant = getattr(params.baselines, name, None)
        model = name
    elif kind == "ablation":
        if name not in params.ablations:
            raise KeyError(f"ablations: no row {name!r} (rows: {', '.join(params.ablations)})")
        variant = params.ablations[name]
        model = f"ablation_{name}"
    elif kind == "student":
        model = "student"
    else:
        raise ValueError(f"kind: expected student, baseline or ablation, got {kind!r}")
    if kind == "baseline" and variant is None:
        raise KeyError(f"baselines: no baseline {name!r}")
    cfg = _seeded(_sized(params.training.student, resolution), seed)
    run = student_run(kind, name, seed, resolution)  # type: ignore[arg-type]
    teacher = teacher_run(resolution).weights if cfg.init_from_teacher else None
    result, _, _ = _student_common(
        params,
        run,
        cfg,
        "kitti_raw",
        "kitti",
        variant,
        teacher,
        model_name=model if resolution is None else f"{model}_{resolution}",
    )
    return result


#: The KITTI seed whose student-type run a Cityscapes / odometry run may start from (dvc.yaml names its model.pt).
KITTI_INIT_SEED = 0


def _kitti_student_weights(cfg: StudentRunConfig, baseline: str | None) -> Path | None:
    """The KITTI run's ``model.pt`` a run starts its student from (``init_student_from_kitti``), else None."""
    if not cfg.init_student_from_kitti:
        return None
    ref = (
        student_run("student", "student", KITTI_INIT_SEED)
        if baseline is None
        else student_run("baseline", baseline, KITTI_INIT_SEED)
    )
    return ref.weights


def run_train_cityscapes(params: Params, *, baseline: str | None = None) -> Any:
    """``train_cityscapes`` (full UM-Depth) or ``train_cityscapes_baseline@<name>`` on Cityscapes."""
    cfg = params.training.cityscapes
    variant = None
    if baseline is not None:
        variant = getattr(params.baselines, baseline, None)
        if variant is None:
            raise KeyError(f"baselines: no baseline {baseline!r}")
    run = cityscapes_run(baseline)
    teacher = teacher_run().weights if cfg.init_from_teacher else None
    result, _, _ = _student_common(
        params,
        run,
        cfg,
        "cityscapes",
        "cityscapes",
        variant,
        teacher,
        model_name="cityscapes_student" if baseline is None else f"cityscapes_{baseline}",
        student_weights=_kitti_student_weights(cfg, baseline),
    )
    return result
