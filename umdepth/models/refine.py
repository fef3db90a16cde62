"""Uncertainty-guided refinement of PBU-HRNet: M_u (eq. (20)), p_post, D_post (eq. (21)), D (eq. (22)).

The paper leaves the module producing p_post ("range-map module") unspecified. Two are implemented
(paper-notes.md options C and B); option A (an AdaBins-style range-attention head) is not:

- ``"residual_logits"`` (C, default): the bin logits are corrected by a residual from three dilated
  depthwise-separable convs over (logits, feature); the residual's last layer starts at zero and a
  learnable temperature starts at 1, so at initialisation p_post = p_pre and D = D_pre.
- ``"neighbourhood"`` (B): p_post is the confidence-weighted mean of p_pre over a k x k window,
  weights exp(-s) of the detached log-variance: uncertain pixels borrow the distributions of their
  confident neighbours. No parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from umdepth.models.bins import bin_probabilities

__all__ = [
    "uncertainty_mask",
    "blend_refined",
    "dilated_depthwise_conv3x3",
    "SeparableConv",
    "ResidualLogitRefiner",
    "NeighbourhoodRefiner",
]


@torch.no_grad()
def uncertainty_mask(log_var: Tensor, quantile: float = 0.8) -> Tensor:
    """M_u of eq. (20): pixels whose variance exceeds the per-image ``quantile`` of the variances.

    .. math:: M_u = \\sigma^2 > \\epsilon, \\quad \\epsilon = \\text{80th percentile of } \\sigma^2

    The log is monotone, so thresholding ``s = log sigma^2`` at its quantile is the same test: pass the
    log-variance or the variance. No gradient (the mask is a selection). The quantile interpolates
    linearly, as ``torch.quantile``, but through ``kthvalue``: ``torch.quantile`` refuses inputs of more
    than 16M elements per call.

    Args:
        log_var: (B, 1, h, w) log-variance (or variance).
        quantile: the per-image quantile in (0, 1) (paper: 0.8, the top 20 % are refined).

    Returns:
        (B, 1, h, w) bool, True = high uncertainty.
    """
    if log_var.dim() != 4 or log_var.shape[1] != 1:
        raise ValueError(f"uncertainty_mask: log_var: expected shape (B, 1, h, w), got {tuple(log_var.shape)}")
    if not 0.0 < quantile < 1.0:
        raise ValueError(f"uncertainty_mask: quantile must be in (0, 1), got {quantile}")
    flat = log_var.detach().float().flatten(1)  # (B, hw)
    pos = quantile * (flat.shape[1] - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    v_lo = flat.kthvalue(lo + 1, dim=1).values
    v_hi = v_lo if hi == lo else flat.kthvalue(hi + 1, dim=1).values
    threshold = v_lo + (v_hi - v_lo) * (pos - lo)
    return (flat > threshold[:, None]).view_as(log_var)


def blend_refined(mask: Tensor, depth_post: Tensor, depth_pre: Tensor) -> Tensor:
    """Eq. (22): ``D = M_u D_post + (1 - M_u) D_pre`` (all (B, 1, h, w))."""
    return mask * depth_post + (1.0 - mask) * depth_pre


def dilated_depthwise_conv3x3(x: Tensor, weight: Tensor, bias: Tensor | None, dilation: int) -> Tensor:
    """A 3x3 depthwise conv with dilation ``d`` and zero padding ``d`` (output size = input size).

    Computed, when ``H`` and ``W`` are multiples of ``d``, as an *undilated* depthwise conv over the
    ``d x d`` interleaved sub-grids of ``x`` (``pixel_unshuffle``, weights repeated per sub-grid,
    ``pixel_shuffle`` back): tap ``(i, j)`` of output pixel ``(d h' + r, d w' + s)`` reads input pixel
    ``(d (h' + i - 1) + r, d (w' + j - 1) + s)``, i.e. pixel ``(h' + i - 1, w' + j - 1)`` of sub-grid
    ``(r, s)``, and the zero padding of the image is the zero padding of every sub-grid. Same values
    as ``F.conv2d(..., dilation=d)`` (output and input gradient bit-identical in fp32, the weight
    gradient summed in another order), but torch 2.13's CPU kernels for the dilated depthwise case are
    slower (fwd+bwd 1.1-1.5x slower, 2.7x without OpenMP spinning; ``python -m benchmarks --only kernels``)
    and, in bf16, compute a wrong weight gradient (docs/decisions.md). Other sizes fall back to the dilated conv.
    """
    c, h, w = x.shape[1], x.shape[-2], x.shape[-1]
    if dilation == 1 or h % dilation or w % dilation:
        return F.conv2d(x, weight, bias, padding=dilation, dilation=dilation, groups=c)
    n = dilation * dilation
    y = F.conv2d(
        F.pixel_unshuffle(x, dilation),
        weight.repeat_interleave(n, dim=0),
        None if bias is None else bias.repeat_interleave(n, dim=0),
        padding=1,
        groups=c * n,
    )
    return F.pixel_shuffle(y, dilation)


class SeparableConv(nn.Module):
    """Depthwise 3x3 (dilated, zero padded) then pointwise 1x1."""

    def __init__(self, in_channels: int, out_channels: int, dilation: int = 1) -> None:
        super().__init__()
        self.dilation = int(dilation)
        # an nn.Conv2d holds the depthwise weights (state-dict keys depthwise.weight / depthwise.bias)
        self.depthwise = nn.Conv2d(in_channels, in_channels, 3, padding=dilation, dilation=dilation, groups=in_channels)
        self.pointwise = nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        d = self.dilation
        if (
            d > 1
            and (x.shape[-2] % d or x.shape[-1] % d)
            and x.device.type == "cpu"
            and torch.is_autocast_enabled("cpu")
        ):
            # torch 2.13 CPU: the weight gradient of a *dilated* depthwise conv in bf16 is wrong (relative
            # error ~1.5, NaN or 1e33 with channels_last; either layout). Sizes the sub-grid path cannot
            # take run this conv in fp32 (decisions.md).
            with torch.autocast("cpu", enabled=False):
                return self.pointwise(
                    dilated_depthwise_conv3x3(x.float(), self.depthwise.weight, self.depthwise.bias, d)
                )
        return self.pointwise(dilated_depthwise_conv3x3(x, self.depthwise.weight, self.depthwise.bias, d))


class ResidualLogitRefiner(nn.Module):
    """Option C: ``p_post`` of eq. (21) ``= softmax((logits + R(logits, feature)) / T)``, R zero at init, T = 1 at init.

    Args:
        n_bins: number of bins (logit channels).
        feature_channels: channels of the decoder feature.
        hidden: hidden channels of the separable convs.
        dilations: one dilation per separable conv (the last conv maps to n_bins, zero-initialised).
    """

    def __init__(
        self, n_bins: int, feature_channels: int, hidden: int = 32, dilations: Sequence[int] = (1, 2, 4)
    ) -> None:
        super().__init__()
        if len(dilations) < 2:
            raise ValueError(f"dilations: expected at least 2 separable convs, got {list(dilations)}")
        layers: list[nn.Module] = []
        in_c = n_bins + feature_channels
        for d in dilations[:-1]:
            layers += [SeparableConv(in_c, hidden, d), nn.ELU(inplace=True)]
            in_c = hidden
        last = SeparableConv(in_c, n_bins, dilations[-1])
        nn.init.zeros_(last.pointwise.weight)
        nn.init.zeros_(last.pointwise.bias)
        layers.append(last)
        self.residual = nn.Sequential(*layers)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, logits: Tensor, feature: Tensor, log_var: Tensor, probs: Tensor) -> Tensor:
        """(B, n, h, w) logits + (B, C, h, w) feature -> p_post (B, n, h, w)."""
        refined = logits + self.residual(torch.cat([logits, feature], dim=1))
        return bin_probabilities(refined, self.log_temperature.exp())


class NeighbourhoodRefiner(nn.Module):
    """Option B: p_post(x) = sum_{y in N(x)} w(y) p_pre(y) / sum w(y), w = exp(-s) (detached).

    Args:
        kernel: odd window size k.
    """

    def __init__(self, kernel: int = 5) -> None:
        super().__init__()
        if kernel < 3 or kernel % 2 == 0:
            raise ValueError(f"kernel: expected an odd size >= 3, got {kernel}")
        self.kernel = kernel

    def forward(self, logits: Tensor, feature: Tensor, log_var: Tensor, probs: Tensor) -> Tensor:
        dtype = torch.promote_types(probs.dtype, torch.float32)
        s = log_var.detach().to(dtype)
        # Shift by the per-image minimum so the best pixel weighs 1; the clamp keeps every weight
        # above exp(-30) so windows of very uncertain pixels still normalise.
        rel = (s - s.flatten(1).min(dim=1).values.view(-1, 1, 1, 1)).clamp(max=30.0)
        w = torch.exp(-rel)
        pad = self.kernel // 2
        num = F.avg_pool2d(probs.to(dtype) * w, self.kernel, stride=1, padding=pad)
        den = F.avg_pool2d(w, self.kernel, stride=1, padding=pad)
        return num / den
