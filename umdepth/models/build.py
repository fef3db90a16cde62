"""Build the teacher, the pose net and the student from frozen config sections.

Defaults are the embedded CPU profile (small widths); :func:`paper_teacher_config`,
:func:`paper_pose_config` and :func:`paper_student_config` give the paper's architectures; the
model-side switches of each Table IV row are the ``model`` overrides of its ``ablations`` entry in
``params.yaml`` (:meth:`umdepth.config.sections.VariantConfig.student_config`).

Note on nested sections: a partial ``encoder:`` mapping in params.yaml starts from
:class:`EncoderConfig`'s own defaults, not from the defaults shown here, so always give ``name`` (and
``num_input_images: 2`` for the pose net); the ``validate`` hooks below reject the inconsistent
combinations this would otherwise produce.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

from torch import nn

from umdepth.config.models import (
    MONODEPTH2_CHANNELS,
    CostVolumeConfig,
    PoseConfig,
    StudentConfig,
    TeacherConfig,
    with_overrides,
)
from umdepth.models.cost_volume import AdaptiveDepthRange
from umdepth.models.depth_decoder import DepthDecoder
from umdepth.models.encoders import EncoderConfig, build_encoder
from umdepth.models.pbu_hrnet import PAPER_PBU_CHANNELS, PBUHRNet, PBUHRNetConfig
from umdepth.models.pose import PoseDecoder, PoseNet
from umdepth.models.student import Student
from umdepth.models.teacher import Teacher
from umdepth.schema import ConfigError

C = TypeVar("C")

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
    "MONODEPTH2_CHANNELS",
]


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
    decoder = DepthDecoder(
        encoder.channels, encoder.reductions, cfg.decoder_channels, cfg.scales, cfg.min_depth, cfg.max_depth
    )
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
            encoder.channels,
            encoder.reductions,
            cfg.plain_channels,
            cfg.pbu.scales,
            cfg.plain_min_depth,
            cfg.plain_max_depth,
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
        pbu=PBUHRNetConfig(
            channels=PAPER_PBU_CHANNELS,
            n_bins=n_bins,
            bin_width_hidden=256,
            bin_logit_hidden=64,
            refine_hidden=32,
            uncertainty_detach=False,
        ),
        plain_channels=MONODEPTH2_CHANNELS,
    )
