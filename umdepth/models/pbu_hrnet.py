"""PBU-HRNet: the student's Prompt-, Bins- and Uncertainty-HRNet decoder (Sec. "Model Architecture").

Structure (re-implemented from the paper's text and the HR-Depth / UNet++ descriptions):

1. Per-level 1x1 projections bring every encoder level (any encoder: ResNet strides 2..32,
   GroupMamba 4..32) to the decoder width of its stride (``channels[log2 stride]``).
2. A nested ("HR") decoder: node X[k][j] (level k, column j >= 1) fuses the upsampled X[k+1][j-1]
   (3x3 conv + ELU, nearest x2) with all earlier nodes of its level X[k][0..j-1] by a
   squeeze-excitation channel gate and a 3x3 conv + ELU. The last node of each level (the diagonal
   X[k][L-1-k]) is that level's output; below the shallowest encoder stride, plain upsampling
   stages continue to full resolution.
3. At every output stride (scales 0..3 -> strides 1, 2, 4, 8) the level output passes the prompt
   fusion (:mod:`umdepth.models.prompt`) *before* the next level up reads it, so the prompt-fused
   feature is both what the heads read and what the following layers receive.
4. Heads per scale on the fused feature h_s: bin logits (1x1 MLP) -> softmax -> D_pre (eq. (19)) with
   per-image bin centres (eq. (18)) from the pooled bottleneck; log-variance (eq. (16)); and the
   refinement: M_u (eq. (20)), p_post -> D_post (eq. (21)), D (eq. (22)).

Table IV switches: ``prompt``, ``uncertainty``, ``refine`` (refine needs uncertainty).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from umdepth.config.models import PAPER_PBU_CHANNELS, PBUHRNetConfig
from umdepth.models.bins import BinLogitsHead, BinWidthHead, bin_centres, bin_probabilities, expected_depth
from umdepth.models.depth_decoder import (
    ConvELU,
    DecoderOutput,
    DepthPrediction,
    _check_features,
    select_scales,
    stage_reductions,
    upsample2x,
)
from umdepth.models.prompt import PromptedFusion
from umdepth.models.refine import NeighbourhoodRefiner, ResidualLogitRefiner, blend_refined, uncertainty_mask
from umdepth.models.uncertainty_head import UncertaintyHead

__all__ = ["PBUHRNetConfig", "PBUHRNet", "PAPER_PBU_CHANNELS"]


class SqueezeExcite(nn.Module):
    """Channel gate sigmoid(W2 relu(W1 mean(x))) (HR-Depth's feature-fusion SE)."""

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.fc = nn.Sequential(
            nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels), nn.Sigmoid()
        )

    def forward(self, x: Tensor) -> Tensor:
        return x * self.fc(x.mean(dim=(2, 3)))[:, :, None, None]


class NestedNode(nn.Module):
    """X[k][j] = ConvELU(SE(cat(up(ConvELU(X[k+1][j-1])), X[k][0], ..., X[k][j-1])))."""

    def __init__(self, deeper_channels: int, channels: int, n_same_level: int) -> None:
        super().__init__()
        self.up = ConvELU(deeper_channels, channels)
        fused = channels * (n_same_level + 1)
        self.gate = SqueezeExcite(fused)
        self.conv = ConvELU(fused, channels)

    def forward(self, deeper: Tensor, same_level: Sequence[Tensor]) -> Tensor:
        x = torch.cat([upsample2x(self.up(deeper)), *same_level], dim=1)
        return self.conv(self.gate(x))


class UpStage(nn.Module):
    """A stage below the shallowest encoder stride: ConvELU, nearest x2, ConvELU."""

    def __init__(self, in_channels: int, channels: int) -> None:
        super().__init__()
        self.pre = ConvELU(in_channels, channels)
        self.post = ConvELU(channels, channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.post(upsample2x(self.pre(x)))


class ScaleHeads(nn.Module):
    """The heads of one output scale: bin logits, log-variance, refiner."""

    def __init__(self, channels: int, cfg: PBUHRNetConfig) -> None:
        super().__init__()
        self.logits = BinLogitsHead(channels, cfg.n_bins, max(cfg.bin_logit_hidden, channels))
        self.uncertainty = (
            UncertaintyHead(
                channels, max(channels // 2, 4), init_var=cfg.uncertainty_init_var, floor=cfg.uncertainty_floor
            )
            if cfg.uncertainty
            else None
        )
        self.refiner: nn.Module | None = None
        if cfg.refine:
            if cfg.refine_mode == "residual_logits":
                self.refiner = ResidualLogitRefiner(cfg.n_bins, channels, cfg.refine_hidden, cfg.refine_dilations)
            else:
                self.refiner = NeighbourhoodRefiner(cfg.refine_kernel)


class PBUHRNet(nn.Module):
    """The PBU-HRNet decoder.

    Args:
        encoder_channels: channels of the encoder levels (shallow to deep).
        encoder_reductions: strides of the encoder levels (consecutive powers of two).
        config: :class:`PBUHRNetConfig`.
    """

    def __init__(
        self, encoder_channels: Sequence[int], encoder_reductions: Sequence[int], config: PBUHRNetConfig | None = None
    ) -> None:
        super().__init__()
        cfg = config or PBUHRNetConfig()
        cfg.validate()
        if len(encoder_channels) != len(encoder_reductions):
            raise ValueError(
                f"encoder_channels / encoder_reductions: expected one channel count per level, got "
                f"{list(encoder_channels)} and {list(encoder_reductions)}"
            )
        below = stage_reductions(encoder_reductions)  # validates the strides
        if encoder_reductions[-1] > 32:
            raise ValueError(
                f"encoder_reductions: deepest stride above 32 has no decoder width, got {list(encoder_reductions)}"
            )
        self.config = cfg
        self.encoder_channels = tuple(int(c) for c in encoder_channels)
        self.reductions = tuple(int(r) for r in encoder_reductions)
        self.scales = tuple(sorted(cfg.scales))
        out_strides = {2**s for s in self.scales}
        width = {r: int(cfg.channels[int(math.log2(r))]) for r in [*below, *self.reductions]}
        L = len(self.reductions)
        self.proj = nn.ModuleList(nn.Conv2d(c, width[r], 1) for c, r in zip(self.encoder_channels, self.reductions))
        # nodes[k][j - 1] is X[k][j]
        self.nodes = nn.ModuleList(
            nn.ModuleList(
                NestedNode(width[self.reductions[k + 1]], width[self.reductions[k]], j) for j in range(1, L - k)
            )
            for k in range(L)
        )
        self.up_strides = [r for r in below if r < self.reductions[0]]  # deepest first
        ups, prev = [], width[self.reductions[0]]
        for r in self.up_strides:
            ups.append(UpStage(prev, width[r]))
            prev = width[r]
        self.up_stages = nn.ModuleList(ups)
        fused_strides = sorted(r for r in width if r in out_strides)
        for s in self.scales:
            if 2**s not in width:
                raise ValueError(f"scales: scale {s} has no decoder stride (strides {sorted(width)})")
        self.fusions = nn.ModuleDict(
            {
                str(r): PromptedFusion(
                    width[r],
                    prompt=cfg.prompt,
                    prompt_channels=max(4, round(width[r] * cfg.prompt_ratio)),
                    prompt_len=cfg.prompt_len,
                    prompt_size=tuple(cfg.prompt_size),
                )
                for r in fused_strides
            }
        )
        self.heads = nn.ModuleDict({str(s): ScaleHeads(width[2**s], cfg) for s in self.scales})
        self.bin_widths = BinWidthHead(width[self.reductions[-1]], cfg.n_bins, cfg.bin_width_hidden)

    def _fuse(self, stride: int, x: Tensor) -> Tensor:
        key = str(stride)
        return self.fusions[key](x) if key in self.fusions else x

    def decode_features(self, features: Sequence[Tensor]) -> tuple[dict[int, Tensor], Tensor]:
        """The nested decoder alone: stride -> fused output feature, and the projected bottleneck."""
        _check_features(features, self.encoder_channels, "PBUHRNet")
        L = len(self.reductions)
        X = [[proj(f)] for proj, f in zip(self.proj, features)]
        bottleneck = X[L - 1][0]
        outputs: dict[int, Tensor] = {}
        for j in range(1, L):
            # The level whose output completed in column j - 1 is read by the diagonal node of column j:
            # fuse it first so the prompt is forwarded to the subsequent layers.
            done = L - j
            X[done][j - 1] = self._fuse(self.reductions[done], X[done][j - 1])
            outputs[self.reductions[done]] = X[done][j - 1]
            for k in range(L - j):
                X[k].append(self.nodes[k][j - 1](X[k + 1][j - 1], X[k][:j]))
        x = self._fuse(self.reductions[0], X[0][L - 1])
        outputs[self.reductions[0]] = x
        for r, stage in zip(self.up_strides, self.up_stages):
            x = self._fuse(r, stage(x))
            outputs[r] = x
        return outputs, bottleneck

    @property
    def uses_depth_range(self) -> bool:
        """Whether :meth:`forward` needs the matching range (``bin_range: cost_volume``)."""
        return self.config.bin_range == "cost_volume"

    def forward(
        self,
        features: Sequence[Tensor],
        depth_range: tuple[float, float] | None = None,
        scales: Sequence[int] | None = None,
    ) -> DecoderOutput:
        """Decode encoder levels into bin-based depth with uncertainty.

        Args:
            features: encoder levels, ``features[l]`` (B, encoder_channels[l], H/r_l, W/r_l).
            depth_range: ``(d_min, d_max)`` of the bins when ``bin_range`` is ``cost_volume`` (the
                student passes its adaptive matching range); ignored for ``fixed``.
            scales: the output scales whose heads run (a subset of ``config.scales``; inference needs
                only scale 0: the heads of scales 1-3 are a third of scale 0's work); None: all.

        Returns:
            :class:`DecoderOutput`: per scale D (eq. (22)), D_pre (eq. (19)), D_post (eq. (21)),
            log-variance, M_u (eq. (20)), disp = 1/D and the fused feature; the bin centres (eq. (18)).
        """
        cfg = self.config
        feats, bottleneck = self.decode_features(features)
        lo, hi = cfg.min_depth, cfg.max_depth
        if self.uses_depth_range:
            if depth_range is None:
                raise ValueError(
                    "PBUHRNet: bin_range 'cost_volume' needs depth_range=(d_min, d_max) "
                    "(the Student passes its matching range)"
                )
            lo, hi = float(depth_range[0]), float(depth_range[1])
        centres = bin_centres(self.bin_widths(bottleneck), lo, hi)  # (B, n) fp32
        out: dict[int, DepthPrediction] = {}
        for s in select_scales(self.scales, scales, "PBUHRNet"):
            h = feats[2**s]
            heads: ScaleHeads = self.heads[str(s)]  # type: ignore[assignment]
            logits = heads.logits(h)
            probs = bin_probabilities(logits)
            depth_pre = expected_depth(probs, centres)
            log_var = None
            if heads.uncertainty is not None:
                # the paper's sigma^2 "from the fusion module" shares the feature; detaching it is the
                # option for a run where eq. (16) must not shape the depth features (decisions.md)
                log_var = heads.uncertainty(h.detach() if cfg.uncertainty_detach else h)
            depth, depth_post, mask = depth_pre, None, None
            if heads.refiner is not None:
                assert log_var is not None  # validated: refine needs uncertainty
                mask = uncertainty_mask(log_var, cfg.refine_quantile).to(log_var.dtype)
                depth_post = expected_depth(heads.refiner(logits, h, log_var, probs), centres)
                depth = blend_refined(mask, depth_post, depth_pre)
            out[s] = DepthPrediction(
                depth=depth,
                disp=1.0 / depth,
                feature=h,
                depth_pre=depth_pre,
                depth_post=depth_post,
                log_var=log_var,
                uncertainty_mask=mask,
            )
        return DecoderOutput(scales=out, bin_centres=centres)
