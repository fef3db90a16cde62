"""The uncertainty head of PBU-HRNet: per-pixel log-variance s = log sigma^2 (eq. (16), (20)).

The paper says sigma^2 comes from "the fusion module" without more detail; we read it as a small
per-scale head on the prompt-fused decoder feature (paper-notes.md), read with gradient by default
(``pbu.uncertainty_detach: false``), so eq. (16) shapes that shared feature too. The head predicts log-variance,
not variance, so the loss ``mean(r^2 exp(-s) + s)`` stays finite, and floors it softly,
``s = logaddexp(raw, log floor)`` (= log(exp(raw) + floor)), so that sigma^2 >= floor and the
gradient never dies. The last bias starts at ``log(init_var - floor)``, i.e. sigma^2 = init_var
everywhere at initialisation (a small variance, about the squared photometric error of a random
depth).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from umdepth.models.depth_decoder import Conv3x3, ConvELU

__all__ = ["UncertaintyHead", "soft_floor_log_var"]


def soft_floor_log_var(raw: Tensor, floor: float) -> Tensor:
    """``log(exp(raw) + floor)``: a smooth lower bound log(floor) on the log-variance (at least fp32)."""
    if floor <= 0:
        raise ValueError(f"floor: expected > 0, got {floor}")
    dtype = torch.promote_types(raw.dtype, torch.float32)
    return torch.logaddexp(raw.to(dtype), torch.tensor(math.log(floor), dtype=dtype, device=raw.device))


class UncertaintyHead(nn.Module):
    """(B, C, h, w) feature -> (B, 1, h, w) log-variance s >= log(floor) (softly).

    Args:
        in_channels: C of the decoder feature.
        hidden: channels of the hidden 3x3 conv.
        init_var: sigma^2 at initialisation.
        floor: soft floor of sigma^2.
    """

    def __init__(self, in_channels: int, hidden: int, *, init_var: float = 1e-2, floor: float = 1e-6) -> None:
        super().__init__()
        if not 0 < floor < init_var:
            raise ValueError(f"floor/init_var: expected 0 < floor < init_var, got {floor}, {init_var}")
        self.floor = float(floor)
        self.hidden = ConvELU(in_channels, hidden)
        self.out = Conv3x3(hidden, 1)
        # Zero weights: every pixel starts at exactly init_var whatever the feature.
        nn.init.zeros_(self.out.conv.weight)
        nn.init.constant_(self.out.conv.bias, math.log(init_var - floor))

    def forward(self, feature: Tensor) -> Tensor:
        return soft_floor_log_var(self.out(self.hidden(feature)), self.floor)
