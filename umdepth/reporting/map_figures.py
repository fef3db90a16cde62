"""Per-pixel map figures: the student's uncertainty (eqs. (16), (20)) and its motion mask (eqs. (10)-(12)).

Both read ``evaluate/<model>/predictions.npz`` (schema: :mod:`umdepth.reporting.mapping`) and return
``(PNG bytes, caption)`` or None; the caption carries the numbers the figure shows, computed from the
artifacts (never typed), and names the artifacts it came from. Deterministic like
:mod:`umdepth.reporting.figures` (bare ``Figure``, no PNG software stamp, fixed order).

- **Uncertainty maps**: one row per (model, image): input | disparity (magma, as the qualitative
  figures) | predicted sigma^2 on a log10 scale, one colour scale and colour bar for every row
  (:func:`sigma_scale`) | the refinement mask M_u of eq. (20) (white = refined;
  "no refinement" where the decoder does not refine) | absolute relative error against the model's
  GT (its ``metrics.json`` protocol). A last row holds the split's sparsification curves (error after
  removing the most uncertain fraction, solid; the oracle order by the true error, dashed) when the
  predictions carry them. Models without ``uncert`` (no uncertainty head) are listed in the caption,
  not drawn.
- **Motion masks**: one row per (model, image): input | ||F - F_hat|| in pixels (with tau of eq. (12))
  | M_flow (white = moving) | the synthetic truth's moving objects | agreement (green: both, red: M_flow
  only, blue: truth only, grey: outside the mask's valid pixels). The caption quotes the pooled IoU /
  precision / recall of the model's ``metrics.json["motion_mask"]`` (the evaluate stage computed them over
  the whole test split; the drawn arrays are its first images) and each image's IoU is in its row label.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from umdepth.reporting.artifacts import ArtifactStore
from umdepth.reporting.figures import (
    _dilate_sparse,
    _load_gt,
    _load_predictions,
    _note,
    error_map,
    figure_images,
    figure_png,
)
from umdepth.reporting.mapping import QualitativeSpec

__all__ = ["uncertainty_figure", "uncertainty_plot", "sigma_scale", "motion_figure", "image_iou", "FigureOut"]

#: (PNG bytes, one-line caption)
FigureOut = tuple[bytes, str]

_MOTION_KEYS = ("motion_mask", "motion_valid", "flow_residual", "motion_tau")
_SPARSE_METRICS = ("abs_rel", "rmse")


def image_iou(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> float:
    """TP / (TP + FP + FN) of one image's masks over its valid pixels (NaN when both are empty)."""
    p, t, v = (np.asarray(a, dtype=bool) for a in (pred, truth, valid))
    union = int(((p | t) & v).sum())
    return float(((p & t) & v).sum()) / union if union else float("nan")


def _arrays(store: ArtifactStore, model: str, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """The extra arrays of ``evaluate/<model>/predictions.npz`` (those of ``keys`` it holds)."""
    path = store.path(model, "predictions.npz")
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in keys if k in z.files}


def _array_names(store: ArtifactStore, model: str) -> list[str]:
    """The array names in ``evaluate/<model>/predictions.npz`` (read from the archive's index, no array loaded)."""
    with np.load(store.path(model, "predictions.npz"), allow_pickle=False) as z:
        return list(z.files)


def _short(name: str, n: int = 30) -> str:
    """A row label that fits beside a panel: the tail of a long split line."""
    return name if len(name) <= n else "…" + name[-(n - 1) :]


def _off(ax: Any) -> None:
    ax.set_xticks([])
    ax.set_yticks([])


def _input(ax: Any, preds: dict[str, Any], j: int, root: Path, warnings: list[str], where: str) -> None:
    from umdepth.data.images import ImageError, read_rgb

    paths = preds.get("image_paths")
    if not paths or j >= len(paths):
        _note(ax, "input not available")
        warnings.append(f"{where}: no image_paths in the predictions")
        return
    p = Path(paths[j])
    try:
        ax.imshow(read_rgb(p if p.is_absolute() else root / p))
        _off(ax)
    except (FileNotFoundError, ImageError) as exc:
        warnings.append(f"{where}: input: {exc}")
        _note(ax, "input not available")


def _disparity(ax: Any, preds: dict[str, Any], j: int) -> None:
    disp = preds["pred"][j] if preds["kind"] == "disparity" else 1.0 / np.maximum(preds["pred"][j], 1e-6)
    ax.imshow(disp, cmap="magma", vmin=float(np.min(disp)), vmax=float(np.percentile(disp, 95)))
    _off(ax)


def _candidates(
    spec: QualitativeSpec,
    store: ArtifactStore,
    warnings: list[str],
    fig_name: str,
    required: str,
    why: str,
    what: str | None = None,
) -> tuple[list[tuple[str, str, dict[str, Any]]], list[str]]:
    """(model, label, predictions) of the models whose predictions hold ``required``; labels of the others.

    With none, the figure is not drawn: a warning says so, naming the array (``what``, default ``'<required>'``).
    """
    labels = spec.labels or spec.models
    drawn, skipped = [], []
    for model, label in zip(spec.models, labels):
        preds = _load_predictions(store, model, warnings, fig_name)
        if preds is None:
            continue
        if required not in _array_names(store, model):
            skipped.append(f"{label} ({why})")
            continue
        drawn.append((model, label, preds))
    if not drawn:
        warnings.append(
            f"figure {fig_name}: not drawn, none of {list(spec.models)} has {what or repr(required)} in predictions.npz"
        )
    return drawn, skipped


def _images(spec: QualitativeSpec, n: int, warnings: list[str], fig_name: str, model: str) -> tuple[list[int], str]:
    """The images of ``model``'s rows (:func:`umdepth.reporting.figures.figure_images`) and how they were chosen."""
    images, how = figure_images(spec.images, n)
    if not how and len(images) < len(spec.images):
        warnings.append(
            f"figure {fig_name}: {model}: images {[i for i in spec.images if i >= n]} out of range ({n} predictions)"
        )
    return images, how


def _log_variance(uncert: np.ndarray) -> np.ndarray:
    return np.log10(np.maximum(np.asarray(uncert, dtype=np.float64), 1e-12))


def sigma_scale(maps: Sequence[np.ndarray]) -> tuple[float, float]:
    """The one log10 sigma^2 colour range of an uncertainty figure: the 1st-99th percentile of all its maps pooled.

    One range for every row, so a colour means the same sigma^2 in each (rows scaled on their own
    would show any model's map as equally confident).
    """
    pooled = np.concatenate([_log_variance(m).ravel() for m in maps])
    lo, hi = (float(v) for v in np.percentile(pooled, (1, 99)))
    return lo, max(hi, lo + 1e-6)


def uncertainty_plot(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str], error_max: float = 0.3
) -> tuple[Figure, str] | None:
    """:func:`uncertainty_figure` as a matplotlib figure (not yet rendered) and its caption."""
    root = Path(repo_root)
    fig_name = f"uncertainty_{spec.name}"
    drawn, skipped = _candidates(
        spec, store, warnings, fig_name, "uncert", "no uncertainty head", what="sigma^2 ('uncert')"
    )
    if not drawn:
        return None
    rows: list[tuple[str, str, dict[str, Any], dict[str, np.ndarray], int]] = []
    extra: dict[str, dict[str, np.ndarray]] = {}
    chosen: dict[str, list[int]] = {}
    how = ""
    for model, label, preds in drawn:
        keys = (
            "uncert",
            "refine_mask",
            "sparse_fractions",
            *(f"sparse_{k}_{m}" for k in ("curve", "oracle") for m in _SPARSE_METRICS),
        )
        extra[model] = _arrays(store, model, keys)
        images, how_m = _images(spec, preds["pred"].shape[0], warnings, fig_name, model)
        chosen[label], how = images, how or how_m
        rows += [(model, label, preds, extra[model], j) for j in images]
    if not rows:
        return None
    curves = [(label, extra[m]) for m, label, _ in drawn if "sparse_fractions" in extra[m]]
    lo, hi = sigma_scale([arr["uncert"][j] for _, _, _, arr, j in rows])
    h, w = rows[0][2]["pred"].shape[1:]
    ncols = 5
    panel = 2.4
    bar_h = 0.32
    heights = [panel * h / w] * len(rows) + [bar_h] + ([panel * 1.1] if curves else [])
    fig = Figure(figsize=(panel * ncols + 0.8, sum(heights) + 1.2))
    gs = fig.add_gridspec(len(heights), ncols, height_ratios=heights)
    gt_cache: dict[str, Any] = {}
    titles = ("input", "disparity", r"$\log_{10}\sigma^2$ (one scale)", r"$M_u$ (eq. 20): refined", "abs. rel. error")
    refined_share: dict[str, float] = {}
    sigma_image = None
    for r, (model, label, preds, arr, j) in enumerate(rows):
        axes = [fig.add_subplot(gs[r, c]) for c in range(ncols)]
        if r == 0:
            for ax, t in zip(axes, titles):
                ax.set_title(t, fontsize=8)
        name = preds["names"][j] if preds.get("names") else f"#{j}"
        _input(axes[0], preds, j, root, warnings, f"figure {fig_name}: {model} image {j}")
        axes[0].set_ylabel(f"{label}\n#{j} {_short(name)}", fontsize=5)
        _disparity(axes[1], preds, j)
        sigma_image = axes[2].imshow(_log_variance(arr["uncert"][j]), cmap="viridis", vmin=lo, vmax=hi)
        _off(axes[2])
        if "refine_mask" in arr:
            axes[3].imshow(
                arr["refine_mask"][j].astype(np.float32), cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest"
            )
            _off(axes[3])
            refined_share[label] = float(np.mean(arr["refine_mask"]))
        else:
            _note(axes[3], "no M_u stored\n(decoder without refinement)")
        gt = _load_gt(store, root, preds["metrics"], warnings, gt_cache)
        gnames = getattr(gt, "names", None) if gt is not None else None
        gi = None
        if gt is not None:
            gi = (
                (gnames.index(name) if name in gnames else None)
                if (gnames and preds.get("names"))
                else (j if j < len(gt) else None)
            )
        if gi is None:
            _note(axes[4], "no GT")
        else:
            err = error_map(
                np.asarray(gt[gi]), preds["pred"][j], str(preds["metrics"].get("protocol", "eigen")), preds["kind"]
            )
            axes[4].set_facecolor("0.85")
            axes[4].imshow(_dilate_sparse(err), cmap="inferno", vmin=0.0, vmax=error_max, interpolation="nearest")
            _off(axes[4])
    # The colour bars: sigma^2's one scale under its column, the error's under its own.
    cb = fig.colorbar(sigma_image, cax=fig.add_subplot(gs[len(rows), 1:3]), orientation="horizontal")
    cb.set_label(r"$\log_{10}\sigma^2$, every row (1st-99th percentile of all maps)", fontsize=6)
    cb.ax.tick_params(labelsize=5)
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    cb_e = fig.colorbar(
        ScalarMappable(Normalize(0.0, error_max), "inferno"),
        cax=fig.add_subplot(gs[len(rows), 4]),
        orientation="horizontal",
    )
    cb_e.set_label("abs. rel. error", fontsize=6)
    cb_e.ax.tick_params(labelsize=5)
    if curves:
        for k, metric in enumerate(_SPARSE_METRICS):
            ax = fig.add_subplot(gs[len(rows) + 1, 0:2] if k == 0 else gs[len(rows) + 1, 3:5])
            for c, (label, arr) in enumerate(curves):
                x = arr["sparse_fractions"]
                colour = f"C{c}"
                if f"sparse_curve_{metric}" in arr:
                    ax.plot(
                        x, arr[f"sparse_curve_{metric}"], color=colour, linewidth=1.0, label=f"{label}: by $\\sigma^2$"
                    )
                if f"sparse_oracle_{metric}" in arr:
                    ax.plot(
                        x,
                        arr[f"sparse_oracle_{metric}"],
                        color=colour,
                        linewidth=1.0,
                        linestyle="--",
                        label=f"{label}: oracle",
                    )
            ax.set_xlabel("fraction of pixels removed (most uncertain first)", fontsize=6)
            ax.set_ylabel(metric, fontsize=6)
            ax.set_title(f"sparsification ({metric}, test split)", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.legend(fontsize=5)
    fig.suptitle(
        f"{spec.name}: predicted uncertainty $\\sigma^2$ (eq. 16), refinement mask $M_u$ (eq. 20), "
        f"error (inferno, 0–{error_max:g})",
        fontsize=8,
    )
    fig.tight_layout()
    sources = ", ".join(f"`evaluate/{m}/predictions.npz`" for m, _, _ in drawn)
    images = next(iter(chosen.values()))
    where = f"test images {images}" if all(v == images for v in chosen.values()) else f"test images {chosen}"
    parts = [
        f"σ² (log10, one colour scale for every row: {lo:.2f} to {hi:.2f}), M_u and abs. rel. error of "
        f"{', '.join(label for _, label, _ in drawn)} on {where}" + (f" ({how})" if how else "")
    ]
    if refined_share:
        parts.append(
            "share of pixels refined (M_u = 1): " + ", ".join(f"{k} {v:.1%}" for k, v in refined_share.items())
        )
    if curves:
        parts.append("with the test split's sparsification curves")
    if skipped:
        parts.append("not drawn: " + ", ".join(skipped))
    return fig, "; ".join(parts) + f" (from {sources})."


def uncertainty_figure(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str], error_max: float = 0.3
) -> FigureOut | None:
    """Input | disparity | log10 sigma^2 | M_u | error per (model, image), colour bars, the sparsification curves.

    sigma^2 has one colour scale for all rows (:func:`sigma_scale`) and one colour bar. Returns None
    (with a warning) when no model of ``spec`` has an uncertainty head in its predictions.
    """
    out = uncertainty_plot(spec, store, repo_root, warnings, error_max)
    return None if out is None else (figure_png(out[0]), out[1])


def _fmt(v: Any, pct: bool = False) -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v):
        return "n/a"
    return f"{v:.1%}" if pct else f"{v:.3f}"


def motion_figure(
    spec: QualitativeSpec, store: ArtifactStore, repo_root: str | Path, warnings: list[str]
) -> FigureOut | None:
    """Input | ||F - F_hat|| | M_flow | truth moving objects | agreement, per (model, image).

    Returns None (with a warning) when no model of ``spec`` stored a motion mask.
    """
    root = Path(repo_root)
    fig_name = f"motion_{spec.name}"
    drawn, skipped = _candidates(spec, store, warnings, fig_name, "motion_mask", "no motion mask stored")
    if not drawn:
        return None
    rows = []
    extra: dict[str, dict[str, np.ndarray]] = {}
    shown: list[int] = []
    how = ""
    for model, label, preds in drawn:
        extra[model] = _arrays(store, model, (*_MOTION_KEYS, "truth_dynamic"))
        missing = [k for k in _MOTION_KEYS if k not in extra[model]]
        if missing:
            warnings.append(
                f"figure {fig_name}: {store.path(model, 'predictions.npz')}: motion_mask without {missing}; not drawn"
            )
            continue
        n = extra[model]["motion_mask"].shape[0]
        images, how_m = _images(spec, n, warnings, fig_name, model)
        shown, how = images, how or how_m
        rows += [(model, label, preds, extra[model], j) for j in images]
    if not rows:
        return None
    h, w = rows[0][3]["motion_mask"].shape[1:]
    ncols, panel = 5, 2.4
    fig = Figure(figsize=(panel * ncols + 0.8, panel * h / w * len(rows) + 0.9))
    axes_all = fig.subplots(len(rows), ncols, squeeze=False)
    titles = ("input", r"$\|F - \hat{F}\|$ (px)", r"$M_{flow}$ (eq. 12): moving", "truth: moving objects", "agreement")
    for r, (model, label, preds, arr, j) in enumerate(rows):
        axes = axes_all[r]
        if r == 0:
            for ax, t in zip(axes, titles):
                ax.set_title(t, fontsize=8)
        name = preds["names"][j] if preds.get("names") and j < len(preds["names"]) else f"#{j}"
        _input(axes[0], preds, j, root, warnings, f"figure {fig_name}: {model} image {j}")
        mask, valid = arr["motion_mask"][j].astype(bool), arr["motion_valid"][j].astype(bool)
        res = arr["flow_residual"][j].astype(np.float32)
        tau = float(arr["motion_tau"][j])
        im = axes[1].imshow(
            np.where(valid, res, np.nan),
            cmap="viridis",
            vmin=0.0,
            vmax=max(float(np.percentile(res[valid], 99)) if valid.any() else 1.0, 1e-3),
        )
        axes[1].set_facecolor("0.85")
        cb = fig.colorbar(im, ax=axes[1], fraction=0.046, pad=0.02)
        cb.ax.tick_params(labelsize=5)
        axes[1].text(
            0.02,
            0.04,
            rf"$\tau$ = {tau:.2f} px",
            transform=axes[1].transAxes,
            fontsize=6,
            color="white",
            bbox={"facecolor": "black", "alpha": 0.6, "pad": 1.0, "linewidth": 0},
        )
        _off(axes[1])
        axes[2].imshow(mask.astype(np.float32), cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
        _off(axes[2])
        iou_text = ""
        if "truth_dynamic" in arr:
            truth = arr["truth_dynamic"][j].astype(bool)
            axes[3].imshow(truth.astype(np.float32), cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
            _off(axes[3])
            rgb = np.zeros((*mask.shape, 3), np.float32)
            rgb[mask & truth] = (0.1, 0.8, 0.1)
            rgb[mask & ~truth] = (0.85, 0.15, 0.1)
            rgb[~mask & truth] = (0.15, 0.35, 0.95)
            rgb[~valid] = (0.6, 0.6, 0.6)
            axes[4].imshow(rgb, interpolation="nearest")
            _off(axes[4])
            iou_text = f"\nIoU {_fmt(image_iou(mask, truth, valid))}"
        else:
            _note(axes[3], "no truth")
            _note(axes[4], "no truth")
        axes[0].set_ylabel(f"{label}\n{_short(name)}{iou_text}", fontsize=5)
    fig.suptitle(
        f"{spec.name}: motion mask $M_{{flow}}$ (eqs. 10–12) vs the synthetic truth's moving objects "
        "(green both, red M_flow only, blue truth only, grey invalid)",
        fontsize=8,
    )
    fig.tight_layout()
    parts = []
    for model, label, _ in drawn:
        status, metrics, _ = store.load(model, "metrics.json")
        agree = (metrics or {}).get("motion_mask") if status == "ok" else None
        if isinstance(agree, dict):
            parts.append(
                f"{label}: IoU {_fmt(agree.get('iou'))}, precision {_fmt(agree.get('precision'))}, "
                f"recall {_fmt(agree.get('recall'))} "
                f"(marked moving {_fmt(agree.get('pred_fraction'), True)} of valid pixels, "
                f"truly moving {_fmt(agree.get('truth_fraction'), True)}; "
                f"{agree.get('n_images', '?')} images, flow {agree.get('flow_provider', '?')}; "
                f"`evaluate/{model}/metrics.json`)"
            )
        else:
            parts.append(f"{label}: no truth agreement in `evaluate/{model}/metrics.json`")
    sources = ", ".join(f"`evaluate/{m}/predictions.npz`" for m, _, _ in drawn)
    text = (
        f"Motion mask M_flow of eqs. (10)–(12) on test images {shown}"
        + (f" ({how})" if how else "")
        + " vs the truth's moving objects: "
        + "; ".join(parts)
    )
    if skipped:
        text += "; not drawn: " + ", ".join(skipped)
    return figure_png(fig), text + f" (maps from {sources})."
