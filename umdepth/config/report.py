"""The ``report`` section: what the default report mapping declares (models, labels, seeds, datasets)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from umdepth.config.schema import ConfigError, spec

__all__ = ["RowDecl", "ReportConfig"]


@dataclass(frozen=True)
class RowDecl:
    model: str = spec(doc="evaluate/<model> folder")
    label: str = spec(doc="row label")
    train: str = spec("", doc="training flags (M/S/F)")


def _decls(*rows: tuple[str, str, str]) -> Any:
    """A ``tuple[RowDecl, ...]`` field defaulting to ``rows`` (model, label, train)."""
    return spec(
        default_factory=lambda: tuple(RowDecl(*r) for r in rows),
        doc="rows: model (evaluate/<model>), label, train flags",
    )


@dataclass(frozen=True)
class ReportConfig:
    """The ``report`` params section: what the default mapping declares (model names, seeds, datasets).

    The stage names are those of dvc.yaml; change them here, not in code. A fully custom mapping can be
    given as YAML instead (``umdepth report build --mapping FILE``; start from ``umdepth report mapping``).
    A paper profile would set, e.g.::

        report:
          kitti_dataset: KITTI Eigen
          cityscapes_dataset: Cityscapes
          odometry_dataset: KITTI Odometry
          extra_resolutions: [1024x320]
          seeds: [0, 1, 2]
    """

    kitti_dataset: str = spec("synthetic-KITTI", doc="dataset label of the Table I / IV / regions rows")
    cityscapes_dataset: str = spec("synthetic-Cityscapes", doc="dataset label of the Table II rows")
    odometry_dataset: str = spec("synthetic-KITTI-Odometry", doc="dataset label of the Table III rows")
    kitti_rows: tuple[RowDecl, ...] = _decls(
        ("teacher", "Monodepth2-like (teacher)", ""),
        ("manydepth", "ManyDepth-like", "M"),
        ("student", "UM-Depth (ours)", "M F"),
    )
    extra_resolutions: tuple[str, ...] = spec(
        (), doc="further KITTI resolutions trained ('1024x320'): Table I rows also read <model>_<WxH>"
    )
    cityscapes_rows: tuple[RowDecl, ...] = _decls(
        ("cityscapes_teacher", "Monodepth2-like (teacher)", ""),
        ("cityscapes_manydepth", "ManyDepth-like", "M"),
        ("cityscapes_student", "UM-Depth (ours)", "M F"),
    )
    odometry_rows: tuple[RowDecl, ...] = _decls(
        ("odometry_teacher", "Monodepth2-like pose (teacher)", ""), ("odometry", "UM-Depth (ours)", "M F")
    )
    ablation_rows: tuple[RowDecl, ...] = _decls(
        ("ablation_no_flow", "w/o Optical Flow", ""),
        ("ablation_no_uncertainty", "w/o Uncertainty (no refine)", ""),
        ("ablation_uncertainty_no_refine", "w/ Uncertainty (no refine)", ""),
        ("ablation_no_prompt", "w/o Prompt", ""),
        ("ablation_resnet34", "w/ ResNet34 Encoder", ""),
        ("student", "UM-Depth (full)", "M F"),
    )
    ablation_reference: str = spec("student", doc="model of the ablation row every other row is compared with")
    seeds: tuple[int, ...] = spec(
        (), min=0, doc="seeds of the compared rows (ablations + seeded_models); empty: one run each"
    )
    seeded_models: tuple[str, ...] = spec(
        ("manydepth", "student"), doc="Table I/II/III models that also run with every seed"
    )
    region_models: tuple[str, ...] = spec(
        ("teacher", "manydepth", "student"), doc="Table I models in the per-region table"
    )
    uncertainty_models: tuple[str, ...] = spec(
        ("student", "ablation_uncertainty_no_refine"), doc="models in the uncertainty table"
    )
    motion_models: tuple[str, ...] = spec(
        ("student",),
        doc="models in the motion-mask table and figure (their evaluation stores M_flow: students trained with the "
        "triplet term)",
    )
    qualitative_images: tuple[int, ...] = spec((0, 1, 2), min=0, doc="fixed test images of the qualitative figures")
    curve_stages: tuple[str, ...] = spec(
        ("train_teacher", "train_student"), doc="stages whose training curves are drawn"
    )
    error_max: float = spec(0.3, min=0.0, min_exclusive=True, doc="top of the error-map colour scale")

    def validate(self) -> None:
        models = [r.model for r in self.ablation_rows]
        if self.ablation_rows and self.ablation_reference not in models:
            raise ConfigError(
                f"ablation_reference: expected one of the ablation models {models}, got {self.ablation_reference!r}"
            )
