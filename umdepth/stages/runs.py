"""Where every run and every evaluated model of the pipeline lives (the artifact layout of dvc.yaml).

Training runs (``artifacts/`` relative to the repository root; the DVC stage name in brackets)::

    train_teacher/                       [train_teacher]             the Monodepth2-like row
    train_teacher_<WxH>/                 [train_teacher_hires@<WxH>]
    train_student/seed<k>/               [train_student@<k>]         full UM-Depth, one folder per seed
    train_baseline/<name>/seed<k>/       [train_baseline@<name>-<k>] ManyDepth-like
    train_ablation/<row>/seed<k>/        [train_ablation@<row>-<k>]  Table IV rows
    train_hires/<model>_<WxH>/seed<k>/   [train_student_hires@<WxH>-<k>, train_baseline_hires@<name>-<WxH>-<k>]
    train_odometry/                      [train_odometry]            + pose_net.pt, trajectories/<NN>.txt
    train_cityscapes/                    [train_cityscapes]
    train_cityscapes_baseline/<name>/    [train_cityscapes_baseline@<name>]

Each run folder holds ``checkpoints/`` (persist), ``model.pt``, ``metrics.json`` (the loop's, plus
``val_untrained``), ``train_log.jsonl`` (persist), ``train_log.csv`` and ``val_log.csv`` (dvc plots).

Evaluated models (the report's names, :mod:`umdepth.reporting.mapping`): ``artifacts/evaluate/<model>``
or ``<model>@seed<k>`` for the seeded ones (student, manydepth, every ablation, and their extra
resolutions ``<model>_<WxH>``). :func:`model_source` maps a model name to its run and network.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from umdepth.schema import ConfigError
from umdepth.stages.sections import parse_resolution

#: Folder of ``artifacts/`` holding the evaluated models (the report reads it).
EVALUATE_DIR = "evaluate"


def seed_artifact(model: str, seed: int) -> str:
    """Artifact name of one seed of a model: ``<model>@seed<k>``."""
    return f"{model}@seed{seed}"


__all__ = [
    "ARTIFACTS",
    "RunRef",
    "ModelSource",
    "prepare_dir",
    "flow_dir",
    "teacher_run",
    "student_run",
    "odometry_run",
    "cityscapes_run",
    "model_source",
    "evaluate_dir",
    "FLOW_SETS",
]

ARTIFACTS = Path("artifacts")
RunKind = Literal["student", "baseline", "ablation"]
Network = Literal["teacher", "student", "pose"]
DatasetName = Literal["kitti", "cityscapes", "odometry"]

#: Flow caches of prepare_flow@<set>: set -> (prepare stage dataset, training section).
FLOW_SETS: dict[str, tuple[str, str]] = {
    "kitti": ("kitti_raw", "student"),
    "odometry": ("odometry", "odometry"),
    "cityscapes": ("cityscapes", "cityscapes"),
}


@dataclass(frozen=True)
class RunRef:
    """One training run: its DVC stage name (also the checkpoints' and MLflow's), folder and seed."""

    stage: str
    directory: Path
    seed: int | None = None
    resolution: str | None = None  # "WxH" for the extra KITTI resolutions, None = the section's own

    @property
    def weights(self) -> Path:
        return self.directory / "model.pt"


@dataclass(frozen=True)
class ModelSource:
    """What ``evaluate`` scores for one report model."""

    model: str  # the report's model name (without @seed)
    artifact: str  # evaluate/<artifact>: model or model@seed<k>
    run: RunRef
    network: Network
    dataset: DatasetName


def prepare_dir(dataset: str) -> Path:
    """``artifacts/prepare_<dataset>`` (kitti_raw, odometry, cityscapes)."""
    return ARTIFACTS / f"prepare_{dataset}"


def flow_dir(flow_set: str, width: int, height: int) -> Path:
    """``artifacts/prepare_flow/<set>/<W>x<H>``: the flow cache of one training size."""
    return ARTIFACTS / "prepare_flow" / flow_set / f"{int(width)}x{int(height)}"


def teacher_run(resolution: str | None = None) -> RunRef:
    if resolution is None:
        return RunRef("train_teacher", ARTIFACTS / "train_teacher")
    return RunRef(f"train_teacher_hires@{resolution}", ARTIFACTS / f"train_teacher_{resolution}", resolution=resolution)


def student_run(kind: RunKind, name: str, seed: int, resolution: str | None = None) -> RunRef:
    """A seeded KITTI student-type run: ``student`` (name ignored), a baseline or an ablation row."""
    if resolution is not None:
        if kind == "ablation":
            raise ConfigError("report.extra_resolutions: ablations train at the main resolution only")
        model = "student" if kind == "student" else name
        stage = (
            f"train_student_hires@{resolution}-{seed}"
            if kind == "student"
            else f"train_baseline_hires@{name}-{resolution}-{seed}"
        )
        return RunRef(stage, ARTIFACTS / "train_hires" / f"{model}_{resolution}" / f"seed{seed}", seed, resolution)
    if kind == "student":
        return RunRef(f"train_student@{seed}", ARTIFACTS / "train_student" / f"seed{seed}", seed)
    return RunRef(f"train_{kind}@{name}-{seed}", ARTIFACTS / f"train_{kind}" / name / f"seed{seed}", seed)


def odometry_run() -> RunRef:
    return RunRef("train_odometry", ARTIFACTS / "train_odometry")


def cityscapes_run(baseline: str | None = None) -> RunRef:
    if baseline is None:
        return RunRef("train_cityscapes", ARTIFACTS / "train_cityscapes")
    return RunRef(f"train_cityscapes_baseline@{baseline}", ARTIFACTS / "train_cityscapes_baseline" / baseline)


def evaluate_dir(artifact: str) -> Path:
    """``artifacts/evaluate/<artifact>``."""
    return ARTIFACTS / EVALUATE_DIR / artifact


def _split_resolution(model: str) -> tuple[str, str | None]:
    base, _, tail = model.rpartition("_")
    if base and "x" in tail:
        try:
            parse_resolution(tail)
        except ConfigError:
            return model, None
        return base, tail
    return model, None


def model_source(model: str, seed: int | None = None) -> ModelSource:
    """The run and network behind a report model (``evaluate/<model>[@seed<k>]``).

    Raises:
        ConfigError: an unknown model name, or a seed missing / given where it does not belong.
    """
    seeded_kinds = {"student": "student", "manydepth": "baseline"}
    base, resolution = _split_resolution(model)
    needs_seed = base in seeded_kinds or base.startswith("ablation_")
    if needs_seed and seed is None:
        raise ConfigError(f"model {model!r}: a compared (seeded) model needs a seed")
    if not needs_seed and seed is not None:
        raise ConfigError(f"model {model!r}: not a seeded model, got seed {seed}")
    artifact = seed_artifact(model, seed) if seed is not None else model
    if base == "teacher":
        return ModelSource(model, artifact, teacher_run(resolution), "teacher", "kitti")
    if base in seeded_kinds:
        return ModelSource(model, artifact, student_run(seeded_kinds[base], base, seed, resolution), "student", "kitti")  # type: ignore[arg-type]
    if resolution is None:
        if base.startswith("ablation_"):
            return ModelSource(
                model, artifact, student_run("ablation", base[len("ablation_") :], seed), "student", "kitti"
            )  # type: ignore[arg-type]
        fixed = {
            "cityscapes_teacher": (cityscapes_run(), "teacher", "cityscapes"),
            "cityscapes_student": (cityscapes_run(), "student", "cityscapes"),
            "cityscapes_manydepth": (cityscapes_run("manydepth"), "student", "cityscapes"),
            "odometry": (odometry_run(), "pose", "odometry"),
            "odometry_teacher": (teacher_run(), "pose", "odometry"),
        }
        if base in fixed:
            run, network, dataset = fixed[base]
            return ModelSource(model, artifact, run, network, dataset)  # type: ignore[arg-type]
    raise ConfigError(f"model {model!r}: not a model of the pipeline (see umdepth/stages/runs.py)")
