"""The pipeline's params sections: models, training runs, ablations, baselines, evaluation.

:class:`umdepth.config.Params` holds these next to ``data`` and ``tracking``; every stage of
``dvc.yaml`` reads its section(s) only. Defaults are the **embedded** profile (synthetic world, 2 CPU
cores, minutes); ``profiles/smoke.yaml`` and ``profiles/paper.yaml`` overlay them.

- ``models``: the architectures (teacher, pose, student, flow teacher), shared by every run;
- ``flow_cache``: how ``prepare_flow`` stores the flow of the training pairs;
- ``training``: one section per training run (``teacher``, ``student``, ``odometry``, ``cityscapes``),
  each with its training resolution, :class:`~umdepth.training.TrainConfig`, objective, step,
  matching-augmentation and validation knobs;
- ``ablations``: one NAMED override set per Table IV row (``model``: overrides of
  ``models.student``; ``terms``: the objective's terms), applied to ``training.student``; dvc.yaml
  gives each row its own stage with ``params: [ablations.<row>]``, so editing one row re-runs only it;
- ``baselines``: the ManyDepth-like run (the student with ResNet18, the plain decoder and ManyDepth's
  loss); the Monodepth2-like baseline is the teacher run itself;
- ``evaluation``: depth protocols (:func:`umdepth.evaluation.depth_protocol.depth_config_from_dict`),
  the odometry protocol, per-region and uncertainty switches.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from umdepth.config.evaluation import (
    DepthEvalConfig,
    OdometryEvalConfig,
    RegionEvalConfig,
    UncertaintyEvalConfig,
    depth_config_from_dict,
)
from umdepth.config.models import (
    MONODEPTH2_CHANNELS,
    EncoderConfig,
    FlowConfig,
    PBUHRNetConfig,
    PoseConfig,
    StudentConfig,
    TeacherConfig,
    with_overrides,
)
from umdepth.config.objective import TEACHER_OBJECTIVE_KEYS, TERM_NAMES, ObjectiveConfig, TermName
from umdepth.config.schema import ConfigError, deep_merge, from_dict, spec, to_dict
from umdepth.config.training import (
    AugmentConfig,
    MatchingAugmentationConfig,
    StudentStepConfig,
    TrainConfig,
    ValidationConfig,
)

__all__ = [
    "ModelsSection",
    "TeacherRunConfig",
    "StudentRunConfig",
    "TrainingSection",
    "TRAINING_DEFAULTS",
    "RUN_READS",
    "expand_training_defaults",
    "training_layout",
    "VariantConfig",
    "BaselinesSection",
    "EvaluationSection",
    "FULL_TERMS",
    "default_ablations",
    "flatten_overrides",
    "nest_overrides",
    "parse_resolution",
]

#: Width of the ResNet encoders of the embedded ablation / baseline rows (the paper's are 1.0).
EMBEDDED_RESNET_WIDTH = 0.25
_MULTIPLE = 32  # encoders downsample by 32: training sizes must be multiples of it


def flatten_overrides(overrides: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"pbu": {"prompt": False}, "encoder.name": "x"}`` -> ``{"pbu.prompt": False, "encoder.name": "x"}``.

    Nested mappings are descended (every mapping-valued field of the model sections is itself a
    section, so a mapping is never a leaf value).

    Raises:
        ConfigError: a key given twice (nested and dotted), named with ``model.`` in front.
    """
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        dotted = f"{prefix}{key}"
        items = flatten_overrides(value, dotted + ".").items() if isinstance(value, Mapping) else [(dotted, value)]
        for k, v in items:
            if k in out:
                raise ConfigError(f"model.{k}: given twice (nested and dotted)")
            out[k] = v
    return out


def nest_overrides(dotted: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`flatten_overrides`: ``{"pbu.prompt": False}`` -> ``{"pbu": {"prompt": False}}``.

    params.yaml stores overrides nested, so that ``dvc exp run -S ablations.<row>.model.pbu.prompt=true``
    (DVC splits keys at dots) edits the same value the file holds.
    """
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def parse_resolution(text: str, where: str = "resolution") -> tuple[int, int]:
    """``"1024x320"`` -> ``(width, height)``; both positive multiples of 32.

    Raises:
        ConfigError: naming ``where`` and the expected form.
    """
    parts = str(text).lower().replace("×", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"{where}: expected WIDTHxHEIGHT such as '1024x320', got {text!r}") from None
    if w <= 0 or h <= 0 or w % _MULTIPLE or h % _MULTIPLE:
        raise ConfigError(f"{where}: width and height must be positive multiples of {_MULTIPLE}, got {text!r}")
    return w, h


def _check_size(height: int, width: int) -> None:
    for key, v in (("height", height), ("width", width)):
        if v % _MULTIPLE:
            raise ConfigError(f"{key}: expected a multiple of {_MULTIPLE} (the encoders downsample by 32), got {v}")


def _embedded_teacher() -> TeacherConfig:
    # Half-width ResNet18 + monodepth2's decoder widths: the quarter-width default of models/build.py
    # does not learn depth within an embedded run's few hundred steps (docs/decisions.md, pipeline section).
    return TeacherConfig(encoder=EncoderConfig(name="resnet18", width=0.5), decoder_channels=MONODEPTH2_CHANNELS)


def _embedded_pose() -> PoseConfig:
    # output_scale 0.1 (monodepth2: 0.01): in a few hundred steps the x0.01 translations grow too slowly,
    # the depth runs into disp_to_depth's minimum instead and the teacher learns a squashed scene
    # (measured: val abs_rel 0.352 -> 0.270 in the same 306 steps; docs/decisions.md, pipeline section).
    return PoseConfig(encoder=EncoderConfig(name="resnet18", width=0.5, num_input_images=2), output_scale=0.1)


def _embedded_student() -> StudentConfig:
    # Bins over the cost volume's adaptive range (the teacher's scale, which is arbitrary): a fixed range
    # had to be re-tuned for every teacher and, mis-set, stops the student learning any structure
    # (docs/decisions.md, "Bin widths, count and range" and the pipeline section).
    return StudentConfig(pbu=PBUHRNetConfig(bin_range="cost_volume"))


@dataclass(frozen=True)
class ModelsSection:
    """The architectures, shared by every run (the student section is the base of ablations and baselines)."""

    teacher: TeacherConfig = spec(
        default_factory=_embedded_teacher,
        doc="single-frame teacher theta_single (paper: ResNet18 + monodepth2 decoder)",
    )
    pose: PoseConfig = spec(
        default_factory=_embedded_pose,
        doc="pose net theta_pose shared by teacher, student and cost volume (paper: ResNet18)",
    )
    student: StudentConfig = spec(
        default_factory=_embedded_student,
        doc="multi-frame student theta_multi (paper: GroupMamba-Tiny + cost volume + PBU-HRNet)",
    )
    flow: FlowConfig = spec(
        default_factory=FlowConfig,
        doc="frozen optical-flow teacher of eq. (10) (paper: RPKNet); run once by prepare_flow",
    )


def _teacher_train() -> TrainConfig:
    return TrainConfig(
        epochs=6,
        batch_size=4,
        lr=1e-4,
        freeze_at=None,
        checkpoint_every=100,
        log_every=5,
        val_every=100,
        progress=False,
    )


def _student_train() -> TrainConfig:
    # freeze_at 0: teacher and pose arrive trained from train_teacher; the run is too short for
    # ManyDepth's joint phase (the paper profile keeps 0.75). lr 1e-3 for the student (measured to learn
    # in 100 steps), the teacher's own 1e-4 for teacher + pose where they train (teacher_lr): at 1e-3 a
    # trained teacher collapses to a constant depth within 30 steps.
    return TrainConfig(
        epochs=2,
        max_steps=80,
        batch_size=4,
        lr=1e-3,
        teacher_lr=1e-4,
        freeze_at=0.0,
        checkpoint_every=40,
        log_every=5,
        val_every=40,
        progress=False,
    )


def _short_student_train() -> TrainConfig:
    # freeze_at 0.75 (ManyDepth): these runs exist to adapt teacher + pose to their dataset (the odometry
    # row IS the pose net; the Cityscapes Monodepth2-like row is the run's teacher), so they must train.
    return dataclasses.replace(_student_train(), max_steps=32, val_every=None, checkpoint_every=16, freeze_at=0.75)


@dataclass(frozen=True)
class TeacherRunConfig:
    """The teacher run (``train_teacher``): single-frame depth + pose on KITTI raw; the Monodepth2-like row."""

    height: int = spec(64, min=32, doc="training height (multiple of 32; paper: 192)")
    width: int = spec(192, min=32, doc="training width (multiple of 32; paper: 640)")
    train: TrainConfig = spec(
        default_factory=_teacher_train,
        doc="length, Adam, schedule, checkpoints (freeze_at must be null: teacher and pose both train)",
    )
    objective: ObjectiveConfig = spec(
        default_factory=ObjectiveConfig.teacher, doc="automasked photometric (eqs. 4-5) + smoothness (eq. 6)"
    )
    source_ids: tuple[int, ...] = spec((-1, 1), doc="source frames of the photometric loss (monodepth2: -1, +1)")
    augment: AugmentConfig = spec(default_factory=AugmentConfig, doc="flip + colour jitter of the training items")
    validation: ValidationConfig | None = spec(
        default_factory=lambda: ValidationConfig(network="teacher"),
        doc="val-split scoring during training (null: none)",
    )

    def validate(self) -> None:
        _check_size(self.height, self.width)
        if self.train.freeze_at is not None:
            raise ConfigError(
                "train.freeze_at: the teacher run trains teacher and pose together, expected null, got "
                f"{self.train.freeze_at}"
            )
        if self.validation is not None and self.validation.network != "teacher":
            raise ConfigError(
                "validation.network: the teacher run has no student, expected 'teacher', got "
                f"{self.validation.network!r}"
            )
        if not self.source_ids or 0 in self.source_ids:
            raise ConfigError(f"source_ids: expected non-zero frame offsets, got {list(self.source_ids)}")


@dataclass(frozen=True)
class StudentRunConfig:
    """One student run (full UM-Depth; ablations and baselines override ``models.student`` and the terms)."""

    height: int = spec(64, min=32, doc="training height (multiple of 32; paper: 192 KITTI, 128 Cityscapes)")
    width: int = spec(192, min=32, doc="training width (multiple of 32; paper: 640 KITTI, 416 Cityscapes)")
    train: TrainConfig = spec(
        default_factory=_student_train,
        doc="length, Adam, schedule, teacher freeze (ManyDepth: freeze_at 0.75), checkpoints",
    )
    objective: ObjectiveConfig = spec(
        default_factory=ObjectiveConfig,
        doc="the student objective, eq. (17) (its terms: the full model; ablations replace them)",
    )
    step: StudentStepConfig = spec(
        default_factory=StudentStepConfig,
        doc="source / lookup / flow frames, motion-mask floor, triplet scales, teacher loss",
    )
    matching: MatchingAugmentationConfig = spec(
        default_factory=MatchingAugmentationConfig, doc="ManyDepth's matching augmentation"
    )
    augment: AugmentConfig = spec(default_factory=AugmentConfig, doc="flip + colour jitter of the training items")
    validation: ValidationConfig | None = spec(
        default_factory=ValidationConfig, doc="val-split scoring during training (null: none)"
    )
    init_from_teacher: bool = spec(
        True, doc="initialise teacher + pose from the train_teacher stage's weights (else their own init, as ManyDepth)"
    )
    init_student_from_kitti: bool = spec(
        False,
        doc="Cityscapes runs: initialise the student from the KITTI run of seed 0 (train_student, or the baseline's "
        "train_baseline) instead of its own init (embedded Cityscapes: a pretrained start in place of ImageNet "
        "weights)",
    )

    def validate(self) -> None:
        _check_size(self.height, self.width)
        if (
            self.validation is not None
            and self.validation.network == "student"
            and self.validation.lookup_id != self.step.lookup_id
        ):
            raise ConfigError(
                f"validation.lookup_id: expected the step's lookup_id {self.step.lookup_id}, got "
                f"{self.validation.lookup_id}"
            )


@dataclass(frozen=True)
class TrainingSection:
    """One section per training run; ablations and baselines reuse ``student`` (same length, same data)."""

    teacher: TeacherRunConfig = spec(default_factory=TeacherRunConfig, doc="train_teacher: KITTI raw, Monodepth2-like")
    student: StudentRunConfig = spec(
        default_factory=StudentRunConfig,
        doc="train_student (and every ablation / the ManyDepth-like baseline): KITTI raw",
    )
    odometry: StudentRunConfig = spec(
        default_factory=lambda: StudentRunConfig(validation=None, train=_short_student_train()),
        doc="train_odometry: the student recipe on KITTI Odometry 00-08 (no depth GT: no validation)",
    )
    cityscapes: StudentRunConfig = spec(
        # the student starts from the KITTI run: in 32 steps a PBU student from scratch learns nothing on
        # Cityscapes (val abs_rel 0.613 against its teacher's 0.414; docs/decisions.md, pipeline section)
        default_factory=lambda: StudentRunConfig(
            validation=None, train=_short_student_train(), init_student_from_kitti=True
        ),
        doc="train_cityscapes (and its ManyDepth-like baseline): the student recipe on Cityscapes (paper: 416x128, 5 "
        "epochs)",
    )


#: The key of ``training`` that holds the knobs shared by the runs, written once (``training.defaults``).
TRAINING_DEFAULTS = "defaults"

#: The shared sections. Resolution and frames (``height``, ``width``, ``step``) stay per run: they belong to the
#: run's dataset (the paper trains Cityscapes at 416x128), and ``prepare_flow`` reads them per run.
_STUDENT_READS = ("train", "objective", "matching", "augment")

#: What each run takes from ``training.defaults`` (dotted prefixes of its section). The teacher has no cost
#: volume, no matching augmentation and only the photometric part of the objective, so editing a triplet or
#: consistency knob in ``training.defaults`` leaves its config, its params hash and its DVC stage alone. A
#: run's own keys (resolution, ``step``, ``validation``, the teacher's ``source_ids``, ``init_*``) are never shared.
RUN_READS: dict[str, tuple[str, ...]] = {
    "teacher": ("train", "augment", *(f"objective.{k}" for k in TEACHER_OBJECTIVE_KEYS)),
    "student": _STUDENT_READS,
    "odometry": _STUDENT_READS,
    "cityscapes": _STUDENT_READS,
}


def _pick(mapping: Mapping[str, Any], prefixes: tuple[str, ...]) -> dict[str, Any]:
    """The part of the nested ``mapping`` under the dotted ``prefixes``."""
    out: dict[str, Any] = {}
    for prefix in prefixes:
        *parents, leaf = prefix.split(".")
        node: Any = mapping
        for key in parents:
            node = node.get(key) if isinstance(node, Mapping) else None
        if not isinstance(node, Mapping) or leaf not in node:
            continue
        target = out
        for key in parents:
            target = target.setdefault(key, {})
        target[leaf] = node[leaf]
    return out


def expand_training_defaults(training: Mapping[str, Any]) -> dict[str, Any]:
    """The ``training`` mapping with ``training.defaults`` merged under each run's own section.

    A run takes from the defaults what :data:`RUN_READS` says it reads; its own section wins. Precedence,
    lowest first: the run's dataclass default, ``training.defaults``, ``training.<run>``.

    Raises:
        ConfigError: ``training.defaults`` is not a mapping, names a key no run reads, or holds a value
            that is not valid for the student runs (named by its dotted key under ``training.defaults``).
    """
    out = dict(training)
    shared = out.pop(TRAINING_DEFAULTS, None)
    if shared is None:
        return out
    if not isinstance(shared, Mapping):
        raise ConfigError(f"{TRAINING_DEFAULTS}: expected a mapping of the knobs the runs share, got {shared!r}")
    for key in shared:
        if key not in _STUDENT_READS:
            raise ConfigError(
                f"{TRAINING_DEFAULTS}.{key}: not a shared knob (shared: {', '.join(_STUDENT_READS)}; "
                f"per-run keys go in training.<run>.{key})"
            )
    try:  # checked once against the student run's schema, so an error names training.defaults, not each run
        from_dict(StudentRunConfig, deep_merge(to_dict(StudentRunConfig()), shared))
    except ConfigError as exc:
        raise ConfigError(f"{TRAINING_DEFAULTS}.{exc}") from None
    for run, reads in RUN_READS.items():
        own = out.get(run) or {}
        if not isinstance(own, Mapping):
            raise ConfigError(f"{run}: expected a mapping, got {own!r}")
        out[run] = deep_merge(_pick(shared, reads), own)
    return out


_SAME = object()


def _diff(full: Any, base: Any) -> Any:
    """The part of ``full`` that differs from ``base`` (nested mappings), :data:`_SAME` when nothing does."""
    if isinstance(full, Mapping) and isinstance(base, Mapping):
        out = {k: d for k, v in full.items() if (d := _diff(v, base.get(k, _SAME))) is not _SAME}
        return out or _SAME
    return _SAME if full == base else full


def _mask(delta: Any) -> Any:
    """``True`` for a leaf, a nested mask for a mapping."""
    return {k: _mask(v) for k, v in delta.items()} if isinstance(delta, Mapping) and delta else True


def training_layout(section: TrainingSection) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """How ``params.yaml`` writes ``section``: the shared knobs once, then what each run holds of its own.

    Returns:
        ``(defaults, masks)``: ``defaults`` the ``training.defaults`` mapping (the student run's values of
        the shared keys), ``masks[run]`` the nested field mask of ``training.<run>``: its own keys in full,
        and of the shared ones only those whose value differs from what it would take from the defaults.
        Parsing the written file (:func:`expand_training_defaults`) gives ``section`` back exactly.
    """
    defaults = _pick(to_dict(section.student), _STUDENT_READS)
    code_defaults = TrainingSection()
    masks: dict[str, dict[str, Any]] = {}
    for run, reads in RUN_READS.items():
        cfg = getattr(section, run)
        full = to_dict(cfg)
        baseline = deep_merge(to_dict(getattr(code_defaults, run)), _pick(defaults, reads))
        delta = _diff(full, baseline)
        mask = {} if delta is _SAME else _mask(delta)
        for fld in dataclasses.fields(cfg):
            if fld.name not in _STUDENT_READS:  # a run's own keys are always written in full
                mask[fld.name] = True
        masks[run] = mask
    return defaults, masks


@dataclass(frozen=True)
class VariantConfig:
    """A NAMED override set of the student run: one Table IV row or a baseline.

    ``model`` overrides ``models.student`` (a nested mapping, or dotted keys: ``{pbu: {prompt: false}}``
    == ``{pbu.prompt: false}``); ``terms`` are the objective's terms (eq. (17) minus what the row removes);
    ``objective`` overrides the run's other objective settings the same way (the ManyDepth-like baseline:
    ``{consistency_teacher: same_scale}``).
    """

    model: dict[str, Any] = spec(
        default_factory=dict, doc="overrides of models.student (nested mapping or dotted keys)"
    )
    terms: tuple[TermName, ...] = spec(
        TERM_NAMES, doc="objective terms of this run (photometric, smoothness, consistency, triplet, uncertainty)"
    )
    objective: dict[str, Any] = spec(
        default_factory=dict, doc="overrides of the run's objective besides its terms (nested mapping or dotted keys)"
    )

    def overrides(self) -> dict[str, Any]:
        """The model overrides as dotted keys.

        Raises:
            ConfigError: one key given twice (nested and dotted).
        """
        return flatten_overrides(self.model)

    def student_config(self, base: StudentConfig) -> StudentConfig:
        """``base`` with the overrides applied and validated (dotted key named on error)."""
        try:
            return with_overrides(base, self.overrides())
        except ConfigError as exc:
            raise ConfigError(f"model: applied to models.student: {exc}") from None

    def objective_config(self, base: ObjectiveConfig) -> ObjectiveConfig:
        """``base`` with the ``objective`` overrides and the terms (dotted key named on error)."""
        dotted = flatten_overrides(self.objective)
        if "terms" in dotted:
            raise ConfigError(
                "objective.terms: give the run's terms as the variant's terms, not as an objective override"
            )
        try:
            cfg = with_overrides(base, dotted)
        except ConfigError as exc:
            raise ConfigError(f"objective: applied to the run's objective: {exc}") from None
        return dataclasses.replace(cfg, terms=tuple(self.terms))

    def validate(self) -> None:
        if len(set(self.terms)) != len(self.terms) or not self.terms:
            raise ConfigError(f"terms: expected distinct term names, at least one, got {list(self.terms)}")
        self.overrides()
        flatten_overrides(self.objective)


def _resnet(name: str) -> dict[str, Any]:
    # the GroupMamba shape fields of models.student must be unset for a ResNet (EncoderConfig.validate)
    return {
        "name": name,
        "width": EMBEDDED_RESNET_WIDTH,
        "stem_channels": None,
        "dims": None,
        "depths": None,
        "mlp_ratios": None,
    }


#: The objective terms of the full model, eq. (17).
FULL_TERMS: tuple[str, ...] = TERM_NAMES


def default_ablations() -> dict[str, VariantConfig]:
    """The five Table IV rows of the paper (embedded widths): the default of ``params.yaml``'s ``ablations``.

    This is the only definition of a row: its key names it everywhere (stage ``train_ablation@<row>-*``,
    report model ``ablation_<row>``), ``model`` holds its architecture switches and ``terms`` its objective.
    "w/o Optical Flow" is an objective switch (no triplet loss), not a model one.
    """
    return {
        "no_flow": VariantConfig(terms=tuple(t for t in FULL_TERMS if t != "triplet")),  # type: ignore[arg-type]
        "no_uncertainty": VariantConfig(
            model={"pbu": {"uncertainty": False, "refine": False}},
            terms=tuple(t for t in FULL_TERMS if t != "uncertainty"),
        ),  # type: ignore[arg-type]
        "uncertainty_no_refine": VariantConfig(model={"pbu": {"refine": False}}),
        "no_prompt": VariantConfig(model={"pbu": {"prompt": False}}),
        "resnet34": VariantConfig(model={"encoder": _resnet("resnet34")}),
    }


def _manydepth_baseline() -> VariantConfig:
    # ManyDepth compares scale s with the teacher's scale s; the UM-Depth student (every Table IV row)
    # with the one full-resolution D_hat of the paper's eq. (8)
    return VariantConfig(
        model={"encoder": _resnet("resnet18"), "decoder": "plain"},
        terms=("photometric", "smoothness", "consistency"),
        objective={"consistency_teacher": "same_scale"},
    )


@dataclass(frozen=True)
class BaselinesSection:
    """Baselines measured under the same conditions (the Monodepth2-like one is the teacher run)."""

    manydepth: VariantConfig = spec(
        default_factory=_manydepth_baseline,
        doc="ManyDepth-like: the student run with ResNet18, plain decoder, no flow / uncertainty / prompt / bins terms",
    )


@dataclass(frozen=True)
class EvaluationSection:
    """What the ``evaluate@<model>`` stages measure, and how."""

    kitti: dict[str, Any] = spec(
        default_factory=lambda: {"protocol": "eigen"},
        doc="KITTI depth protocol: a preset name + field overrides (depth_config_from_dict)",
    )
    cityscapes: dict[str, Any] = spec(
        default_factory=lambda: {"protocol": "cityscapes"}, doc="Cityscapes depth protocol (ManyDepth's crop)"
    )
    odometry: OdometryEvalConfig = spec(
        default_factory=OdometryEvalConfig, doc="KITTI devkit odometry protocol (segments 100-800 m, 7-DoF alignment)"
    )
    per_region: bool = spec(
        True, doc="per-region errors (dynamic / boundary / static / texture-less) where the synthetic truth exists"
    )
    regions: RegionEvalConfig = spec(
        default_factory=RegionEvalConfig, doc="boundary band and aggregation of the per-region errors"
    )
    uncertainty: bool = spec(True, doc="sparsification AUSE / AURG for models with an uncertainty head")
    sparsification: UncertaintyEvalConfig = spec(
        default_factory=UncertaintyEvalConfig, doc="removal steps of the sparsification curves"
    )
    batch_size: int = spec(4, min=1, doc="images per forward pass")
    figure_images: int = spec(8, min=0, doc="first N test predictions stored in predictions.npz for the figures")
    device: Literal["auto", "cpu", "cuda"] = spec("auto", doc="auto = cuda when available")

    def depth_config(self, dataset: Literal["kitti", "cityscapes"]) -> DepthEvalConfig:
        return depth_config_from_dict(getattr(self, dataset), dataset)

    def validate(self) -> None:
        self.depth_config("kitti")
        self.depth_config("cityscapes")
