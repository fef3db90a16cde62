r"""Teacher-student consistency (eqs. (7)-(9)), ManyDepth semantics.

.. math::

    M = \max\Bigl(\frac{D_{cv} - \hat D_t}{\hat D_t}, \frac{\hat D_t - D_{cv}}{D_{cv}}\Bigr) > 1, \qquad
    L_{consistency} = \mathrm{mean}(M \, |D_t - \mathrm{sg}(\hat D_t)|), \qquad
    L_{self} = (1 - M) L_{ph} + L_{consistency} + \lambda_{sm} L_{sm}

``M = 1`` marks pixels where the student's cost volume is *not* trusted: the cost-volume depth ``D_cv`` (the
arg-min depth hypothesis) and the single-frame teacher's depth ``D_hat`` differ by more than a factor of 2
(``max(D_cv / D_hat, D_hat / D_cv) > 2`` is the same rule). Items whose cost volume was made meaningless by
ManyDepth's augmentation (static camera: lookup frame := target; zeroed pose) count as ``M = 1`` everywhere,
and so do pixels the cost volume did not observe under every hypothesis (its *confidence* is 0: the matching
border, projections leaving the lookup image), whose ``D_cv`` is an arg-min over few or no costs. This is
ManyDepth's mask, ``M = 1 - confidence * [eq. (7) consistent] * (1 - augmented)``; the paper's eq. (7) names
only the depth test.

Threshold: eq. (7) uses ``> 1``; ManyDepth keeps pixels with both ratios ``< 1``, i.e. masks ``>= 1``. They
differ only on exact equality; we follow the paper. Eq. (8) writes a sum; ManyDepth (and we) average over
all pixels so the loss does not scale with resolution (docs/decisions.md, losses section).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["consistency_mask", "consistency_loss"]


def _check_depth(fn: str, name: str, d: Tensor) -> None:
    if not isinstance(d, Tensor) or d.ndim != 4 or d.shape[1] != 1:
        shape = tuple(d.shape) if isinstance(d, Tensor) else type(d).__name__
        raise ValueError(f"{fn}: {name}: expected shape (B, 1, H, W), got {shape}")


@torch.no_grad()
def consistency_mask(
    cost_volume_depth: Tensor,
    teacher_depth: Tensor,
    augmented: Tensor | None = None,
    *,
    confidence: Tensor | None = None,
    threshold: float = 1.0,
) -> Tensor:
    """Inconsistency mask ``M`` of eq. (7) (no gradient), with ManyDepth's confidence and augmentation.

    Args:
        cost_volume_depth: ``(B, 1, h, w)`` ``D_cv``; a lower resolution (ManyDepth: H/4) is upsampled with
            nearest neighbour to the teacher's size.
        teacher_depth: ``(B, 1, H, W)`` teacher depth ``D_hat``.
        augmented: ``(B,)`` bool, True for items with a static-camera or zero-pose augmentation (``M = 1``).
        confidence: ``(B, 1, h', w')`` the cost volume's confidence (float 0/1 or bool; confident where
            ``> 0.5``), upsampled like ``D_cv``; unconfident pixels get ``M = 1``. None: every pixel confident.
        threshold: ``M = 1`` where the larger relative difference exceeds it (paper: 1).

    Returns:
        ``(B, 1, H, W)`` float mask in ``{0, 1}`` (1 = cost volume untrusted), dtype of ``teacher_depth``.
    """
    _check_depth("consistency_mask", "cost_volume_depth", cost_volume_depth)
    _check_depth("consistency_mask", "teacher_depth", teacher_depth)
    if cost_volume_depth.shape[0] != teacher_depth.shape[0]:
        raise ValueError(
            f"consistency_mask: cost_volume_depth batch {cost_volume_depth.shape[0]} "
            f"!= teacher_depth batch {teacher_depth.shape[0]}"
        )
    d_cv = cost_volume_depth.to(teacher_depth.dtype)
    if d_cv.shape[-2:] != teacher_depth.shape[-2:]:
        d_cv = F.interpolate(d_cv, size=teacher_depth.shape[-2:], mode="nearest")
    d_hat = teacher_depth
    rel = torch.maximum((d_cv - d_hat) / d_hat, (d_hat - d_cv) / d_cv)
    mask = rel > threshold
    if confidence is not None:
        if not isinstance(confidence, Tensor) or confidence.ndim != 4 or confidence.shape[:2] != (mask.shape[0], 1):
            shape = tuple(confidence.shape) if isinstance(confidence, Tensor) else type(confidence).__name__
            raise ValueError(f"consistency_mask: confidence: expected shape ({mask.shape[0]}, 1, h, w), got {shape}")
        confident = confidence if confidence.dtype == torch.bool else confidence > 0.5
        if confident.shape[-2:] != mask.shape[-2:]:
            confident = F.interpolate(confident.to(torch.uint8), size=mask.shape[-2:], mode="nearest").to(torch.bool)
        mask = mask | ~confident
    if augmented is not None:
        if augmented.ndim != 1 or augmented.shape[0] != mask.shape[0]:
            raise ValueError(
                f"consistency_mask: augmented: expected shape ({mask.shape[0]},), got {tuple(augmented.shape)}"
            )
        mask = mask | augmented.to(torch.bool).reshape(-1, 1, 1, 1)
    return mask.to(teacher_depth.dtype)


def consistency_loss(depth: Tensor, teacher_depth: Tensor, mask: Tensor) -> Tensor:
    """``L_consistency`` of eq. (8): ``mean(M |D - D_hat|)`` with the teacher detached.

    Args:
        depth: ``(B, 1, H, W)`` student depth ``D_t`` (full resolution).
        teacher_depth: ``(B, 1, H, W)`` ``D_hat``; gradients never reach it.
        mask: ``(B, 1, H, W)`` ``M`` from :func:`consistency_mask`.

    Returns:
        Scalar, averaged over all pixels (masked or not), as ManyDepth.
    """
    _check_depth("consistency_loss", "depth", depth)
    if teacher_depth.shape != depth.shape or mask.shape != depth.shape:
        raise ValueError(
            f"consistency_loss: depth {tuple(depth.shape)}, teacher_depth {tuple(teacher_depth.shape)} and mask "
            f"{tuple(mask.shape)} must have one shape"
        )
    return ((depth - teacher_depth.detach()).abs() * mask.to(depth.dtype)).mean()
