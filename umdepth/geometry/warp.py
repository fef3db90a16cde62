"""View synthesis ``I_{s->t} = I_s<K T_{t->s} D_t K^{-1} p_t>`` (eq. (3)).

Sampling is bilinear ``F.grid_sample`` with ``align_corners=False`` and the pixel-centre convention of
:mod:`umdepth.geometry.camera`. Bilinear sampling is piecewise linear in the sampling position (kinks at
integer pixel coordinates), so gradients w.r.t. depth and pose are one-sided exactly at integer positions;
the float64 gradcheck in ``tests/test_geometry.py`` uses a pose that keeps samples off integers.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from umdepth.geometry.camera import ALIGN_CORNERS, backproject, pixels_to_grid_sample, project

__all__ = ["sample_at_pixels", "inside_image", "warp_image"]

_PADDING_MODES = ("zeros", "border", "reflection")


def sample_at_pixels(image: Tensor, pix: Tensor, padding_mode: str = "border", mode: str = "bilinear") -> Tensor:
    """Sample ``image`` at pixel coordinates (pixel centres at integers).

    Args:
        image: ``(B, C, H, W)`` image or feature map to read from.
        pix: ``(B, h, w, 2)`` pixel coordinates ``(x, y)`` in ``image``.
        padding_mode: ``grid_sample`` padding for samples outside the image
            (``"zeros"``, ``"border"``, ``"reflection"``).
        mode: ``grid_sample`` interpolation (``"bilinear"`` or ``"nearest"``).

    Returns:
        ``(B, C, h, w)`` sampled values, in at least float32: a bf16/fp16 image is sampled in float32
        because a half-precision grid resolves only ~1/128 of the image width.
    """
    if padding_mode not in _PADDING_MODES:
        raise ValueError(f"sample_at_pixels: padding_mode: expected one of {_PADDING_MODES}, got {padding_mode!r}")
    if image.ndim != 4:
        raise ValueError(f"sample_at_pixels: image: expected shape (B, C, H, W), got {tuple(image.shape)}")
    dtype = torch.promote_types(torch.promote_types(image.dtype, pix.dtype), torch.float32)
    grid = pixels_to_grid_sample(pix.to(dtype), image.shape[-2], image.shape[-1])
    with torch.autocast(device_type=image.device.type, enabled=False):
        return F.grid_sample(image.to(dtype), grid, mode=mode, padding_mode=padding_mode, align_corners=ALIGN_CORNERS)


def inside_image(
    pix: Tensor,
    z: Tensor,
    height: int,
    width: int,
    *,
    margin: float = 0.0,
    far_margin: float | None = None,
    eps: float = 1e-7,
    tol: float = 1e-3,
) -> Tensor:
    """Mask of projections in front of the camera whose centre lies within the pixel-centre box.

    A sample is *valid* when ``z > eps`` and ``margin - tol <= x <= W - 1 - far_margin + tol`` (same for
    ``y``; ``far_margin`` defaults to ``margin``): with both 0 bilinear interpolation needs no padded value.
    ``tol`` absorbs the round-off of ``K (K^{-1} p)`` so that the identity warp is valid everywhere.
    ManyDepth's cost volume keeps ``2 <= x <= W - 2``, an asymmetric box: ``margin=2, far_margin=1``.

    Args:
        pix: ``(B, h, w, 2)`` pixel coordinates.
        z: ``(B, 1, h, w)`` depth in the sampled camera.
        height: ``H`` of the sampled image.
        width: ``W`` of the sampled image.
        margin: pixels of the image border counted as outside (of the near border only when
            ``far_margin`` is given).
        far_margin: pixels of the far (right, bottom) border counted as outside; ``None``: ``margin``.
        eps: minimum depth counted as in front of the camera.
        tol: round-off tolerance in pixels.

    Returns:
        ``(B, 1, h, w)`` bool.
    """
    x, y = pix[..., 0], pix[..., 1]
    lo = margin - tol
    far = (margin if far_margin is None else far_margin) - tol
    ok = (x >= lo) & (x <= width - 1 - far) & (y >= lo) & (y <= height - 1 - far)
    return ok.unsqueeze(1) & (z > eps)


def warp_image(
    src: Tensor,
    depth: Tensor,
    K: Tensor,
    inv_K: Tensor,
    T_src_from_tgt: Tensor,
    padding_mode: str = "border",
    *,
    margin: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """Synthesise the target view from a source image (eq. (3)).

    Args:
        src: ``(B, C, Hs, Ws)`` source image ``I_s`` (its size may differ from the depth's; ``K`` must then be
            the intrinsics of the source resolution and ``inv_K`` those of the depth resolution).
        depth: ``(B, 1, H, W)`` target depth ``D_t``.
        K: ``(B, 3|4, 3|4)`` intrinsics of ``src``.
        inv_K: ``(B, 3|4, 3|4)`` inverse intrinsics of the target (depth) grid.
        T_src_from_tgt: ``(B, 4, 4)`` pose mapping target-camera points into the source camera
            (the paper's ``T_{t->s}``).
        padding_mode: ``grid_sample`` padding (monodepth2 uses ``"border"``).
        margin: border width (pixels) of the source counted as outside for ``valid``.

    Returns:
        ``(I_{s->t} (B, C, H, W), valid (B, 1, H, W) bool)``: ``valid`` marks target pixels whose projection
        lands in front of the source camera and inside the source image (see :func:`inside_image`).
    """
    if src.ndim != 4 or src.shape[0] != depth.shape[0]:
        raise ValueError(
            f"warp_image: src: expected shape (B, C, H, W) with B = depth batch {depth.shape[0]}, "
            f"got {tuple(src.shape)}"
        )
    points = backproject(depth, inv_K)
    pix, z = project(points, K, T_src_from_tgt)
    warped = sample_at_pixels(src, pix, padding_mode=padding_mode)
    return warped, inside_image(pix, z, src.shape[-2], src.shape[-1], margin=margin)
