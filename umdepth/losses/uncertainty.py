r"""Aleatoric uncertainty loss (eq. (16)) and the uncertainty mask (eq. (20)).

.. math::

    L_u = \frac{1}{N} \sum_i \Bigl(\frac{r_i^2}{\sigma_i^2} + \log \sigma_i^2\Bigr)
        = \frac{1}{N} \sum_i \bigl(r_i^2 e^{-s_i} + s_i\bigr), \quad s = \log\sigma^2, \qquad
    M_u = \sigma^2 > \epsilon_{80\%}

Stable form (docs/decisions.md, losses section): the network predicts ``s = log sigma^2`` directly, softly floored
(:func:`soft_log_variance`: ``logaddexp(raw, log floor)`` >= ``log floor``), so the loss stays bounded below
when the residual goes to 0 and ``exp(-s)`` cannot overflow. The loss is evaluated in float32 (also under
bf16/fp16 autocast). The residual ``r`` is **detached**: eq. (16) then only trains the variance head; with
gradient through ``r`` the depth would be pushed hardest where ``sigma`` is smallest, i.e. where the error
already is small. ``r`` is the per-pixel photometric residual the photometric term sees: the minimum over
source views of ``pe`` (eq. (5)), after automasking where that is enabled (the multi-frame student has no
automasking in ManyDepth, so for it ``r = min_s pe(I_{s->t}, I_t)``). For fixed ``r`` the minimiser is
``s = log r^2``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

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


def uncertainty_loss(residual: Tensor, log_variance: Tensor, weight: Tensor | None = None) -> Tensor:
    """``L_u`` of eq. (16) in log-variance form, at least float32, residual detached.

    Args:
        residual: ``(B, 1, H, W)`` photometric residual ``r`` (see module docstring); detached here.
        log_variance: ``(B, 1, H, W)`` ``s = log sigma^2`` (e.g. from :func:`soft_log_variance`).
        weight: optional ``(B, 1, H, W)`` pixel weights; the mean becomes ``sum(w l) / sum(w)``.

    Returns:
        Scalar in float32 (float64 for float64 inputs).
    """
    if residual.shape != log_variance.shape:
        raise ValueError(
            f"uncertainty_loss: residual {tuple(residual.shape)} and log_variance {tuple(log_variance.shape)} must have one shape"
        )
    # at least float32 (bf16/fp16 inputs are promoted; float64 stays float64)
    dtype = torch.promote_types(log_variance.dtype, torch.float32)
    with torch.autocast(device_type=log_variance.device.type, enabled=False):
        r2 = residual.detach().to(dtype).square()
        s = log_variance.to(dtype)
        per_pixel = r2 * torch.exp(-s) + s
        if weight is None:
            return per_pixel.mean()
        w = weight.detach().to(dtype).expand_as(per_pixel)
        return (per_pixel * w).sum() / w.sum().clamp(min=1e-7)


@torch.no_grad()
def uncertainty_mask(variance: Tensor, quantile: float = 0.8) -> Tensor:
    """``M_u`` of eq. (20): pixels whose variance exceeds the per-image ``quantile`` (paper: 80th percentile).

    Pass the variance or the log-variance: the mask is the same (``log`` is monotone). Detached.

    Args:
        variance: ``(B, 1, H, W)`` ``sigma^2`` (or ``log sigma^2``).
        quantile: per-image threshold quantile in ``(0, 1)`` (linear interpolation, as ``torch.quantile``).

    Returns:
        ``(B, 1, H, W)`` bool, True = high uncertainty (about the top ``1 - quantile`` of each image).
    """
    if variance.ndim != 4 or variance.shape[1] != 1:
        raise ValueError(f"uncertainty_mask: variance: expected shape (B, 1, H, W), got {tuple(variance.shape)}")
    if not 0.0 < quantile < 1.0:
        raise ValueError(f"uncertainty_mask: quantile must be in (0, 1), got {quantile}")
    flat = variance.detach().float().flatten(1)  # (B, HW)
    # kthvalue-based linear-interpolated quantile: torch.quantile refuses inputs above 16M elements
    n = flat.shape[1]
    pos = quantile * (n - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    v_lo = flat.kthvalue(lo + 1, dim=1).values
    v_hi = v_lo if hi == lo else flat.kthvalue(hi + 1, dim=1).values
    eps_q = v_lo + (v_hi - v_lo) * (pos - lo)
    return variance > eps_q.to(variance.dtype).reshape(-1, 1, 1, 1)
