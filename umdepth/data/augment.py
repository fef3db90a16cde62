"""From raw frames to a training item: one flip and one colour jitter per item, scale pyramid, K pyramid.

monodepth2/ManyDepth sample one augmentation per *item* and apply it to every frame of the item, so
the pose network sees consistent frames:

- horizontal flip with probability 0.5 (training only), applied to the raw frames, hence to both
  ``("color", f, s)`` and ``("color_aug", f, s)`` and to any GT map of the item;
- colour jitter with probability 0.5 (training only): brightness, contrast, saturation factors in
  [0.8, 1.2], hue shift in [-0.1, 0.1] (fraction of the hue circle), applied in a random order
  (torchvision ``ColorJitter`` semantics), only to ``("color_aug", f, s)``.

Sampling draws from a ``torch.Generator`` when one is given, so an item is reproducible from a seed.
The jitter operators follow torchvision's definitions (blend with black for brightness, with the
grey mean for contrast, with the grey image for saturation; hue rotated in HSV), on float images.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Mapping

import numpy as np
import torch
from kornia.color import hsv_to_rgb, rgb_to_hsv

from umdepth.config.training import AugmentConfig
from umdepth.data.images import resize_image
from umdepth.data.kitti_calib import intrinsics_pyramid

__all__ = [
    "AugmentConfig",
    "ColourJitter",
    "ItemAugmentation",
    "NO_AUGMENTATION",
    "sample_augmentation",
    "adjust_brightness",
    "adjust_contrast",
    "adjust_saturation",
    "adjust_hue",
    "apply_colour_jitter",
    "flip_intrinsics",
    "build_item",
]

FrameId = Hashable  # int offsets, or "s" for the stereo partner


@dataclass(frozen=True)
class ColourJitter:
    """One sampled jitter: factors and the order (0 brightness, 1 contrast, 2 saturation, 3 hue)."""

    order: tuple[int, ...]
    brightness: float
    contrast: float
    saturation: float
    hue: float


@dataclass(frozen=True)
class ItemAugmentation:
    """What is applied to every frame of one item."""

    flip: bool
    colour: ColourJitter | None


NO_AUGMENTATION = ItemAugmentation(flip=False, colour=None)


def _uniform(lo: float, hi: float, generator: torch.Generator | None) -> float:
    return float(lo + (hi - lo) * torch.rand((), generator=generator, dtype=torch.float64))


def sample_augmentation(config: AugmentConfig, generator: torch.Generator | None = None) -> ItemAugmentation:
    """Draw the flip and colour jitter of one training item (deterministic for a seeded generator)."""
    do_colour = float(torch.rand((), generator=generator, dtype=torch.float64)) < config.colour_prob
    do_flip = float(torch.rand((), generator=generator, dtype=torch.float64)) < config.flip_prob
    colour = None
    if do_colour:
        order = tuple(int(i) for i in torch.randperm(4, generator=generator))
        colour = ColourJitter(
            order=order,
            brightness=_uniform(1 - config.brightness, 1 + config.brightness, generator),
            contrast=_uniform(1 - config.contrast, 1 + config.contrast, generator),
            saturation=_uniform(1 - config.saturation, 1 + config.saturation, generator),
            hue=_uniform(-config.hue, config.hue, generator),
        )
    return ItemAugmentation(flip=do_flip, colour=colour)


def _grey(img: torch.Tensor) -> torch.Tensor:
    # ITU-R 601 luma weights, as torchvision's rgb_to_grayscale
    r, g, b = img.unbind(dim=-3)
    return (0.2989 * r + 0.587 * g + 0.114 * b).unsqueeze(-3)


def adjust_brightness(img: torch.Tensor, factor: float) -> torch.Tensor:
    """``clamp(img * factor)``. img: (…, 3, H, W) in [0, 1]."""
    return (img * factor).clamp(0.0, 1.0)


def adjust_contrast(img: torch.Tensor, factor: float) -> torch.Tensor:
    """Blend each image with the mean of its grey image. img: (…, 3, H, W)."""
    mean = _grey(img).mean(dim=(-3, -2, -1), keepdim=True)
    return (factor * img + (1.0 - factor) * mean).clamp(0.0, 1.0)


def adjust_saturation(img: torch.Tensor, factor: float) -> torch.Tensor:
    """Blend with the grey image. img: (…, 3, H, W)."""
    return (factor * img + (1.0 - factor) * _grey(img)).clamp(0.0, 1.0)


def adjust_hue(img: torch.Tensor, shift: float) -> torch.Tensor:
    """Rotate the hue by ``shift`` (fraction of the circle, in [-0.5, 0.5]). img: (…, 3, H, W)."""
    if shift == 0.0:
        return img
    shape = img.shape
    hsv = rgb_to_hsv(img.reshape(-1, *shape[-3:]))
    h = torch.remainder(hsv[:, :1] + shift * 2.0 * torch.pi, 2.0 * torch.pi)  # kornia hue is in radians
    return hsv_to_rgb(torch.cat([h, hsv[:, 1:]], dim=1)).clamp(0.0, 1.0).reshape(shape)


def apply_colour_jitter(img: torch.Tensor, jitter: ColourJitter | None) -> torch.Tensor:
    """Apply one sampled jitter to (…, 3, H, W) images in [0, 1] (every image gets the same factors)."""
    if jitter is None:
        return img
    ops = (
        lambda x: adjust_brightness(x, jitter.brightness),
        lambda x: adjust_contrast(x, jitter.contrast),
        lambda x: adjust_saturation(x, jitter.saturation),
        lambda x: adjust_hue(x, jitter.hue),
    )
    for i in jitter.order:
        img = ops[i](img)
    return img


def flip_intrinsics(K_norm: np.ndarray) -> np.ndarray:
    """Normalised intrinsics of the mirrored image: ``cx -> 1 - cx`` (a no-op for KITTI's fixed K)."""
    K = np.array(K_norm, dtype=np.float32, copy=True)
    K[0, 2] = 1.0 - K[0, 2]
    return K


def _to_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255.0)


def build_item(
    frames: Mapping[FrameId, np.ndarray | None],
    K_norm: np.ndarray,
    height: int,
    width: int,
    num_scales: int,
    augmentation: ItemAugmentation = NO_AUGMENTATION,
    valid: Mapping[FrameId, bool] | None = None,
) -> dict:
    """The image part of a monodepth2-style item.

    Args:
        frames: frame id -> (H, W, 3) uint8 RGB raw frame, or None for a missing neighbour (its images
            are zeros in both "color" and "color_aug", as ManyDepth fills a blank frame, and
            ``("valid", f)`` is False).
        K_norm: (4, 4) normalised intrinsics of the (un-flipped) frame 0.
        height, width: size of scale 0; scale s is ``(height // 2**s, width // 2**s)``.
        num_scales: number of scales.
        augmentation: the item's flip and colour jitter.
        valid: frame id -> found; defaults to ``frames[f] is not None`` (a substituted frame is not valid).

    Returns:
        dict with ``("color", f, s)``, ``("color_aug", f, s)``: (3, h_s, w_s) float32 in [0, 1];
        ``("valid", f)``: bool tensor; ``("K", s)``, ``("inv_K", s)``: (4, 4) float32; ``"do_flip"``.
    """
    item: dict = {}
    sizes = [(height // 2**s, width // 2**s) for s in range(num_scales)]
    for fid, raw in frames.items():
        item[("valid", fid)] = torch.tensor(bool(valid[fid]) if valid is not None else raw is not None)
        if raw is None:
            for s, (h, w) in enumerate(sizes):
                item[("color", fid, s)] = torch.zeros(3, h, w)
                item[("color_aug", fid, s)] = torch.zeros(3, h, w)
            continue
        if raw.ndim != 3 or raw.shape[2] != 3 or raw.dtype != np.uint8:
            raise ValueError(f"frame {fid!r}: expected (H, W, 3) uint8 RGB, got {raw.dtype} {raw.shape}")
        img = raw[:, ::-1] if augmentation.flip else raw
        for s, (h, w) in enumerate(sizes):
            # Every scale is resized from the raw frame (not chained), area-averaged when shrinking.
            item[("color", fid, s)] = _to_tensor(resize_image(np.ascontiguousarray(img), h, w))
    for s in range(num_scales):
        keys = [fid for fid, raw in frames.items() if raw is not None]
        if not keys:
            continue
        stack = torch.stack([item[("color", fid, s)] for fid in keys])
        jittered = apply_colour_jitter(stack, augmentation.colour)
        for fid, img in zip(keys, jittered):
            item[("color_aug", fid, s)] = img
    K = flip_intrinsics(K_norm) if augmentation.flip else np.asarray(K_norm, dtype=np.float32)
    for s, (Ks, inv_Ks) in intrinsics_pyramid(K, height, width, num_scales).items():
        item[("K", s)] = torch.from_numpy(Ks)
        item[("inv_K", s)] = torch.from_numpy(inv_Ks)
    item["do_flip"] = torch.tensor(augmentation.flip)
    return item
