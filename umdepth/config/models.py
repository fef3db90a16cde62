"""The model sections of ``params.yaml``: encoder, teacher, pose, student (PBU-HRNet, cost volume), flow.

Plain frozen dataclasses; the networks they describe are built by :mod:`umdepth.models.build`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from umdepth.config.schema import ConfigError, from_dict, replace_path, spec, to_dict

__all__ = [
    "EncoderName",
    "InputNorm",
    "GROUPMAMBA_TINY",
    "GROUPMAMBA_CPU",
    "EncoderConfig",
    "DEFAULT_SCALES",
    "PAPER_PBU_CHANNELS",
    "PBUHRNetConfig",
    "MONODEPTH2_CHANNELS",
    "TeacherConfig",
    "PoseConfig",
    "CostVolumeConfig",
    "StudentConfig",
    "FlowConfig",
    "with_overrides",
]

C = TypeVar("C")

EncoderName = Literal["resnet18", "resnet34", "groupmamba_tiny", "groupmamba"]


InputNorm = Literal["auto", "monodepth2", "imagenet", "none"]


# The official GroupMamba-Tiny (Shaker et al. 2024, ``groupmamba_tiny``): stem width, stage widths,
# blocks per stage and FFN expansion per stage.
GROUPMAMBA_TINY = {
    "stem_channels": 32,
    "dims": (64, 128, 348, 448),
    "depths": (3, 4, 9, 3),
    "mlp_ratios": (8.0, 8.0, 4.0, 4.0),
}


# The CPU-sized variant used by the embedded profile (1.15 M parameters): Tiny's MLP ratios, half its
# stage-1 width (and stem), fewer blocks.
GROUPMAMBA_CPU = {
    "stem_channels": 16,
    "dims": (32, 64, 128, 192),
    "depths": (1, 1, 2, 1),
    "mlp_ratios": (8.0, 8.0, 4.0, 4.0),
}


@dataclass(frozen=True)
class EncoderConfig:
    """Which encoder to build and how large (defaults: the embedded CPU profile's student encoder).

    ``groupmamba_tiny`` is the official Tiny model exactly (its shape fields must stay unset);
    ``groupmamba`` is the same code with the shape fields below (unset fields take the CPU variant's
    values). ``width`` scales the ResNet channel counts (ImageNet weights load only at width 1).
    """

    name: EncoderName = spec("groupmamba", doc="encoder family / preset")
    width: float = spec(1.0, min=0.0625, max=4.0, doc="ResNet channel multiplier (1 = torchvision widths)")
    stem_channels: int | None = spec(None, min=4, doc="GroupMamba stem width (variant 'groupmamba' only)")
    dims: tuple[int, ...] | None = spec(None, min=4, doc="GroupMamba stage widths, 4 stages, each divisible by 4")
    depths: tuple[int, ...] | None = spec(None, min=1, doc="GroupMamba blocks per stage, 4 stages")
    mlp_ratios: tuple[float, ...] | None = spec(None, min=0.25, doc="GroupMamba FFN expansion per stage")
    d_state: int = spec(1, min=1, max=64, doc="GroupMamba SSM state size (official: 1)")
    drop_path: float = spec(0.0, min=0.0, max=0.9, doc="GroupMamba stochastic-depth rate (linear over blocks)")
    num_input_images: int = spec(1, min=1, max=8, doc="RGB frames stacked on the channel axis (pose net: 2)")
    weights: str | None = spec(None, doc="path of an ImageNet checkpoint to load by parameter name")
    scan_impl: Literal["fast", "reference"] = spec("fast", doc="selective-scan implementation (GroupMamba)")
    input_norm: InputNorm = spec("auto", doc="input normalisation inside the encoder (see base.py)")

    @property
    def is_resnet(self) -> bool:
        return self.name.startswith("resnet")

    def validate(self) -> None:
        """Cross-field checks; raise :class:`ConfigError` naming the offending key."""
        shape_fields = {k: getattr(self, k) for k in ("stem_channels", "dims", "depths", "mlp_ratios")}
        if self.is_resnet or self.name == "groupmamba_tiny":
            for key, value in shape_fields.items():
                if value is not None:
                    raise ConfigError(f"{key}: only used by name 'groupmamba', got {value!r} with name {self.name!r}")
        if not self.is_resnet and self.width != 1.0:
            raise ConfigError(
                f"width: only used by ResNet encoders, got {self.width} with name {self.name!r} (use dims)"
            )
        if self.is_resnet and self.weights is not None and self.width != 1.0:
            raise ConfigError(f"weights: ImageNet weights need width 1.0, got width {self.width}")
        if self.name == "groupmamba":
            for key in ("dims", "depths", "mlp_ratios"):
                value = shape_fields[key]
                if value is not None and len(value) != 4:
                    raise ConfigError(f"{key}: expected 4 values (one per stage), got {list(value)}")
            for i, d in enumerate(self.groupmamba_shape()["dims"]):  # type: ignore[arg-type]
                if d % 4 or d < 16:
                    raise ConfigError(
                        f"dims[{i}]: expected a multiple of 4 (four scan groups) and >= 16 (the C//16 affinity "
                        f"bottleneck), got {d}"
                    )

    def groupmamba_shape(self) -> dict[str, object]:
        """Stem/dims/depths/mlp_ratios of a GroupMamba variant (Tiny preset or CPU defaults + overrides)."""
        if self.name == "groupmamba_tiny":
            return dict(GROUPMAMBA_TINY)
        shape = dict(GROUPMAMBA_CPU)
        for key in shape:
            value = getattr(self, key)
            if value is not None:
                shape[key] = tuple(float(v) for v in value) if key == "mlp_ratios" else value
        return shape

    def resolved_input_norm(self) -> InputNorm:
        if self.input_norm != "auto":
            return self.input_norm
        return "monodepth2" if self.is_resnet else "imagenet"


DEFAULT_SCALES: tuple[int, ...] = (0, 1, 2, 3)


# Decoder widths at strides 1, 2, 4, 8, 16, 32 for the paper profile (monodepth2/HR-Depth widths,
# the stride-32 bottleneck projected to 256).
PAPER_PBU_CHANNELS = (16, 32, 64, 128, 256, 256)


@dataclass(frozen=True)
class PBUHRNetConfig:
    """Every knob of PBU-HRNet (defaults: the embedded CPU profile; paper values in the docs)."""

    channels: tuple[int, ...] = spec(
        (8, 16, 24, 32, 48, 64),
        min=4,
        doc="decoder widths at strides 1, 2, 4, 8, 16, 32 (paper: 16, 32, 64, 128, 256, 256)",
    )
    scales: tuple[int, ...] = spec(DEFAULT_SCALES, min=0, max=3, doc="output scales (s -> H / 2**s)")
    bin_range: Literal["fixed", "cost_volume"] = spec(
        "fixed",
        doc="fixed: bins over [min_depth, max_depth]; cost_volume: over the student's adaptive matching range (the "
        "teacher's scale)",
    )
    min_depth: float = spec(
        0.1, min=0.0, min_exclusive=True, doc="d_min of the bins (ManyDepth range 0.1; bin_range fixed)"
    )
    max_depth: float = spec(
        100.0, min=0.0, min_exclusive=True, doc="d_max of the bins (ManyDepth range 100; bin_range fixed)"
    )
    n_bins: int = spec(32, min=2, max=512, doc="number of adaptive bins (paper profile: 128, SQLdepth; AdaBins 256)")
    bin_width_hidden: int = spec(64, min=4, doc="hidden width of the bin-width MLP")
    bin_logit_hidden: int = spec(32, min=4, doc="hidden channels of the per-pixel bin-logit MLP (at least C_s)")
    prompt: bool = spec(True, doc="Table IV 'w/o Prompt' switches this off")
    prompt_len: int = spec(5, min=1, max=64, doc="learnable maps per prompt bank (PromptIR: 5)")
    prompt_ratio: float = spec(0.5, min=0.0, min_exclusive=True, max=4.0, doc="prompt channels / feature channels")
    prompt_size: tuple[int, int] = spec((6, 20), min=1, doc="stored (h, w) of each prompt map")
    uncertainty: bool = spec(True, doc="predict log sigma^2 per scale (Table IV 'w/o Uncertainty')")
    uncertainty_init_var: float = spec(1e-2, min=0.0, min_exclusive=True, doc="sigma^2 at initialisation")
    uncertainty_floor: float = spec(1e-6, min=0.0, min_exclusive=True, doc="soft floor of sigma^2")
    uncertainty_detach: bool = spec(
        True,
        doc="true: the variance head reads the decoder feature through a stop-gradient (eq. (16) still moves depth "
        "through its residual; embedded: val abs_rel 0.320 vs 0.423 attached, decisions.md); false (paper profile): "
        "eq. (16) also shapes the shared feature",
    )
    refine: bool = spec(True, doc="uncertainty-masked refinement, eqs. (20)-(22) (Table IV 'no refine')")
    refine_mode: Literal["residual_logits", "neighbourhood"] = spec(
        "residual_logits", doc="p_post module (options C / B)"
    )
    refine_quantile: float = spec(0.8, min=0.0, max=1.0, doc="per-image variance quantile of M_u (paper: 0.8)")
    refine_hidden: int = spec(32, min=4, doc="hidden channels of the residual-logit refiner")
    refine_dilations: tuple[int, ...] = spec((1, 2, 4), min=1, doc="dilations of the refiner's separable convs")
    refine_kernel: int = spec(5, min=3, doc="window of the neighbourhood refiner (odd)")

    def validate(self) -> None:
        if len(self.channels) != 6:
            raise ConfigError(f"channels: expected 6 widths (strides 1, 2, 4, 8, 16, 32), got {list(self.channels)}")
        if not self.min_depth < self.max_depth:
            raise ConfigError(f"max_depth: expected > min_depth ({self.min_depth}), got {self.max_depth}")
        if self.refine and not self.uncertainty:
            raise ConfigError("refine: the refinement is masked by the uncertainty (eq. 20): needs uncertainty: true")
        if not 0.0 < self.refine_quantile < 1.0:
            raise ConfigError(f"refine_quantile: expected in (0, 1), got {self.refine_quantile}")
        if self.refine_kernel % 2 == 0:
            raise ConfigError(f"refine_kernel: expected an odd window, got {self.refine_kernel}")
        if len(self.refine_dilations) < 2:
            raise ConfigError(
                f"refine_dilations: expected 2 or more separable convs, got {list(self.refine_dilations)}"
            )
        if self.uncertainty_floor >= self.uncertainty_init_var:
            raise ConfigError(
                f"uncertainty_floor: expected < uncertainty_init_var ({self.uncertainty_init_var}), got "
                f"{self.uncertainty_floor}"
            )
        if len(set(self.scales)) != len(self.scales):
            raise ConfigError(f"scales: expected distinct scales, got {list(self.scales)}")


#: monodepth2's decoder widths at strides 1, 2, 4, 8, 16.
MONODEPTH2_CHANNELS = (16, 32, 64, 128, 256)


_SMALL_PLAIN_CHANNELS = (8, 16, 32, 64, 128)


@dataclass(frozen=True)
class TeacherConfig:
    """The single-frame teacher: encoder + monodepth2-style decoder."""

    encoder: EncoderConfig = spec(
        default_factory=lambda: EncoderConfig(name="resnet18", width=0.25), doc="paper: resnet18, width 1"
    )
    decoder_channels: tuple[int, ...] = spec(
        _SMALL_PLAIN_CHANNELS, min=4, doc="widths at strides 1..16 (paper: 16, 32, 64, 128, 256)"
    )
    scales: tuple[int, ...] = spec(DEFAULT_SCALES, min=0, max=3)
    min_depth: float = spec(0.1, min=0.0, min_exclusive=True, doc="disp_to_depth range (monodepth2: 0.1)")
    max_depth: float = spec(100.0, min=0.0, min_exclusive=True, doc="disp_to_depth range (monodepth2: 100)")

    def validate(self) -> None:
        if self.encoder.num_input_images != 1:
            raise ConfigError(
                "encoder.num_input_images: the teacher encodes one frame, expected 1, got "
                f"{self.encoder.num_input_images}"
            )
        if not self.min_depth < self.max_depth:
            raise ConfigError(f"max_depth: expected > min_depth ({self.min_depth}), got {self.max_depth}")


@dataclass(frozen=True)
class PoseConfig:
    """The two-frame pose network (shared by teacher, student and cost volume)."""

    encoder: EncoderConfig = spec(
        default_factory=lambda: EncoderConfig(name="resnet18", width=0.25, num_input_images=2),
        doc="paper: resnet18, width 1, 2 images",
    )
    hidden_channels: int = spec(64, min=4, doc="pose decoder width (monodepth2: 256)")
    output_scale: float = spec(0.01, min=0.0, min_exclusive=True, doc="factor on the 6 outputs (monodepth2: 0.01)")

    def validate(self) -> None:
        if self.encoder.num_input_images != 2:
            raise ConfigError(
                "encoder.num_input_images: the pose net stacks two frames, expected 2, got "
                f"{self.encoder.num_input_images}"
            )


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
            raise ConfigError(
                f"init_max_depth: expected > init_min_depth ({self.init_min_depth}), got {self.init_max_depth}"
            )


@dataclass(frozen=True)
class StudentConfig:
    """The multi-frame student (all Table IV switches live here or in ``pbu``)."""

    encoder: EncoderConfig = spec(
        default_factory=EncoderConfig, doc="paper: groupmamba_tiny; Table IV: resnet34; baseline: resnet18"
    )
    decoder: Literal["pbu_hrnet", "plain"] = spec(
        "pbu_hrnet", doc="'plain' = monodepth2 sigmoid-disparity decoder (ManyDepth-like baseline)"
    )
    pbu: PBUHRNetConfig = spec(
        default_factory=PBUHRNetConfig, doc="PBU-HRNet knobs (pbu.scales also sets the plain decoder's scales)"
    )
    plain_channels: tuple[int, ...] = spec(
        _SMALL_PLAIN_CHANNELS, min=4, doc="plain decoder widths at strides 1..16 (paper: 16..256)"
    )
    plain_min_depth: float = spec(0.1, min=0.0, min_exclusive=True, doc="plain decoder disp_to_depth range")
    plain_max_depth: float = spec(100.0, min=0.0, min_exclusive=True, doc="plain decoder disp_to_depth range")
    cost_volume: CostVolumeConfig = spec(default_factory=CostVolumeConfig)

    def validate(self) -> None:
        if self.encoder.num_input_images != 1:
            raise ConfigError(
                "encoder.num_input_images: the student encodes one frame at a time, expected 1, got "
                f"{self.encoder.num_input_images}"
            )
        if not self.plain_min_depth < self.plain_max_depth:
            raise ConfigError(
                f"plain_max_depth: expected > plain_min_depth ({self.plain_min_depth}), got {self.plain_max_depth}"
            )


def with_overrides(cfg: C, overrides: Mapping[str, Any]) -> C:
    """A copy of section ``cfg`` with dotted-key overrides applied and validated (``{"pbu.prompt": False}``)."""
    data = to_dict(cfg)
    for key, value in overrides.items():
        replace_path(data, key, value)
    return from_dict(type(cfg), data)


@dataclass(frozen=True)
class FlowConfig:
    """Which flow teacher computes F_{t -> t-1} (eq. (10))."""

    method: Literal["dis", "rpknet", "oracle"] = spec(
        "dis", doc="dis: OpenCV DIS (no weights); rpknet: the paper's (ptlflow + weights); oracle: true flow"
    )
    dis_preset: Literal["ultrafast", "fast", "medium"] = spec("medium", doc="OpenCV DIS preset")
    rpknet_weights: str | None = spec(None, doc="rpknet: path of a ptlflow RPKNet checkpoint (e.g. rpknet-kitti)")
    rpknet_iters: int = spec(32, min=1, max=64, doc="rpknet: refinement iterations (32 with the released weights)")
    rpknet_group_norm_groups: int = spec(
        4, min=1, doc="rpknet: group_norm_num_groups (4 for the released weights; class default 8 loads but is wrong)"
    )
    device: str = spec("cpu", doc="rpknet: torch device")

    def validate(self) -> None:
        if self.method == "rpknet" and not self.rpknet_weights:
            raise ConfigError(
                'rpknet_weights: required when method is "rpknet" (expected the path of an RPKNet checkpoint), got null'
            )
