"""Figures from artifacts: qualitative depth maps, training curves, per-table bars, trajectories.

Deterministic: figures are built on a bare :class:`matplotlib.figure.Figure` (the Agg renderer, no
pyplot state, no GUI backend), PNG metadata carries no software/date stamp, inputs are read in a
fixed order. Each function returns PNG bytes (or None when there is nothing to draw) and appends to
``warnings`` what it could not find; the caller writes the bytes atomically
(:func:`umdepth.atomic.write_bytes`).

- **Qualitative** (like the paper's Figs. "Qualitative results on KITTI" and the ablation figure):
  one row per fixed test image: the input | the predicted disparity of each model (colour scale
  from the map's minimum to its 95th percentile, as monodepth2 shows disparities) | the absolute
  relative error of each model where GT exists (the evaluation protocol of the model's
  ``metrics.json``: mask, crop, per-image median scaling; sparse LiDAR GT dilated 3×3 for visibility).
- **Training curves**: one panel per training stage, every ``loss/*`` term against the step.
- **Bars**: one panel per bar column of a table, one bar per measured row (± std over seeds).
- **Trajectories** (like the paper's odometry figure): GT and each model's trajectory, 7-DoF aligned, x–z.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from matplotlib.figure import Figure

from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.mapping import QualitativeSpec
from umdepth.reporting.resolve import ResolvedTable

__all__ = [
    "figure_png",
    "qualitative_figure",
    "error_map",
    "read_training_log",
    "curves_figure",
    "bars_figure",
    "trajectory_figure",
    "TRAIN_LOG",
]

TRAIN_LOG = "train_log.jsonl"
_DPI = 100


def figure_png(fig: Figure) -> bytes:
    """PNG bytes of a figure, without the metadata that would make two builds differ."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    return buf.getvalue()


def _note(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.3", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


# ---- qualitative ------------------------------------------------------------------------------


def error_map(gt: np.ndarray, pred: np.ndarray, protocol: str = "eigen", pred_kind: str = "disparity") -> np.ndarray:
    """Per-pixel absolute relative error of one prediction under a depth protocol.

    Args:
        gt: (H, W) GT depth (0 = none).
        pred: (h, w) disparity (or depth per ``pred_kind``), resized to the GT as the protocol does.
        protocol: :func:`umdepth.evaluation.depth_eval_config` preset name.
        pred_kind: ``disparity`` or ``depth``.

    Returns:
        (H, W) float32: |d − d*| / d* at the protocol's valid pixels (median-scaled, clamped), NaN elsewhere.
    """
    from umdepth.evaluation.depth_protocol import crop_box, depth_eval_config, protocol_pixels, valid_mask

    cfg = depth_eval_config(protocol, pred_kind=pred_kind)
    g = np.asarray(gt, dtype=np.float32)
    h, w = g.shape
    r0, r1, c0, c1 = crop_box(h, w, cfg)
    box = np.zeros_like(g, dtype=bool)
    box[r0:r1, c0:c1] = True
    mask = (g > 0) & valid_mask(g, cfg) & box
    px = next(protocol_pixels([g], pred[None], cfg))
    out = np.full(g.shape, np.nan, dtype=np.float32)
    # protocol_pixels returns the valid pixels in flat-index order: the same order as flatnonzero(mask).
    out.reshape(-1)[np.flatnonzero(mask)] = np.abs(px.pred - px.gt) / px.gt
    return out


def _dilate_sparse(err: np.ndarray) -> np.ndarray:
    valid = np.isfinite(err)
    if valid.mean() >= 0.3:
        return err
    filled = np.where(valid, err, -1.0).astype(np.float32)
    grown = cv2.dilate(filled, np.ones((3, 3), np.uint8))
    return np.where(grown >= 0, grown, np.nan).astype(np.float32)


def _load_predictions(store: ArtifactStore, model: str, warnings: list[str], fig_name: str) -> dict[str, Any] | None:
    from umdepth.evaluation.cli import load_predictions
    from umdepth.evaluation.depth_protocol import EvaluationInputError

    path = store.path(model, "predictions.npz")
    if not path.is_file():
        warnings.append(f"figure {fig_name}: no predictions for '{model}' ({path} missing)")
        return None
    store.record(path)
    try:
        preds = load_predictions(path)
        with np.load(path, allow_pickle=False) as z:
            preds["image_paths"] = tuple(str(s) for s in z["image_paths"]) if "image_paths" in z.files else None
    except (EvaluationInputError, ValueError, OSError) as exc:
        warnings.append(f"figure {fig_name}: {exc}")
        return None
    status, metrics, _ = store.load(model, "metrics.json")
    preds["metrics"] = metrics if status == "ok" else {}
    return preds


def _load_gt(
    store: ArtifactStore, repo_root: Path, metrics: dict[str, Any], warnings: list[str], cache: dict[str, Any]
) -> Any:
    from umdepth.data.depth_gt import DepthGTError
    from umdepth.evaluation.cli import load_gt
    from umdepth.evaluation.depth_protocol import EvaluationInputError

    rel = metrics.get("gt_path")
    if not rel:
        return None
    if rel not in cache:
        path = Path(rel) if Path(rel).is_absolute() else repo_root / rel
        try:
            cache[rel] = load_gt(path)
            store.record(path)
        except (DepthGTError, EvaluationInputError, OSError) as exc:
            warnings.append(f"qualitative figures: GT {path}: {exc}")
            cache[rel] = None
    return cache[rel]


def _index_of(preds: dict[str, Any], name: str | None, fallback: int) -> int | None:
    names = preds.get("names")
    if name is not None and names is not None:
        return names.index(name) if name in names else None
    return fallback if fallback < preds["pred"].shape[0] else None


def qualitative_figure(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str], error_max: float = 0.3
) -> bytes | None:
    """Input | prediction per model | error per model, one row per image of ``spec.images``.

    Returns None (with a warning) when no model of the figure has predictions.
    """
    from umdepth.data.images import ImageError, read_rgb

    root = Path(repo_root)
    fig_name = f"qualitative_{spec.name}"
    labels = spec.labels or spec.models
    preds = [_load_predictions(store, m, warnings, fig_name) for m in spec.models]
    first = next((p for p in preds if p is not None), None)
    if first is None:
        warnings.append(f"figure {fig_name}: not drawn, none of {list(spec.models)} has predictions.npz")
        return None
    n_avail = first["pred"].shape[0]
    images = [i for i in spec.images if i < n_avail]
    if len(images) < len(spec.images):
        warnings.append(
            f"figure {fig_name}: images {[i for i in spec.images if i >= n_avail]} out of range ({n_avail} predictions)"
        )
    if not images:
        return None
    gt_cache: dict[str, Any] = {}
    gts = [None if p is None else _load_gt(store, root, p["metrics"], warnings, gt_cache) for p in preds]
    with_err = any(g is not None for g in gts)
    ncols = 1 + len(spec.models) * (2 if with_err else 1)
    h, w = first["pred"].shape[1:]
    aspect = h / w
    fig = Figure(figsize=(2.6 * ncols, 2.6 * aspect * len(images) + 0.6))
    axes = fig.subplots(len(images), ncols, squeeze=False)
    for r, i in enumerate(images):
        name = first["names"][i] if first.get("names") else None
        ax = axes[r][0]
        try:
            # The input image: from the first model whose predictions name their inputs.
            src = next((q for q in preds if q is not None and q.get("image_paths")), None)
            k_src = None if src is None else _index_of(src, name, i)
            if src is None or k_src is None:
                raise FileNotFoundError("no predictions.npz of this figure has image_paths for it")
            p = Path(src["image_paths"][k_src])
            ax.imshow(read_rgb(p if p.is_absolute() else root / p))
            ax.set_xticks([])
            ax.set_yticks([])
        except (FileNotFoundError, ImageError) as exc:
            warnings.append(f"figure {fig_name}: input of image {i}: {exc}")
            _note(ax, "input not available")
        ax.set_ylabel(name or f"#{i}", fontsize=6)
        if r == 0:
            ax.set_title("input", fontsize=8)
        for k, (label, p, gt) in enumerate(zip(labels, preds, gts)):
            ax_p = axes[r][1 + k]
            ax_e = axes[r][1 + len(spec.models) + k] if with_err else None
            if r == 0:
                ax_p.set_title(label, fontsize=8)
                if ax_e is not None:
                    ax_e.set_title(f"error: {label}", fontsize=8)
            j = None if p is None else _index_of(p, name, i)
            if j is None:
                _note(ax_p, "not run" if p is None else "image not predicted")
                if ax_e is not None:
                    _note(ax_e, "not run" if p is None else "-")
                continue
            disp = p["pred"][j] if p["kind"] == "disparity" else 1.0 / np.maximum(p["pred"][j], 1e-6)
            ax_p.imshow(disp, cmap="magma", vmin=float(np.min(disp)), vmax=float(np.percentile(disp, 95)))
            ax_p.set_xticks([])
            ax_p.set_yticks([])
            if ax_e is None:
                continue
            gi = None
            if gt is not None:
                gnames = getattr(gt, "names", None)
                gi = (
                    (gnames.index(name) if name in gnames else None)
                    if (gnames and name)
                    else (j if j < len(gt) else None)
                )
            if gi is None:
                _note(ax_e, "no GT")
                continue
            err = error_map(np.asarray(gt[gi]), p["pred"][j], str(p["metrics"].get("protocol", "eigen")), p["kind"])
            ax_e.set_facecolor("0.85")
            ax_e.imshow(_dilate_sparse(err), cmap="inferno", vmin=0.0, vmax=error_max, interpolation="nearest")
            ax_e.set_xticks([])
            ax_e.set_yticks([])
    fig.suptitle(f"{spec.name}: disparity (magma) and abs. rel. error (inferno, 0–{error_max:g})", fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


# ---- training curves --------------------------------------------------------------------------


def read_training_log(stage_dir: str | Path) -> tuple[dict[str, list[tuple[int, float]]], str]:
    """The loss curves of one training stage: ``({term: [(step, value), ...]}, where they came from)``.

    Reads ``train_log.jsonl`` (one JSON object per logged step); without it, the final ``train``
    terms of ``metrics.json`` (one point each). Lines that are not JSON objects with an int
    ``step`` are skipped. Returns ``({}, reason)`` when neither file is usable.
    """
    d = Path(stage_dir)
    log = d / TRAIN_LOG
    curves: dict[str, list[tuple[int, float]]] = {}
    if log.is_file():
        for line in log.read_text(encoding="utf-8").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(rec, dict) or not isinstance(rec.get("step"), int):
                continue
            for k, v in rec.items():
                if k.startswith("loss/") and isinstance(v, (int, float)) and math.isfinite(v):
                    curves.setdefault(k, []).append((rec["step"], float(v)))
        if curves:
            return {k: sorted(v) for k, v in sorted(curves.items())}, str(log)
    metrics = d / "metrics.json"
    if metrics.is_file():
        try:
            data = json.loads(metrics.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            return {}, f"{metrics}: not valid JSON ({exc})"
        step = data.get("step") if isinstance(data, dict) else None
        train = data.get("train") if isinstance(data, dict) else None
        if isinstance(step, int) and isinstance(train, dict):
            for k, v in sorted(train.items()):
                if isinstance(v, (int, float)) and math.isfinite(v):
                    curves[k] = [(step, float(v))]
            if curves:
                return curves, f"{metrics} (final step only: no {TRAIN_LOG})"
    return {}, f"{d}: neither {TRAIN_LOG} nor metrics.json with 'train' terms"


def curves_figure(stages: Sequence[str], artifacts_root: str | Path, warnings: list[str]) -> bytes | None:
    """One panel per training stage with every ``loss/*`` term against the step (None: no stage)."""
    if not stages:
        return None
    root = Path(artifacts_root)
    fig = Figure(figsize=(4.2 * len(stages), 3.2))
    axes = fig.subplots(1, len(stages), squeeze=False)[0]
    drawn = False
    for ax, stage in zip(axes, stages):
        curves, origin = read_training_log(root / stage)
        ax.set_title(stage, fontsize=9)
        if not curves:
            warnings.append(f"training curves: {stage}: not run ({origin})")
            _note(ax, "not run")
            continue
        if "final step only" in origin:
            warnings.append(f"training curves: {stage}: {origin}")
        for term, pts in curves.items():
            steps, vals = zip(*pts)
            ax.plot(
                steps,
                vals,
                marker="o" if len(pts) == 1 else None,
                markersize=4,
                linewidth=1.0,
                label=term.removeprefix("loss/"),
            )
        drawn = True
        ax.set_xlabel("step", fontsize=8)
        ax.set_ylabel("loss", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    fig.tight_layout()
    return figure_png(fig) if drawn else None


# ---- bars ------------------------------------------------------------------------------------


def bars_figure(table: ResolvedTable) -> bytes | None:
    """Bars of the table's ``bar_columns`` for its measured rows (error bars: std over seeds).

    Only measured rows: published numbers are on other data, and a bar chart would compare them silently.
    """
    rows = list(table.measured)
    if not any(c.stats is not None for r in rows for c in r.cells):
        return None
    cols = [(k, c) for k, c in enumerate(table.spec.columns) if c.id in table.spec.bar_columns]
    fig = Figure(figsize=(3.6 * len(cols), 3.4))
    axes = fig.subplots(1, len(cols), squeeze=False)[0]
    x = np.arange(len(rows))
    for ax, (k, col) in zip(axes, cols):
        means = [r.cells[k].stats.mean if r.cells[k].stats else np.nan for r in rows]  # type: ignore[union-attr]
        stds = [(r.cells[k].stats.std or 0.0) if r.cells[k].stats else 0.0 for r in rows]  # type: ignore[union-attr]
        ax.bar(x, np.nan_to_num(means), yerr=stds, capsize=3, color="#4c72b0")
        for xi, m in zip(x, means):
            if not np.isfinite(m):
                ax.text(xi, 0, "not run", rotation=90, ha="center", va="bottom", fontsize=6)
        ax.set_xticks(x)
        ax.set_xticklabels(
            [f"{r.label}\n{r.dataset} {(r.resolution or '').replace('x', '×')}" for r in rows],
            rotation=30,
            ha="right",
            fontsize=6,
        )
        ax.set_title(col.header, fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
    fig.suptitle(table.spec.title + " (measured rows)", fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


# ---- trajectories ----------------------------------------------------------------------------


def trajectory_figure(
    models: Sequence[str],
    labels: Sequence[str],
    store: ArtifactStore,
    warnings: list[str],
    sequences: Sequence[str] = ("09", "10"),
) -> bytes | None:
    """GT and each model's trajectory per sequence, 7-DoF aligned to the GT, seen from above (x–z)."""
    from umdepth.data.kitti_poses import PoseFileError, read_kitti_poses
    from umdepth.evaluation.odometry import align_trajectory, rebase_to_first

    fig = Figure(figsize=(4.0 * len(sequences), 4.0))
    axes = fig.subplots(1, len(sequences), squeeze=False)[0]
    drawn = False
    for ax, seq in zip(axes, sequences):
        ax.set_title(f"sequence {seq}", fontsize=9)
        gt_drawn = False
        for model, label in zip(models, labels):
            d = store.path(model, "trajectories")
            gt_p, pr_p = d / f"{seq}_gt.txt", d / f"{seq}_pred.txt"
            if not (gt_p.is_file() and pr_p.is_file()):
                warnings.append(f"trajectory figure: {model} sequence {seq}: not run ({pr_p} or {gt_p} missing)")
                continue
            try:
                gt, pred = read_kitti_poses(gt_p), read_kitti_poses(pr_p)
            except PoseFileError as exc:
                warnings.append(f"trajectory figure: {exc}")
                continue
            store.record(gt_p)
            store.record(pr_p)
            if gt.shape != pred.shape:
                warnings.append(f"trajectory figure: {pr_p} has {len(pred)} poses, {gt_p} {len(gt)}")
                continue
            gt_r = rebase_to_first(gt)
            aligned, _ = align_trajectory(gt_r, rebase_to_first(pred), "7dof")
            if not gt_drawn:
                ax.plot(gt_r[:, 0, 3], gt_r[:, 2, 3], color="black", linewidth=1.2, label="ground truth")
                gt_drawn = True
            ax.plot(aligned[:, 0, 3], aligned[:, 2, 3], linewidth=1.0, label=label)
            drawn = True
        if gt_drawn:
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend(fontsize=6)
            ax.set_xlabel("x (m)", fontsize=8)
            ax.set_ylabel("z (m)", fontsize=8)
            ax.tick_params(labelsize=7)
        else:
            _note(ax, "not run")
    fig.tight_layout()
    return figure_png(fig) if drawn else None
