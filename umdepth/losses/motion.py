r"""Motion mask from optical vs rigid flow (eqs. (10)-(12)).

.. math::

    M_{flow} = \lVert F_{t \to t-1} - \hat F_{t \to t-1} \rVert_2 > \tau, \qquad
    \tau = \mathrm{mean}_{image}\lVert F - \hat F\rVert_2

``F`` is the optical flow of the (frozen) flow teacher (eq. (10)), ``F_hat`` the rigid flow of the teacher's
depth and pose (eq. (11), :func:`umdepth.geometry.rigid_flow`), both target -> source in pixels.
**Semantics: ``M_flow = 1`` marks moving (rigid-motion-violating) pixels**, ``0`` static ones. The mask
enters the objective only through the isolated triplet loss (eqs. (13)-(15)) as a binary label map; it does
not weight the photometric loss (the paper does not say so; docs/decisions.md, losses section).

With ``tau`` the per-image mean only, a fully static scene still marks roughly half its pixels as moving (the
flow residual's own noise is thresholded at its mean). ``min_threshold`` (pixels) adds an absolute floor,
``tau = max(mean, min_threshold)``; ``None`` (default) is the paper's rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from umdepth.geometry.camera import pixel_grid
from umdepth.geometry.flow import rigid_flow
from umdepth.geometry.warp import inside_image

__all__ = ["flow_difference", "motion_mask", "RigidMotion", "rigid_motion"]


def flow_difference(flow: Tensor, rigid: Tensor) -> Tensor:
    """Per-pixel end-point difference ``||F - F_hat||_2``.

    Args:
        flow: ``(B, 2, H, W)`` optical flow.
        rigid: ``(B, 2, H, W)`` rigid flow.

    Returns:
        ``(B, 1, H, W)`` magnitudes in pixels.
    """
    for name, f in (("flow", flow), ("rigid", rigid)):
        if not isinstance(f, Tensor) or f.ndim != 4 or f.shape[1] != 2:
            shape = tuple(f.shape) if isinstance(f, Tensor) else type(f).__name__
            raise ValueError(f"flow_difference: {name}: expected shape (B, 2, H, W), got {shape}")
    if flow.shape != rigid.shape:
        raise ValueError(
            f"flow_difference: flow {tuple(flow.shape)} and rigid {tuple(rigid.shape)} must have one shape"
        )
    d = flow - rigid
    # hypot of the two channels, not Tensor.norm(dim=1): torch 2.13's CPU norm over a 2-long channel dim took
    # 9.5 ms at 4x2x64x192 against 0.07 ms (same values to 5e-7; docs/decisions.md, "Two small reductions written out")
    return torch.hypot(d[:, :1], d[:, 1:])


@torch.no_grad()
def motion_mask(
    flow: Tensor,
    rigid: Tensor,
    *,
    min_threshold: float | None = None,
    valid: Tensor | None = None,
) -> Tensor:
    """``M_flow`` of eq. (12) (no gradient): True where the flows disagree by more than ``tau``.

    Args:
        flow: ``(B, 2, H, W)`` optical flow ``F_{t->t-1}``.
        rigid: ``(B, 2, H, W)`` rigid flow ``F_hat_{t->t-1}``.
        min_threshold: absolute floor on ``tau`` in pixels (``None``: the paper's per-image mean only).
        valid: ``(B, 1, H, W)`` bool; pixels outside it (e.g. rigid flow leaving the image) are excluded from
            the mean and never marked moving.

    Returns:
        ``(B, 1, H, W)`` bool, True = moving.
    """
    diff = flow_difference(flow, rigid)
    mask = diff > _threshold(diff, valid, min_threshold)
    return mask if valid is None else mask & valid.to(torch.bool)


def _threshold(diff: Tensor, valid: Tensor | None, min_threshold: float | None) -> Tensor:
    """``tau`` of eq. (12), (B, 1, 1, 1): the per-image mean of ``diff`` over ``valid``, floored."""
    if valid is None:
        tau = diff.mean(dim=(2, 3), keepdim=True)
    else:
        if valid.shape != diff.shape:
            raise ValueError(f"motion_mask: valid: expected shape {tuple(diff.shape)}, got {tuple(valid.shape)}")
        v = valid.to(diff.dtype)
        tau = (diff * v).sum(dim=(2, 3), keepdim=True) / v.sum(dim=(2, 3), keepdim=True).clamp(min=1.0)
    if min_threshold is not None:
        if min_threshold < 0:
            raise ValueError(f"motion_mask: min_threshold must be >= 0 pixels, got {min_threshold}")
        tau = tau.clamp(min=min_threshold)
    return tau


@dataclass(frozen=True)
class RigidMotion:
    """What :func:`rigid_motion` returns (B images of H x W).

    Attributes:
        mask: (B, 1, H, W) bool ``M_flow`` of eq. (12), True = moving.
        valid: (B, 1, H, W) bool pixels whose rigid flow lands inside the image (and whose item has the frame).
        residual: (B, 1, H, W) ``||F - F_hat||`` in pixels.
        tau: (B,) the threshold of eq. (12).
    """

    mask: Tensor
    valid: Tensor
    residual: Tensor
    tau: Tensor


@torch.no_grad()
def rigid_motion(
    flow: Tensor,
    depth: Tensor,
    K: Tensor,
    inv_K: Tensor,
    T_source_from_target: Tensor,
    *,
    item_valid: Tensor | None = None,
    min_threshold: float | None = None,
) -> RigidMotion:
    """Eqs. (10)-(12) from the teacher's depth and pose: rigid flow, its valid pixels, ``M_flow``.

    The one place the training step (the triplet term's labels) and the evaluation (the motion-mask
    figure) build the mask. Computed in fp32 with autocast off: pixel coordinates need more than
    bf16's 8 mantissa bits. Pixels whose rigid flow leaves the image, and items with
    ``item_valid`` False (no source frame / no cached flow), are excluded from ``tau`` and never moving.

    Args:
        flow: (B, 2, H, W) optical flow ``F_{t->s}`` (eq. (10)), pixels, on the depth's grid.
        depth: (B, 1, H, W) teacher depth of the target frame.
        K, inv_K: (B, 4, 4) intrinsics of the H x W grid and their inverse.
        T_source_from_target: (B, 4, 4) pose of eq. (11).
        item_valid: optional (B,) bool per item.
        min_threshold: floor on ``tau`` in pixels (None: the paper's per-image mean).

    Raises:
        ValueError: ``flow`` is not on the depth's grid.
    """
    with torch.autocast(device_type=depth.device.type, enabled=False):
        rigid = rigid_flow(depth.float(), K.float(), inv_K.float(), T_source_from_target.float())
        b, _, h, w = rigid.shape
        if flow.shape != rigid.shape:
            raise ValueError(
                f"rigid_motion: flow: expected shape {tuple(rigid.shape)} (the network's grid), got {tuple(flow.shape)}"
            )
        landing = (rigid + pixel_grid(h, w, device=rigid.device, dtype=rigid.dtype)).permute(0, 2, 3, 1)
        valid = inside_image(landing, torch.ones_like(rigid[:, :1]), h, w)
        if item_valid is not None:
            valid = valid & item_valid.to(device=valid.device, dtype=torch.bool).view(b, 1, 1, 1)
        residual = flow_difference(flow.float(), rigid)
        tau = _threshold(residual, valid, min_threshold)
        return RigidMotion(mask=(residual > tau) & valid, valid=valid, residual=residual, tau=tau.flatten())
