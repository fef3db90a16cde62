"""The depth evaluation protocols (KITTI Eigen, Eigen-benchmark, Cityscapes), in one place.

Per image, exactly as monodepth2 / ManyDepth evaluate (paper Section IV-B, Tables I and II):

1. (Cityscapes) keep the top ``gt_keep_top`` fraction of the GT rows (ego-car bonnet removed);
2. resize the predicted **disparity** to the (kept) GT size, bilinear (``cv2.resize``), depth = 1/disp;
3. mask the GT: ``min_depth < gt < max_depth`` (or ``gt > 0`` for the benchmark split), intersected
   with the crop (Garg for Eigen, the ManyDepth centre crop for Cityscapes, none for the benchmark);
4. multiply by ``pred_depth_scale_factor`` (5.4 for stereo-trained models), then per-image median
   scaling ``median(gt) / median(pred)`` when enabled;
5. clamp the prediction to ``[min_depth, max_depth]``;
6. the seven errors per image (:mod:`umdepth.evaluation.depth_metrics`), averaged over images.

GT maps are sparse (KITTI: ~5% of pixels), so the protocol works on the list of valid GT pixels of each
image (flat index + depth) and only gathers the prediction there: the masks and crops are tests on the
pixel's row/column, never dense (H, W) boolean maps. ``tests/test_eval_depth.py`` checks the result
against a literal dense transcription of the reference loop: equal to float64 round-off (1e-10), and
rmse_log to 1e-7 relative (the reference takes the log of its float32 prediction in float32).

Training-time validation calls :func:`evaluate_depth` on in-memory arrays: there is one implementation.

Step 2 resizes whatever it gets, so a prediction of another aspect ratio (a transposed (N, W, H)
array, a map of another dataset) would be scored as if it were right. :func:`check_prediction_shapes`
refuses a transposed prediction always, and, with ``allow_resize=False`` (``umdepth evaluate depth``'s
default: the file may come from anywhere), one whose width/height ratio differs from its truth's by
more than :data:`ASPECT_TOLERANCE`. The pipeline's own predictions are made at the network size
on purpose (e.g. ManyDepth's 416x128 Cityscapes input for a 2048x768 truth) and pass
``allow_resize=True``, the functions' default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import cv2
import numpy as np

from umdepth.config.evaluation import PROTOCOLS, DepthEvalConfig, depth_config_from_dict, depth_eval_config
from umdepth.data.depth_gt import DepthGT
from umdepth.evaluation.depth_metrics import METRIC_NAMES, error_row, errors_to_dict
from umdepth.evaluation.errors import EvaluationInputError

__all__ = [
    "GARG_CROP",
    "CITYSCAPES_CROP",
    "STEREO_SCALE_FACTOR",
    "PROTOCOLS",
    "DepthEvalConfig",
    "DepthEvalResult",
    "EvaluationInputError",
    "depth_eval_config",
    "depth_config_from_dict",
    "crop_box",
    "evaluate_depth",
    "merge_results",
    "prediction_to_depth",
    "resize_disparity",
    "valid_mask",
    "iter_gt_sparse",
    "ImagePixels",
    "protocol_pixels",
    "as_prediction_stack",
    "kept_height",
    "ASPECT_TOLERANCE",
    "gt_sizes",
    "check_prediction_shapes",
]

#: Garg et al. (ECCV 2016) crop as fractions of the GT size (row0, row1, col0, col1); int-truncated,
#: at 375x1242 it is rows 153:371, cols 44:1197.
GARG_CROP: tuple[float, float, float, float] = (0.40810811, 0.99189189, 0.03594771, 0.96405229)

#: ManyDepth's Cityscapes crop, ``gt[256:, 192:1856]`` on a 1024x2048 GT whose top 3/4 (768 rows) are
#: kept: (reference height, reference width, row0, col0, col1). Other GT sizes scale these indices by
#: H/1024 and W/2048, rounded to the nearest integer (the synthetic Cityscapes is smaller).
CITYSCAPES_CROP: tuple[int, int, int, int, int] = (1024, 2048, 256, 192, 1856)

#: monodepth2: stereo models trained with a 0.1 baseline; KITTI's rig is 0.54 m.
STEREO_SCALE_FACTOR = 5.4


#: Largest relative difference ``|(w/h) / (W/H) - 1|`` of a prediction's aspect ratio from its
#: truth's that is scored without ``allow_resize``: the KITTI dates' image sizes (1224x370 to
#: 1242x375 and 1241x376) are within 0.99 % of the 640x192 network input; 1024x320 is 3.1-3.4 % off.
ASPECT_TOLERANCE = 0.01


def kept_height(height: int, cfg: DepthEvalConfig) -> int:
    """GT rows left after the top-fraction crop (ManyDepth: ``int(round(h * 0.75))``)."""
    return height if cfg.gt_keep_top >= 1.0 else int(round(height * cfg.gt_keep_top))


def crop_box(height: int, width: int, cfg: DepthEvalConfig) -> tuple[int, int, int, int]:
    """Evaluation crop ``(row0, row1, col0, col1)`` (half-open) for a GT map of the given full size.

    The box is in the coordinates of the map after the top-fraction crop, whose height is
    :func:`kept_height`. Garg fractions are int-truncated as monodepth2 does
    (``np.array([...]).astype(np.int32)``); the Cityscapes indices are scaled from 1024x2048 and rounded.
    """
    hk = kept_height(height, cfg)
    if cfg.crop == "none":
        return 0, hk, 0, width
    if cfg.crop == "garg":
        r0, r1, c0, c1 = GARG_CROP
        box = np.array([r0 * hk, r1 * hk, c0 * width, c1 * width]).astype(np.int32)
        return int(box[0]), int(box[1]), int(box[2]), int(box[3])
    ref_h, ref_w, row0, col0, col1 = CITYSCAPES_CROP
    return int(round(row0 * height / ref_h)), hk, int(round(col0 * width / ref_w)), int(round(col1 * width / ref_w))


def valid_mask(gt: np.ndarray, cfg: DepthEvalConfig) -> np.ndarray:
    """The GT validity test of the protocol (range or > 0), elementwise; crops are applied separately."""
    if cfg.gt_range_mask:
        return (gt > cfg.min_depth) & (gt < cfg.max_depth)
    return gt > 0


def as_prediction_stack(pred: Any, name: str = "pred") -> np.ndarray:
    """(N, h, w) float32 from an array, a list of (h, w) maps, or (N, 1, h, w) (network layout)."""
    if isinstance(pred, (list, tuple)):
        pred = np.stack([np.asarray(p) for p in pred]) if len(pred) else np.zeros((0, 1, 1))
    arr = np.asarray(pred)
    if arr.ndim == 4 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 3:
        raise EvaluationInputError(f"{name}: expected predictions of shape (N, h, w) or (N, 1, h, w), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise EvaluationInputError(f"{name}: expected floating-point predictions, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float32)


def iter_gt_sparse(
    gt: DepthGT | np.ndarray | Sequence[np.ndarray],
) -> Iterator[tuple[np.ndarray, np.ndarray, tuple[int, int]]]:
    """(flat index, depth, (H, W)) of the GT pixels with depth > 0, per map, in order.

    Accepts the sparse artifact (:class:`~umdepth.data.depth_gt.DepthGT`), an (N, H, W) array or a
    list of (H, W) maps (0 or negative = no GT). No protocol mask accepts gt <= 0, so dropping those
    pixels here loses nothing.
    """
    if isinstance(gt, DepthGT):
        for i in range(len(gt)):
            yield gt.sparse(i)
        return
    for i, m in enumerate(gt):
        m = np.asarray(m)
        if m.ndim != 2:
            raise EvaluationInputError(f"gt[{i}]: expected a 2-D (H, W) depth map, got shape {m.shape}")
        flat = m.reshape(-1)
        idx = np.flatnonzero(flat > 0)
        yield idx, flat[idx], (int(m.shape[0]), int(m.shape[1]))


def _gt_count(gt: DepthGT | np.ndarray | Sequence[np.ndarray]) -> int:
    return len(gt)


def gt_sizes(gt: DepthGT | np.ndarray | Sequence[np.ndarray]) -> list[tuple[int, int]]:
    """(H, W) of each GT map, without expanding a sparse artifact."""
    if isinstance(gt, DepthGT):
        return [(int(h), int(w)) for h, w in gt.shapes]
    if isinstance(gt, np.ndarray) and gt.ndim == 3:
        return [(int(gt.shape[1]), int(gt.shape[2]))] * int(gt.shape[0])
    return [tuple(int(v) for v in np.shape(m)[:2]) for m in gt]  # type: ignore[misc]


def check_prediction_shapes(
    gt: DepthGT | np.ndarray | Sequence[np.ndarray],
    pred: np.ndarray,
    config: DepthEvalConfig | None = None,
    *,
    allow_resize: bool = True,
    name: str = "pred",
) -> None:
    """Refuse predictions the protocol's resize would score although they do not fit their truth.

    The truth of prediction ``i`` is GT map ``i`` as evaluated (the top :func:`kept_height` rows).
    A prediction in portrait orientation for a landscape truth (or the reverse) is a transposed array
    and is always refused; with ``allow_resize=False`` so is any aspect ratio more than
    :data:`ASPECT_TOLERANCE` away from the truth's.

    Args:
        gt: the GT maps (see :func:`evaluate_depth`).
        pred: (N, h, w) predictions (or companion maps) in GT order.
        config: the protocol (for the kept height).
        allow_resize: resize any landscape prediction to its truth's size, as monodepth2 does.
        name: what the error messages call the predictions (e.g. the file).

    Raises:
        EvaluationInputError: naming ``name``, the prediction's and the truth's shapes.
    """
    cfg = config or DepthEvalConfig()
    ph, pw = int(pred.shape[-2]), int(pred.shape[-1])
    for i, size in enumerate(gt_sizes(gt)[: pred.shape[0]]):
        if len(size) != 2:
            continue  # not a map: iter_gt_sparse names it
        h, w = size
        th = kept_height(h, cfg)
        if (ph, pw) == (th, w) or min(ph, pw, th, w) <= 0:
            continue
        what = (
            f"{name}: prediction {i} has (h, w) = ({ph}, {pw}) (array {tuple(pred.shape)}) "
            f"but its ground truth has (H, W) = ({th}, {w})"
        )
        if th != h:
            what += f" (the evaluated top {th} of {h} rows)"
        if ph != pw and th != w and (ph > pw) != (th > w):
            raise EvaluationInputError(
                f"{what}; one is portrait and the other landscape: a transposed (N, W, H) array? Expected (N, h, w)"
            )
        off = abs((pw / ph) / (w / th) - 1.0)
        if not allow_resize and off > ASPECT_TOLERANCE:
            raise EvaluationInputError(
                f"{what}; their aspect ratios (width/height {pw / ph:.3f} vs {w / th:.3f}) differ by {100 * off:.1f} % "
                f"(more than {100 * ASPECT_TOLERANCE:.0f} %): predictions of another dataset or layout? "
                f"To resize them to the truth's size anyway (as monodepth2 does for e.g. 1024x320 inputs) pass "
                f"--allow-resize (allow_resize=True)"
            )


def resize_disparity(pred: np.ndarray, height: int, width: int, cfg: DepthEvalConfig) -> np.ndarray:
    """One prediction as a float32 disparity map of size (height, width).

    Disparities are resized bilinearly (``cv2.resize``, the OpenCV/monodepth2 pixel-centre
    convention). Depth predictions are first inverted to disparity so that the resize rule is the
    same ("resize the disparity", decisions: evaluation).
    """
    disp = pred if cfg.pred_kind == "disparity" else 1.0 / pred
    disp = np.ascontiguousarray(disp, dtype=np.float32)
    if disp.shape != (height, width):
        disp = cv2.resize(disp, (width, height), interpolation=cv2.INTER_LINEAR)
    return disp


def prediction_to_depth(pred: np.ndarray, height: int, width: int, cfg: DepthEvalConfig) -> np.ndarray:
    """Resize one prediction to (height, width) as disparity and return float32 depth = 1 / disp."""
    with np.errstate(divide="ignore"):
        return 1.0 / resize_disparity(pred, height, width, cfg)


@dataclass(frozen=True)
class DepthEvalResult:
    """Output of :func:`evaluate_depth`.

    Attributes:
        metrics: mean over images of each error (images without a valid pixel are skipped).
        per_image: (N, 7) errors in :data:`METRIC_NAMES` order (NaN rows for images without a valid pixel).
        ratios: (N,) median-scaling ratio per image (NaN where median scaling is off or no pixel).
        ratio_median: median of the ratios (monodepth2's "Scaling ratios | med").
        ratio_std: std(ratios / ratio_median), population std (monodepth2's "| std").
        n_valid: (N,) valid pixels per image.
        config: the protocol constants used.
    """

    metrics: dict[str, float]
    per_image: np.ndarray
    ratios: np.ndarray
    ratio_median: float
    ratio_std: float
    n_valid: np.ndarray
    config: DepthEvalConfig = field(default_factory=DepthEvalConfig)

    @property
    def n_images(self) -> int:
        return int(self.per_image.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """Flat JSON-ready summary (a DVC metric file): the seven means, ratio stats, counts."""
        out: dict[str, Any] = {"protocol": self.config.protocol, **self.metrics}
        out.update(
            ratio_median=self.ratio_median,
            ratio_std=self.ratio_std,
            median_scaling=self.config.median_scaling,
            pred_depth_scale_factor=self.config.pred_depth_scale_factor,
            n_images=self.n_images,
            n_images_without_gt=int(np.sum(self.n_valid == 0)),
            n_valid_pixels=int(np.sum(self.n_valid)),
        )
        return out

    def summary_line(self) -> str:
        """The two lines monodepth2 prints (ratio line first when median scaling is on)."""
        head = "  " + " | ".join(f"{k:>8}" for k in METRIC_NAMES)
        vals = "  " + "   ".join(f"{self.metrics[k]:8.3f}" for k in METRIC_NAMES)
        lines = [head, vals]
        if self.config.median_scaling:
            lines.insert(0, f" Scaling ratios | med: {self.ratio_median:0.3f} | std: {self.ratio_std:0.3f}")
        return "\n".join(lines)


def _ratio_stats(ratios: np.ndarray) -> tuple[float, float]:
    r = ratios[np.isfinite(ratios)]
    if r.size == 0:
        return float("nan"), float("nan")
    med = float(np.median(r))
    return med, float(np.std(r / med))


def _summarise(per_image: np.ndarray, ratios: np.ndarray, n_valid: np.ndarray, cfg: DepthEvalConfig) -> DepthEvalResult:
    ok = n_valid > 0
    means = per_image[ok].mean(axis=0) if ok.any() else np.full(len(METRIC_NAMES), np.nan)
    med, std = _ratio_stats(ratios)
    return DepthEvalResult(errors_to_dict(means), per_image, ratios, med, std, n_valid, cfg)


@dataclass(frozen=True)
class ImagePixels:
    """The evaluated pixels of one image after the protocol (see :func:`protocol_pixels`).

    Attributes:
        index: position of the image in the split.
        gt: (M,) float64 GT depth at the valid pixels (in flat-index order).
        pred: (M,) float32 predicted depth there, scaled and clamped.
        ratio: the median-scaling ratio (NaN when median scaling is off or M == 0).
        aux: (M,) float32 companion map (e.g. uncertainty) resized like the disparity and gathered at
            the same pixels, or None.
    """

    index: int
    gt: np.ndarray
    pred: np.ndarray
    ratio: float
    aux: np.ndarray | None = None


def protocol_pixels(
    gt: DepthGT | np.ndarray | Sequence[np.ndarray],
    pred: np.ndarray | Sequence[np.ndarray],
    config: DepthEvalConfig | None = None,
    aux: np.ndarray | Sequence[np.ndarray] | None = None,
    *,
    allow_resize: bool = True,
    name: str = "pred",
) -> Iterator[ImagePixels]:
    """Steps 1-5 of the protocol, image by image: the (gt, pred) pixel pairs the errors are taken on.

    Args:
        gt: N GT maps (see :func:`evaluate_depth`).
        pred: (N, h, w) or (N, 1, h, w) disparities (or depths per ``config.pred_kind``).
        config: protocol constants.
        aux: optional (N, h', w') map per image (e.g. predicted variance) resized bilinearly to the
            GT size and gathered at the same pixels (mono-uncertainty resizes uncertainty this way).
        allow_resize, name: see :func:`check_prediction_shapes` (applied to ``pred`` and ``aux``).

    Raises:
        EvaluationInputError: N differs, bad shapes (a transposed prediction; another aspect ratio
            without ``allow_resize``), or a non-positive/non-finite predicted depth at a valid GT pixel.
    """
    cfg = config or DepthEvalConfig()
    preds = as_prediction_stack(pred)
    n = _gt_count(gt)
    if preds.shape[0] != n:
        raise EvaluationInputError(f"pred: {preds.shape[0]} predictions but {n} ground-truth maps")
    auxs = None if aux is None else as_prediction_stack(aux, "aux")
    if auxs is not None and auxs.shape[0] != n:
        raise EvaluationInputError(f"aux: {auxs.shape[0]} maps but {n} ground-truth maps")
    check_prediction_shapes(gt, preds, cfg, allow_resize=allow_resize, name=name)
    if auxs is not None:
        check_prediction_shapes(gt, auxs, cfg, allow_resize=allow_resize, name=f"{name} (uncertainty)")
    for i, (idx, depth, (h, w)) in enumerate(iter_gt_sparse(gt)):
        hk = kept_height(h, cfg)
        r0, r1, c0, c1 = crop_box(h, w, cfg)
        rows, cols = np.divmod(idx, w)
        keep = valid_mask(depth, cfg) & (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
        gt_i = depth[keep].astype(np.float64)  # monodepth2's GT arrays are float64
        if gt_i.size == 0:
            yield ImagePixels(
                i, gt_i, gt_i.astype(np.float32), float("nan"), None if auxs is None else gt_i.astype(np.float32)
            )
            continue
        # The kept-top crop keeps the width, so flat indices stay valid in the (hk, w) prediction.
        sel = idx[keep]
        # 1/disp only where it is used: elementwise the same float32 values as inverting the whole map.
        with np.errstate(divide="ignore"):
            pred_depth = 1.0 / resize_disparity(preds[i], hk, w, cfg).reshape(-1)[sel]
        good = np.isfinite(pred_depth) & (pred_depth > 0)
        if not good.all():
            raise EvaluationInputError(
                f"pred[{i}]: {int(np.sum(~good))} valid GT pixels get a non-positive or non-finite predicted depth "
                "(disparity <= 0?)"
            )
        # In-place float32 arithmetic mirrors the reference (pred float32, GT and ratio float64).
        if cfg.pred_depth_scale_factor != 1.0:
            pred_depth *= cfg.pred_depth_scale_factor
        ratio = float("nan")
        if cfg.median_scaling:
            ratio = np.median(gt_i) / np.median(pred_depth)
            pred_depth *= ratio
        np.clip(pred_depth, cfg.min_depth, cfg.max_depth, out=pred_depth)
        aux_i = None
        if auxs is not None:
            a = auxs[i] if auxs[i].shape == (hk, w) else cv2.resize(auxs[i], (w, hk), interpolation=cv2.INTER_LINEAR)
            aux_i = a.reshape(-1)[sel]
        yield ImagePixels(i, gt_i, pred_depth, float(ratio), aux_i)


def evaluate_depth(
    gt: DepthGT | np.ndarray | Sequence[np.ndarray],
    pred: np.ndarray | Sequence[np.ndarray],
    config: DepthEvalConfig | None = None,
    *,
    allow_resize: bool = True,
    name: str = "pred",
) -> DepthEvalResult:
    """Run a depth protocol over a split (or a validation batch).

    Args:
        gt: N ground-truth depth maps: the sparse artifact, an (N, H, W) array or a list of (H, W)
            maps (0 = no GT). Sizes may differ per map (KITTI dates).
        pred: (N, h, w) or (N, 1, h, w) predicted disparities (``config.pred_kind == "disparity"``,
            e.g. the network's 0.01 + 9.99·sigmoid) or depths, any resolution; a torch CPU tensor or
            a list of (h, w) arrays also works.
        config: protocol constants; default KITTI Eigen (:func:`depth_eval_config`).
        allow_resize: resize a prediction of another aspect ratio to its GT's size (False: refuse one
            more than :data:`ASPECT_TOLERANCE` off, see :func:`check_prediction_shapes`).
        name: what error messages call the predictions (e.g. their file).

    Returns:
        :class:`DepthEvalResult` (means, per-image errors, scaling-ratio median and std/median).

    Raises:
        EvaluationInputError: N differs between gt and pred, or a prediction has the wrong shape
            (transposed, or another aspect ratio without ``allow_resize``) or holds a
            non-positive/non-finite value at a valid GT pixel.
    """
    cfg = config or DepthEvalConfig()
    rows: list[np.ndarray] = []
    ratios: list[float] = []
    n_valid: list[int] = []
    # Errors per image inside the loop: its arrays are cache-sized, which beats one pass over the
    # concatenated ~12M pixels of a KITTI split (measured in benchmarks/bench_evaluation.py).
    for px in protocol_pixels(gt, pred, cfg, allow_resize=allow_resize, name=name):
        rows.append(error_row(px.gt, px.pred))
        ratios.append(px.ratio)
        n_valid.append(px.gt.size)
    per_image = np.asarray(rows, dtype=np.float64).reshape(-1, len(METRIC_NAMES))
    return _summarise(per_image, np.asarray(ratios, dtype=np.float64), np.asarray(n_valid, dtype=np.int64), cfg)


def merge_results(results: Sequence[DepthEvalResult]) -> DepthEvalResult:
    """Combine results of consecutive batches (training-time validation) into one split result.

    The means and ratio statistics are recomputed from the concatenated per-image values, so the
    merge equals one call on the whole split.
    """
    if not results:
        raise EvaluationInputError("merge_results: no results to merge")
    cfg = results[0].config
    if any(r.config != cfg for r in results):
        raise EvaluationInputError("merge_results: results were computed with different protocol configs")
    return _summarise(
        np.concatenate([r.per_image for r in results]),
        np.concatenate([r.ratios for r in results]),
        np.concatenate([r.n_valid for r in results]),
        cfg,
    )
