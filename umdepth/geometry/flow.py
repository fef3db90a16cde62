"""Rigid (ego-motion) flow ``F_hat_{t->s} = K T_{t->s} D_t K^{-1} p_t - p_t`` (eq. (11)).

The flow is the displacement, in pixels of the target grid, from each target pixel to where the same
static 3-D point appears in the source frame: the direction an optical-flow network reports for
``F_{t->t-1}`` (eq. (10)) when the source is ``t-1``.
"""

from __future__ import annotations

from torch import Tensor

from umdepth.geometry.camera import backproject, pixel_grid, project

__all__ = ["rigid_flow"]


def rigid_flow(depth: Tensor, K: Tensor, inv_K: Tensor, T_src_from_tgt: Tensor) -> Tensor:
    """Flow induced by camera motion alone on a static scene (eq. (11)).

    Args:
        depth: ``(B, 1, H, W)`` target depth (the teacher's ``D_hat_t`` in eq. (11)).
        K: ``(B, 3|4, 3|4)`` intrinsics at the depth's resolution.
        inv_K: ``(B, 3|4, 3|4)`` their inverse.
        T_src_from_tgt: ``(B, 4, 4)`` target-to-source pose ``T_{t->s}``.

    Returns:
        ``(B, 2, H, W)`` displacement ``(dx, dy)`` in pixels, target -> source.
    """
    _, _, h, w = depth.shape
    pix, _ = project(backproject(depth, inv_K), K, T_src_from_tgt)
    return pix.permute(0, 3, 1, 2) - pixel_grid(h, w, device=depth.device, dtype=pix.dtype)
