"""Per-region depth errors on the synthetic sidecars (dense GT + dynamic / sky / texture-less masks).

The paper claims UM-Depth is better "at dynamic object boundaries and in textureless regions"
(abstract, Section III-E); the real datasets cannot measure that, the synthetic world can. Regions,
all intersected with the protocol's valid GT pixels:

- ``all``: every valid pixel (the ordinary protocol number, for reference);
- ``dynamic``: pixels of moving objects;
- ``boundary``: the band of pixels within ``boundary_px`` of a dynamic-mask edge, on both sides
  (Chebyshev distance: dilation minus erosion with a (2k+1)x(2k+1) square; the image border is
  not an edge);
- ``static``: valid pixels not on a moving object;
- ``textureless``: texture-less pixels that are not sky (sky has no depth);
- ``comoving`` (when its mask is given): moving-object pixels that move with the camera, where an infinite
  depth explains the photometric loss (:func:`umdepth.evaluation.mechanisms.comoving_mask`).

Scaling follows the main protocol: the per-image median-scaling ratio comes from *all* valid pixels of
the image, then each region's errors are computed on the scaled, clamped prediction. A region empty in
an image contributes nothing to the per-image mean; a region empty everywhere gives NaN and count 0.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from umdepth.config.evaluation import RegionEvalConfig
from umdepth.evaluation.depth_metrics import METRIC_NAMES, compute_errors, error_row
from umdepth.evaluation.depth_protocol import (
    DepthEvalConfig,
    EvaluationInputError,
    as_prediction_stack,
    crop_box,
    depth_eval_config,
    kept_height,
    prediction_to_depth,
    valid_mask,
)

__all__ = ["REGION_NAMES", "OPTIONAL_REGIONS", "RegionEvalConfig", "boundary_band", "region_depth_metrics"]

REGION_NAMES: tuple[str, ...] = ("all", "dynamic", "boundary", "static", "textureless")
#: Regions scored only when the caller gives their mask.
OPTIONAL_REGIONS: tuple[str, ...] = ("comoving",)


def boundary_band(dynamic: np.ndarray, k: int) -> np.ndarray:
    """Pixels within k px (Chebyshev) of an edge of a binary mask, inside and outside.

    Args:
        dynamic: (H, W) bool mask.
        k: band half-width; 0 gives an empty band.

    Returns:
        (H, W) bool: ``dilate(mask, k) & ~erode(mask, k)``.
    """
    m = np.asarray(dynamic, dtype=bool)
    if k <= 0 or not m.any():
        return np.zeros_like(m)
    kernel = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
    u8 = m.astype(np.uint8)
    # OpenCV's default border for erode is +inf (the outside counts as "inside the mask"), so an object
    # touching the image border gets no band there: the border is not an object edge.
    dil = cv2.dilate(u8, kernel).astype(bool)
    ero = cv2.erode(u8, kernel).astype(bool)
    return dil & ~ero


def _check_masks(name: str, mask: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(mask)
    if arr.shape != shape:
        raise EvaluationInputError(f"{name}: expected a mask of shape {shape} (as gt), got {arr.shape}")
    if arr.dtype != bool:
        if not np.isin(arr, (0, 1)).all():
            raise EvaluationInputError(f"{name}: expected a boolean mask (or 0/1 values)")
        arr = arr.astype(bool)
    return arr


def region_depth_metrics(
    gt: np.ndarray,
    pred: np.ndarray,
    dynamic: np.ndarray,
    sky: np.ndarray,
    textureless: np.ndarray,
    depth_config: DepthEvalConfig | None = None,
    config: RegionEvalConfig | None = None,
    comoving: np.ndarray | None = None,
) -> dict[str, dict[str, float | int]]:
    """Depth errors per region over a set of images with dense GT.

    Args:
        gt: (N, H, W) dense GT depth (values outside the protocol range are invalid).
        pred: (N, h, w) or (N, 1, h, w) predicted disparities (or depths, per ``depth_config.pred_kind``);
            resized to (H, W) as in the main protocol.
        dynamic: (N, H, W) bool, moving-object pixels.
        sky: (N, H, W) bool, sky pixels.
        textureless: (N, H, W) bool, texture-less pixels (may include sky; sky is removed).
        depth_config: protocol (default ``depth_eval_config("dense")``: no crop, 1e-3 < gt < 80,
            median scaling).
        config: boundary width and aggregation.
        comoving: optional (N, H, W) bool, moving pixels that move with the camera (region ``comoving``).

    Returns:
        ``{region: {"abs_rel", ..., "a3", "count", "n_images"}}`` for each of :data:`REGION_NAMES` (and
        ``comoving`` when its mask is given);
        ``count`` = region pixels over all images, ``n_images`` = images where the region is non-empty.

    Raises:
        EvaluationInputError: shapes disagree or a mask is not boolean.
    """
    dcfg = depth_config or depth_eval_config("dense")
    rcfg = config or RegionEvalConfig()
    g = np.asarray(gt)
    if g.ndim != 3:
        raise EvaluationInputError(f"gt: expected dense depth of shape (N, H, W), got {g.shape}")
    preds = as_prediction_stack(pred)
    if preds.shape[0] != g.shape[0]:
        raise EvaluationInputError(f"pred: {preds.shape[0]} predictions but {g.shape[0]} ground-truth maps")
    dyn = _check_masks("dynamic", dynamic, g.shape)
    sky_m = _check_masks("sky", sky, g.shape)
    tex = _check_masks("textureless", textureless, g.shape)
    com = None if comoving is None else _check_masks("comoving", comoving, g.shape)
    names = REGION_NAMES if com is None else (*REGION_NAMES, "comoving")
    n, h, w = g.shape
    hk = kept_height(h, dcfg)
    r0, r1, c0, c1 = crop_box(h, w, dcfg)
    crop = np.zeros((h, w), dtype=bool)
    crop[r0:r1, c0:c1] = True
    per_region_gt: dict[str, list[np.ndarray]] = {r: [] for r in names}
    per_region_pd: dict[str, list[np.ndarray]] = {r: [] for r in names}
    for i in range(n):
        valid = valid_mask(g[i], dcfg) & crop
        pd_full = np.zeros((h, w), dtype=np.float32)
        pd_full[:hk] = prediction_to_depth(preds[i], hk, w, dcfg)
        if dcfg.pred_depth_scale_factor != 1.0:
            pd_full *= dcfg.pred_depth_scale_factor
        if dcfg.median_scaling and valid.any():
            pd_full *= np.median(g[i][valid].astype(np.float64)) / np.median(pd_full[valid])
        np.clip(pd_full, dcfg.min_depth, dcfg.max_depth, out=pd_full)
        masks = {
            "all": valid,
            "dynamic": valid & dyn[i],
            "boundary": valid & boundary_band(dyn[i], rcfg.boundary_px),
            "static": valid & ~dyn[i],
            "textureless": valid & tex[i] & ~sky_m[i],
        }
        if com is not None:
            masks["comoving"] = valid & com[i]
        for name, m in masks.items():
            per_region_gt[name].append(g[i][m].astype(np.float64))
            per_region_pd[name].append(pd_full[m])
    out: dict[str, dict[str, float | int]] = {}
    for name in names:
        counts = np.array([a.size for a in per_region_gt[name]], dtype=np.int64)
        if rcfg.aggregate == "pooled":
            cat_g = np.concatenate(per_region_gt[name]) if n else np.zeros(0)
            cat_p = np.concatenate(per_region_pd[name]) if n else np.zeros(0)
            vals = compute_errors(cat_g, cat_p)
        else:
            ok = counts > 0
            rows = [error_row(a, b) for a, b, c in zip(per_region_gt[name], per_region_pd[name], counts) if c > 0]
            means = np.mean(rows, axis=0) if ok.any() else np.full(len(METRIC_NAMES), np.nan)
            vals = {k: float(v) for k, v in zip(METRIC_NAMES, means)}
        out[name] = {**vals, "count": int(counts.sum()), "n_images": int(np.sum(counts > 0))}
    return out
