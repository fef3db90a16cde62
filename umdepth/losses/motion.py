r"""Motion mask from optical vs rigid flow (eqs. (10)-(12)).

.. math::

    M_{flow} = \lVert F_{t \to t-1} - \hat F_{t \to t-1} \rVert_2 > \tau, \qquad
    \tau = \mathrm{mean}_{image}\lVert F - \hat F\rVert_2

``F`` is the optical flow of the (frozen) flow teacher (eq. (10)), ``F_hat`` the rigid flow of the teacher's
depth and pose (eq. (11), :func:`umdepth.geometry.rigid_flow`), both target -> source in pixels.
**Semantics: ``M_flow = 1`` marks moving (rigid-motion-violating) pixels**, ``0`` static ones. The mask
enters the objective only through the isolated triplet loss (eqs. (13)-(15)) as a binary label map; it does
not weight the photometric loss (the paper does not say so; docs/decisions.md, losses section).

Threshold rules of eq. (12) (``rule``, :data:`MOTION_RULES`):

- ``"paper"``: the score is ``||F - F_hat||`` and ``tau`` its per-image mean, as the paper writes it. With the
  mean alone a fully static scene still marks roughly half its pixels as moving (the flow residual's own
  noise is thresholded at its mean);
- ``"relative"`` (an extension beyond the paper): the score is ``r = ||F - F_hat|| / (||F_hat|| + 1)`` and
  ``tau = mean(r) + 2 std(r)`` per image. Flow error grows with the flow's size (near ground, image borders),
  a moving object's residual does not; dividing by ``||F_hat|| + 1`` evens the error out and the
  ``2 std`` margin keeps a static scene's noise below ``tau`` (docs/decisions.md, motion mask).

``min_threshold`` (pixels) is an absolute floor on ``||F - F_hat||`` for either rule: a pixel is moving only
where its residual also exceeds it (for ``"paper"`` this is ``tau = max(mean, min_threshold)``); ``None``
(default) is no floor. The statistics over each image are taken in float64.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from umdepth.geometry.camera import pixel_grid
from umdepth.geometry.flow import rigid_flow
from umdepth.geometry.warp import inside_image

__all__ = [
    "MOTION_RULES",
    "RELATIVE_STDS",
    "MotionRule",
    "flow_difference",
    "motion_score",
    "motion_threshold",
    "motion_mask",
    "RigidMotion",
    "rigid_motion",
]

MotionRule = Literal["paper", "relative"]
#: The threshold rules of eq. (12): the paper's per-image mean, and the relative residual (extension).
MOTION_RULES: tuple[str, ...] = ("paper", "relative")
#: ``k`` of the relative rule's ``tau = mean + k std`` (the rule as named: 2).
RELATIVE_STDS = 2.0


def flow_difference(flow: Tensor, rigid: Tensor) -> Tensor:
    """Per-pixel end-point difference ``||F - F_hat||_2`` of eq. (12).

    Args:
        flow: ``(B, 2, H, W)`` optical flow.
        rigid: ``(B, 2, H, W)`` rigid flow.

    Returns:
        ``(B, 1, H, W)`` magnitudes in pixels.
    """
    _check_pair("flow_difference", flow, rigid)
    d = flow - rigid
    # hypot of the two channels, not Tensor.norm(dim=1): torch 2.13's CPU norm over a 2-long channel dim took
    # 9.5 ms at 4x2x64x192 against 0.07 ms (same values to 5e-7; docs/decisions.md, "Two small reductions written out")
    return torch.hypot(d[:, :1], d[:, 1:])


def _check_pair(where: str, flow: Tensor, rigid: Tensor) -> None:
    for name, f in (("flow", flow), ("rigid", rigid)):
        if not isinstance(f, Tensor) or f.ndim != 4 or f.shape[1] != 2:
            shape = tuple(f.shape) if isinstance(f, Tensor) else type(f).__name__
            raise ValueError(f"{where}: {name}: expected shape (B, 2, H, W), got {shape}")
    if flow.shape != rigid.shape:
        raise ValueError(f"{where}: flow {tuple(flow.shape)} and rigid {tuple(rigid.shape)} must have one shape")


def _check_rule(where: str, rule: str) -> None:
    if rule not in MOTION_RULES:
        raise ValueError(f"{where}: rule: expected one of {', '.join(MOTION_RULES)}, got {rule!r}")


def motion_score(residual: Tensor, rigid: Tensor, rule: MotionRule = "paper") -> Tensor:
    """The per-pixel quantity that eq. (12) thresholds under ``rule``.

    Args:
        residual: ``(B, 1, H, W)`` ``||F - F_hat||`` in pixels (:func:`flow_difference`).
        rigid: ``(B, 2, H, W)`` rigid flow ``F_hat`` (read by ``"relative"`` only).
        rule: ``"paper"``: the residual itself; ``"relative"``: ``residual / (||F_hat|| + 1)``.

    Returns:
        ``(B, 1, H, W)`` in the residual's dtype.

    Raises:
        ValueError: an unknown ``rule``.
    """
    _check_rule("motion_score", rule)
    if rule == "paper":
        return residual
    return residual / (torch.hypot(rigid[:, :1], rigid[:, 1:]) + 1.0)


def motion_threshold(
    score: Tensor, valid: Tensor | None = None, rule: MotionRule = "paper", *, relative_stds: float = RELATIVE_STDS
) -> Tensor:
    """``tau`` of eq. (12) per image, float64 ``(B, 1, 1, 1)``, from the ``valid`` pixels of ``score``.

    ``"paper"``: ``mean(score)``; ``"relative"``: ``mean(score) + k std(score)`` (population std, ``k`` =
    ``relative_stds``, 2 by default). An image without a valid pixel gets ``tau = 0`` (it marks nothing: the
    mask is limited to ``valid``).

    Raises:
        ValueError: an unknown ``rule``, ``valid`` of another shape than ``score``, a negative ``relative_stds``.
    """
    _check_rule("motion_threshold", rule)
    if relative_stds < 0:
        raise ValueError(f"motion_threshold: relative_stds must be >= 0, got {relative_stds}")
    s = score.double()
    if valid is None:
        v = torch.ones_like(s)
    else:
        if valid.shape != score.shape:
            raise ValueError(f"motion_mask: valid: expected shape {tuple(score.shape)}, got {tuple(valid.shape)}")
        v = valid.to(torch.float64)
    s = torch.where(v > 0, s, torch.zeros_like(s))  # a non-finite score outside valid must not reach the sums
    n = v.sum(dim=(2, 3), keepdim=True).clamp(min=1.0)
    mean = s.sum(dim=(2, 3), keepdim=True) / n
    if rule == "paper":
        return mean
    var = (((s - mean) * v) ** 2).sum(dim=(2, 3), keepdim=True) / n
    return mean + relative_stds * var.sqrt()


def _mask(
    residual: Tensor,
    score: Tensor,
    tau: Tensor,
    valid: Tensor | None,
    min_threshold: float | None,
) -> Tensor:
    mask = score.double() > tau
    if min_threshold is not None:
        if min_threshold < 0:
            raise ValueError(f"motion_mask: min_threshold must be >= 0 pixels, got {min_threshold}")
        mask = mask & (residual > min_threshold)
    return mask if valid is None else mask & valid.to(torch.bool)


@torch.no_grad()
def motion_mask(
    flow: Tensor,
    rigid: Tensor,
    *,
    min_threshold: float | None = None,
    valid: Tensor | None = None,
    rule: MotionRule = "paper",
    relative_stds: float = RELATIVE_STDS,
) -> Tensor:
    """``M_flow`` of eq. (12) (no gradient): True where the flows disagree by more than ``tau``.

    Args:
        flow: ``(B, 2, H, W)`` optical flow ``F_{t->t-1}``.
        rigid: ``(B, 2, H, W)`` rigid flow ``F_hat_{t->t-1}``.
        min_threshold: absolute floor in pixels on ``||F - F_hat||`` (``None``: none, the paper's rule).
        valid: ``(B, 1, H, W)`` bool; pixels outside it (e.g. rigid flow leaving the image) are excluded from
            ``tau``'s statistics and never marked moving.
        rule: ``"paper"`` (per-image mean of the residual) or ``"relative"`` (module docstring).
        relative_stds: ``k`` of the relative rule's ``mean + k std``.

    Returns:
        ``(B, 1, H, W)`` bool, True = moving.
    """
    _check_rule("motion_mask", rule)
    residual = flow_difference(flow, rigid)
    score = motion_score(residual, rigid, rule)
    tau = motion_threshold(score, valid, rule, relative_stds=relative_stds)
    return _mask(residual, score, tau, valid, min_threshold)


@dataclass(frozen=True)
class RigidMotion:
    """What :func:`rigid_motion` returns (B images of H x W).

    Attributes:
        mask: (B, 1, H, W) bool ``M_flow`` of eq. (12), True = moving.
        valid: (B, 1, H, W) bool pixels whose rigid flow lands inside the image (and whose item has the frame).
        residual: (B, 1, H, W) ``||F - F_hat||`` in pixels.
        tau: (B,) the threshold of eq. (12) on the rule's score (``"paper"``: pixels, floored by
            ``min_threshold``; ``"relative"``: a ratio).
        score: (B, 1, H, W) what ``tau`` thresholds (``"paper"``: ``residual``).
    """

    mask: Tensor
    valid: Tensor
    residual: Tensor
    tau: Tensor
    score: Tensor | None = None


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
    rule: MotionRule = "paper",
    relative_stds: float = RELATIVE_STDS,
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
        min_threshold: floor in pixels on ``||F - F_hat||`` (None: none, the paper's per-image mean).
        rule: threshold rule of eq. (12), ``"paper"`` or ``"relative"`` (module docstring).
        relative_stds: ``k`` of the relative rule's ``mean + k std``.

    Raises:
        ValueError: ``flow`` is not on the depth's grid; an unknown ``rule``.
    """
    _check_rule("rigid_motion", rule)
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
        score = motion_score(residual, rigid, rule)
        tau = motion_threshold(score, valid, rule, relative_stds=relative_stds)
        mask = _mask(residual, score, tau, valid, min_threshold)
        if rule == "paper" and min_threshold is not None:
            tau = tau.clamp(min=min_threshold)
        return RigidMotion(mask=mask, valid=valid, residual=residual, tau=tau.flatten().to(residual.dtype), score=score)
