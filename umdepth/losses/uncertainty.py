r"""Aleatoric uncertainty loss (eq. (16)) and the uncertainty mask (eq. (20)).

.. math::

    L_u = \frac{1}{N} \sum_i \Bigl(\frac{r_i^2}{\sigma_i^2} + \log \sigma_i^2\Bigr)
        = \frac{1}{N} \sum_i \bigl(r_i^2 e^{-s_i} + s_i\bigr), \quad s = \log\sigma^2, \qquad
    M_u = \sigma^2 > \epsilon_{80\%}

Stable form (docs/decisions.md, losses section): the network predicts ``s = log sigma^2`` directly, softly floored
(:func:`soft_log_variance`: ``logaddexp(raw, log floor)`` >= ``log floor``), so the loss stays bounded below
when the residual goes to 0 and ``exp(-s)`` cannot overflow. The loss is evaluated in float32 (also under
bf16/fp16 autocast). The residual ``r`` **carries gradient** by default, as eq. (16) is written: its
depth gradient ``2 r e^{-s} / N`` is the photometric error re-weighted by ``1 / sigma^2``, which is how the
paper's "high-uncertainty regions contribute less to the photometric error" acts on the depth (Kendall &
Gal's attenuation). ``residual_gradient=False`` detaches ``r``: eq. (16) then trains only ``sigma^2``
(``ObjectiveConfig.uncertainty_residual: detached``). ``r`` is the per-pixel photometric residual the
photometric term sees: the minimum over source views of ``pe`` (eq. (5)), after automasking where that is
enabled (the multi-frame student has no automasking in ManyDepth, so for it ``r = min_s pe(I_{s->t}, I_t)``).
For fixed ``r`` the minimiser is ``s = log r^2``; there ``L_u = mean(1 + log r^2)``, so the depth feels a
log-residual loss, bounded below by the floor (``r^2 < floor`` gives ``r^2 / floor``, whose gradient vanishes).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from umdepth.models.refine import uncertainty_mask  # eq. (20): defined once, with the refinement that uses it

__all__ = ["soft_log_variance", "uncertainty_loss", "uncertainty_mask"]


def soft_log_variance(raw: Tensor, floor: float = 1e-6) -> Tensor:
    """``s = log(exp(raw) + floor)``: a smooth lower bound ``log floor`` on the predicted log-variance.

    Args:
        raw: head output (any shape).
        floor: smallest variance ``sigma^2`` (approached as ``raw -> -inf``).

    Returns:
        ``s`` shaped like ``raw``; ``s ~ raw`` for ``exp(raw) >> floor``.
    """
    if floor <= 0:
        raise ValueError(f"soft_log_variance: floor must be > 0, got {floor}")
    return torch.logaddexp(raw, torch.full_like(raw, math.log(floor)))


def uncertainty_loss(
    residual: Tensor, log_variance: Tensor, weight: Tensor | None = None, *, residual_gradient: bool = True
) -> Tensor:
    """``L_u`` of eq. (16) in log-variance form, at least float32.

    Args:
        residual: ``(B, 1, H, W)`` photometric residual ``r`` (see module docstring).
        log_variance: ``(B, 1, H, W)`` ``s = log sigma^2`` (e.g. from :func:`soft_log_variance`).
        weight: optional ``(B, 1, H, W)`` pixel weights; the mean becomes ``sum(w l) / sum(w)``.
        residual_gradient: True (eq. (16)): the loss differentiates through ``r`` too, so it moves the
            depth; False: ``r`` is detached and the loss trains only the variance. Same value either way.

    Returns:
        Scalar in float32 (float64 for float64 inputs).
    """
    if residual.shape != log_variance.shape:
        raise ValueError(
            f"uncertainty_loss: residual {tuple(residual.shape)} and log_variance {tuple(log_variance.shape)} "
            "must have one shape"
        )
    # at least float32 (bf16/fp16 inputs are promoted; float64 stays float64)
    dtype = torch.promote_types(log_variance.dtype, torch.float32)
    with torch.autocast(device_type=log_variance.device.type, enabled=False):
        r = residual if residual_gradient else residual.detach()
        r2 = r.to(dtype).square()
        s = log_variance.to(dtype)
        per_pixel = r2 * torch.exp(-s) + s
        if weight is None:
            return per_pixel.mean()
        w = weight.detach().to(dtype).expand_as(per_pixel)
        return (per_pixel * w).sum() / w.sum().clamp(min=1e-7)
