"""The seven standard depth errors (Eigen et al. 2014, as monodepth2 computes them).

For ground truth g and prediction p over the valid pixels of one image:

.. math::

    \\text{abs\\_rel} = \\operatorname{mean}\\frac{|g - p|}{g}, \\quad
    \\text{sq\\_rel} = \\operatorname{mean}\\frac{(g - p)^2}{g}, \\quad
    \\text{rmse} = \\sqrt{\\operatorname{mean}(g - p)^2}, \\quad
    \\text{rmse\\_log} = \\sqrt{\\operatorname{mean}(\\log g - \\log p)^2},

    a_k = \\operatorname{mean}\\left[\\max(g/p, p/g) < 1.25^k\\right], \\quad k = 1, 2, 3.

Values are in metres (rmse) or unit-less; the paper reports them under "Abs Rel, Sq Rel, RMSE, RMSE log,
δ<1.25, δ<1.25², δ<1.25³" (Section IV-B). All arithmetic is float64. (The reference takes ``np.log`` of
its float32 prediction in float32; our float64 log moves rmse_log by ~3e-9 relative, six orders below
the printed digit, and keeps "prediction == GT gives exactly 0".)
"""

from __future__ import annotations

import numpy as np

__all__ = ["METRIC_NAMES", "compute_errors", "error_row", "errors_to_dict"]

METRIC_NAMES: tuple[str, ...] = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
_DELTA = 1.25


def _check_pair(gt: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt = np.asarray(gt)
    pred = np.asarray(pred)
    if gt.ndim != 1 or pred.ndim != 1:
        raise ValueError(
            f"compute_errors: gt and pred must be 1-D arrays of valid pixels, got shapes {gt.shape} and {pred.shape}"
        )
    if gt.shape != pred.shape:
        raise ValueError(f"compute_errors: gt has {gt.size} values but pred has {pred.size}")
    return gt.astype(np.float64, copy=False), pred.astype(np.float64, copy=False)


def errors_to_dict(values: np.ndarray) -> dict[str, float]:
    """Name a (7,) vector of errors in :data:`METRIC_NAMES` order."""
    return {k: float(v) for k, v in zip(METRIC_NAMES, np.asarray(values, dtype=np.float64).reshape(-1))}


def error_row(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """:func:`compute_errors` as a (7,) float64 vector in :data:`METRIC_NAMES` order (NaN if empty)."""
    g, p = _check_pair(gt, pred)
    if g.size == 0:
        return np.full(len(METRIC_NAMES), np.nan)
    thresh = np.maximum(g / p, p / g)
    diff = g - p
    sq = diff * diff
    log_diff = np.log(g) - np.log(p)
    return np.array(
        [
            np.mean(np.abs(diff) / g),
            np.mean(sq / g),
            np.sqrt(np.mean(sq)),
            np.sqrt(np.mean(log_diff * log_diff)),
            np.mean(thresh < _DELTA),
            np.mean(thresh < _DELTA**2),
            np.mean(thresh < _DELTA**3),
        ]
    )


def compute_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Depth errors of one image (or one region) over its valid pixels.

    Args:
        gt: (M,) ground-truth depths, all > 0.
        pred: (M,) predicted depths, all > 0 (already scaled and clamped by the protocol).

    Returns:
        ``{"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"}`` as floats; every value is NaN
        when M == 0 (an empty region is not an error).

    Raises:
        ValueError: the inputs are not 1-D or differ in length.
    """
    return errors_to_dict(error_row(gt, pred))
