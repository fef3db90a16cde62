"""The multi-frame student, eq. (1): D_t = theta_multi(I_t, I_{t-1}) (ManyDepth-style).

1. The encoder runs on I_t up to its stride-4 level (``forward_until``).
2. Without gradient, the same encoder stem runs on the lookup frame (I_{t-1}; for items flagged
   ``static_camera`` the current frame, ManyDepth's un-augmented ``("color", 0, 0)`` when the caller
   gives it as ``static_lookup``), and :func:`matching_cost_volume` compares the two stride-4 features
   under ``n`` depth hypotheses from the :class:`AdaptiveDepthRange` (items flagged ``no_pose`` get a
   zero cost volume).
3. ``reduce``: a 3x3 conv + ReLU of cat(feature, cost volume), brought to the form of the encoder's own
   stride-4 output (``normalize_replacement``: unchanged for ResNet, the stage LayerNorm for GroupMamba),
   replaces the stride-4 feature and the encoder continues from there (``forward_after``).
4. The decoder (PBU-HRNet, or the plain monodepth2 decoder for the ManyDepth-like baseline) maps the
   encoder levels to depth at 4 scales. The plain decoder reads ManyDepth's levels: its stride-4 skip is
   the encoder's *pre-matching* feature, so the cost volume reaches it only through the deeper levels
   (``pre_matching_skip``). PBU-HRNet reads the fused stride-4 level: the paper's student "builds a
   cost-volume, processes it with a GroupMamba encoder, and decodes the features" of that encoder.

The pose ``T_lookup_from_current`` is given in (the shared pose net's prediction, computed by the
caller under ``no_grad`` as ManyDepth does for matching).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from umdepth.geometry.camera import scale_intrinsics
from umdepth.models.cost_volume import AdaptiveDepthRange, CostVolume, matching_cost_volume
from umdepth.models.depth_decoder import DecoderOutput, DepthPrediction
from umdepth.models.encoders import Encoder

__all__ = ["Student", "StudentOutput"]


@dataclass
class StudentOutput:
    """What the student returns.

    Attributes:
        decoder: the decoder's per-scale predictions (and bin centres for PBU-HRNet).
        cost_volume: the matching cost volume at stride ``matching_reduction`` (its
            ``lowest_cost_depth`` is D_cv of eq. (7), at H/4: nearest-upsample it for the mask).
        augmented: (B,) bool, items whose cost volume was made uninformative (static camera or no
            pose): the loss treats all their pixels as inconsistent (M = 1).
    """

    decoder: DecoderOutput
    cost_volume: CostVolume
    augmented: Tensor

    def __getitem__(self, scale: int) -> DepthPrediction:
        return self.decoder[scale]

    @property
    def scales(self) -> dict[int, DepthPrediction]:
        return self.decoder.scales


def _flags(flag: Tensor | None, batch: int, name: str, device: torch.device) -> Tensor:
    if flag is None:
        return torch.zeros(batch, dtype=torch.bool, device=device)
    if not isinstance(flag, Tensor) or flag.shape != (batch,):
        shape = tuple(flag.shape) if isinstance(flag, Tensor) else type(flag).__name__
        raise ValueError(f"{name}: expected a ({batch},) bool tensor (one flag per item), got {shape}")
    return flag.to(device=device, dtype=torch.bool)


class Student(nn.Module):
    """Cost-volume student around any :class:`Encoder` and a decoder returning :class:`DecoderOutput`.

    Args:
        encoder: single-image encoder with a level at stride ``matching_reduction``.
        decoder: module mapping the encoder's levels to a :class:`DecoderOutput`.
        depth_range: the adaptive hypothesis range (its buffers live in the student's state dict).
        num_depth_bins: hypotheses of the cost volume (ManyDepth: 96).
        matching_reduction: stride of the matched features (ManyDepth: 4).
        edge_margin: border pixels excluded from matching.
        chunk: hypotheses per warp call.
        pre_matching_skip: give the decoder the matching level's pre-matching feature instead of the
            fused one (ManyDepth's wiring); None: the decoder's ``pre_matching_skip`` attribute (True for
            :class:`~umdepth.models.depth_decoder.DepthDecoder`), else False.
    """

    def __init__(
        self,
        encoder: Encoder,
        decoder: nn.Module,
        depth_range: AdaptiveDepthRange | None = None,
        *,
        num_depth_bins: int = 96,
        matching_reduction: int = 4,
        edge_margin: float = 2.0,
        chunk: int = 16,
        pre_matching_skip: bool | None = None,
    ) -> None:
        super().__init__()
        if encoder.num_input_images != 1:
            raise ValueError(
                f"encoder: the student encodes one frame at a time, got num_input_images={encoder.num_input_images}"
            )
        self.encoder = encoder
        self.decoder = decoder
        self.depth_range = depth_range or AdaptiveDepthRange()
        self.num_depth_bins = int(num_depth_bins)
        self.matching_level = encoder.level_of(matching_reduction)
        self.matching_reduction = int(matching_reduction)
        self.edge_margin = float(edge_margin)
        self.chunk = int(chunk)
        self.pre_matching_skip = bool(
            getattr(decoder, "pre_matching_skip", False) if pre_matching_skip is None else pre_matching_skip
        )
        c = encoder.channels[self.matching_level]
        # ManyDepth's reduce conv: (C + n) -> C, 3x3, ReLU (encoder-side, zero padding).
        self.reduce = nn.Sequential(nn.Conv2d(c + self.num_depth_bins, c, 3, padding=1), nn.ReLU(inplace=True))

    def forward(
        self,
        image: Tensor,
        lookup: Tensor,
        T_lookup_from_current: Tensor,
        K: Tensor,
        *,
        static_camera: Tensor | None = None,
        no_pose: Tensor | None = None,
        static_lookup: Tensor | None = None,
        scales: Sequence[int] | None = None,
    ) -> StudentOutput:
        """Predict the current frame's depth ``D_t = theta_multi(I_t, I_{t-1})`` (eq. (1)).

        Args:
            image: (B, 3, H, W) current frame I_t in [0, 1].
            lookup: (B, 3, H, W) lookup frame I_{t-1} in [0, 1].
            T_lookup_from_current: (B, 4, 4) pose mapping current-camera points to the lookup camera
                (``T_{t -> t-1}``); used without gradient.
            K: (B, 3|4, 3|4) intrinsics of the H x W input (scaled here to the matching stride).
            static_camera: optional (B,) bool: match against the current frame itself (ManyDepth's
                static-camera augmentation: the cost volume carries no depth information).
            no_pose: optional (B,) bool: zero cost volume (ManyDepth's "missing pose" augmentation).
            static_lookup: optional (B, 3, H, W): the current frame as the static-camera items' lookup
                (ManyDepth: the un-augmented ``("color", 0, 0)``, while ``image`` is colour-jittered);
                None: ``image``.
            scales: the decoder's output scales to compute (None: all; inference: ``(0,)``).

        Returns:
            :class:`StudentOutput`.
        """
        if image.dim() != 4 or image.shape[1] != 3 or lookup.shape != image.shape:
            raise ValueError(
                f"image/lookup: expected equal (B, 3, H, W) shapes, got {tuple(image.shape)} and {tuple(lookup.shape)}"
            )
        b, _, H, W = image.shape
        static = _flags(static_camera, b, "static_camera", image.device)
        skip = _flags(no_pose, b, "no_pose", image.device)
        if static_lookup is None:
            static_lookup = image
        elif static_lookup.shape != image.shape:
            raise ValueError(
                f"static_lookup: expected the image's shape {tuple(image.shape)}, got {tuple(static_lookup.shape)}"
            )
        level = self.matching_level
        feats = self.encoder.forward_until(image, level)
        current = feats[level]
        with torch.no_grad():
            lookup_images = torch.where(static.view(b, 1, 1, 1), static_lookup.to(lookup.dtype), lookup)
            lookup_feat = self.encoder.forward_until(lookup_images, level)[level]
            h, w = current.shape[-2:]
            K_match = scale_intrinsics(K.to(current.device), w / W, h / H)
            volume = matching_cost_volume(
                current.detach(),
                lookup_feat,
                T_lookup_from_current.detach(),
                K_match,
                self.depth_range.hypotheses(self.num_depth_bins),
                edge_margin=self.edge_margin,
                chunk=self.chunk,
                skip=skip,
            )
        fused = self.reduce(torch.cat([current, volume.cost.to(current.dtype)], dim=1))
        # the next encoder stage was pretrained on this level's own output form (GroupMamba: its stage norm)
        fused = self.encoder.normalize_replacement(level, fused)
        feats = self.encoder.forward_after([*feats[:level], fused], level)
        if self.pre_matching_skip:
            feats[level] = current  # ManyDepth: the decoder's skip at this stride never sees the cost volume
        if getattr(self.decoder, "uses_depth_range", False):
            # bins over the matching range: the student's depth lives on the teacher's scale (decisions.md)
            decoded = self.decoder(
                feats, depth_range=(float(self.depth_range.min_depth), float(self.depth_range.max_depth)), scales=scales
            )
        else:
            decoded = self.decoder(feats, scales=scales)
        return StudentOutput(decoder=decoded, cost_volume=volume, augmented=static | skip)
