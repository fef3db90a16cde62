"""Figures from artifacts: qualitative depth maps, training curves, per-table bars, trajectories.

Deterministic: figures are built on a bare :class:`matplotlib.figure.Figure` (the Agg renderer, no
pyplot state, no GUI backend), PNG metadata carries no software/date stamp, inputs are read in a
fixed order. Each function returns PNG bytes (the qualitative one with its caption; None when there
is nothing to draw) and appends to ``warnings`` what it could not find; the caller writes the bytes
atomically (:func:`umdepth.atomic.write_bytes`). The ``*_plot`` twins return the unrendered figure.

- **Qualitative** (like the paper's Figs. "Qualitative results on KITTI" and the ablation figure):
  one row per test image (:func:`figure_images`: spread over the stored predictions), titled with
  its index and split line, colour bars below: the input | the predicted disparity of each model
  (colour scale from the map's minimum to its 95th percentile, as monodepth2 shows disparities) | the absolute
  relative error of each model where GT exists (the evaluation protocol of the model's
  ``metrics.json``: mask, crop, per-image median scaling; sparse LiDAR GT dilated 3×3 for visibility).
- **Training curves**: one panel per training stage, every ``loss/*`` term against the step.
- **Bars**: one panel per bar column of a table, one bar per measured row (± std over seeds where a row
  has two or more; the seed count of each row in its label).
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

from umdepth.reporting.artifacts import TRAIN_LOG, ArtifactStore, log_records
from umdepth.reporting.mapping import QualitativeSpec
from umdepth.reporting.resolve import ResolvedTable

__all__ = [
    "figure_png",
    "qualitative_figure",
    "error_map",
    "read_training_log",
    "curves_figure",
    "bars_figure",
    "bars_plot",
    "seed_summary",
    "qualitative_plot",
    "figure_images",
    "trajectory_figure",
    "TRAIN_LOG",
]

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


def figure_images(configured: Sequence[int], n_stored: int) -> tuple[list[int], str]:
    """The test images a figure shows, and a note for its caption saying how they were chosen.

    The evaluation stores the first ``evaluation.figure_images`` test predictions, and consecutive
    test images are near-identical frames of one drive. When the configured indices are consecutive
    (``0, 1, 2``, the default) and more predictions are stored, the figure shows ``k`` images evenly
    spaced over the stored ones instead: index ``j * (N - 1) // (k - 1)`` for ``j = 0 .. k - 1`` (N
    stored); other indices are taken as given (those out of range dropped).
    """
    k = len(configured)
    consecutive = k >= 2 and list(configured) == list(range(configured[0], configured[0] + k))
    if consecutive and n_stored > k:
        chosen = [j * (n_stored - 1) // (k - 1) for j in range(k)]
        return chosen, (
            f"evenly spaced over the {n_stored} stored test predictions; the configured {list(configured)} are "
            "consecutive, near-identical frames"
        )
    return [i for i in configured if i < n_stored], ""


def _error_index(gt: Any, name: str | None, j: int) -> int | None:
    if gt is None:
        return None
    gnames = getattr(gt, "names", None)
    if gnames and name:
        return gnames.index(name) if name in gnames else None
    return j if j < len(gt) else None


def _colour_bars(fig: Any, specs: Sequence[tuple[str, float, float, str, Sequence[tuple[float, str]]]]) -> None:
    """Horizontal colour bars side by side in ``fig`` (a subfigure): (cmap, vmin, vmax, label, tick labels)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    axes = fig.subplots(1, len(specs), squeeze=False)[0]
    for ax, (cmap, lo, hi, label, ticks) in zip(axes, specs):
        cb = fig.colorbar(ScalarMappable(Normalize(lo, hi), cmap), cax=ax, orientation="horizontal")
        cb.set_label(label, fontsize=7)
        if ticks:
            cb.set_ticks([t for t, _ in ticks], labels=[t for _, t in ticks])
        cb.ax.tick_params(labelsize=6)


def qualitative_plot(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str], error_max: float = 0.3
) -> tuple[Figure, str] | None:
    """:func:`qualitative_figure` as a matplotlib figure (not yet rendered) and its caption."""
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
    images, how = figure_images(spec.images, n_avail)
    if not how and len(images) < len(spec.images):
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
    panel = 2.6
    row_h = panel * h / w + 0.45  # the panels, the row's title above them (and the column titles on the first)
    bar_h = 0.6
    fig = Figure(figsize=(panel * ncols, row_h * len(images) + bar_h + 0.4), layout="constrained")
    subs = fig.subfigures(len(images) + 1, 1, height_ratios=[row_h] * len(images) + [bar_h], squeeze=False)[:, 0]
    for r, i in enumerate(images):
        name = first["names"][i] if first.get("names") else None
        row = subs[r]
        # One horizontal title per row (long split lines would overlap as rotated axis labels).
        row.suptitle(f"test image #{i}" + (f": {name}" if name else ""), fontsize=7, x=0.0, ha="left")
        axes = row.subplots(1, ncols, squeeze=False)[0]
        ax = axes[0]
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
        if r == 0:
            ax.set_title("input", fontsize=8)
        for k, (label, p, gt) in enumerate(zip(labels, preds, gts)):
            ax_p = axes[1 + k]
            ax_e = axes[1 + len(spec.models) + k] if with_err else None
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
            gi = _error_index(gt, name, j)
            if gi is None:
                _note(ax_e, "no GT")
                continue
            err = error_map(np.asarray(gt[gi]), p["pred"][j], str(p["metrics"].get("protocol", "eigen")), p["kind"])
            ax_e.set_facecolor("0.85")
            ax_e.imshow(_dilate_sparse(err), cmap="inferno", vmin=0.0, vmax=error_max, interpolation="nearest")
            ax_e.set_xticks([])
            ax_e.set_yticks([])
    bars = [
        ("magma", 0.0, 1.0, "disparity (each map: its minimum to its 95th percentile)", ((0.0, "min"), (1.0, "p95")))
    ]
    if with_err:
        bars.append(("inferno", 0.0, error_max, "abs. rel. error |d - d*| / d* (grey: no GT)", ()))
    _colour_bars(subs[-1], bars)
    fig.suptitle(f"{spec.name}: disparity (magma) and abs. rel. error (inferno, 0–{error_max:g})", fontsize=9)
    label_text = ", ".join(labels)
    chosen = f"test images {images}" + (f" ({how})" if how else "")
    caption = (
        f"Qualitative depth ({spec.name}): input, predicted disparity of {label_text} and their abs. rel. error "
        f"against the GT (0–{error_max:g}, colour bars below) on {chosen} "
        f"(from {', '.join(f'`evaluate/{m}/predictions.npz`' for m in spec.models)} "
        "and the GT each `metrics.json` names)."
    )
    return fig, caption


def qualitative_figure(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str], error_max: float = 0.3
) -> tuple[bytes, str] | None:
    """Input | prediction per model | error per model, one row per test image, colour bars below.

    The images are :func:`figure_images` of ``spec.images`` (evenly spaced over the stored
    predictions when the configured ones are consecutive); each row is titled with its index and
    split line. Returns ``(PNG bytes, caption)``, or None (with a warning) when no model of the
    figure has predictions.
    """
    out = qualitative_plot(spec, store, repo_root, warnings, error_max)
    return None if out is None else (figure_png(out[0]), out[1])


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
        for rec in log_records(log):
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


def _row_seeds(row: Any) -> int:
    """Seeds behind a measured row's numbers (the most any of its cells aggregates)."""
    return max((c.stats.n for c in row.cells if c.stats is not None), default=0)


def seed_summary(table: ResolvedTable) -> str:
    """What the whiskers of :func:`bars_figure` show, with the number of seeds (for its legend and caption)."""
    counts = sorted({_row_seeds(r) for r in table.measured} - {0})
    if not counts:
        return "no measured values"
    if counts[-1] < 2:
        return "one seed per row: no whiskers, no spread measured"
    if counts[0] == counts[-1]:
        return f"whiskers: ± std over {counts[0]} seeds"
    return "whiskers: ± std over the seeds of rows with two or more, none on rows with one seed"


def bars_plot(table: ResolvedTable) -> Figure | None:
    """:func:`bars_figure` as a matplotlib figure (not yet rendered)."""
    rows = list(table.measured)
    if not any(c.stats is not None for r in rows for c in r.cells):
        return None
    cols = [(k, c) for k, c in enumerate(table.spec.columns) if c.id in table.spec.bar_columns]
    # wide enough for one slanted two-line label per row
    fig = Figure(figsize=(max(3.6, 0.75 * len(rows) + 1.0) * len(cols), 4.0))
    axes = fig.subplots(1, len(cols), squeeze=False)[0]
    x = np.arange(len(rows))
    for ax, (k, col) in zip(axes, cols):
        stats = [r.cells[k].stats for r in rows]
        means = [s.mean if s is not None else np.nan for s in stats]
        ax.bar(x, np.nan_to_num(means), color="#4c72b0")
        # Whiskers only where a spread was measured: one seed has no std, and a zero-length whisker would claim one.
        spread = [(xi, s.mean, s.std) for xi, s in zip(x, stats) if s is not None and s.n >= 2 and s.std is not None]
        if spread:
            xs, ms, sd = zip(*spread)
            ax.errorbar(xs, ms, yerr=sd, fmt="none", ecolor="black", capsize=3, linewidth=1.0, label="± std over seeds")
            ax.legend(fontsize=6, loc="upper right")
        for xi, m in zip(x, means):
            if not np.isfinite(m):
                ax.text(xi, 0, "not run", rotation=90, ha="center", va="bottom", fontsize=6)
        ax.set_xticks(x)
        ax.set_xticklabels(
            [f"{r.label}\n{r.dataset} {(r.resolution or '').replace('x', '×')}, n={_row_seeds(r)}" for r in rows],
            rotation=40,
            ha="right",
            fontsize=6,
        )
        ax.set_title(col.header, fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
    fig.suptitle(f"{table.spec.title} (measured rows; {seed_summary(table)})", fontsize=8)
    fig.tight_layout()
    return fig


def bars_figure(table: ResolvedTable) -> bytes | None:
    """Bars of the table's ``bar_columns`` for its measured rows, each labelled with its seed count ``n``.

    Whiskers (± sample std over seeds) only on rows with two or more seeds; the title says which
    (:func:`seed_summary`). Only measured rows: published numbers are on other data, and a bar chart
    would compare them silently.
    """
    fig = bars_plot(table)
    return None if fig is None else figure_png(fig)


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
