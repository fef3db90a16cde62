"""Build the teacher, the pose net and the student from frozen config sections.

Defaults are the embedded CPU profile (small widths); :func:`paper_teacher_config`,
:func:`paper_pose_config` and :func:`paper_student_config` give the paper's architectures, and
:data:`TABLE_IV_STUDENT_OVERRIDES` the model-side switches of each Table IV row, as dotted overrides
of the student section (apply them with :func:`with_overrides`).

Note on nested sections: a partial ``encoder:`` mapping in params.yaml starts from
:class:`EncoderConfig`'s own defaults, not from the defaults shown here, so always give ``name`` (and
``num_input_images: 2`` for the pose net); the ``validate`` hooks below reject the inconsistent
combinations this would otherwise produce.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from torch import nn

from umdepth.models.cost_volume import AdaptiveDepthRange
from umdepth.models.depth_decoder import DEFAULT_SCALES, DepthDecoder
from umdepth.models.encoders import EncoderConfig, build_encoder
from umdepth.models.pbu_hrnet import PAPER_PBU_CHANNELS, PBUHRNet, PBUHRNetConfig
from umdepth.models.pose import PoseDecoder, PoseNet
from umdepth.models.student import Student
from umdepth.models.teacher import Teacher
from umdepth.schema import ConfigError, from_dict, replace_path, spec, to_dict

__all__ = [
    "TeacherConfig",
    "PoseConfig",
    "CostVolumeConfig",
    "StudentConfig",
    "build_teacher",
    "build_pose",
    "build_student",
    "count_parameters",
    "with_overrides",
    "paper_teacher_config",
    "paper_pose_config",
    "paper_student_config",
    "TABLE_IV_STUDENT_OVERRIDES",
    "MONODEPTH2_CHANNELS",
]

C = TypeVar("C")

#: monodepth2's decoder widths at strides 1, 2, 4, 8, 16.
MONODEPTH2_CHANNELS = (16, 32, 64, 128, 256)
_SMALL_PLAIN_CHANNELS = (8, 16, 32, 64, 128)


@dataclass(frozen=True)
class TeacherConfig:
    """The single-frame teacher: encoder + monodepth2-style decoder."""

    encoder: EncoderConfig = spec(default_factory=lambda: EncoderConfig(name="resnet18", width=0.25), doc="paper: resnet18, width 1")
    decoder_channels: tuple[int, ...] = spec(_SMALL_PLAIN_CHANNELS, min=4, doc="widths at strides 1..16 (paper: 16, 32, 64, 128, 256)")
    scales: tuple[int, ...] = spec(DEFAULT_SCALES, min=0, max=3)
    min_depth: float = spec(0.1, min=0.0, min_exclusive=True, doc="disp_to_depth range (monodepth2: 0.1)")
    max_depth: float = spec(100.0, min=0.0, min_exclusive=True, doc="disp_to_depth range (monodepth2: 100)")

    def validate(self) -> None:
        if self.encoder.num_input_images != 1:
            raise ConfigError(f"encoder.num_input_images: the teacher encodes one frame, expected 1, got {self.encoder.num_input_images}")
        if not self.min_depth < self.max_depth:
            raise ConfigError(f"max_depth: expected > min_depth ({self.min_depth}), got {self.max_depth}")


@dataclass(frozen=True)
class PoseConfig:
    """The two-frame pose network (shared by teacher, student and cost volume)."""

    encoder: EncoderConfig = spec(
        default_factory=lambda: EncoderConfig(name="resnet18", width=0.25, num_input_images=2), doc="paper: resnet18, width 1, 2 images"
    )
    hidden_channels: int = spec(64, min=4, doc="pose decoder width (monodepth2: 256)")
    output_scale: float = spec(0.01, min=0.0, min_exclusive=True, doc="factor on the 6 outputs (monodepth2: 0.01)")

    def validate(self) -> None:
        if self.encoder.num_input_images != 2:
            raise ConfigError(f"encoder.num_input_images: the pose net stacks two frames, expected 2, got {self.encoder.num_input_images}")


@dataclass(frozen=True)
class CostVolumeConfig:
    """ManyDepth's matching cost volume and its adaptive depth range."""

    num_depth_bins: int = spec(96, min=2, max=512, doc="depth hypotheses (ManyDepth: 96)")
    matching_reduction: int = spec(4, choices=(4, 8), doc="stride of the matched features (ManyDepth: 4)")
    edge_margin: float = spec(2.0, min=0.0, doc="border pixels excluded from matching (ManyDepth: 2)")
    chunk: int = spec(16, min=1, doc="hypotheses warped per grid_sample call (memory knob, no effect on values)")
    init_min_depth: float = spec(0.1, min=0.0, min_exclusive=True, doc="starting min of the range (ManyDepth: 0.1)")
    init_max_depth: float = spec(10.0, min=0.0, min_exclusive=True, doc="starting max of the range (ManyDepth: 10)")
    momentum: float = spec(0.99, min=0.0, max=0.999999, doc="EMA momentum of the range")
    min_scale: float = spec(0.9, min=0.0, min_exclusive=True, doc="widening of the teacher's minimum")
    max_scale: float = spec(1.1, min=1.0, doc="widening of the teacher's maximum")
    floor: float = spec(0.1, min=0.0, min_exclusive=True, doc="lower bound of the widened minimum")
    reduction: Literal["mean_of_images", "batch"] = spec("mean_of_images", doc="batch statistic of the teacher depth")

    def validate(self) -> None:
        if not self.init_min_depth < self.init_max_depth:
            raise ConfigError(f"init_max_depth: expected > init_min_depth ({self.init_min_depth}), got {self.init_max_depth}")


@dataclass(frozen=True)
class StudentConfig:
    """The multi-frame student (all Table IV switches live here or in ``pbu``)."""

    encoder: EncoderConfig = spec(default_factory=EncoderConfig, doc="paper: groupmamba_tiny; Table IV: resnet34; baseline: resnet18")
    decoder: Literal["pbu_hrnet", "plain"] = spec("pbu_hrnet", doc="'plain' = monodepth2 sigmoid-disparity decoder (ManyDepth-like baseline)")
    pbu: PBUHRNetConfig = spec(default_factory=PBUHRNetConfig, doc="PBU-HRNet knobs (pbu.scales also sets the plain decoder's scales)")
    plain_channels: tuple[int, ...] = spec(_SMALL_PLAIN_CHANNELS, min=4, doc="plain decoder widths at strides 1..16 (paper: 16..256)")
    plain_min_depth: float = spec(0.1, min=0.0, min_exclusive=True, doc="plain decoder disp_to_depth range")
    plain_max_depth: float = spec(100.0, min=0.0, min_exclusive=True, doc="plain decoder disp_to_depth range")
    cost_volume: CostVolumeConfig = spec(default_factory=CostVolumeConfig)

    def validate(self) -> None:
        if self.encoder.num_input_images != 1:
            raise ConfigError(f"encoder.num_input_images: the student encodes one frame at a time, expected 1, got {self.encoder.num_input_images}")
        if not self.plain_min_depth < self.plain_max_depth:
            raise ConfigError(f"plain_max_depth: expected > plain_min_depth ({self.plain_min_depth}), got {self.plain_max_depth}")


def _validated(cfg: C) -> C:
    # Sections built in Python (not through from_dict) are validated here, nested ones first.
    for f in dataclasses.fields(cfg):  # type: ignore[arg-type]
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and hasattr(value, "validate"):
            try:
                value.validate()
            except ConfigError as exc:
                raise ConfigError(f"{f.name}.{exc}") from None
    cfg.validate()  # type: ignore[attr-defined]
    return cfg


def build_teacher(cfg: TeacherConfig | None = None) -> Teacher:
    """Teacher depth network (encoder + monodepth2-style decoder)."""
    cfg = _validated(cfg or TeacherConfig())
    encoder = build_encoder(cfg.encoder)
    decoder = DepthDecoder(encoder.channels, encoder.reductions, cfg.decoder_channels, cfg.scales, cfg.min_depth, cfg.max_depth)
    return Teacher(encoder, decoder)


def build_pose(cfg: PoseConfig | None = None) -> PoseNet:
    """Two-frame pose network."""
    cfg = _validated(cfg or PoseConfig())
    encoder = build_encoder(cfg.encoder)
    return PoseNet(encoder, PoseDecoder(encoder.channels[-1], cfg.hidden_channels, cfg.output_scale))


def build_student(cfg: StudentConfig | None = None) -> Student:
    """Multi-frame student: encoder + cost volume + PBU-HRNet (or the plain decoder)."""
    cfg = _validated(cfg or StudentConfig())
    encoder = build_encoder(cfg.encoder)
    decoder: nn.Module
    if cfg.decoder == "pbu_hrnet":
        decoder = PBUHRNet(encoder.channels, encoder.reductions, cfg.pbu)
    else:
        decoder = DepthDecoder(
            encoder.channels, encoder.reductions, cfg.plain_channels, cfg.pbu.scales, cfg.plain_min_depth, cfg.plain_max_depth
        )
    cv = cfg.cost_volume
    depth_range = AdaptiveDepthRange(
        cv.init_min_depth,
        cv.init_max_depth,
        momentum=cv.momentum,
        min_scale=cv.min_scale,
        max_scale=cv.max_scale,
        floor=cv.floor,
        reduction=cv.reduction,
    )
    return Student(
        encoder,
        decoder,
        depth_range,
        num_depth_bins=cv.num_depth_bins,
        matching_reduction=cv.matching_reduction,
        edge_margin=cv.edge_margin,
        chunk=cv.chunk,
    )


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def with_overrides(cfg: C, overrides: Mapping[str, Any]) -> C:
    """A copy of section ``cfg`` with dotted-key overrides applied and validated (``{"pbu.prompt": False}``)."""
    data = to_dict(cfg)
    for key, value in overrides.items():
        replace_path(data, key, value)
    return from_dict(type(cfg), data)


def paper_teacher_config(weights: str | None = None) -> TeacherConfig:
    """The paper's teacher: ResNet18 (ImageNet weights from ``weights``) + monodepth2 decoder."""
    return TeacherConfig(encoder=EncoderConfig(name="resnet18", weights=weights), decoder_channels=MONODEPTH2_CHANNELS)


def paper_pose_config(weights: str | None = None) -> PoseConfig:
    """The paper's pose net: ResNet18 on two stacked frames + monodepth2 pose decoder (256)."""
    return PoseConfig(encoder=EncoderConfig(name="resnet18", num_input_images=2, weights=weights), hidden_channels=256)


def paper_student_config(weights: str | None = None, n_bins: int = 128) -> StudentConfig:
    """The paper's student: GroupMamba-Tiny + cost volume (96) + PBU-HRNet at paper widths."""
    return StudentConfig(
        encoder=EncoderConfig(name="groupmamba_tiny", weights=weights),
        pbu=PBUHRNetConfig(channels=PAPER_PBU_CHANNELS, n_bins=n_bins, bin_width_hidden=256, bin_logit_hidden=64, refine_hidden=32),
        plain_channels=MONODEPTH2_CHANNELS,
    )


#: Model-side switches of each Table IV row (and the ManyDepth-like baseline), as dotted overrides
#: of the student section. "w/o Optical Flow" is an objective switch (no triplet loss), not a model one.
#: The ResNet rows set only ``encoder.name``: the profile chooses the width (1.0 for the paper).
TABLE_IV_STUDENT_OVERRIDES: dict[str, dict[str, Any]] = {
    "um_depth": {},
    "wo_uncertainty_no_refine": {"pbu.uncertainty": False, "pbu.refine": False},
    "w_uncertainty_no_refine": {"pbu.refine": False},
    "wo_prompt": {"pbu.prompt": False},
    "resnet34_encoder": {"encoder.name": "resnet34", "encoder.stem_channels": None, "encoder.dims": None, "encoder.depths": None, "encoder.mlp_ratios": None},
    "manydepth_baseline": {
        "encoder.name": "resnet18",
        "encoder.stem_channels": None,
        "encoder.dims": None,
        "encoder.depths": None,
        "encoder.mlp_ratios": None,
        "decoder": "plain",
    },
}
