"""The pose network theta_pose of eq. (2) (monodepth2 / ManyDepth "separate" pose net).

A ResNet encoder on two RGB frames stacked on the channel axis (``num_input_images=2``) and a pose
decoder: 1x1 "squeeze" conv (C -> hidden) + ReLU, two 3x3 convs + ReLU, a 1x1 conv to 6 numbers per
pixel, the mean over the image, times 0.01: ``(axisangle, translation)``.

Convention (as monodepth2; one pose net serves teacher, student and cost volume):

- The two frames always enter in **temporal order**: ``pose_net(earlier, later)``. The 6 numbers,
  through ``pose_vec_to_mat(axisangle, translation)`` (invert=False), are read as
  ``T_later_from_earlier``: the transform mapping points of the earlier camera into the later one.
- :func:`pose_source_from_target` gives the ``T_source_from_target`` (``T_{t -> s}``, eqs. (3), (11))
  the warps need: for a source *after* the target (offset > 0) it runs ``pose_net(target, source)``
  and uses the matrix as is; for a source *before* the target (offset < 0) it runs
  ``pose_net(source, target)`` (= T_target_from_source) and inverts it (``invert=True``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from umdepth.geometry.pose import pose_vec_to_mat
from umdepth.models.encoders import Encoder

__all__ = ["PoseVector", "PoseDecoder", "PoseNet", "pose_source_from_target"]


@dataclass
class PoseVector:
    """Raw 6-DoF output of the pose net: ``axisangle`` (B, 3) and ``translation`` (B, 3)."""

    axisangle: Tensor
    translation: Tensor

    def matrix(self, invert: bool = False) -> Tensor:
        """(B, 4, 4) ``[R | t]`` (or its inverse)."""
        return pose_vec_to_mat(self.axisangle, self.translation, invert=invert)


class PoseDecoder(nn.Module):
    """Deepest encoder feature (B, C, h, w) -> :class:`PoseVector` (scaled by ``output_scale``).

    Args:
        in_channels: C of the deepest encoder level.
        hidden: channels of the squeeze and 3x3 convs (monodepth2: 256).
        output_scale: the factor on the 6 outputs (monodepth2: 0.01: small initial motions).
    """

    def __init__(self, in_channels: int, hidden: int = 256, output_scale: float = 0.01) -> None:
        super().__init__()
        self.output_scale = float(output_scale)
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, 6, 1),
        )

    def forward(self, feature: Tensor) -> PoseVector:
        out = self.output_scale * self.net(feature).mean(dim=(2, 3))  # (B, 6)
        return PoseVector(axisangle=out[:, :3], translation=out[:, 3:])


class PoseNet(nn.Module):
    """Two-frame pose network: ``forward(earlier, later)`` -> PoseVector of ``T_later_from_earlier``.

    Args:
        encoder: an encoder with ``num_input_images == 2``.
        decoder: a :class:`PoseDecoder` for the encoder's deepest level.
    """

    def __init__(self, encoder: Encoder, decoder: PoseDecoder) -> None:
        super().__init__()
        if encoder.num_input_images != 2:
            raise ValueError(f"encoder: the pose net stacks 2 frames, got num_input_images={encoder.num_input_images}")
        self.encoder = encoder
        self.decoder = decoder

    def forward(self, earlier: Tensor, later: Tensor) -> PoseVector:
        """Args: two (B, 3, H, W) frames in temporal order, values in [0, 1]."""
        if earlier.shape != later.shape or earlier.dim() != 4:
            raise ValueError(
                f"earlier/later: expected equal (B, 3, H, W) shapes, "
                f"got {tuple(earlier.shape)} and {tuple(later.shape)}"
            )
        return self.decoder(self.encoder(torch.cat([earlier, later], dim=1))[-1])


def pose_source_from_target(pose_net: PoseNet, target: Tensor, source: Tensor, source_offset: int) -> Tensor:
    """``T_source_from_target`` (B, 4, 4), the ``T_{t->s}`` of eq. (2), for a source frame at ``source_offset``
    (-1, +1, ...) from the target.

    Frames enter the pose net in temporal order; a source before the target gets the inverted matrix
    (monodepth2's rule, see the module docstring).
    """
    if source_offset == 0:
        raise ValueError("source_offset: expected a non-zero frame offset (the target itself has identity pose)")
    if source_offset < 0:
        return pose_net(source, target).matrix(invert=True)
    return pose_net(target, source).matrix(invert=False)
