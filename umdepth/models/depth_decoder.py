"""The monodepth2-style depth decoder (teacher, and the ManyDepth-like student baseline).

Also holds what every depth decoder returns (:class:`DepthPrediction` per scale inside a
:class:`DecoderOutput`) and the two conv blocks the decoders share.

Decoder shape (Godard et al. 2019, re-implemented from the description): starting at the deepest
encoder level, each stage ``i`` (output stride ``2**i``) is a reflection-padded 3x3 conv + ELU, a
nearest x2 upsampling, a concatenation with the encoder feature of stride ``2**i`` when the encoder
has one (skip connection), and a second 3x3 conv + ELU. A 3x3 conv + sigmoid on the outputs of the
stages at strides 1, 2, 4, 8 gives the disparity at scales 0..3. The stages are derived from the
encoder's ``reductions``, so a ResNet (strides 2..32) and a GroupMamba (strides 4..32) both fit.

Depth comes from the sigmoid disparity by :func:`umdepth.geometry.depth.disp_to_depth`
(``1 / (1/max + (1/min - 1/max) sigma)``, monodepth2's mapping).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from umdepth.config.models import DEFAULT_SCALES
from umdepth.geometry.depth import disp_to_depth

__all__ = [
    "DepthPrediction",
    "DecoderOutput",
    "ConvELU",
    "Conv3x3",
    "DepthDecoder",
    "upsample2x",
    "stage_reductions",
    "select_scales",
    "DEFAULT_SCALES",
]


@dataclass
class DepthPrediction:
    """One output scale of a depth decoder (all maps (B, 1, h, w) at h = H / 2**s unless noted).

    Attributes:
        depth: the final depth D (eq. (22) for PBU-HRNet; ``disp_to_depth`` of the sigmoid for the
            plain decoder).
        disp: the disparity the smoothness term (eq. (6)) is computed on: the sigmoid output for the
            plain decoder (as monodepth2/ManyDepth), ``1 / depth`` for PBU-HRNet.
        feature: the decoder feature the heads of this scale read (B, C_s, h, w): for PBU-HRNet the
            prompt-fused feature; the triplet loss (eq. (15)) uses scales 1..3 (H/2, H/4, H/8).
        depth_pre: D_pre of eq. (19) (PBU-HRNet only).
        depth_post: D_post of eq. (21) (PBU-HRNet with refinement only).
        log_var: s = log sigma^2 of eq. (16), softly floored (PBU-HRNet with uncertainty only).
        uncertainty_mask: M_u of eq. (20) as float 0/1 (PBU-HRNet with refinement only).
    """

    depth: Tensor
    disp: Tensor
    feature: Tensor
    depth_pre: Tensor | None = None
    depth_post: Tensor | None = None
    log_var: Tensor | None = None
    uncertainty_mask: Tensor | None = None


@dataclass
class DecoderOutput:
    """What a depth decoder returns.

    Attributes:
        scales: scale s -> :class:`DepthPrediction` at H / 2**s.
        bin_centres: (B, n_bins) bin centres c(b_i) of eq. (18) (PBU-HRNet only, else None).
    """

    scales: dict[int, DepthPrediction]
    bin_centres: Tensor | None = None

    def __getitem__(self, scale: int) -> DepthPrediction:
        try:
            return self.scales[scale]
        except KeyError:
            raise KeyError(f"scale {scale}: this decoder outputs scales {sorted(self.scales)}") from None


class Conv3x3(nn.Module):
    """3x3 conv with reflection padding (border pixels see mirrored, not zero, context)."""

    def __init__(self, in_channels: int, out_channels: int, *, dilation: int = 1, bias: bool = True) -> None:
        super().__init__()
        self.pad = nn.ReflectionPad2d(dilation)
        self.conv = nn.Conv2d(in_channels, out_channels, 3, dilation=dilation, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(self.pad(x))


class ConvELU(nn.Module):
    """Reflection-padded 3x3 conv followed by ELU (monodepth2's ``ConvBlock``)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.act = nn.ELU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.conv(x))


def upsample2x(x: Tensor) -> Tensor:
    """Nearest-neighbour x2 upsampling (B, C, h, w) -> (B, C, 2h, 2w)."""
    return F.interpolate(x, scale_factor=2.0, mode="nearest")


def stage_reductions(reductions: Sequence[int]) -> list[int]:
    """Strides of the decoder stages, deepest first: ``reductions[-1] / 2, ..., 2, 1``.

    Raises:
        ValueError: if the encoder strides are not consecutive powers of two.
    """
    reductions = list(reductions)
    if not reductions or any(r <= 0 or r & (r - 1) for r in reductions):
        raise ValueError(f"reductions: expected powers of two, got {reductions}")
    if any(b != 2 * a for a, b in zip(reductions, reductions[1:])):
        raise ValueError(f"reductions: expected each level to halve the resolution, got {reductions}")
    n = int(math.log2(reductions[-1]))
    return [2**i for i in range(n - 1, -1, -1)]


def select_scales(configured: Sequence[int], asked: Sequence[int] | None, owner: str) -> tuple[int, ...]:
    """The scales a decoder call computes: ``asked`` (None: all ``configured``), checked against them."""
    if asked is None:
        return tuple(configured)
    unknown = sorted(set(asked) - set(configured))
    if unknown or not asked:
        raise ValueError(
            f"{owner} scales: expected a non-empty subset of the configured scales {sorted(configured)}, "
            f"got {list(asked)}"
        )
    return tuple(sorted(set(asked)))


def _check_features(features: Sequence[Tensor], channels: Sequence[int], owner: str) -> None:
    if len(features) != len(channels):
        raise ValueError(f"{owner} features: expected {len(channels)} levels, got {len(features)}")
    for i, (f, c) in enumerate(zip(features, channels)):
        if f.dim() != 4 or f.shape[1] != c:
            raise ValueError(f"{owner} features[{i}]: expected (B, {c}, h, w), got {tuple(f.shape)}")


class DepthDecoder(nn.Module):
    """Monodepth2-style sigmoid-disparity decoder behind any encoder.

    Behind the student (the ManyDepth-like baseline) it reads ManyDepth's levels: the skip at the
    matching stride is the encoder's pre-matching feature (``pre_matching_skip``, read by
    :class:`umdepth.models.student.Student`); the teacher has no matching and is unaffected.

    Args:
        encoder_channels: channels of the encoder levels (shallow to deep).
        encoder_reductions: strides of the encoder levels (e.g. (2, 4, 8, 16, 32)).
        channels: decoder channels of the stages at strides 1, 2, 4, 8, 16, ... (monodepth2:
            (16, 32, 64, 128, 256)); needs one entry per stage (``log2(max stride)`` entries).
        scales: output scales (s -> stride 2**s), each must be a stage stride.
        min_depth, max_depth: depth range of :func:`disp_to_depth`.
    """

    #: ManyDepth feeds this decoder the matching level's feature from *before* the cost volume fusion.
    pre_matching_skip = True

    def __init__(
        self,
        encoder_channels: Sequence[int],
        encoder_reductions: Sequence[int],
        channels: Sequence[int] = (16, 32, 64, 128, 256),
        scales: Sequence[int] = DEFAULT_SCALES,
        min_depth: float = 0.1,
        max_depth: float = 100.0,
    ) -> None:
        super().__init__()
        if len(encoder_channels) != len(encoder_reductions):
            raise ValueError(
                f"encoder_channels / encoder_reductions: expected one channel count per level, got "
                f"{list(encoder_channels)} and {list(encoder_reductions)}"
            )
        strides = stage_reductions(encoder_reductions)
        if len(channels) < len(strides):
            raise ValueError(
                f"channels: expected {len(strides)} entries (strides 1..{strides[0]}), got {list(channels)}"
            )
        for s in scales:
            if 2**s not in strides:
                raise ValueError(
                    f"scales: scale {s} (stride {2**s}) is not a decoder stage (strides {sorted(strides)})"
                )
        if not 0 < min_depth < max_depth:
            raise ValueError(f"min_depth/max_depth: expected 0 < min < max, got {min_depth}, {max_depth}")
        self.encoder_channels = tuple(int(c) for c in encoder_channels)
        self.encoder_reductions = tuple(int(r) for r in encoder_reductions)
        self.scales = tuple(sorted(scales))
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        self.strides = strides
        skip_of = {r: c for r, c in zip(self.encoder_reductions, self.encoder_channels)}
        self.pre = nn.ModuleList()
        self.post = nn.ModuleList()
        in_c = self.encoder_channels[-1]
        for stride in strides:
            out_c = int(channels[int(math.log2(stride))])
            self.pre.append(ConvELU(in_c, out_c))
            self.post.append(ConvELU(out_c + skip_of.get(stride, 0), out_c))
            in_c = out_c
        self._skip_index = {r: i for i, r in enumerate(self.encoder_reductions)}
        self.heads = nn.ModuleDict({str(s): Conv3x3(int(channels[s]), 1) for s in self.scales})

    def forward(self, features: Sequence[Tensor], scales: Sequence[int] | None = None) -> DecoderOutput:
        """Decode encoder levels into sigmoid disparities.

        Args:
            features: encoder levels, ``features[l]`` of shape (B, encoder_channels[l], H/r_l, W/r_l).
            scales: the output scales to compute (a subset of the configured ones; inference needs only
                scale 0); None: all of them.

        Returns:
            :class:`DecoderOutput` with ``disp`` in (0, 1) and ``depth`` in [min_depth, max_depth]
            at each scale; ``feature`` is the stage output that feeds that scale's head.
        """
        _check_features(features, self.encoder_channels, "DepthDecoder")
        wanted = select_scales(self.scales, scales, "DepthDecoder")
        x = features[-1]
        out: dict[int, DepthPrediction] = {}
        for stride, pre, post in zip(self.strides, self.pre, self.post):
            x = upsample2x(pre(x))
            if stride in self._skip_index:
                x = torch.cat([x, features[self._skip_index[stride]]], dim=1)
            x = post(x)
            s = int(math.log2(stride))
            if s in wanted:
                disp = torch.sigmoid(self.heads[str(s)](x))
                _, depth = disp_to_depth(disp, self.min_depth, self.max_depth)
                out[s] = DepthPrediction(depth=depth, disp=disp, feature=x)
        return DecoderOutput(scales=out)
