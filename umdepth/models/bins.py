"""The bins head of PBU-HRNet: adaptive bin widths, bin centres (eq. (18)) and D = sum p c (eqs. (19), (21)).

Bin widths are one vector per image, predicted from the globally pooled bottleneck feature and
normalised as AdaBins' "linear" mode: ``w = relu(y) + 0.1`` then ``w / sum(w)``. Centres follow the
*corrected* eq. (18), ``c_i = d_min + (d_max - d_min) (b_i / 2 + sum_{j<i} b_j)`` (the paper's ``2 b_i``
is a typo: it makes the centres non-monotone and lets them pass d_max; see paper-notes.md).
Per-pixel bin probabilities come from a 1x1-conv MLP on the decoder feature followed by a softmax.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["BinWidthHead", "BinLogitsHead", "bin_centres", "bin_probabilities", "expected_depth", "normalise_widths"]


def normalise_widths(raw: Tensor, eps: float = 0.1) -> Tensor:
    """AdaBins "linear" normalisation: ``(relu(raw) + eps) / sum(relu(raw) + eps)`` over dim 1.

    Args:
        raw: (B, n) unconstrained head outputs.
        eps: floor added to every width before normalising (AdaBins: 0.1).

    Returns:
        (B, n) positive widths summing to 1.
    """
    w = torch.relu(raw) + eps
    return w / w.sum(dim=1, keepdim=True)


def bin_centres(widths: Tensor, min_depth: float, max_depth: float) -> Tensor:
    """Bin centres of eq. (18) (corrected): ``c_i = d_min + (d_max - d_min)(b_i / 2 + sum_{j<i} b_j)``.

    .. math::
        c(b_i) = d_{min} + (d_{max} - d_{min}) \\left(\\tfrac{b_i}{2} + \\sum_{j=1}^{i-1} b_j\\right)

    Args:
        widths: (B, n) positive normalised widths (sum 1 per row).
        min_depth, max_depth: the depth range d_min < d_max.

    Returns:
        (B, n) strictly increasing centres inside (d_min, d_max).
    """
    if widths.dim() != 2:
        raise ValueError(f"widths: expected (B, n_bins), got {tuple(widths.shape)}")
    if not 0 <= min_depth < max_depth:
        raise ValueError(f"min_depth/max_depth: expected 0 <= min < max, got {min_depth}, {max_depth}")
    before = torch.cumsum(widths, dim=1) - widths  # sum_{j<i} b_j
    return min_depth + (max_depth - min_depth) * (before + 0.5 * widths)


def _bins_last(x: Tensor) -> bool:
    """Whether the bins (dim 1) of a (B, n, h, w) map are its innermost memory dim (channels_last)."""
    return x.shape[1] > 1 and x.stride(1) == 1 and x.is_contiguous(memory_format=torch.channels_last)


def bin_probabilities(logits: Tensor, temperature: Tensor | float | None = None) -> Tensor:
    """Per-pixel bin probabilities ``softmax(logits / T)`` over the bins (dim 1), in at least fp32.

    The softmax of eq. (19) (and of ``p_post``, eq. (21), with a temperature). Under channels_last the
    bins are the innermost memory dim: the softmax then runs over the last dim of the NHWC view and
    the result keeps that layout. ``torch.softmax(dim=1)`` would first copy the map to NCHW (about
    50 ms per copy of a 128-bin 192 x 640 map on 2 cores, forward and backward). Contiguous NCHW
    input takes ``torch.softmax(dim=1)`` unchanged (bit-identical to before).

    Args:
        logits: (B, n, h, w) bin logits, any float dtype and either memory format.
        temperature: divides the logits after the cast to fp32 (None: no division).

    Returns:
        (B, n, h, w) probabilities summing to 1 over dim 1; fp32 (float64 stays float64); channels_last
        strides when ``logits`` had them.
    """
    if logits.dim() != 4:
        raise ValueError(f"logits: expected (B, n_bins, h, w), got {tuple(logits.shape)}")
    dtype = torch.promote_types(logits.dtype, torch.float32)
    bins_last = _bins_last(logits)
    x = (logits.permute(0, 2, 3, 1) if bins_last else logits).to(dtype)  # NHWC view: (B, h, w, n), contiguous
    if temperature is not None:
        x = x / temperature
    probs = torch.softmax(x, dim=-1 if bins_last else 1)
    return probs.permute(0, 3, 1, 2) if bins_last else probs


def expected_depth(probs: Tensor, centres: Tensor) -> Tensor:
    """Probability-weighted bin centres, eqs. (19) / (21): ``D = sum_i p_i c_i``.

    Computed in at least fp32 (under autocast the products of ~100 m centres with bf16
    probabilities lose about 0.4 % of depth); float64 inputs stay float64. Channels_last
    probabilities are reduced as ``(B, h*w, n) @ (B, n, 1)`` on their own layout (no NCHW copy).

    Args:
        probs: (B, n, h, w) per-pixel bin probabilities (sum 1 over n).
        centres: (B, n) bin centres.

    Returns:
        (B, 1, h, w) depth.
    """
    if probs.dim() != 4 or centres.dim() != 2 or probs.shape[:2] != centres.shape:
        raise ValueError(
            f"probs/centres: expected (B, n, h, w) and (B, n), got {tuple(probs.shape)} and {tuple(centres.shape)}"
        )
    dtype = torch.promote_types(torch.promote_types(probs.dtype, centres.dtype), torch.float32)
    if _bins_last(probs):
        b, n, h, w = probs.shape
        nhwc = probs.to(dtype).permute(0, 2, 3, 1).reshape(b, h * w, n)  # a view: the layout is already NHWC
        return torch.bmm(nhwc, centres.to(dtype).unsqueeze(-1)).view(b, 1, h, w)
    return torch.einsum("bnhw,bn->bhw", probs.to(dtype), centres.to(dtype)).unsqueeze(1)


class BinWidthHead(nn.Module):
    """Per-image bin widths from the pooled bottleneck feature: (B, C, h, w) -> (B, n_bins).

    Args:
        in_channels: C of the bottleneck feature.
        n_bins: number of bins.
        hidden: width of the MLP's hidden layer.
    """

    def __init__(self, in_channels: int, n_bins: int, hidden: int = 64) -> None:
        super().__init__()
        if n_bins < 2:
            raise ValueError(f"n_bins: expected >= 2, got {n_bins}")
        self.mlp = nn.Sequential(nn.Linear(in_channels, hidden), nn.LeakyReLU(inplace=True), nn.Linear(hidden, n_bins))

    def forward(self, bottleneck: Tensor) -> Tensor:
        return normalise_widths(self.mlp(bottleneck.mean(dim=(2, 3))).float())


class BinLogitsHead(nn.Module):
    """Per-pixel bin logits ("an MLP followed by a softmax"): 1x1 conv, ELU, 1x1 conv.

    Args:
        in_channels: channels of the decoder feature.
        n_bins: number of bins.
        hidden: hidden channels of the MLP.
    """

    def __init__(self, in_channels: int, n_bins: int, hidden: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Conv2d(in_channels, hidden, 1), nn.ELU(inplace=True), nn.Conv2d(hidden, n_bins, 1))

    def forward(self, feature: Tensor) -> Tensor:
        """(B, C, h, w) -> logits (B, n_bins, h, w)."""
        return self.mlp(feature)
