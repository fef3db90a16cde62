"""``params.yaml`` parsed once into frozen dataclasses.

``params.yaml`` is the single source of truth for every knob, and it is always complete: the
dataclass defaults below are the embedded default, and a *profile* (``profiles/<name>.yaml``, an
overlay on those defaults: ``smoke`` for CI, ``paper`` for the paper's datasets, resolutions and
architectures) is switched by one command, ``umdepth config apply-profile NAME``, which rewrites
``params.yaml`` with every value explicit and documented. DVC therefore sees every value, and
``dvc exp run -S key=value`` works on any profile. Every section is validated by
:mod:`umdepth.schema`: unknown keys, wrong types and out-of-range values fail with the dotted key
path, the bad value and what was expected.

Stages receive only their section (``params.data.kitti_raw``, ``params.training.student``, ...),
never this module's globals. The pipeline sections (``models``, ``flow_cache``, ``training``,
``ablations``, ``baselines``, ``evaluation``, ``report``) are defined in :mod:`umdepth.config.sections`;
:meth:`Params.validate` checks that they agree with each other and with the stage graph of ``dvc.yaml``
(every ablation row has a report row, the seeded models are the ones the graph seeds, ...).

This package holds every section ``params.yaml`` is parsed into, as plain frozen dataclasses
(:mod:`~umdepth.config.data`, :mod:`~umdepth.config.synthetic`, :mod:`~umdepth.config.scene`,
:mod:`~umdepth.config.models`, :mod:`~umdepth.config.objective`, :mod:`~umdepth.config.training`,
:mod:`~umdepth.config.evaluation`, :mod:`~umdepth.config.report`, :mod:`~umdepth.config.tracking`,
:mod:`~umdepth.config.sections`) with the schema machinery (:mod:`~umdepth.config.schema`). It imports
only the standard library, ``yaml`` and itself (plus :mod:`umdepth.paths` and :mod:`umdepth.atomic`,
standard-library leaves, inside the functions that write files), so every module may import its section
from here, reading or checking the params never loads torch, and a stage's code dependencies do not
include the modules of other stages through their config.

A params mapping (``params.yaml`` or a profile overlay) is merged onto the dataclass defaults section
by section before it is parsed (:func:`merge_onto_defaults`): a partial section such as
``training: {teacher: {train: {max_steps: 10}}}`` keeps every other value of *that section's* default
(the teacher's ``freeze_at: null``, its batch size, ...), not of the field type's own defaults.
Mappings that are values (``ablations``, an override set's ``model``) are replaced as a whole, so a
row removed from ``params.yaml`` stays removed.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from umdepth.config.data import CityscapesSource, DataConfig, KittiRawSource, OdometrySource
from umdepth.config.report import ReportConfig
from umdepth.config.schema import ConfigError, deep_merge, from_dict, replace_path, spec, to_dict
from umdepth.config.sections import (
    BaselinesSection,
    EvaluationSection,
    ModelsSection,
    TrainingSection,
    VariantConfig,
    default_ablations,
    expand_training_defaults,
    parse_resolution,
    training_layout,
)
from umdepth.config.tracking import TrackingConfig
from umdepth.config.training import FlowCacheConfig

__all__ = [
    "Params",
    "DataConfig",
    "KittiRawSource",
    "OdometrySource",
    "CityscapesSource",
    "load_params",
    "load_raw_params",
    "profile_params",
    "merge_onto_defaults",
    "apply_profile",
    "render_params_yaml",
    "render_params_doc",
    "available_profiles",
    "ConfigError",
    "PROFILE_DIR",
]

PROFILE_DIR = "profiles"
DEFAULT_PROFILE = "embedded"


#: Models of the report that the stage graph of dvc.yaml produces (Params.validate checks the report section).
KITTI_MODELS = ("teacher", "manydepth", "student")
CITYSCAPES_MODELS = ("cityscapes_teacher", "cityscapes_manydepth", "cityscapes_student")
ODOMETRY_MODELS = ("odometry_teacher", "odometry")
SEEDED_MODELS = ("manydepth", "student")  # + every ablation row: the compared rows


@dataclass(frozen=True)
class Params:
    profile: str = spec(
        DEFAULT_PROFILE, doc="the profile this file was generated from (umdepth config apply-profile NAME)"
    )
    data: DataConfig = spec(default_factory=DataConfig)
    tracking: TrackingConfig = spec(default_factory=TrackingConfig)
    models: ModelsSection = spec(default_factory=ModelsSection, doc="architectures shared by every run")
    flow_cache: FlowCacheConfig = spec(
        default_factory=FlowCacheConfig,
        doc="prepare_flow: the flow of every training pair, computed once by models.flow",
    )
    training: TrainingSection = spec(
        default_factory=TrainingSection,
        doc="one section per training run (resolution, schedule, objective, step, validation)",
    )
    ablations: dict[str, VariantConfig] = spec(
        default_factory=default_ablations,
        doc="Table IV rows: stage train_ablation@<row>-<seed> = training.student with these overrides (report model "
        "ablation_<row>)",
    )
    baselines: BaselinesSection = spec(
        default_factory=BaselinesSection, doc="baselines under the same conditions (Monodepth2-like = the teacher run)"
    )
    evaluation: EvaluationSection = spec(
        default_factory=EvaluationSection, doc="evaluate@<model>: protocols, per-region and uncertainty metrics"
    )
    report: ReportConfig = spec(
        default_factory=lambda: ReportConfig(seeds=(0,)),
        doc="report rows and figures; report.seeds are THE seeds of the compared runs (student, manydepth, ablations) "
        "and report.extra_resolutions the extra KITTI training sizes",
    )

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    def validate(self) -> None:
        """Cross-section checks: the report must describe what the stage graph of dvc.yaml produces."""
        for row, variant in self.ablations.items():
            _check_variant(f"ablations.{row}", variant, self)
        _check_variant("baselines.manydepth", self.baselines.manydepth, self)
        rep = self.report
        if not rep.seeds:
            raise ConfigError(
                "report.seeds: the pipeline runs every compared row once per seed, expected at least one seed (e.g. "
                "[0]), got []"
            )
        if self.training.student.init_student_from_kitti:
            raise ConfigError(
                "training.student.init_student_from_kitti: the KITTI runs are what the other runs start from; expected "
                "false"
            )
        if self.training.odometry.init_student_from_kitti:
            raise ConfigError(
                "training.odometry.init_student_from_kitti: not wired in dvc.yaml (only the Cityscapes runs depend on "
                "the KITTI runs' weights); expected false"
            )
        if self.training.cityscapes.init_student_from_kitti and 0 not in rep.seeds:
            raise ConfigError(
                f"training.cityscapes.init_student_from_kitti: starts from the KITTI runs of seed 0 (dvc.yaml), "
                f"but report.seeds {list(rep.seeds)} does not run seed 0"
            )
        if sorted(rep.seeded_models) != sorted(SEEDED_MODELS):
            raise ConfigError(
                f"report.seeded_models: dvc.yaml seeds exactly {list(SEEDED_MODELS)} (and the ablations), got "
                f"{list(rep.seeded_models)}"
            )
        if rep.ablation_reference != "student":
            raise ConfigError(
                "report.ablation_reference: the Table IV reference is the student run, expected 'student', got "
                f"{rep.ablation_reference!r}"
            )
        declared = {r.model for r in rep.ablation_rows} - {rep.ablation_reference}
        produced = {f"ablation_{row}" for row in self.ablations}
        for model in sorted(produced - declared):
            raise ConfigError(
                f"report.ablation_rows: no row for {model} (ablations.{model[len('ablation_') :]}); add {{model: "
                f"{model}, label: ..., train: ''}}"
            )
        for model in sorted(declared - produced):
            raise ConfigError(
                f"report.ablation_rows: row {model} has no ablations.{model.removeprefix('ablation_')} to train it"
            )
        produced_all = set(KITTI_MODELS) | set(CITYSCAPES_MODELS) | set(ODOMETRY_MODELS) | produced
        for key, rows, allowed in (
            ("kitti_rows", rep.kitti_rows, KITTI_MODELS),
            ("cityscapes_rows", rep.cityscapes_rows, CITYSCAPES_MODELS),
            ("odometry_rows", rep.odometry_rows, ODOMETRY_MODELS),
        ):
            bad = [r.model for r in rows if r.model not in allowed]
            if bad:
                raise ConfigError(f"report.{key}: the pipeline produces models {list(allowed)}, not {bad}")
        for key in ("region_models", "uncertainty_models", "motion_models"):
            bad = [m for m in getattr(rep, key) if m not in produced_all]
            if bad:
                raise ConfigError(f"report.{key}: no stage produces {bad}")
        for i, res in enumerate(rep.extra_resolutions):
            parse_resolution(res, f"report.extra_resolutions[{i}]")


def _check_variant(where: str, variant: VariantConfig, params: Params) -> None:
    """The override set must build a valid student config whose decoder has what the terms need."""
    try:
        student = variant.student_config(params.models.student)
        variant.objective_config(params.training.student.objective)
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc}") from None
    if "uncertainty" in variant.terms and not (student.decoder == "pbu_hrnet" and student.pbu.uncertainty):
        raise ConfigError(
            f"{where}.terms: 'uncertainty' needs a student with an uncertainty head (decoder pbu_hrnet, "
            "pbu.uncertainty: true)"
        )


def _section_type(tp: Any) -> Any:
    """The dataclass of a field annotation (also inside ``X | None``), else None."""
    if dataclasses.is_dataclass(tp):
        return tp
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if len(args) == 1 and dataclasses.is_dataclass(args[0]):
        return args[0]
    return None


def merge_onto_defaults(cls: type, overlay: Mapping[str, Any], defaults: Any = None) -> dict[str, Any]:
    """``overlay`` merged onto the defaults of section ``cls``, section by section (see the module docstring).

    Args:
        cls: the section dataclass.
        overlay: the plain mapping read from YAML.
        defaults: the default instance of the section (default ``cls()``); nested sections use
            the parent's default value of that field, so a partial section keeps *its* defaults.

    Unknown keys and wrongly typed values are kept as they are: :func:`umdepth.schema.from_dict`
    then rejects them with their dotted path.
    """
    default_obj = defaults if defaults is not None else cls()
    if cls is TrainingSection:
        try:
            overlay = expand_training_defaults(overlay)
        except ConfigError as exc:
            raise ConfigError(f"training.{exc}") from None
    hints = typing.get_type_hints(cls)
    out = to_dict(default_obj)
    for key, value in overlay.items():
        sub = _section_type(hints[key]) if key in hints else None
        default_value = getattr(default_obj, key, None)
        if sub is not None and isinstance(value, Mapping) and dataclasses.is_dataclass(default_value):
            out[key] = merge_onto_defaults(sub, value, default_value)
        else:
            out[key] = value
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """``"a.b=3"`` -> ``("a.b", 3)``; the value is parsed as YAML (``null``, lists, numbers)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY.PATH=VALUE")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {text!r}: value is not valid YAML ({exc})") from None


def load_raw_params(path: str | os.PathLike[str] = "params.yaml", overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The plain mapping of ``params.yaml`` with ``overrides`` applied, not yet validated."""
    data = _read_yaml(Path(path))
    for text in overrides:
        key, value = parse_override(text)
        replace_path(data, key, value)
    return data


def load_params(path: str | os.PathLike[str] = "params.yaml", overrides: Sequence[str] = ()) -> Params:
    """Parse ``params.yaml`` (+ ``KEY=VALUE`` overrides) into :class:`Params`.

    Raises:
        ConfigError: with the dotted key path, the bad value and what was expected.
    """
    where = str(path)
    try:
        return from_dict(Params, merge_onto_defaults(Params, load_raw_params(path, overrides)))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def profile_dir(params_path: str | os.PathLike[str] = "params.yaml") -> Path:
    """``profiles/`` beside the params file, else the repository's."""
    beside = Path(params_path).resolve().parent / PROFILE_DIR
    if beside.is_dir():
        return beside
    from umdepth.paths import repo_root

    return repo_root() / PROFILE_DIR


def available_profiles(params_path: str | os.PathLike[str] = "params.yaml") -> list[str]:
    return sorted({DEFAULT_PROFILE, *(p.stem for p in profile_dir(params_path).glob("*.yaml"))})


#: the key of a profile overlay that names the overlay it builds on
EXTENDS_KEY = "extends"


def _profile_overlay(name: str, params_path: str | os.PathLike[str], chain: tuple[str, ...] = ()) -> dict[str, Any]:
    """The overlay of profile ``name`` with the overlays it ``extends`` (transitively) merged under it."""
    overlay_path = profile_dir(params_path) / f"{name}.yaml"
    if name in chain:
        raise ConfigError(
            f"{overlay_path}: {EXTENDS_KEY}: profiles extend each other in a circle ({' -> '.join((*chain, name))})"
        )
    if overlay_path.is_file():
        data = _read_yaml(overlay_path)
    elif name == DEFAULT_PROFILE:
        return {}
    else:
        where = f"{EXTENDS_KEY} of profile {chain[-1]!r}" if chain else "profile"
        raise ConfigError(
            f"{where}: no overlay {overlay_path} (available: {', '.join(available_profiles(params_path))}), got "
            f'"{name}"'
        )
    base_name = data.pop(EXTENDS_KEY, None)
    if base_name is None:
        return data
    if not isinstance(base_name, str):
        raise ConfigError(f"{overlay_path}: {EXTENDS_KEY}: expected the name of another profile, got {base_name!r}")
    return deep_merge(_profile_overlay(base_name, params_path, (*chain, name)), data)


def profile_params(
    name: str, params_path: str | os.PathLike[str] = "params.yaml", overrides: Sequence[str] = ()
) -> Params:
    """The params of profile ``name``: the embedded defaults with ``profiles/<name>.yaml`` on top.

    An overlay may start with ``extends: <profile>``: it is then applied on top of that profile's
    overlay (e.g. ``paper-fp32`` is ``paper`` with every run in exact fp32).
    """
    overlay_path = profile_dir(params_path) / f"{name}.yaml"
    data = _profile_overlay(name, params_path)
    data["profile"] = name
    for text in overrides:
        key, value = parse_override(text)
        replace_path(data, key, value)
    try:
        return from_dict(Params, merge_onto_defaults(Params, data))
    except ConfigError as exc:
        raise ConfigError(f"{overlay_path}: {exc}") from None


def _yaml_value(value: Any) -> str:
    """One value as flow-style YAML on one line (a scalar without its ``...`` document end)."""
    text = yaml.safe_dump(to_dict(value), default_flow_style=True, width=10_000).strip()
    return text.removesuffix("...").strip()


def _emit(obj: Any, indent: int, lines: list[str], mask: Mapping[str, Any] | None = None) -> None:
    """YAML lines of the dataclass ``obj``, one comment line per key; ``mask`` (nested, ``True`` = all)
    limits them to some fields."""
    pad = "  " * indent
    for fld in dataclasses.fields(obj):
        if mask is not None and fld.name not in mask:
            continue
        sub_mask = None if mask is None or mask[fld.name] is True else mask[fld.name]
        value = getattr(obj, fld.name)
        doc = fld.metadata.get("doc", "") if fld.metadata else ""
        if isinstance(value, TrainingSection):
            if doc:
                lines.append(f"{pad}# {doc}")
            lines.append(f"{pad}{fld.name}:")
            _emit_training(value, indent + 1, lines)
            continue
        if dataclasses.is_dataclass(value):
            if doc:
                lines.append(f"{pad}# {doc}")
            lines.append(f"{pad}{fld.name}:")
            _emit(value, indent + 1, lines, sub_mask)
            continue
        if isinstance(value, dict) and value and all(dataclasses.is_dataclass(v) for v in value.values()):
            if doc:  # a mapping of sections (the ablation rows): one block per entry
                lines.append(f"{pad}# {doc}")
            lines.append(f"{pad}{fld.name}:")
            for key, section in value.items():
                lines.append(f"{pad}  {key}:")
                _emit(section, indent + 2, lines)
            continue
        lines.append(f"{pad}{fld.name}: {_yaml_value(value)}" + (f"  # {doc}" if doc else ""))


def _emit_training(section: TrainingSection, indent: int, lines: list[str]) -> None:
    """``training``: the shared knobs once under ``defaults``, then each run with only what is its own."""
    pad = "  " * indent
    defaults, masks = training_layout(section)
    lines.append(
        f"{pad}# knobs every run shares unless its own section below sets them (teacher: not the student-only ones)"
    )
    lines.append(f"{pad}defaults:")
    _emit(section.student, indent + 1, lines, {k: True for k in defaults})
    for fld in dataclasses.fields(section):
        doc = fld.metadata.get("doc", "") if fld.metadata else ""
        if doc:
            lines.append(f"{pad}# {doc}")
        mask = masks[fld.name]
        lines.append(f"{pad}{fld.name}:" + ("" if mask else " {}"))
        if mask:
            _emit(getattr(section, fld.name), indent + 1, lines, mask)


def render_params_yaml(params: Params) -> str:
    """``params.yaml`` text for ``params``: every knob explicit, each with its documentation."""
    lines = [
        "# umdepth params: the single source of truth for every knob (parsed by umdepth.config).",
        f"# Generated by `umdepth config apply-profile {params.profile}`; edit freely or use `dvc exp run -S "
        "key=value`.",
        "# Unknown keys, wrong types and out-of-range values are errors naming the dotted key.",
    ]
    _emit(params, 0, lines)
    return "\n".join(lines) + "\n"


def _doc_rows(obj: Any, prefix: str, rows: list[tuple[str, str, str]], keys: Sequence[str] | None = None) -> None:
    for fld in dataclasses.fields(obj):
        if keys is not None and fld.name not in keys:
            continue
        value = getattr(obj, fld.name)
        doc = fld.metadata.get("doc", "") if fld.metadata else ""
        dotted = f"{prefix}{fld.name}"
        if isinstance(value, TrainingSection):
            defaults, _ = training_layout(value)
            _doc_rows(value.student, f"{dotted}.defaults.", rows, list(defaults))
            for run in (f.name for f in dataclasses.fields(value)):
                own = [f.name for f in dataclasses.fields(getattr(value, run)) if f.name not in defaults]
                _doc_rows(getattr(value, run), f"{dotted}.{run}.", rows, own)
        elif dataclasses.is_dataclass(value):
            _doc_rows(value, f"{dotted}.", rows)
        elif isinstance(value, dict) and value and all(dataclasses.is_dataclass(v) for v in value.values()):
            for key, section in value.items():
                _doc_rows(section, f"{dotted}.{key}.", rows)
        else:
            rows.append((dotted, _yaml_value(value), doc))


def render_params_doc(params: Params) -> str:
    """``docs/params.md``: every key of ``params.yaml`` with its value in ``params`` and its documentation."""
    rows: list[tuple[str, str, str]] = []
    _doc_rows(params, "", rows)
    lines = [
        "# params.yaml keys",
        "",
        f"Generated by `umdepth config doc` from the `{params.profile}` profile "
        "(the dataclasses of `umdepth/config/`).",
        "`training.defaults` holds the knobs every training run shares; `training.<run>` holds the run's own keys and",
        "overrides any shared one (the teacher reads only the photometric part of the objective: "
        "`umdepth.config.sections.RUN_READS`).",
        "Set a key with `dvc exp run -S KEY=VALUE`; a key that is not written in params.yaml (an override of a shared",
        "knob for one run) is added with `dvc exp run -S '+KEY=VALUE'`.",
        "",
        "| key | value | meaning |",
        "|---|---|---|",
    ]
    for key, value, doc in rows:
        cell = value.replace("|", "\\|")
        lines.append(f"| `{key}` | `{cell}` | {doc.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def apply_profile(name: str, params_path: str | os.PathLike[str] = "params.yaml") -> Params:
    """Write the complete params of profile ``name`` to ``params_path`` (atomically)."""
    from umdepth.atomic import write_text

    params = profile_params(name, params_path)
    text = render_params_yaml(params)
    if from_dict(Params, merge_onto_defaults(Params, yaml.safe_load(text))) != params:  # must round-trip exactly
        raise RuntimeError("internal error: rendered params.yaml does not parse back to the same params")
    write_text(params_path, text)
    return params
