"""The declared mapping of report cells to artifacts, and the artifact schema the stages must write.

The report never types a number: a measured cell is ``artifacts/evaluate/<model>/<file>`` →
dotted ``key``, declared here; a published cell is a row of ``published_tables.yaml``.

Artifact schema (what the pipeline stages write; paths relative to the artifacts root)
======================================================================================

``evaluate/<model>/metrics.json`` — depth evaluation of one model (written atomically)::

    {
      "abs_rel": float, "sq_rel": float, "rmse": float, "rmse_log": float,
      "a1": float, "a2": float, "a3": float,          # the protocol means (NaN written as null)
      "dataset": "synthetic-KITTI" | "KITTI Eigen" | "Cityscapes" | ...,   # named on every row
      "resolution": [width, height],                   # network input (a "WxH" string also accepted)
      "profile": "embedded" | "smoke" | "paper" | ...,
      "seed": int, "params_hash": str, "git_commit": str,
      "protocol": "eigen" | "cityscapes" | "dense" | ...,   # (evaluation CLI writes it) error maps use it
      "gt_path": "artifacts/prepare_data/.../gt_depth.npz", # optional: the GT the model was scored on
                                                     #   (relative to the repo root) — error maps
      "regions": {                                     # optional (synthetic world only)
        "all" | "dynamic" | "boundary" | "static" | "textureless" | "comoving":
            {"abs_rel": ..., ..., "a3": ..., "count": int, "n_images": int}
      },
      "uncertainty": {                                 # optional (models with an uncertainty head)
        "ause_abs_rel": float, "aurg_abs_rel": float, "ause_rmse": float, "aurg_rmse": float
      },                                               # (flat top-level ause_* keys, as written by
                                                       #  `umdepth evaluate depth`, are read too)
      "motion_mask": {                                 # optional (students trained with M_flow, synthetic truth)
        "iou": float, "precision": float, "recall": float,   # M_flow (eqs. (10)-(12)) vs the truth's
        "pred_fraction": float, "truth_fraction": float,     #   moving objects, pooled over the valid
        "tp": int, "fp": int, "fn": int, "pixels": int, "n_images": int, ...  # pixels of the test split
      }
    }

``evaluate/<model>/odometry.json`` — one entry per test sequence (keys as the sequence ids are
printed: ``"09"``, ``"10"``), plus the same provenance keys as above::

    {"09": {"t_err": %, "r_err": deg/100 m, "ate": m, ...}, "10": {...},
     "dataset": ..., "resolution": [w, h], "profile": ..., "seed": ..., "params_hash": ..., "git_commit": ...}

``evaluate/<model>/trajectories/<seq>_pred.txt`` and ``<seq>_gt.txt`` — optional, KITTI pose
format (12 numbers per line): the trajectory figure aligns and draws them.

``evaluate/<model>/predictions.npz`` — optional, for the qualitative figures: ``disp`` (N, h, w)
float32 (or ``depth``), ``names`` (N,) str (the GT's split lines), ``image_paths`` (N,) str (the
input images, relative to the repo root or absolute); the file written by
:func:`umdepth.evaluation.cli.save_predictions` plus ``image_paths``. Keep N small (the fixed
figure images), or the whole test split if it is small. Optional, for the map figures (all
(N, h, w) at the network's size unless noted): ``uncert`` float sigma^2 (eq. (16)), ``refine_mask``
bool M_u (eq. (20)), ``sparse_fractions`` (K,) with ``sparse_curve_<m>`` / ``sparse_oracle_<m>`` (K,)
(the split's mean sparsification curves, m = abs_rel, rmse); ``motion_mask`` bool M_flow (eq. (12),
True = moving), ``motion_valid`` bool, ``flow_residual`` float16 ||F - F_hat|| (px), ``motion_tau``
(N,) float (eq. (12)'s threshold), ``truth_dynamic`` bool (the synthetic truth's moving objects).

``<train_stage>/train_log.jsonl`` — optional, the training curves: one JSON object per logged step,
``{"step": int, "loss/total": float, "loss/<term>": float, ..., "lr": float}``. The training loop
(``umdepth.training.loop``) does not write it today (per-step losses go only to MLflow); without it
the curve figure falls back to ``<train_stage>/metrics.json`` (``{"stage", "step", "val", "train":
{"loss/<term>": last value}}``), which gives one point per term at the final step.

Seeds: a row with ``seeds = (0, 1, 2)`` reads ``evaluate/<model>@seed0`` … ``@seed2`` and shows
mean ± std; with no seeds it reads ``evaluate/<model>``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from umdepth.config.report import ReportConfig, RowDecl
from umdepth.schema import ConfigError, from_dict, spec, to_dict
from umdepth.stages.runs import EVALUATE_DIR, seed_artifact

__all__ = [
    "Column",
    "TableSpec",
    "TABLES",
    "TableId",
    "MeasuredRow",
    "QualitativeSpec",
    "FigureSpec",
    "ReportMapping",
    "RowDecl",
    "ReportConfig",
    "default_mapping",
    "load_mapping",
    "mapping_to_yaml",
    "seed_artifact",
    "EVALUATE_DIR",
]

TableId = Literal["I", "II", "III", "IV", "regions", "motion", "uncertainty"]


@dataclass(frozen=True)
class Column:
    """One metric column: ``id`` (also the published YAML's column id), header, artifact key."""

    id: str
    header: str
    key: str  # dotted path into the artifact JSON
    lower_is_better: bool = True
    fallback: str | None = None  # a second declared key, tried when ``key`` is absent
    ranked: bool = True  # False: a descriptive column (e.g. a pixel share) that has no "best" to bold


@dataclass(frozen=True)
class TableSpec:
    """The shape of one report table (which file each measured row is read from, decimals, ...)."""

    id: str
    title: str
    file: str  # metrics.json | odometry.json
    columns: tuple[Column, ...]
    decimals: int
    has_published: bool
    bar_columns: tuple[str, ...]
    note: str = ""  # printed under the table whenever it has rows
    # True: a null (NaN) value is an empty set (a ratio with nothing to count), printed "n/a", not a failure.
    nan_is_empty: bool = False


_DEPTH = (
    Column("abs_rel", "Abs Rel ↓", "abs_rel"),
    Column("sq_rel", "Sq Rel ↓", "sq_rel"),
    Column("rmse", "RMSE ↓", "rmse"),
    Column("rmse_log", "RMSE log ↓", "rmse_log"),
    Column("a1", "δ<1.25 ↑", "a1", False),
    Column("a2", "δ<1.25² ↑", "a2", False),
    Column("a3", "δ<1.25³ ↑", "a3", False),
)
_ODOM = tuple(
    Column(f"{seq}.{k}", f"{seq} {h}", f"{seq}.{k}")
    for seq in ("09", "10")
    for k, h in (("t_err", "t_err (%) ↓"), ("r_err", "r_err (°/100 m) ↓"), ("ate", "ATE (m) ↓"))
)
_REGIONS = tuple(
    Column(r, f"{r} Abs Rel ↓", f"regions.{r}.abs_rel")
    for r in ("all", "dynamic", "boundary", "static", "textureless", "comoving")
)
# ``umdepth evaluate depth --out`` writes the AUSE/AURG keys flat at the top level: the fallback.
# The motion mask M_flow (eqs. (10)-(12)) against the synthetic truth's moving objects (evaluate: the test split).
_MOTION = (
    Column("iou", "IoU ↑", "motion_mask.iou", False),
    Column("precision", "Precision ↑", "motion_mask.precision", False),
    Column("recall", "Recall ↑", "motion_mask.recall", False),
    Column("pred_fraction", "Marked moving", "motion_mask.pred_fraction", False, ranked=False),
    Column("truth_fraction", "Truly moving", "motion_mask.truth_fraction", False, ranked=False),
)
_UNCERT = (
    Column("ause_abs_rel", "AUSE Abs Rel ↓", "uncertainty.ause_abs_rel", True, "ause_abs_rel"),
    Column("aurg_abs_rel", "AURG Abs Rel ↑", "uncertainty.aurg_abs_rel", False, "aurg_abs_rel"),
    Column("ause_rmse", "AUSE RMSE ↓", "uncertainty.ause_rmse", True, "ause_rmse"),
    Column("aurg_rmse", "AURG RMSE ↑", "uncertainty.aurg_rmse", False, "aurg_rmse"),
)

#: The tables of the report. I–IV mirror the paper (their column ids are the published YAML's).
TABLES: dict[str, TableSpec] = {
    "I": TableSpec("I", "Table I — KITTI depth (Eigen split)", "metrics.json", _DEPTH, 3, True, ("abs_rel", "rmse")),
    "II": TableSpec("II", "Table II — Cityscapes depth", "metrics.json", _DEPTH, 3, True, ("abs_rel", "rmse")),
    "III": TableSpec(
        "III",
        "Table III — KITTI Odometry, sequences 09 / 10",
        "odometry.json",
        _ODOM,
        2,
        True,
        ("09.t_err", "10.t_err"),
    ),
    "IV": TableSpec("IV", "Table IV — ablations (KITTI)", "metrics.json", _DEPTH[:4], 3, True, ("abs_rel", "rmse")),
    "regions": TableSpec(
        "regions",
        "Per-region depth error (synthetic world: Abs Rel per region)",
        "metrics.json",
        _REGIONS,
        3,
        False,
        ("dynamic", "boundary", "textureless"),
        "Every region, 'all' included, is scored against the synthetic world's dense truth (every pixel in the "
        "depth range, no crop); Table I scores against the sparse LiDAR GT of the Eigen protocol (its crop, the "
        "LiDAR points only). The two measure different pixels, so 'all' Abs Rel differs from Table I's and can "
        "rank the models differently. 'comoving': moving objects whose true flow is within 1 px of the flow at "
        "infinite depth (vehicles that keep their distance, where the photometric loss is satisfied by an "
        "infinite depth; umdepth.evaluation.mechanisms.comoving_mask).",
    ),
    "motion": TableSpec(
        "motion",
        "Per-region: motion mask M_flow (eqs. (10)-(12)) vs the synthetic truth's moving objects (test split)",
        "metrics.json",
        _MOTION,
        3,
        False,
        ("iou", "precision", "recall"),
        "Pooled over the valid pixels of the whole test split (the figure draws its first images); "
        "M_flow as training builds it (the run's flow provider, its teacher depth and pose). "
        "'Truly moving' is also the precision a random mask would reach. "
        "n/a: an empty set (precision when M_flow marks no pixel, recall when no pixel truly moves, IoU when neither).",
        nan_is_empty=True,
    ),
    "uncertainty": TableSpec(
        "uncertainty",
        "Uncertainty calibration (sparsification: AUSE / AURG)",
        "metrics.json",
        _UNCERT,
        4,
        False,
        ("ause_abs_rel", "ause_rmse"),
    ),
}


@dataclass(frozen=True)
class MeasuredRow:
    """One measured row of a report table.

    ``resolution`` / ``dataset`` are what the row is declared to be; the artifact's own
    ``resolution`` / ``dataset`` keys are shown when present (a disagreement is a warning).
    """

    table: TableId = spec(doc="report table: I, II, III, IV, regions, motion, uncertainty")
    label: str = spec(doc="row label, e.g. 'UM-Depth (ours)'")
    model: str = spec(doc="evaluate/<model>/ artifact folder (the base name when seeds are given)")
    dataset: str = spec(doc="dataset label named on the row, e.g. 'synthetic-KITTI'")
    train: str = spec("", doc="training flags as in the paper (M multi-frame, S semantics, F flow)")
    resolution: str | None = spec(None, doc="expected WxH; null: taken from the artifact")
    seeds: tuple[int, ...] = spec((), min=0, doc="seeds: read <model>@seed<k> for each; empty: <model>")
    keys: dict[str, str] = spec(default_factory=dict, doc="column id -> artifact key, overriding the table's")
    reference: str | None = spec(None, doc="label of the row gaps are compared with (Table IV: the full model)")

    @property
    def artifacts(self) -> tuple[str, ...]:
        return tuple(seed_artifact(self.model, s) for s in self.seeds) if self.seeds else (self.model,)

    def validate(self) -> None:
        if self.table not in TABLES:
            raise ConfigError(f"table: expected one of {', '.join(TABLES)}, got {self.table!r}")
        cols = {c.id for c in TABLES[self.table].columns}
        bad = sorted(set(self.keys) - cols)
        if bad:
            raise ConfigError(f"keys.{bad[0]}: not a column of table {self.table} (columns: {', '.join(sorted(cols))})")
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"seeds: expected distinct seeds, got {list(self.seeds)}")


@dataclass(frozen=True)
class QualitativeSpec:
    """One qualitative figure: input | prediction per model | error map per model, per image."""

    name: str = spec(doc="figure file stem: figures/qualitative_<name>.png")
    models: tuple[str, ...] = spec(
        doc="evaluate/<model> folders holding predictions.npz (first seed artifact for seeded rows)"
    )
    labels: tuple[str, ...] = spec((), doc="column titles (default: the model names)")
    images: tuple[int, ...] = spec(
        (0, 1, 2),
        min=0,
        doc="indices into the stored predictions; consecutive ones are spread evenly over them "
        "(umdepth.reporting.figures.figure_images)",
    )

    def validate(self) -> None:
        if self.labels and len(self.labels) != len(self.models):
            raise ConfigError(f"labels: expected {len(self.models)} labels (one per model), got {len(self.labels)}")


@dataclass(frozen=True)
class FigureSpec:
    qualitative: tuple[QualitativeSpec, ...] = spec((), doc="qualitative figures")
    uncertainty_maps: tuple[QualitativeSpec, ...] = spec(
        (),
        doc="figures/uncertainty_<name>.png: input | disparity | sigma^2 | M_u | error per model and image, "
        "+ sparsification curves; "
        "models whose predictions.npz has no 'uncert' (no uncertainty head) are skipped",
    )
    motion_masks: tuple[QualitativeSpec, ...] = spec(
        (),
        doc="figures/motion_<name>.png: input | ||F - F_hat|| | M_flow | truth moving objects | agreement "
        "per model and image; "
        "models whose predictions.npz has no 'motion_mask' are skipped",
    )
    comoving_maps: tuple[QualitativeSpec, ...] = spec(
        (),
        doc="figures/comoving_<name>.png: input | true inverse depth | error per model on vehicles that move with "
        "the camera, for the stored images with the most such pixels; models whose predictions.npz has no "
        "'truth_comoving' are skipped",
    )
    curve_stages: tuple[str, ...] = spec((), doc="training stages whose loss curves are drawn (artifacts/<stage>/)")
    trajectory_models: tuple[str, ...] = spec(
        (), doc="evaluate/<model> folders with trajectories/ for the odometry figure"
    )
    error_max: float = spec(
        0.3, min=0.0, min_exclusive=True, doc="top of the error-map colour scale (absolute relative error)"
    )
    bars: bool = spec(True, doc="per-table bar charts of the measured rows")


@dataclass(frozen=True)
class ReportMapping:
    """Everything the report is built from: the measured rows and the figures."""

    rows: tuple[MeasuredRow, ...] = spec(())
    figures: FigureSpec = spec(default_factory=FigureSpec)

    def validate(self) -> None:
        for kind in ("qualitative", "uncertainty_maps", "motion_masks", "comoving_maps"):
            for i, q in enumerate(getattr(self.figures, kind)):
                try:
                    q.validate()
                except ConfigError as exc:
                    raise ConfigError(f"figures.{kind}[{i}].{exc}") from None
        seen: set[tuple[str, str]] = set()
        for i, r in enumerate(self.rows):
            try:
                r.validate()
            except ConfigError as exc:
                raise ConfigError(f"rows[{i}].{exc}") from None
            if (r.table, r.label) in seen:
                raise ConfigError(f"rows: two rows of table {r.table} are labelled {r.label!r}")
            seen.add((r.table, r.label))
        for i, r in enumerate(self.rows):
            if r.reference is not None and (r.table, r.reference) not in seen:
                raise ConfigError(f"rows[{i}].reference: no row {r.reference!r} in table {r.table}")


def _seeds_for(model: str, cfg: ReportConfig, always: bool = False) -> tuple[int, ...]:
    return tuple(cfg.seeds) if (always or model in cfg.seeded_models) else ()


def default_mapping(cfg: ReportConfig | None = None) -> ReportMapping:
    """The standard mapping: Tables I–IV, per-region and uncertainty tables, and the figures."""
    cfg = cfg or ReportConfig()
    rows: list[MeasuredRow] = []
    for res in (None, *cfg.extra_resolutions):
        for d in cfg.kitti_rows:
            model = d.model if res is None else f"{d.model}_{res}"
            label = d.label if res is None else f"{d.label} {res}"
            rows.append(MeasuredRow("I", label, model, cfg.kitti_dataset, d.train, res, _seeds_for(d.model, cfg)))
    for d in cfg.cityscapes_rows:
        rows.append(
            MeasuredRow("II", d.label, d.model, cfg.cityscapes_dataset, d.train, None, _seeds_for(d.model, cfg))
        )
    for d in cfg.odometry_rows:
        rows.append(MeasuredRow("III", d.label, d.model, cfg.odometry_dataset, d.train, None, _seeds_for(d.model, cfg)))
    ref_label = next((d.label for d in cfg.ablation_rows if d.model == cfg.ablation_reference), None)
    for d in cfg.ablation_rows:
        ref = None if d.model == cfg.ablation_reference else ref_label
        rows.append(
            MeasuredRow("IV", d.label, d.model, cfg.kitti_dataset, d.train, None, tuple(cfg.seeds), reference=ref)
        )
    labels = {d.model: d.label for d in (*cfg.ablation_rows, *cfg.kitti_rows)}  # Table I names win
    for m in cfg.region_models:
        rows.append(
            MeasuredRow(
                "regions",
                labels.get(m, m),
                m,
                cfg.kitti_dataset,
                "",
                None,
                _seeds_for(m, cfg, m in {d.model for d in cfg.ablation_rows}),
            )
        )
    for m in cfg.motion_models:
        rows.append(
            MeasuredRow(
                "motion",
                labels.get(m, m),
                m,
                cfg.kitti_dataset,
                "",
                None,
                _seeds_for(m, cfg, m in {d.model for d in cfg.ablation_rows}),
            )
        )
    for m in cfg.uncertainty_models:
        rows.append(
            MeasuredRow(
                "uncertainty",
                labels.get(m, m),
                m,
                cfg.kitti_dataset,
                "",
                None,
                _seeds_for(m, cfg, m in {d.model for d in cfg.ablation_rows}),
            )
        )

    def first(model: str, seeded: bool) -> str:
        return seed_artifact(model, cfg.seeds[0]) if (seeded and cfg.seeds) else model

    abl = {d.model for d in cfg.ablation_rows}
    kitti_q = QualitativeSpec(
        "kitti",
        tuple(first(d.model, d.model in cfg.seeded_models or d.model in abl) for d in cfg.kitti_rows),
        tuple(d.label for d in cfg.kitti_rows),
        tuple(cfg.qualitative_images),
    )
    abl_q = QualitativeSpec(
        "ablation",
        tuple(first(d.model, True) for d in cfg.ablation_rows),
        tuple(d.label for d in cfg.ablation_rows),
        tuple(cfg.qualitative_images),
    )
    city_q = QualitativeSpec(
        "cityscapes",
        tuple(first(d.model, d.model in cfg.seeded_models) for d in cfg.cityscapes_rows),
        tuple(d.label for d in cfg.cityscapes_rows),
        tuple(cfg.qualitative_images),
    )
    # Uncertainty maps: the student and every Table IV row (the figure keeps those with an uncertainty head).
    unc_models = list(dict.fromkeys([cfg.ablation_reference, *(d.model for d in cfg.ablation_rows)]))
    unc_q = QualitativeSpec(
        "kitti",
        tuple(first(m, m in cfg.seeded_models or m in abl) for m in unc_models),
        tuple(labels.get(m, m) for m in unc_models),
        tuple(cfg.qualitative_images),
    )
    motion_q = QualitativeSpec(
        "kitti",
        tuple(first(m, m in cfg.seeded_models or m in abl) for m in cfg.motion_models),
        tuple(labels.get(m, m) for m in cfg.motion_models),
        tuple(cfg.qualitative_images),
    )
    # Vehicles moving with the camera: the per-region models (the single-frame teacher, ManyDepth-like, UM-Depth).
    comoving_q = QualitativeSpec(
        "kitti",
        tuple(first(m, m in cfg.seeded_models or m in abl) for m in cfg.region_models),
        tuple(labels.get(m, m) for m in cfg.region_models),
        tuple(cfg.qualitative_images),
    )
    figures = FigureSpec(
        qualitative=tuple(q for q in (kitti_q, abl_q, city_q) if q.models),
        uncertainty_maps=tuple(q for q in (unc_q,) if q.models),
        motion_masks=tuple(q for q in (motion_q,) if q.models),
        comoving_maps=tuple(q for q in (comoving_q,) if q.models),
        curve_stages=tuple(cfg.curve_stages),
        trajectory_models=tuple(first(d.model, d.model in cfg.seeded_models) for d in cfg.odometry_rows),
        error_max=cfg.error_max,
    )
    mapping = ReportMapping(tuple(rows), figures)
    mapping.validate()
    return mapping


def load_mapping(path: str | os.PathLike[str]) -> ReportMapping:
    """A :class:`ReportMapping` from YAML (``rows: [...]``, ``figures: {...}``).

    Raises:
        ConfigError: the file is missing, not YAML, or a key is unknown / of the wrong type (dotted path).
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: mapping file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML ({exc})") from None
    try:
        return from_dict(ReportMapping, data or {}, "")
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def mapping_to_yaml(mapping: ReportMapping) -> str:
    """YAML text of a mapping that :func:`load_mapping` reads back to the same mapping."""
    return yaml.safe_dump(to_dict(mapping), sort_keys=False, allow_unicode=True, width=120)
