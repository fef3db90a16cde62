r"""Photometric reconstruction loss: ``pe`` (eq. (4)), the per-pixel minimum over sources (eq. (5)) and
monodepth2's automasking of static pixels.

.. math::

    pe(I_a, I_b) = \frac{\alpha}{2} (1 - \mathrm{SSIM}(I_a, I_b)) + (1 - \alpha) \lVert I_a - I_b \rVert_1,
    \qquad L_{ph} = \min_s pe(I_{s \to t}, I_t)

SSIM is monodepth2's operator: 3x3 box (mean) window, reflection padding of 1, ``C1 = 0.01^2``,
``C2 = 0.03^2``, ``(1 - SSIM) / 2`` clamped to ``[0, 1]``; both terms are averaged over colour channels.
kornia's ``kornia.metrics.ssim`` uses an 11x11 Gaussian window (sigma 1.5): a different operator (the
per-pixel ``(1 - SSIM) / 2`` maps differ by 28-38% of their mean on blurred-noise textures shifted by
1-2 px, ``tests/test_losses_photometric.py``; paper-notes quote ~18% on another check) and 2.5x slower
with gradients at 12x3x192x640 on CPU (``benchmarks/bench_losses.py``); it is available as
``ssim_window="gaussian11"`` for comparison only. The target's local statistics can be filtered once and
shared by every source and scale (:func:`ssim_stats`; 1.5x faster ``pe`` fwd+bwd in the same benchmark).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from umdepth.config.objective import SSIMWindow

__all__ = [
    "SSIMWindow",
    "SSIMStats",
    "ssim_stats",
    "ssim",
    "photometric_error",
    "identity_errors",
    "min_over_sources",
    "automask",
    "masked_mean",
    "PhotometricResult",
    "photometric_loss",
]

_WINDOWS = ("box3", "gaussian11")


def _check_pair(fn: str, a: Tensor, b: Tensor) -> None:
    if not isinstance(a, Tensor) or not isinstance(b, Tensor):
        raise TypeError(f"{fn}: expected two torch.Tensors, got {type(a).__name__}, {type(b).__name__}")
    if a.ndim != 4 or a.shape != b.shape:
        raise ValueError(
            f"{fn}: expected two (B, C, H, W) tensors of one shape, got {tuple(a.shape)} and {tuple(b.shape)}"
        )


class SSIMStats(NamedTuple):
    """Local 3x3 statistics of one image, reusable across every SSIM against it (e.g. the target ``I_t``
    against each source and scale): ``mean`` = ``E[y]``, ``mean_sq`` = ``E[y^2]``, both ``(B, C, H, W)``."""

    mean: Tensor
    mean_sq: Tensor


def _box3(t: Tensor) -> Tensor:
    # 3x3 mean with reflection padding as one depthwise conv: the avg_pool2d operator, 2.2x faster fwd+bwd on
    # CPU (benchmarks/bench_losses.py, 8x15x96x320). On CPU the conv runs channels_last (the copy included:
    # bit-identical values, SSIM fwd+bwd 1.18x at 4x3x64x192, 1.3x at 1x3x192x640; docs/decisions.md).
    c = t.shape[1]
    kernel = torch.full((c, 1, 3, 3), 1.0 / 9.0, dtype=t.dtype, device=t.device)
    padded = F.pad(t, (1, 1, 1, 1), mode="reflect")
    if t.device.type != "cpu":
        return F.conv2d(padded, kernel, groups=c)
    return F.conv2d(padded.contiguous(memory_format=torch.channels_last), kernel, groups=c).contiguous()


def _stats_dtype(*ts: Tensor) -> torch.dtype:
    # SSIM statistics in at least float32: sigma = E[x^2] - E[x]^2 cancels catastrophically in bf16
    dtype = torch.float32
    for t in ts:
        dtype = torch.promote_types(dtype, t.dtype)
    return dtype


def ssim_stats(y: Tensor) -> SSIMStats:
    """Box-window statistics of ``y`` for :func:`ssim` (computed once, shared by many comparisons).

    Args:
        y: ``(B, C, H, W)`` image (typically the target, which needs no gradient).

    Returns:
        :class:`SSIMStats` in at least float32.
    """
    if not isinstance(y, Tensor) or y.ndim != 4:
        shape = tuple(y.shape) if isinstance(y, Tensor) else type(y).__name__
        raise ValueError(f"ssim_stats: y: expected shape (B, C, H, W), got {shape}")
    dtype = _stats_dtype(y)
    with torch.autocast(device_type=y.device.type, enabled=False):
        y = y.to(dtype)
        c = y.shape[1]
        mean, mean_sq = _box3(torch.cat((y, y * y), dim=1)).split(c, dim=1)
    return SSIMStats(mean, mean_sq)


def ssim(
    x: Tensor,
    y: Tensor,
    *,
    window: SSIMWindow = "box3",
    c1: float = 0.01**2,
    c2: float = 0.03**2,
    y_stats: SSIMStats | None = None,
) -> Tensor:
    """Per-pixel, per-channel SSIM map (the SSIM of eq. (4)).

    Args:
        x: ``(B, C, H, W)`` image in ``[0, 1]``.
        y: ``(B, C, H, W)`` image in ``[0, 1]``.
        window: ``"box3"`` (monodepth2: 3x3 mean, reflection pad 1) or ``"gaussian11"`` (kornia's operator).
        c1: stabiliser of the luminance term (``(0.01 L)^2``, ``L = 1``).
        c2: stabiliser of the contrast/structure term (``(0.03 L)^2``).
        y_stats: precomputed :func:`ssim_stats` of ``y`` (box window only): the filter then runs on 3
            instead of 5 statistics per call.

    Returns:
        ``(B, C, H, W)`` SSIM in ``[-1, 1]`` (1 where ``x == y``), in at least float32.
    """
    _check_pair("ssim", x, y)
    if window == "gaussian11":
        from kornia.metrics import ssim as kornia_ssim

        # kornia adds its own c1/c2 from max_val; eps=0 keeps the formula the same as ours
        return kornia_ssim(x, y, 11, max_val=1.0, eps=0.0)
    if window != "box3":
        raise ValueError(f"ssim: window: expected one of {_WINDOWS}, got {window!r}")

    c = x.shape[1]
    dtype = _stats_dtype(x, y)
    with torch.autocast(device_type=x.device.type, enabled=False):
        x, y = x.to(dtype), y.to(dtype)
        if y_stats is None:
            mu_x, mu_y, e_xx, e_yy, e_xy = _box3(torch.cat((x, y, x * x, y * y, x * y), dim=1)).split(c, dim=1)
        else:
            if y_stats.mean.shape != y.shape:
                raise ValueError(
                    f"ssim: y_stats: expected statistics of shape {tuple(y.shape)}, got {tuple(y_stats.mean.shape)}"
                )
            mu_x, e_xx, e_xy = _box3(torch.cat((x, x * x, x * y), dim=1)).split(c, dim=1)
            mu_y, e_yy = y_stats.mean.to(dtype), y_stats.mean_sq.to(dtype)
        mu_xx, mu_yy, mu_xy = mu_x * mu_x, mu_y * mu_y, mu_x * mu_y
        num = (2 * mu_xy + c1) * (2 * (e_xy - mu_xy) + c2)
        den = (mu_xx + mu_yy + c1) * ((e_xx - mu_xx) + (e_yy - mu_yy) + c2)
        return num / den


def photometric_error(
    pred: Tensor,
    target: Tensor,
    *,
    alpha: float = 0.85,
    ssim_window: SSIMWindow = "box3",
    target_stats: SSIMStats | None = None,
) -> Tensor:
    """``pe`` of eq. (4): ``alpha/2 (1 - SSIM) + (1 - alpha) |pred - target|``, averaged over channels.

    Args:
        pred: ``(B, C, H, W)`` synthesised image ``I_{s->t}``.
        target: ``(B, C, H, W)`` target image ``I_t``.
        alpha: SSIM weight (paper: 0.85).
        ssim_window: see :func:`ssim`.
        target_stats: precomputed :func:`ssim_stats` of ``target`` (box window), shared across calls.

    Returns:
        ``(B, 1, H, W)`` per-pixel error, ``0`` where ``pred == target``.
    """
    _check_pair("photometric_error", pred, target)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"photometric_error: alpha must be in [0, 1], got {alpha}")
    l1 = (pred - target).abs().mean(1, keepdim=True)
    if alpha == 0.0:
        return l1
    # (1 - SSIM) / 2 clamped as monodepth2 does: SSIM is in [-1, 1] only up to round-off
    sim = ssim(pred, target, window=ssim_window, y_stats=target_stats if ssim_window == "box3" else None)
    dssim = ((1.0 - sim) * 0.5).clamp(0.0, 1.0).mean(1, keepdim=True)
    return alpha * dssim + (1.0 - alpha) * l1


def _stack_errors(fn: str, errors: Sequence[Tensor] | Tensor) -> Tensor:
    if isinstance(errors, Tensor):
        if errors.ndim != 4:
            raise ValueError(
                f"{fn}: expected a (B, S, H, W) tensor or a list of (B, 1, H, W), got {tuple(errors.shape)}"
            )
        return errors
    if len(errors) == 0:
        raise ValueError(f"{fn}: expected at least one source's error map, got none")
    return torch.cat(list(errors), dim=1)


def identity_errors(
    sources: Sequence[Tensor],
    target: Tensor,
    *,
    alpha: float = 0.85,
    ssim_window: SSIMWindow = "box3",
    target_stats: SSIMStats | None = None,
) -> list[Tensor]:
    """``pe(I_s, I_t)`` of each unwarped source (the identity errors of the automask), without a graph.

    They depend on no network output, so no gradient flows through them and a multi-scale objective
    can compute them once for all its scales. Arguments as :func:`photometric_error`.
    """
    with torch.no_grad():
        return [
            photometric_error(s, target, alpha=alpha, ssim_window=ssim_window, target_stats=target_stats)
            for s in sources
        ]


def min_over_sources(errors: Sequence[Tensor] | Tensor) -> Tensor:
    """Per-pixel minimum over source views, ``L_ph`` of eq. (5) before reduction.

    Args:
        errors: ``(B, S, H, W)`` or a list of ``S`` maps ``(B, 1, H, W)``.

    Returns:
        ``(B, 1, H, W)``.
    """
    return _stack_errors("min_over_sources", errors).min(dim=1, keepdim=True).values


def automask(
    reprojection: Sequence[Tensor] | Tensor,
    identity: Sequence[Tensor] | Tensor,
    *,
    noise_std: float = 1e-5,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """monodepth2's auto-masking of pixels that do not move between frames.

    A pixel is kept where the best warped source explains the target better than the best *unwarped*
    source (``min_s pe(I_{s->t}, I_t) < min_s pe(I_s, I_t)``); static-camera frames and objects moving with
    the camera are dropped. Gaussian noise of ``noise_std`` is added to the identity error to break ties, as
    monodepth2 does; ``noise_std=0`` makes it deterministic (ties then count as *masked*), a ``generator``
    makes the noise reproducible.

    Args:
        reprojection: ``(B, S, H, W)`` or list of ``(B, 1, H, W)``: ``pe(I_{s->t}, I_t)``.
        identity: same shape: ``pe(I_s, I_t)``.
        noise_std: standard deviation of the tie-break noise.
        generator: random generator for the noise (on the errors' device).

    Returns:
        ``(residual, mask)``: ``residual`` ``(B, 1, H, W)`` is the per-pixel minimum over warped *and*
        identity errors (what the loss sees at each pixel); ``mask`` ``(B, 1, H, W)`` bool is True where a
        warped source won.
    """
    rep = min_over_sources(reprojection)
    ident = min_over_sources(identity)
    if ident.shape != rep.shape:
        raise ValueError(f"automask: identity errors {tuple(ident.shape)} do not match reprojection {tuple(rep.shape)}")
    if noise_std > 0:
        noise = torch.randn(ident.shape, generator=generator, device=ident.device, dtype=ident.dtype)
        ident = ident + noise_std * noise
    mask = rep < ident
    return torch.where(mask, rep, ident.detach()), mask


def masked_mean(values: Tensor, weight: Tensor | None = None, eps: float = 1e-7) -> Tensor:
    """``sum(w * v) / (sum(w) + eps)`` (ManyDepth's normalisation by the mask sum); plain mean without ``w``.

    Args:
        values: ``(B, 1, H, W)``.
        weight: broadcastable to ``values``; bool or float in ``[0, 1]``.
        eps: keeps an all-zero mask at exactly 0 instead of NaN.

    Returns:
        Scalar.
    """
    if weight is None:
        return values.mean()
    w = weight.to(values.dtype).expand_as(values)
    return (values * w).sum() / (w.sum() + eps)


class PhotometricResult(NamedTuple):
    """``loss``: scalar; ``residual``: (B, 1, H, W) per-pixel error the loss sees (min over sources, after
    automasking); ``weight``: (B, 1, H, W) float pixel weights used in the mean."""

    loss: Tensor
    residual: Tensor
    weight: Tensor


def photometric_loss(
    warped: Sequence[Tensor],
    target: Tensor,
    *,
    identity_sources: Sequence[Tensor] | None = None,
    weight: Tensor | None = None,
    alpha: float = 0.85,
    ssim_window: SSIMWindow = "box3",
    noise_std: float = 1e-5,
    generator: torch.Generator | None = None,
    target_stats: SSIMStats | None = None,
    identity: Sequence[Tensor] | None = None,
) -> PhotometricResult:
    """``L_ph`` (eqs. (4)-(5)) reduced to a scalar, with optional automasking and pixel weights.

    Args:
        warped: list of ``S`` synthesised images ``I_{s->t}``, each ``(B, 3, H, W)``.
        target: ``(B, 3, H, W)`` target ``I_t``.
        identity_sources: the unwarped source images ``I_s``; when given, automasking is applied (single-frame
            network only, as in ManyDepth).
        weight: ``(B, 1, H, W)`` extra pixel weights, e.g. ``1 - M`` of eq. (9) for the multi-frame student.
        alpha: SSIM weight of eq. (4).
        ssim_window: see :func:`ssim`.
        noise_std: automasking tie-break noise.
        generator: random generator for the noise.
        target_stats: :func:`ssim_stats` of ``target``; computed here (once for all sources) when omitted.
        identity: :func:`identity_errors` of ``identity_sources``, if already computed (a multi-scale
            objective computes them once for all scales); else computed here.

    Returns:
        :class:`PhotometricResult`; ``loss = sum(w * residual) / (sum(w) + 1e-7)`` with ``w`` the product of
        the automask and ``weight``.
    """
    if len(warped) == 0:
        raise ValueError("photometric_loss: warped: expected at least one synthesised image, got none")
    if target_stats is None and ssim_window == "box3" and alpha > 0:
        with torch.no_grad():
            target_stats = ssim_stats(target.detach())
    kw = {"alpha": alpha, "ssim_window": ssim_window, "target_stats": target_stats}
    reprojection = [photometric_error(w, target, **kw) for w in warped]  # type: ignore[arg-type]
    if identity_sources is not None:
        if identity is None:
            identity = identity_errors(identity_sources, target, **kw)  # type: ignore[arg-type]
        elif len(identity) != len(identity_sources):
            raise ValueError(
                f"photometric_loss: identity: expected one error per identity source ({len(identity_sources)}), "
                f"got {len(identity)}"
            )
        residual, keep = automask(reprojection, identity, noise_std=noise_std, generator=generator)
        w = keep.to(residual.dtype)
    else:
        residual = min_over_sources(reprojection)
        w = torch.ones_like(residual)
    if weight is not None:
        w = w * weight.to(residual.dtype)
    return PhotometricResult(masked_mean(residual, w), residual, w)
