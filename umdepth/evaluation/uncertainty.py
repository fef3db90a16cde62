"""Calibration of predicted uncertainty (σ², eq. (16)/(20)): sparsification curves, AUSE and AURG.

Convention of mono-uncertainty (Poggi et al., CVPR 2020, ``evaluate.py``), followed exactly:

- per image, over the protocol's valid pixels (after scaling and clamping);
- removal fractions ``q = 0, 1/n, ..., (n-1)/n`` (``n_intervals = 50``: 0, 0.02, ..., 0.98); at each, the
  pixels kept are those whose negated uncertainty is ``>=`` its ``100 q``-th percentile
  (``np.percentile``, linear), i.e. the most uncertain ``q`` are removed; the metric of the kept pixels
  (abs_rel = mean |g-p|/g, rmse = sqrt(mean (g-p)²)) is the curve value, and a final point 0 at q = 1;
- the oracle curve does the same with the true per-pixel error (|g-p|/g for abs_rel, (g-p)² for rmse);
- ``AUSE = trapz(curve) - trapz(oracle)`` and ``AURG = metric(all pixels) - trapz(curve)`` over
  x = q (the random curve is flat at the full-image metric);
- AUSE and AURG averaged over images. Curves are not normalised by their first value.

The uncertainty map is resized bilinearly to the GT size like the disparity. Higher value = less
confident (variance or std both work: only the order matters).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from umdepth.config.evaluation import UncertaintyEvalConfig
from umdepth.data.depth_gt import DepthGT
from umdepth.evaluation.depth_protocol import DepthEvalConfig, EvaluationInputError, protocol_pixels

__all__ = ["UNCERTAINTY_METRICS", "UncertaintyEvalConfig", "sparsification", "evaluate_uncertainty"]

UNCERTAINTY_METRICS: tuple[str, ...] = ("abs_rel", "rmse")

_trapz = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 only has trapz


def _pixel_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, np.ndarray]:
    d = gt - pred
    return {"abs_rel": np.abs(d) / gt, "rmse": d * d}


def _reduce(metric: str, sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    mean = sums / counts
    return np.sqrt(mean) if metric == "rmse" else mean


def _curve(order_key: np.ndarray, per_pixel: np.ndarray, metric: str, quants: np.ndarray) -> np.ndarray:
    """Metric over the pixels with ``order_key >= percentile(order_key, q)`` for each q, plus a final 0.

    Sorting once and taking suffix sums gives every threshold's subset mean in one pass
    (the same subsets as masking with ``>=``, ties included).
    """
    order = np.argsort(order_key, kind="stable")
    key_sorted = order_key[order]
    suffix = np.cumsum(per_pixel[order][::-1])[::-1]  # suffix[k] = sum of per_pixel over sorted k..end
    thresholds = np.percentile(order_key, quants)
    first = np.searchsorted(key_sorted, thresholds, side="left")
    counts = key_sorted.size - first
    vals = _reduce(metric, suffix[first], counts.astype(np.float64))
    return np.concatenate([vals, [0.0]])


def sparsification(gt: np.ndarray, pred: np.ndarray, uncert: np.ndarray, n_intervals: int = 50) -> dict[str, Any]:
    """Sparsification, oracle curves, AUSE and AURG of one image.

    Args:
        gt: (M,) GT depth at valid pixels. pred: (M,) predicted depth (scaled, clamped).
        uncert: (M,) uncertainty, higher = less confident.
        n_intervals: number of removal steps.

    Returns:
        ``fractions`` (n+1,), and per metric m in :data:`UNCERTAINTY_METRICS`: ``curve_m`` (n+1,),
        ``oracle_m`` (n+1,), ``random_m`` (the full-image metric), ``ause_m``, ``aurg_m``.

    Raises:
        EvaluationInputError: lengths differ or M == 0.
    """
    g = np.asarray(gt, dtype=np.float64)
    p = np.asarray(pred, dtype=np.float64)
    u = np.asarray(uncert, dtype=np.float64)
    if not (g.shape == p.shape == u.shape) or g.ndim != 1:
        raise EvaluationInputError(
            f"sparsification: gt, pred and uncert must be equal-length 1-D arrays, got {g.shape}, {p.shape}, {u.shape}"
        )
    if g.size == 0:
        raise EvaluationInputError("sparsification: no valid pixels")
    quants = 100.0 / n_intervals * np.arange(n_intervals)
    fractions = np.arange(n_intervals + 1) / n_intervals
    errs = _pixel_errors(g, p)
    out: dict[str, Any] = {"fractions": fractions}
    for m in UNCERTAINTY_METRICS:
        curve = _curve(-u, errs[m], m, quants)
        oracle = _curve(-errs[m], errs[m], m, quants)
        full = float(_reduce(m, np.sum(errs[m]), np.float64(g.size)))
        area = float(_trapz(curve, x=fractions))
        out[f"curve_{m}"] = curve
        out[f"oracle_{m}"] = oracle
        out[f"random_{m}"] = full
        out[f"ause_{m}"] = area - float(_trapz(oracle, x=fractions))
        out[f"aurg_{m}"] = full - area
    return out


def evaluate_uncertainty(
    gt: DepthGT | np.ndarray | Sequence[np.ndarray],
    pred: np.ndarray | Sequence[np.ndarray],
    uncert: np.ndarray | Sequence[np.ndarray],
    depth_config: DepthEvalConfig | None = None,
    config: UncertaintyEvalConfig | None = None,
) -> dict[str, Any]:
    """AUSE / AURG over a split, per image then averaged (mono-uncertainty's convention).

    Args:
        gt: N GT maps (sparse artifact, (N, H, W) or list).
        pred: (N, h, w) disparities (or depths per ``depth_config.pred_kind``).
        uncert: (N, h', w') uncertainty (e.g. σ²), resized bilinearly to the GT size.
        depth_config: the depth protocol (masking, crop, scaling) applied before the curves.
            mono-uncertainty itself never median-scales; we apply the protocol's rule (switch
            ``median_scaling`` off to reproduce theirs exactly).
        config: number of removal steps.

    Returns:
        ``ause_abs_rel, aurg_abs_rel, ause_rmse, aurg_rmse`` (means over images with valid pixels),
        ``n_images``, ``fractions`` (list) and the mean curves ``curve_<m>``, ``oracle_<m>`` (lists).
    """
    ucfg = config or UncertaintyEvalConfig()
    per: list[dict[str, Any]] = []
    for px in protocol_pixels(gt, pred, depth_config, aux=uncert):
        if px.gt.size == 0:
            continue
        per.append(sparsification(px.gt, px.pred, px.aux, ucfg.n_intervals))
    fractions = np.arange(ucfg.n_intervals + 1) / ucfg.n_intervals
    out: dict[str, Any] = {"n_images": len(per), "fractions": fractions.tolist()}
    for m in UNCERTAINTY_METRICS:
        for key in (f"ause_{m}", f"aurg_{m}"):
            out[key] = float(np.mean([d[key] for d in per])) if per else float("nan")
        for key in (f"curve_{m}", f"oracle_{m}"):
            out[key] = np.mean([d[key] for d in per], axis=0).tolist() if per else []
    return out
