"""The prompt branch of PBU-HRNet (Sec. "Prompt-HRNet"): learnable prompts concatenated on channels.

The paper says only that a learnable prompt P is concatenated with an intermediate decoder feature F,
F~ = Concat(F, P), and forwarded to the subsequent layers. How P is formed follows PromptIR
(Potlapalli et al. 2023), re-implemented from its description: a small bank of ``prompt_len``
learnable maps (prompt_channels x h_p x w_p) is mixed per image by softmax weights predicted from
the globally pooled feature, resized (bilinear) to the feature's size and passed through a 3x3 conv.
:class:`PromptedFusion` is the "subsequent layer": a 3x3 conv + ELU from the concatenation back to the
feature's channel count. With prompts switched off the same fusion conv runs on F alone, so the
ablation removes exactly the prompt (see docs/decisions.md, networks section).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from umdepth.models.depth_decoder import ConvELU

__all__ = ["PromptGenerator", "PromptedFusion"]


class PromptGenerator(nn.Module):
    """Image-conditioned prompt P (B, prompt_channels, h, w) for a feature (B, C, h, w).

    Args:
        feature_channels: C of the feature the prompt is conditioned on.
        prompt_channels: channels of the prompt maps.
        prompt_len: number of learnable maps in the bank.
        prompt_size: (h_p, w_p) of the stored maps (resized to each feature).
    """

    def __init__(
        self, feature_channels: int, prompt_channels: int, prompt_len: int = 5, prompt_size: tuple[int, int] = (6, 20)
    ) -> None:
        super().__init__()
        if prompt_len < 1 or prompt_channels < 1 or min(prompt_size) < 1:
            raise ValueError(
                "prompt_len/prompt_channels/prompt_size: expected positive values, "
                f"got {prompt_len}, {prompt_channels}, {prompt_size}"
            )
        # PromptIR draws its prompt bank from U[0, 1); the maps carry no prior information.
        self.bank = nn.Parameter(torch.rand(prompt_len, prompt_channels, *prompt_size))
        self.mix = nn.Linear(feature_channels, prompt_len)
        self.conv = nn.Conv2d(prompt_channels, prompt_channels, 3, padding=1, bias=False)

    def forward(self, feature: Tensor) -> Tensor:
        """Prompt for ``feature`` (B, C, h, w) -> (B, prompt_channels, h, w)."""
        weights = torch.softmax(self.mix(feature.mean(dim=(2, 3))), dim=1)  # (B, N)
        prompt = torch.einsum("bn,nchw->bchw", weights, self.bank.to(weights.dtype))
        prompt = F.interpolate(prompt, size=feature.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv(prompt)


class PromptedFusion(nn.Module):
    """F -> ConvELU(Concat(F, P(F))) with C output channels; without prompt: ConvELU(F).

    Args:
        channels: C of the feature (in and out).
        prompt: whether to concatenate a learnable prompt.
        prompt_channels, prompt_len, prompt_size: see :class:`PromptGenerator`.
    """

    def __init__(
        self,
        channels: int,
        *,
        prompt: bool = True,
        prompt_channels: int = 8,
        prompt_len: int = 5,
        prompt_size: tuple[int, int] = (6, 20),
    ) -> None:
        super().__init__()
        self.generator = PromptGenerator(channels, prompt_channels, prompt_len, prompt_size) if prompt else None
        self.fuse = ConvELU(channels + (prompt_channels if prompt else 0), channels)

    def forward(self, feature: Tensor) -> Tensor:
        """(B, C, h, w) -> (B, C, h, w)."""
        if self.generator is not None:
            feature = torch.cat([feature, self.generator(feature)], dim=1)
        return self.fuse(feature)
