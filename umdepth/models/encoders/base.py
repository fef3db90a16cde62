"""The common encoder interface and its config section.

Every depth/pose encoder (ResNet18/34, GroupMamba) is an :class:`Encoder`: a stack of *levels*, each
a feature map ``(B, channels[l], H / reductions[l], W / reductions[l])``. Besides ``forward`` an
encoder can stop after a level (``forward_until``) and resume from a possibly replaced feature of
that level (``forward_after``): ManyDepth-style students build the cost volume from the H/4 feature,
fuse it into that feature, and continue the encoder from there.

Input normalisation lives inside the encoder (images enter in [0, 1], see ``umdepth`` conventions):

- ``"monodepth2"``: ``(x - 0.45) / 0.225`` on every channel, what monodepth2/ManyDepth do for their
  ImageNet ResNets (an approximation of the ImageNet statistics);
- ``"imagenet"``: per-channel ImageNet mean (0.485, 0.456, 0.406) and std (0.229, 0.224, 0.225), what
  GroupMamba's ImageNet weights were trained with (timm's default transform);
- ``"none"``: the encoder sees the input unchanged;
- ``"auto"`` (default): ``"monodepth2"`` for ResNets, ``"imagenet"`` for GroupMamba.

Stacked multi-image inputs (the pose net: ``num_input_images`` RGB frames on the channel axis) are
normalised frame by frame with the same statistics.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from umdepth.config.models import EncoderConfig, EncoderName, InputNorm

__all__ = ["EncoderConfig", "Encoder", "InputNorm", "EncoderName"]


_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


class Encoder(nn.Module, ABC):
    """A multi-level feature extractor (abstract).

    Subclasses set ``channels`` / ``reductions`` (one entry per level, reductions increasing) and
    implement :meth:`run_level`, which maps level ``l - 1``'s output (or the normalised image for
    ``l = 0``) to level ``l``'s output. Everything else is shared.

    Attributes:
        channels: feature channels per level.
        reductions: stride of each level relative to the input image.
        num_input_images: RGB frames expected on the input's channel axis.
    """

    channels: tuple[int, ...]
    reductions: tuple[int, ...]
    # Checkpoint keys the encoder does not have on purpose (classifier heads): a load reports them as
    # unexpected without failing. Subclasses override.
    checkpoint_ignored_prefixes: tuple[str, ...] = ()

    def __init__(self, *, num_input_images: int = 1, input_norm: InputNorm = "none") -> None:
        super().__init__()
        if num_input_images < 1:
            raise ValueError(f"num_input_images: expected >= 1, got {num_input_images}")
        if input_norm not in ("monodepth2", "imagenet", "none"):
            raise ValueError(f"input_norm: expected 'monodepth2', 'imagenet' or 'none', got {input_norm!r}")
        self.num_input_images = num_input_images
        self.input_norm = input_norm
        if input_norm == "none":
            mean, std = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
        elif input_norm == "monodepth2":
            mean, std = (0.45,) * 3, (0.225,) * 3
        else:
            mean, std = _IMAGENET_MEAN, _IMAGENET_STD
        # Buffers, not parameters; persistent=False keeps them out of state dicts (and checkpoints).
        shape = (1, 3 * num_input_images, 1, 1)
        self.register_buffer("_mean", torch.tensor(mean).repeat(num_input_images).view(shape), persistent=False)
        self.register_buffer("_std", torch.tensor(std).repeat(num_input_images).view(shape), persistent=False)

    # ---- to implement -------------------------------------------------------------------------
    @abstractmethod
    def run_level(self, level: int, x: Tensor) -> Tensor:
        """Compute level ``level`` from the previous level's output (or the normalised image)."""

    # ---- shared ---------------------------------------------------------------------------------
    @property
    def num_levels(self) -> int:
        return len(self.channels)

    def level_of(self, reduction: int) -> int:
        """Index of the level with stride ``reduction`` (e.g. ``level_of(4)``)."""
        if reduction not in self.reductions:
            raise ValueError(
                f"reduction: {type(self).__name__} has levels at strides {list(self.reductions)}, got {reduction}"
            )
        return self.reductions.index(reduction)

    def normalize(self, x: Tensor) -> Tensor:
        """Apply the encoder's input normalisation to a [0, 1] image batch (B, 3 * n, H, W)."""
        if self.input_norm == "none":
            return x
        return (x - self._mean.to(x.dtype)) / self._std.to(x.dtype)

    def _check_input(self, x: Tensor) -> None:
        expect_c = 3 * self.num_input_images
        if x.dim() != 4 or x.shape[1] != expect_c:
            raise ValueError(
                f"{type(self).__name__} input: expected (B, {expect_c}, H, W) "
                f"({self.num_input_images} RGB image(s)), got {tuple(x.shape)}"
            )
        r = self.reductions[-1]
        if x.shape[2] % r or x.shape[3] % r:
            raise ValueError(
                f"{type(self).__name__} input: H and W must be multiples of {r} (the deepest stride), "
                f"got {tuple(x.shape[2:])}"
            )

    def _check_level(self, level: int, arg: str = "level") -> None:
        if not 0 <= level < self.num_levels:
            raise ValueError(f"{arg}: expected 0..{self.num_levels - 1}, got {level}")

    def forward_until(self, x: Tensor, level: int) -> list[Tensor]:
        """Levels ``0..level`` of image batch ``x`` (B, 3 * num_input_images, H, W) in [0, 1]."""
        self._check_level(level)
        self._check_input(x)
        feats: list[Tensor] = []
        h = self.normalize(x)
        for i in range(level + 1):
            h = self.run_level(i, h)
            feats.append(h)
        return feats

    def normalize_replacement(self, level: int, feature: Tensor) -> Tensor:
        """Bring a caller-made replacement of level ``level``'s output (ManyDepth's fused cost-volume
        feature) to the form of the encoder's own output there, which level ``level + 1`` was trained on.

        Default: unchanged (ResNet levels end in a ReLU, as the fusing conv does). Encoders whose level
        outputs end in a normalisation (GroupMamba's stage LayerNorms) override this.
        """
        self._check_level(level)
        return feature

    def forward_after(self, feats: Sequence[Tensor], level: int) -> list[Tensor]:
        """Continue from ``feats[level]`` (possibly replaced by the caller, same shape); all levels.

        ``feats[:level + 1]`` are returned as given; the deeper levels are computed from ``feats[level]``.
        """
        self._check_level(level)
        if len(feats) < level + 1:
            raise ValueError(
                f"feats: expected at least {level + 1} levels to resume after level {level}, got {len(feats)}"
            )
        f = feats[level]
        if f.dim() != 4 or f.shape[1] != self.channels[level]:
            raise ValueError(f"feats[{level}]: expected (B, {self.channels[level]}, h, w), got {tuple(f.shape)}")
        out = list(feats[: level + 1])
        h = f
        for i in range(level + 1, self.num_levels):
            h = self.run_level(i, h)
            out.append(h)
        return out

    def forward(self, x: Tensor) -> list[Tensor]:
        """All levels: list of (B, channels[l], H / reductions[l], W / reductions[l])."""
        return self.forward_until(x, self.num_levels - 1)

    def adapt_checkpoint(self, state_dict: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Turn a checkpoint's state dict into this encoder's layout (default: unchanged)."""
        return dict(state_dict)
