"""How well the motion mask of eqs. (10)-(12) can find the moving objects: upper bounds on the synthetic world.

The training step builds ``M_flow`` from the flow teacher's ``F`` (eq. (10)) and the rigid flow ``F_hat`` of the
teacher's depth and pose (eq. (11)). Here ``F_hat`` comes from the *true* depth and pose instead, so what is left
is the flow source and the threshold rule of eq. (12); the result is an upper bound on what training can get
from that flow source and rule. For each combination of

- flow source (:data:`FLOW_SOURCES`): ``dis_train`` (OpenCV DIS on the frames resized to the training size, the
  flow cache's ``resolution: train``), ``dis_native`` (DIS on the frames as rendered, the flow resized with its
  vectors scaled: ``resolution: native``), ``oracle`` (the world's true flow, resized the same way);
- depth / pose: ``truth`` (the sidecar depth and the drive's camera poses);
- rule (:data:`umdepth.losses.motion.MOTION_RULES`): ``paper`` and ``relative``;

:func:`motion_mechanisms` pools the pixels of all frames and scores ``M_flow`` against the truth's moving-object
mask (:func:`mask_agreement`: precision, recall, IoU, the fraction of truly moving and of marked pixels), over
the pixels whose rigid flow lands inside the image (the mask's ``valid`` pixels).

Frames come from a KITTI-raw layout on disk (:func:`layout_frames`: images, sidecar truth, calibration and
OXTS poses, as ``umdepth prepare kitti_raw`` writes them) or straight from the renderer
(:func:`umdepth.evaluation.world_frames.world_frames`: the same test drives, without writing them; its own
module, so that the evaluation stages, which read the prepared layout, do not depend on the renderer). Both give
:class:`MotionFrame` at the rendered size.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "FLOW_SOURCES",
    "SKY_DEPTH",
    "MotionFrame",
    "mask_agreement",
    "resize_mask",
    "layout_frames",
    "prepared_frames",
    "motion_mechanisms",
    "moving_fraction",
    "format_table",
    "refinement_effect",
    "COMOVING_PX",
    "infinite_depth_flow",
    "comoving_mask",
]

#: Flow sources of eq. (10) compared by :func:`motion_mechanisms`.
FLOW_SOURCES: tuple[str, ...] = ("dis_train", "dis_native", "oracle")
#: Depth (m) given to sky pixels (infinite in the truth): their rigid flow is then the rotation's alone.
SKY_DEPTH = 1e5
#: Largest distance (px, at the rendered size) of a moving pixel's true flow from the flow it would have at
#: infinite depth for it to count as moving with the camera (:func:`comoving_mask`).
COMOVING_PX = 1.0


@dataclass(frozen=True, eq=False)
class MotionFrame:
    """One target frame t and its source frame t-1 at the rendered size (H, W).

    Attributes:
        name: the split line.
        rgb_t, rgb_s: (H, W, 3) uint8 RGB of frames t and t-1.
        flow: (H, W, 2) float32 true flow t -> t-1 in pixels.
        depth: (H, W) float32 true camera-z depth of frame t (``inf`` = sky).
        dynamic: (H, W) bool pixels of independently moving objects in frame t.
        K: (3, 3) intrinsics of the (H, W) image.
        T_source_from_target: (4, 4) float64 camera t-1 <- camera t (the pose of eq. (11)).
    """

    name: str
    rgb_t: np.ndarray
    rgb_s: np.ndarray
    flow: np.ndarray
    depth: np.ndarray
    dynamic: np.ndarray
    K: np.ndarray
    T_source_from_target: np.ndarray


# ---------------------------------------------------------------- agreement of two masks
def mask_agreement(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> dict[str, float | int]:
    """Pooled agreement of a predicted mask with a truth mask over the ``valid`` pixels of all images.

    Args:
        pred: (N, H, W) bool, e.g. the motion mask M_flow (True = moving).
        truth: (N, H, W) bool, e.g. the truth's moving objects.
        valid: (N, H, W) bool pixels where ``pred`` is defined (default: all).

    Returns:
        ``iou`` = TP / (TP + FP + FN), ``precision`` = TP / (TP + FP), ``recall`` = TP / (TP + FN)
        (NaN when the denominator is 0), ``pred_fraction`` / ``truth_fraction`` (share of valid pixels
        marked; the truth fraction is the precision of a random mask), ``tp``, ``fp``, ``fn``,
        ``pixels`` (valid pixels) and ``n_images``.
    """
    p, t = np.asarray(pred, dtype=bool), np.asarray(truth, dtype=bool)
    v = np.ones_like(p) if valid is None else np.asarray(valid, dtype=bool)
    if not p.shape == t.shape == v.shape:
        raise ValueError(f"mask_agreement: pred {p.shape}, truth {t.shape} and valid {v.shape} must have one shape")
    tp, fp, fn = int((p & t & v).sum()), int((p & ~t & v).sum()), int((~p & t & v).sum())
    n = int(v.sum())

    def ratio(a: int, b: int) -> float:
        return a / b if b else float("nan")

    return {
        "iou": ratio(tp, tp + fp + fn),
        "precision": ratio(tp, tp + fp),
        "recall": ratio(tp, tp + fn),
        "pred_fraction": ratio(int((p & v).sum()), n),
        "truth_fraction": ratio(int((t & v).sum()), n),
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "pixels": n,
        "n_images": int(p.shape[0]) if p.ndim == 3 else 1,
    }


def resize_mask(mask: np.ndarray, height: int, width: int) -> np.ndarray:
    """(N, H, W) bool masks at (height, width): a pixel is set when at least half its area is.

    Area majority (``INTER_AREA`` of the 0/1 map, >= 0.5) keeps a thin object's share of the pixels
    when shrinking, which nearest-neighbour sampling would drop or keep by chance.
    """
    import cv2

    m = np.asarray(mask, dtype=bool)
    if m.ndim != 3:
        raise ValueError(f"resize_mask: expected (N, H, W) masks, got shape {m.shape}")
    if m.shape[1:] == (height, width):
        return m.copy()
    interp = cv2.INTER_AREA if height <= m.shape[1] and width <= m.shape[2] else cv2.INTER_LINEAR
    return (
        np.stack([cv2.resize(x.astype(np.float32), (width, height), interpolation=interp) >= 0.5 for x in m])
        if len(m)
        else np.zeros((0, height, width), bool)
    )


def refinement_effect(
    gt: Any, disp_pre: np.ndarray, disp_post: np.ndarray, refine_mask: np.ndarray, config: Any = None
) -> dict[str, float | int]:
    """Abs Rel of D_pre (eq. (19)) and of the refined D (eq. (22)) on the pixels M_u (eq. (20)) replaces.

    Each depth passes the evaluation protocol on its own (:func:`umdepth.evaluation.depth_protocol.protocol_pixels`:
    crop, range, the per-image median-scaling ratio from *all* its valid pixels, clamp), so the numbers are the
    protocol's Abs Rel restricted to M_u. M_u (network size) is resized to the GT size as the protocol resizes a
    companion map (bilinear); a GT pixel is in M_u when the interpolated mask is >= 0.5.

    Args:
        gt: the split's GT (as :func:`umdepth.evaluation.evaluate_depth` takes it).
        disp_pre, disp_post: (N, h, w) disparities 1 / D_pre and 1 / D.
        refine_mask: (N, h, w) bool M_u.
        config: the depth protocol (:class:`umdepth.evaluation.depth_protocol.DepthEvalConfig`).

    Returns:
        ``abs_rel_pre`` and ``abs_rel_post`` (per-image means over the M_u pixels with GT, averaged over the
        images that have any; NaN when none), ``gain`` = pre - post (positive: the refinement helps there),
        ``pixels`` (M_u pixels with GT) and ``n_images``.
    """
    from umdepth.evaluation.depth_protocol import protocol_pixels

    mask = np.asarray(refine_mask, dtype=np.float32)
    pre_rows, post_rows, pixels = [], [], 0
    for a, b in zip(protocol_pixels(gt, disp_pre, config, aux=mask), protocol_pixels(gt, disp_post, config, aux=mask)):
        sel = a.aux >= 0.5 if a.aux is not None else np.zeros(0, bool)
        if not sel.any():
            continue
        g = a.gt[sel]
        pre_rows.append(float(np.mean(np.abs(g - a.pred[sel]) / g)))
        post_rows.append(float(np.mean(np.abs(g - b.pred[sel]) / g)))
        pixels += int(sel.sum())
    pre = float(np.mean(pre_rows)) if pre_rows else float("nan")
    post = float(np.mean(post_rows)) if post_rows else float("nan")
    return {"abs_rel_pre": pre, "abs_rel_post": post, "gain": pre - post, "pixels": pixels, "n_images": len(pre_rows)}


def infinite_depth_flow(K: np.ndarray, T_source_from_target: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 2) rigid flow of eq. (11) in the limit D -> inf: ``K R K^-1 p - p``, the camera's rotation alone.

    A point at infinite depth moves in the image by the rotation only; the translation's parallax vanishes.
    This is the flow the photometric loss of eq. (4) explains with an infinitely far surface.

    Args:
        K: (3, 3) intrinsics of the (height, width) image.
        T_source_from_target: (4, 4) pose of eq. (11); only its rotation enters.
        height, width: the image size.
    """
    R = np.asarray(T_source_from_target, dtype=np.float64)[:3, :3]
    Kd = np.asarray(K, dtype=np.float64)[:3, :3]
    H = Kd @ R @ np.linalg.inv(Kd)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    p = np.stack([u, v, np.ones_like(u)], -1) @ H.T
    return np.stack([p[..., 0] / p[..., 2] - u, p[..., 1] / p[..., 2] - v], -1).astype(np.float32)


def comoving_mask(frame: MotionFrame, max_px: float = COMOVING_PX) -> np.ndarray:
    """(H, W) bool: pixels of moving objects that move with the camera, at the rendered size.

    A moving pixel whose true flow lies within ``max_px`` of :func:`infinite_depth_flow`: the photometric
    loss is satisfied there by an infinite depth: the failure on vehicles that keep their distance that
    ManyDepth's consistency loss (the single-frame teacher's depth where the cost volume disagrees) and
    UM-Depth's M_flow (eq. (12)) address. Sky is not a moving object, so it is never marked.
    """
    h, w = frame.dynamic.shape
    gap = np.hypot(*(frame.flow - infinite_depth_flow(frame.K, frame.T_source_from_target, h, w)).transpose(2, 0, 1))
    return np.asarray(frame.dynamic, dtype=bool) & (gap <= max_px)


# ---------------------------------------------------------------- frames
def layout_frames(root: str | os.PathLike[str], lines: Sequence[Any]) -> list[MotionFrame]:
    """Frames of a synthetic KITTI-raw layout on disk (``umdepth prepare kitti_raw``'s ``dataset/``).

    Reads, per split line (left camera), the images of frames t and t-1, the sidecar truth of frame t (its flow
    to the previous frame, depth, moving mask), ``P_rect_02`` and the camera poses from the OXTS packets and the
    calibration (as the devkit chains them: ``T_world_imu inv(T_cam2_imu)``).

    Raises:
        FileNotFoundError / TruthError: an image or sidecar is missing, or a sidecar holds no flow (frame 0 or
        ``truth_flow: false``); the message names the file.
    """
    from umdepth.data import oxts
    from umdepth.data.images import read_rgb
    from umdepth.data.kitti_calib import read_kitti_raw_calib
    from umdepth.data.kitti_raw import image_path
    from umdepth.data.splits import SIDE_TO_CAMERA, format_split_line
    from umdepth.data.synthetic.truth import TruthError, kitti_truth_path, load_frame_truth

    root = Path(root)
    calibs: dict[str, Any] = {}
    cameras: dict[str, np.ndarray] = {}
    out = []
    for ln in lines:
        date = ln.folder.split("/")[0]
        if date not in calibs:
            calibs[date] = read_kitti_raw_calib(root / date)
        cam = 2 if ln.side == "l" else 3
        calib = calibs[date]
        key = f"{ln.folder}:{cam}"
        if key not in cameras:
            packets = oxts.read_oxts_dir(root / ln.folder / "oxts")
            T_cam_imu = calib.T_cam_velo(cam) @ calib.T_velo_imu()
            cameras[key] = oxts.oxts_to_poses(packets, origin="first_pose") @ np.linalg.inv(T_cam_imu)
        poses = cameras[key]
        path = kitti_truth_path(root, ln.folder, ln.frame, SIDE_TO_CAMERA[ln.side])
        truth = load_frame_truth(path)
        if truth.flow is None:
            raise TruthError(f"{path}: the sidecar holds no flow to the previous frame (expected truth_flow: true)")
        out.append(
            MotionFrame(
                name=format_split_line(ln, 10),
                rgb_t=read_rgb(image_path(root, ln.folder, ln.frame, ln.side)),
                rgb_s=read_rgb(image_path(root, ln.folder, ln.frame - 1, ln.side)),
                flow=truth.flow,
                depth=truth.depth,
                dynamic=truth.dynamic,
                K=np.asarray(calib.K(cam), dtype=np.float64)[:3, :3],
                T_source_from_target=np.linalg.inv(poses[ln.frame - 1]) @ poses[ln.frame],
            )
        )
    return out


def prepared_frames(out_dir: str | os.PathLike[str]) -> list[MotionFrame]:
    """:func:`layout_frames` of the test split of a prepared synthetic KITTI raw (``artifacts/prepare_kitti_raw``)."""
    from umdepth.data.manifest import read_manifest
    from umdepth.data.splits import read_split

    manifest = read_manifest(out_dir)
    if manifest.get("dataset") != "kitti_raw" or manifest.get("source") != "synthetic":
        raise ValueError(
            f"{Path(out_dir) / 'manifest.json'}: expected a synthetic kitti_raw preparation, got "
            f"dataset {manifest.get('dataset')!r}, source {manifest.get('source')!r}"
        )
    return layout_frames(manifest["dataset_root"], read_split(Path(out_dir) / manifest["splits"]["test"]))


def moving_fraction(frames: Sequence[MotionFrame]) -> float:
    """Share of truly moving pixels over all pixels of ``frames`` (at the rendered size)."""
    if not frames:
        raise ValueError("moving_fraction: no frames")
    return float(sum(int(f.dynamic.sum()) for f in frames) / sum(f.dynamic.size for f in frames))


# ---------------------------------------------------------------- the comparison
def _flow_of(source: str, frame: MotionFrame, height: int, width: int, dis: Any) -> np.ndarray:
    from umdepth.data.images import resize_image
    from umdepth.training.flow_cache import resize_flow

    if source == "oracle":
        return resize_flow(frame.flow, height, width)
    if source == "dis_native":
        return resize_flow(dis(frame.rgb_t, frame.rgb_s), height, width)
    small = [np.ascontiguousarray(resize_image(img, height, width)) for img in (frame.rgb_t, frame.rgb_s)]
    return resize_flow(dis(small[0], small[1]), height, width)


def _intrinsics(K: np.ndarray, native: tuple[int, int], height: int, width: int) -> np.ndarray:
    """4x4 intrinsics of the (height, width) grid from the (H, W) image's, scaled as the loaders scale them."""
    out = np.eye(4)
    out[:3, :3] = K
    out[0, :3] *= width / native[1]
    out[1, :3] *= height / native[0]
    return out


def motion_mechanisms(
    frames: Sequence[MotionFrame],
    height: int = 64,
    width: int = 192,
    *,
    flow_sources: Sequence[str] = FLOW_SOURCES,
    rules: Sequence[str] | None = None,
    dis_preset: str = "medium",
    min_threshold: float | None = None,
    relative_stds: float | None = None,
    flows: Mapping[str, np.ndarray] | None = None,
) -> dict[str, Any]:
    """``M_flow`` (eq. (12)) of every flow source x rule, with the true depth and pose, against the truth.

    Everything is taken at the training size ``height x width``: the true depth by nearest neighbour (sky at
    :data:`SKY_DEPTH`), the moving mask by area majority (:func:`resize_mask`), the flows as
    :func:`umdepth.training.flow_cache.resize_flow` resizes them, the intrinsics scaled by the size ratios. The
    mask is :func:`umdepth.losses.motion.rigid_motion`'s, as the training step builds it.

    Args:
        frames: the frames (:func:`layout_frames`, :func:`umdepth.evaluation.world_frames.world_frames`).
        height, width: the training size.
        flow_sources: a subset of :data:`FLOW_SOURCES`.
        rules: threshold rules of eq. (12) (default: all of ``MOTION_RULES``).
        dis_preset: the DIS preset (``models.flow.dis_preset``).
        min_threshold: the floor of eq. (12) in pixels (None: none).
        relative_stds: ``k`` of the relative rule's ``mean + k std`` (None: the rule's 2).
        flows: source -> (N, height, width, 2) flows already computed as :func:`_flow_of` computes them (the
            evaluation's run flow), used instead of computing them again.

    Returns:
        ``rows``: one dict per (flow source, rule) with ``flow``, ``depth_pose`` ("truth"), ``rule`` and the
        pooled :func:`mask_agreement` keys; ``flow_error``: per flow source the mean end-point error (px, at the
        training size) against the true flow on the static and on the moving pixels; ``moving_fraction``: truly
        moving pixels over all pixels at the training size; ``height``, ``width``, ``frames``, ``dis_preset``,
        ``min_threshold``, ``relative_stds``.

    Raises:
        ValueError: no frames, an unknown flow source or rule.
    """
    import torch

    from umdepth.data.kitti_raw import resize_nearest
    from umdepth.losses.motion import MOTION_RULES, RELATIVE_STDS, rigid_motion

    rules = tuple(MOTION_RULES if rules is None else rules)
    k = RELATIVE_STDS if relative_stds is None else float(relative_stds)
    if not frames:
        raise ValueError("motion_mechanisms: frames: expected at least one frame, got none")
    bad = [s for s in flow_sources if s not in FLOW_SOURCES]
    if bad or not flow_sources:
        raise ValueError(f"motion_mechanisms: flow_sources: expected a subset of {list(FLOW_SOURCES)}, got {bad}")
    bad = [r for r in rules if r not in MOTION_RULES]
    if bad or not rules:
        raise ValueError(f"motion_mechanisms: rules: expected a subset of {list(MOTION_RULES)}, got {bad}")
    given = dict(flows or {})
    dis = None
    if any(s.startswith("dis") and s not in given for s in flow_sources):
        from umdepth.models.flow import DISFlow

        dis = DISFlow(dis_preset)
    dynamic = resize_mask(np.stack([f.dynamic for f in frames]), height, width)
    depth, K, T = [], [], []
    for f in frames:
        d = np.where(np.isfinite(f.depth), f.depth, SKY_DEPTH).astype(np.float32)
        depth.append(resize_nearest(d, (height, width)))
        K.append(_intrinsics(f.K, f.depth.shape, height, width))
        T.append(f.T_source_from_target)
    depth_t = torch.from_numpy(np.stack(depth))[:, None]
    K_t = torch.from_numpy(np.stack(K)).float()
    inv_K_t = torch.linalg.inv(torch.from_numpy(np.stack(K))).float()
    T_t = torch.from_numpy(np.stack(T)).float()
    oracle = np.stack([_flow_of("oracle", f, height, width, None) for f in frames])
    rows, flow_error = [], {}
    for source in flow_sources:
        if source == "oracle":
            flow = oracle
        elif source in given:
            flow = np.asarray(given[source], dtype=np.float32)
            if flow.shape != oracle.shape:
                raise ValueError(
                    f"motion_mechanisms: flows[{source!r}]: expected shape {oracle.shape}, got {flow.shape}"
                )
        else:
            flow = np.stack([_flow_of(source, f, height, width, dis) for f in frames])
        epe = np.hypot(*(flow - oracle).transpose(3, 0, 1, 2))
        flow_error[source] = {
            "epe_static": float(epe[~dynamic].mean()) if (~dynamic).any() else float("nan"),
            "epe_moving": float(epe[dynamic].mean()) if dynamic.any() else float("nan"),
        }
        flow_t = torch.from_numpy(np.ascontiguousarray(flow.transpose(0, 3, 1, 2)))
        for rule in rules:
            m = rigid_motion(
                flow_t, depth_t, K_t, inv_K_t, T_t, min_threshold=min_threshold, rule=rule, relative_stds=k
            )
            agreement = mask_agreement(m.mask[:, 0].numpy(), dynamic, m.valid[:, 0].numpy())
            rows.append({"flow": source, "depth_pose": "truth", "rule": rule, **agreement})
    return {
        "rows": rows,
        "flow_error": flow_error,
        "moving_fraction": float(dynamic.mean()),
        "height": height,
        "width": width,
        "frames": len(frames),
        "dis_preset": dis_preset,
        "min_threshold": min_threshold,
        "relative_stds": k,
    }


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of :func:`motion_mechanisms`' rows (one line per flow source x rule)."""
    head = (
        f"{'flow':<11} {'depth/pose':<10} {'rule':<9} {'precision':>9} {'recall':>7} {'IoU':>6} "
        f"{'moving':>7} {'marked':>7}"
    )
    lines = [head, "-" * len(head)]
    for r in result["rows"]:
        lines.append(
            f"{r['flow']:<11} {r['depth_pose']:<10} {r['rule']:<9} {r['precision']:>9.3f} {r['recall']:>7.3f} "
            f"{r['iou']:>6.3f} {r['truth_fraction']:>7.3f} {r['pred_fraction']:>7.3f}"
        )
    errors = ", ".join(
        f"{k} {v['epe_static']:.2f} / {v['epe_moving']:.2f}" for k, v in result.get("flow_error", {}).items()
    )
    lines.append(
        f"{result['frames']} frames at {result['width']}x{result['height']}; moving pixels "
        f"{100 * result['moving_fraction']:.2f} %; relative: mean + {result['relative_stds']:g} std; "
        f"flow EPE static / moving (px): {errors}"
    )
    return "\n".join(lines)
