"""The co-moving figure: depth on vehicles that keep their distance from the camera, per model and image.

A moving object whose true flow is (nearly) the flow of a point at infinity is explained by the photometric loss
with an infinite depth: the failure of self-supervised video depth on vehicles driving ahead at the ego's speed
(:func:`umdepth.evaluation.mechanisms.comoving_mask`). The evaluate stage stores, for the figure images of the
synthetic KITTI split, the dense truth depth (``truth_depth``) and that mask (``truth_comoving``) in
``predictions.npz``; this figure draws, per image (the stored ones with the most co-moving pixels):

input | true inverse depth | per model: its absolute relative error against the dense truth (median-scaled as the
dense protocol does), with the co-moving pixels outlined.

Each panel's label gives that image's Abs Rel on the co-moving pixels and the median ratio of predicted to true
depth there (above 1: the vehicle is put too far away). The caption quotes the split-wide ``regions.comoving`` and
``regions.dynamic`` Abs Rel of each model's ``metrics.json``. Nothing here is a new metric of the tables.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from matplotlib.figure import Figure

from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.figures import _note, error_map, figure_png
from umdepth.reporting.map_figures import FigureOut, _arrays, _candidates, _fmt, _input, _off, _short
from umdepth.reporting.mapping import QualitativeSpec

__all__ = ["COMOVING_KEYS", "comoving_images", "comoving_ratio", "comoving_figure"]

#: The arrays of ``predictions.npz`` the figure reads.
COMOVING_KEYS = ("truth_comoving", "truth_depth")


def comoving_images(comoving: np.ndarray, n: int) -> list[int]:
    """Indices of the ``n`` images with the most co-moving pixels (ties: the earlier image), images without any
    left out."""
    counts = np.asarray(comoving, dtype=bool).reshape(len(comoving), -1).sum(1)
    order = sorted((i for i in range(len(counts)) if counts[i] > 0), key=lambda i: (-int(counts[i]), i))
    return order[:n]


def comoving_ratio(depth: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """Median of predicted / true depth over the ``mask`` pixels where both are defined (NaN when none are)."""
    sel = np.asarray(mask, dtype=bool) & np.isfinite(depth) & (gt > 0)
    return float(np.median(depth[sel] / gt[sel])) if sel.any() else float("nan")


def _scaled_depth(gt: np.ndarray, pred: np.ndarray, kind: str) -> np.ndarray:
    """The prediction as depth on the GT grid, median-scaled over the dense protocol's valid pixels (NaN off them)."""
    err = error_map(gt, pred, "dense", kind)
    valid = np.isfinite(err)
    p = np.asarray(pred, dtype=np.float32)
    depth = 1.0 / np.maximum(p, 1e-6) if kind == "disparity" else p
    depth = cv2.resize(depth, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_LINEAR)
    if not valid.any():
        return np.full(gt.shape, np.nan, np.float32)
    scaled = depth * np.median(gt[valid]) / np.median(depth[valid])
    return np.where(valid, scaled, np.nan).astype(np.float32)


def _outline(ax: Any, mask: np.ndarray) -> None:
    if mask.any():
        ax.contour(mask.astype(np.float32), levels=[0.5], colors="cyan", linewidths=0.6)


def comoving_figure(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str], error_max: float = 1.0
) -> FigureOut | None:
    """Input | true inverse depth | each model's error on the dense truth, co-moving pixels outlined, per image.

    The images are the ``len(spec.images)`` stored ones with the most co-moving pixels in the first model's
    ``truth_comoving``. Returns None (with a warning) when no model stored the co-moving truth.
    """
    root = Path(repo_root)
    fig_name = f"comoving_{spec.name}"
    drawn, skipped = _candidates(spec, store, warnings, fig_name, "truth_comoving", "no co-moving truth stored")
    if not drawn:
        return None
    truth = _arrays(store, drawn[0][0], COMOVING_KEYS)
    if any(k not in truth for k in COMOVING_KEYS):
        warnings.append(f"figure {fig_name}: {store.path(drawn[0][0], 'predictions.npz')}: no truth_depth; not drawn")
        return None
    images = comoving_images(truth["truth_comoving"], len(spec.images))
    if not images:
        warnings.append(f"figure {fig_name}: no stored image has co-moving pixels; not drawn")
        return None
    preds0 = drawn[0][2]
    ncols, panel = 2 + len(drawn), 2.4
    h, w = truth["truth_depth"].shape[1:]
    fig = Figure(figsize=(panel * ncols + 0.8, panel * h / w * len(images) + 1.1))
    axes_all = fig.subplots(len(images), ncols, squeeze=False)
    titles = ("input", "truth: 1 / depth", *(f"{label}: abs. rel. error" for _, label, _ in drawn))
    for r, j in enumerate(images):
        axes = axes_all[r]
        if r == 0:
            for ax, t in zip(axes, titles):
                ax.set_title(t, fontsize=7)
        gt = np.asarray(truth["truth_depth"][j], dtype=np.float32)
        gt = np.where(np.isfinite(gt), gt, 0.0)
        mask = np.asarray(truth["truth_comoving"][j], dtype=bool)
        name = preds0["names"][j] if preds0.get("names") and j < len(preds0["names"]) else f"#{j}"
        _input(axes[0], preds0, j, root, warnings, f"figure {fig_name}: image {j}")
        if axes[0].images and axes[0].images[0].get_array().shape[:2] == mask.shape:
            _outline(axes[0], mask)
        inv = np.where(gt > 0, 1.0 / np.maximum(gt, 1e-6), np.nan)
        axes[1].imshow(inv, cmap="magma", vmin=0.0, vmax=float(np.nanpercentile(inv, 99)))
        _outline(axes[1], mask)
        _off(axes[1])
        axes[0].set_ylabel(f"{_short(name)}\nco-moving {mask.mean():.1%} of pixels", fontsize=5)
        for c, (model, label, preds) in enumerate(drawn, start=2):
            ax = axes[c]
            if j >= len(preds["pred"]):
                _note(ax, "not stored")
                continue
            err = error_map(gt, preds["pred"][j], "dense", preds["kind"])
            ax.imshow(err, cmap="inferno", vmin=0.0, vmax=error_max, interpolation="nearest")
            ax.set_facecolor("0.85")
            _outline(ax, mask)
            _off(ax)
            sel = mask & np.isfinite(err)
            ratio = comoving_ratio(_scaled_depth(gt, preds["pred"][j], preds["kind"]), gt, mask)
            ax.set_xlabel(
                f"co-moving Abs Rel {_fmt(float(err[sel].mean()) if sel.any() else float('nan'))}, "
                f"depth x{_fmt(ratio)}",
                fontsize=5,
            )
    fig.suptitle(
        f"{spec.name}: vehicles moving with the camera (cyan outline; true flow within 1 px of the flow at infinite "
        f"depth): abs. rel. error on the dense truth (inferno, 0–{error_max:g})",
        fontsize=7,
    )
    fig.tight_layout()
    parts = []
    for model, label, _ in drawn:
        status, metrics, _ = store.load(model, "metrics.json")
        regions = (metrics or {}).get("regions") if status == "ok" else None
        com = (regions or {}).get("comoving") or {}
        dyn = (regions or {}).get("dynamic") or {}
        parts.append(
            f"{label}: co-moving Abs Rel {_fmt(com.get('abs_rel'))} vs all moving objects {_fmt(dyn.get('abs_rel'))} "
            f"(`evaluate/{model}/metrics.json`)"
        )
    text = (
        f"Depth on vehicles that move with the camera, test images {images} (the stored ones with the most such "
        "pixels); per panel, the image's Abs Rel on them and the median ratio of predicted to true depth there "
        "(above 1: too far, the infinite-depth solution). Over the split: " + "; ".join(parts)
    )
    if skipped:
        text += "; not drawn: " + ", ".join(skipped)
    sources = ", ".join(f"`evaluate/{m}/predictions.npz`" for m, _, _ in drawn)
    return figure_png(fig), text + f" (maps from {sources})."
