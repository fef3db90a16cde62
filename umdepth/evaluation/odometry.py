"""KITTI Odometry evaluation (paper Table III): alignment, devkit segment errors, ATE, RPE, snippet ATE.

Trajectories are (N, 4, 4) camera-to-world poses ``T_world_from_cam_i`` (KITTI ``poses/XX.txt``).
:func:`evaluate_odometry` does, in order (as the KITTI devkit and the widely used Python port
``kitti-odom-eval`` do):

1. re-base both trajectories to their first pose: ``P_i <- P_0^{-1} P_i``;
2. align the estimate to GT (``7dof`` Umeyama Sim(3) over all positions, ``scale`` least-squares
   scale, ``6dof`` Umeyama SE(3), or ``none``). The alignment scales translations only and
   left-multiplies rotations, so aligned poses stay rigid;
3. devkit segment errors: a segment starts every ``step_frames`` frames, for each length L it ends at
   the first frame whose GT path distance exceeds ``dist[start] + L``;
   ``E = (P_i^{-1} P_j)^{-1} (G_i^{-1} G_j)`` (general 4x4 inverses), ``t = |E_t| / L``,
   ``r = acos(clip((tr E_R - 1) / 2, -1, 1)) / L``; ``t_err = 100 mean(t)`` in %,
   ``r_err = mean(r)`` in deg per 100 m;
4. ATE = RMSE of the aligned positions; RPE = mean translation / rotation error per frame step;
5. monodepth2's 5-frame-snippet ATE (scale-aligned per snippet) as a secondary number.

An estimate may hold only some frames (``frames``: kitti-odom-eval's frame-index pose files, 13
numbers a line, from VO systems that skip frames). As kitti-odom-eval then does: both trajectories are
re-based at the first held frame; the alignment, the ATE and the RPE (between consecutive held
poses) use the held frames; the segments are those of the whole GT (path distances along every GT
frame, a start every ``step_frames`` GT frames) whose start and end frames are both held. The
snippet ATE needs consecutive frames and is NaN (with a warning) when frames are skipped.

Precision: the C++ devkit accumulates path distances and errors in float32; this module uses float64
(as kitti-odom-eval does). The two differ only when a path distance lands within float32 rounding of a
segment boundary, which moves one segment end by one frame.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from umdepth.config.evaluation import DEVKIT_SEGMENT_LENGTHS, OdometryEvalConfig
from umdepth.data.kitti_poses import ROTATION_TOLERANCE
from umdepth.evaluation.errors import EvaluationInputError

__all__ = [
    "DEVKIT_SEGMENT_LENGTHS",
    "OdometryEvalConfig",
    "as_pose_array",
    "check_rotations",
    "rebase_to_first",
    "umeyama_alignment",
    "align_trajectory",
    "trajectory_distances",
    "segment_errors",
    "absolute_trajectory_error",
    "relative_pose_error",
    "chain_relative_poses",
    "relative_from_absolute",
    "snippet_ate",
    "evaluate_odometry",
]

AlignMode = Literal["7dof", "scale", "6dof", "none"]
Convention = Literal["prev_from_next", "next_from_prev"]


def as_pose_array(poses: Any, name: str = "poses") -> np.ndarray:
    """(N, 4, 4) float64 from (N, 4, 4) or (N, 3, 4) input; checks finiteness."""
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)):
        raise EvaluationInputError(f"{name}: expected poses of shape (N, 4, 4) or (N, 3, 4), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise EvaluationInputError(f"{name}: poses hold non-finite values")
    if arr.shape[1] == 3:
        full = np.zeros((arr.shape[0], 4, 4))
        full[:, :3] = arr
        full[:, 3, 3] = 1.0
        arr = full
    return arr


def check_rotations(poses: np.ndarray, name: str = "poses") -> None:
    """Refuse a pose whose rotation block is not a rotation (see :data:`ROTATION_TOLERANCE`).

    The errors below take the alignment's and the segments' rotations as rigid; a scaled or sheared
    block would be scored without complaint.
    """
    R = poses[:, :3, :3]
    off = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((off > ROTATION_TOLERANCE) | (np.linalg.det(R) < 0))
    if bad.size:
        i = int(bad[0])
        raise EvaluationInputError(
            f"{name}[{i}]: rotation block is not a rotation (max |R^T R - I| = {off[i]:.3g}, "
            f"det {np.linalg.det(R[i]):.3f}; expected orthonormal within {ROTATION_TOLERANCE:g}, det +1); "
            f"{bad.size} of {len(poses)} poses"
        )


def rebase_to_first(poses: np.ndarray) -> np.ndarray:
    """``P_0^{-1} P_i`` for every i: the trajectory expressed in its first camera's frame."""
    return np.linalg.inv(poses[0])[None] @ poses


def umeyama_alignment(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = True
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (or rigid) transform with ``dst ≈ s R src + t`` (Umeyama 1991).

    Reflection-safe: when the SVD's best orthogonal fit has det -1, the smallest singular direction is
    flipped, so R is always a proper rotation.

    Args:
        src: (N, 3) points (the estimate).
        dst: (N, 3) points (GT).
        with_scale: fit the scale s (Sim(3), 7 DoF); otherwise s = 1 (SE(3), 6 DoF).

    Returns:
        (R (3, 3), t (3,), s). When ``src`` has zero spread (all points equal), R = I, s = 1 and
        t = mean(dst) - mean(src): nothing else is observable.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise EvaluationInputError(
            f"umeyama_alignment: expected two (N, 3) point sets, got {src.shape} and {dst.shape}"
        )
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float(np.mean(np.sum(xs * xs, axis=1)))
    if var_s == 0.0:
        return np.eye(3), mu_d - mu_s, 1.0
    cov = xd.T @ xs / src.shape[0]  # (3, 3): sum_i xd_i xs_i^T / N
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rot = (u * sign) @ vt
    scale = float(np.sum(d * sign) / var_s) if with_scale else 1.0
    trans = mu_d - scale * rot @ mu_s
    return rot, trans, scale


def align_trajectory(gt: np.ndarray, pred: np.ndarray, mode: AlignMode = "7dof") -> tuple[np.ndarray, dict[str, Any]]:
    """Align ``pred`` to ``gt`` (both (N, 4, 4)); returns the aligned copy and the fitted parameters.

    ``7dof``/``6dof``: Umeyama over all positions; aligned pose = ``[R R_i | s R t_i + t]``.
    ``scale``: ``s = sum(g . p) / sum(p . p)`` over all positions; aligned = ``[R_i | s t_i]``.
    ``none``: unchanged. Rotations are never scaled, so the aligned poses remain rigid motions.
    """
    out = pred.copy()
    p, g = pred[:, :3, 3], gt[:, :3, 3]
    info: dict[str, Any] = {"align": mode, "scale": 1.0, "rotation": np.eye(3).tolist(), "translation": [0.0, 0.0, 0.0]}
    if mode == "none":
        return out, info
    if mode == "scale":
        denom = float(np.sum(p * p))
        scale = float(np.sum(g * p) / denom) if denom > 0 else 1.0
        out[:, :3, 3] *= scale
        info["scale"] = scale
        return out, info
    if mode not in ("7dof", "6dof"):
        raise EvaluationInputError(f"align: expected one of 7dof, scale, 6dof, none, got {mode!r}")
    rot, trans, scale = umeyama_alignment(p, g, with_scale=(mode == "7dof"))
    out[:, :3, :3] = rot[None] @ pred[:, :3, :3]
    out[:, :3, 3] = scale * p @ rot.T + trans
    info.update(scale=scale, rotation=rot.tolist(), translation=trans.tolist())
    return out, info


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """(N,) cumulative path length along the positions, ``dist[0] = 0`` (devkit ``trajectoryDistances``)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _rotation_angle(mats: np.ndarray) -> np.ndarray:
    """acos(clip((trace(R) - 1) / 2)) of (..., 4, 4) or (..., 3, 3) matrices, radians."""
    tr = mats[..., 0, 0] + mats[..., 1, 1] + mats[..., 2, 2]
    return np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))


def segment_errors(
    gt: np.ndarray,
    pred: np.ndarray,
    lengths: tuple[float, ...] = DEVKIT_SEGMENT_LENGTHS,
    step_frames: int = 10,
    frames: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The devkit's per-segment errors (``calcSequenceErrors``), vectorised.

    Args:
        gt: (N, 4, 4) GT poses. pred: (N, 4, 4) estimated poses (already aligned), or (M, 4, 4) the
            poses of ``frames``.
        lengths: segment lengths in metres. step_frames: spacing of segment starts.
        frames: (M,) increasing GT frame indices that ``pred`` holds; None: every frame. Segments are
            found on the whole GT and kept when both their ends are held (kitti-odom-eval).

    Returns:
        ``first`` (S,) start frames, ``last`` (S,) end frames, ``length`` (S,) L,
        ``t`` (S,) |E_t| / L (unit-less), ``r`` (S,) rotation angle / L (rad per metre). S may be 0.
        Order: by start frame, then by length (the devkit's loop order).
    """
    dist = trajectory_distances(gt)
    starts = np.arange(0, gt.shape[0], step_frames)
    lens = np.asarray(lengths, dtype=np.float64)
    # first j with dist[j] > dist[start] + L; dist is non-decreasing, so this equals the devkit's scan from start.
    last = np.searchsorted(dist, dist[starts][:, None] + lens[None, :], side="right")  # (F, L)
    first = np.broadcast_to(starts[:, None], last.shape)
    length = np.broadcast_to(lens[None, :], last.shape)
    ok = last < gt.shape[0]
    first, last, length = first[ok], last[ok], length[ok]
    at = np.arange(gt.shape[0])  # where each GT frame's pose is in pred (-1: not held)
    if frames is not None:
        at = np.full(gt.shape[0], -1)
        at[np.asarray(frames)] = np.arange(len(frames))
        held = (at[first] >= 0) & (at[last] >= 0)
        first, last, length = first[held], last[held], length[held]
    if first.size == 0:
        empty = np.zeros(0)
        return {"first": first.astype(np.int64), "last": last.astype(np.int64), "length": empty, "t": empty, "r": empty}
    delta_gt = np.linalg.inv(gt[first]) @ gt[last]
    delta_pred = np.linalg.inv(pred[at[first]]) @ pred[at[last]]
    err = np.linalg.inv(delta_pred) @ delta_gt
    t = np.linalg.norm(err[:, :3, 3], axis=1) / length
    r = _rotation_angle(err) / length
    return {"first": first.astype(np.int64), "last": last.astype(np.int64), "length": length.copy(), "t": t, "r": r}


def absolute_trajectory_error(gt: np.ndarray, pred: np.ndarray) -> float:
    """RMSE of the position differences, ``sqrt(mean_i |g_i - p_i|^2)`` (metres)."""
    d = gt[:, :3, 3] - pred[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def relative_pose_error(gt: np.ndarray, pred: np.ndarray) -> tuple[float, float]:
    """Mean translation (m) and rotation (deg) error of the frame-to-frame motions.

    Per step i: ``E_i = (G_i^{-1} G_{i+1})^{-1} (P_i^{-1} P_{i+1})``; returns the means over i of
    ``|E_t|`` and of the rotation angle of E in degrees.
    """
    if gt.shape[0] < 2:
        return float("nan"), float("nan")
    rel_g = np.linalg.inv(gt[:-1]) @ gt[1:]
    rel_p = np.linalg.inv(pred[:-1]) @ pred[1:]
    err = np.linalg.inv(rel_g) @ rel_p
    return float(np.mean(np.linalg.norm(err[:, :3, 3], axis=1))), float(np.degrees(np.mean(_rotation_angle(err))))


def chain_relative_poses(
    rel: np.ndarray, convention: Convention = "prev_from_next", start: np.ndarray | None = None
) -> np.ndarray:
    """Absolute camera-to-world poses from consecutive relative poses.

    Conventions (``rel[i]`` relates frames i and i+1; points are column vectors, ``x_a = T_{a from b} x_b``):

    - ``"prev_from_next"``: ``rel[i] = T_{i from i+1}``, mapping points of camera i+1 into camera i
      (equivalently: the pose of camera i+1 in camera i). This is what the pose network gives for a
      target frame t and its previous frame t-1 in the monodepth2/ManyDepth warp, where
      ``cam_T_cam`` maps target-camera points into the source camera: ``T_{t-1 from t}``.
      Composition: ``P_{i+1} = P_i @ rel[i]``.
    - ``"next_from_prev"``: ``rel[i] = T_{i+1 from i}`` (the network's output for the pair with the
      *next* frame as source, and what monodepth2's ``evaluate_pose.py`` feeds for frames [0, 1]).
      Composition: ``P_{i+1} = P_i @ inv(rel[i])``.

    Args:
        rel: (N - 1, 4, 4) or (N - 1, 3, 4) relative poses.
        convention: see above.
        start: (4, 4) pose of frame 0 (default identity).

    Returns:
        (N, 4, 4) camera-to-world poses ``T_{world from i}``; ``out[0] = start``.
    """
    r = as_pose_array(rel, "rel") if np.asarray(rel).size else np.zeros((0, 4, 4))
    if convention == "next_from_prev":
        r = np.linalg.inv(r) if r.shape[0] else r
    elif convention != "prev_from_next":
        raise EvaluationInputError(f"convention: expected 'prev_from_next' or 'next_from_prev', got {convention!r}")
    out = np.empty((r.shape[0] + 1, 4, 4))
    out[0] = np.eye(4) if start is None else as_pose_array(np.asarray(start)[None], "start")[0]
    for i in range(r.shape[0]):  # a sequential product: each pose depends on the previous one
        out[i + 1] = out[i] @ r[i]
    return out


def relative_from_absolute(poses: np.ndarray, convention: Convention = "prev_from_next") -> np.ndarray:
    """Inverse of :func:`chain_relative_poses`: (N - 1, 4, 4) relative poses of a trajectory."""
    p = as_pose_array(poses)
    rel = np.linalg.inv(p[:-1]) @ p[1:]  # T_{i from i+1}
    if convention == "next_from_prev":
        return np.linalg.inv(rel)
    if convention != "prev_from_next":
        raise EvaluationInputError(f"convention: expected 'prev_from_next' or 'next_from_prev', got {convention!r}")
    return rel


def snippet_ate(gt: np.ndarray, pred: np.ndarray, snippet_frames: int = 5) -> tuple[float, float]:
    """monodepth2's (SfMLearner's) snippet ATE: mean and std over all snippets of ``snippet_frames`` frames.

    As in monodepth2's ``evaluate_pose.py``: local motions ``L_k = (P_k^{-1} P_{k+1})^{-1}`` of both
    trajectories; for every start i in [0, N - 1) the snippet ``L[i : i + snippet_frames - 1]`` (shorter
    at the end of the sequence) is chained from the identity by right-multiplication (positions of
    ``I, L_i, L_i L_{i+1}, ...``), the estimate is shifted onto the GT's first point and scaled by
    ``s = sum(g . p) / sum(p . p)``; the snippet error is ``sqrt(sum |s p - g|^2) / n_points``
    (sic: the reference divides the root of the sum by the point count, not a true RMSE).
    The chaining applies GT and estimate alike, so the number is the community's. From raw pose-net
    outputs, first build the trajectory with :func:`chain_relative_poses` in their convention
    (monodepth2's ``evaluate_pose.py`` outputs for frames [k, k+1] are ``next_from_prev``).

    Args:
        gt: (N, 4, 4) GT camera-to-world poses. pred: (N, 4, 4) estimated camera-to-world poses.
        snippet_frames: frames per snippet (monodepth2: 5).

    Returns:
        (mean, std) over snippets in metres; NaN for fewer than 2 frames.
    """
    n = gt.shape[0]
    if n < 2:
        return float("nan"), float("nan")
    loc_g = np.linalg.inv(np.linalg.inv(gt[:-1]) @ gt[1:])  # (N-1, 4, 4)
    loc_p = np.linalg.inv(np.linalg.inv(pred[:-1]) @ pred[1:])
    m = n - 1  # number of snippets = number of local motions
    k = snippet_frames - 1
    starts = np.arange(m)
    cg = np.broadcast_to(np.eye(4), (m, 4, 4)).copy()
    cp = cg.copy()
    xyz_g = np.zeros((m, k + 1, 3))
    xyz_p = np.zeros((m, k + 1, 3))
    npts = np.ones(m, dtype=np.int64)
    for j in range(k):  # chain snippets in lockstep: snippet i takes motion i + j at step j
        idx = starts + j
        live = idx < m
        cg[live] = cg[live] @ loc_g[idx[live]]
        cp[live] = cp[live] @ loc_p[idx[live]]
        xyz_g[live, j + 1] = cg[live, :3, 3]
        xyz_p[live, j + 1] = cp[live, :3, 3]
        npts[live] += 1
    valid = np.arange(k + 1)[None, :] < npts[:, None]  # (m, k+1) points that exist in each snippet
    xyz_p = xyz_p + (xyz_g[:, :1] - xyz_p[:, :1])  # first points coincide (both at the origin anyway)
    xyz_g = np.where(valid[..., None], xyz_g, 0.0)
    xyz_p = np.where(valid[..., None], xyz_p, 0.0)
    num = np.sum(xyz_g * xyz_p, axis=(1, 2))
    den = np.sum(xyz_p * xyz_p, axis=(1, 2))
    scale = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)  # a motionless snippet: any scale, same error
    err = xyz_p * scale[:, None, None] - xyz_g
    ates = np.sqrt(np.sum(err * err, axis=(1, 2))) / npts
    return float(np.mean(ates)), float(np.std(ates))


def _held_frames(frames: Any, n_gt: int, n_pred: int) -> np.ndarray:
    """(M,) int64 frame indices of an estimate with M poses, checked against a GT of N poses."""
    f = np.asarray(frames)
    if f.ndim != 1 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise EvaluationInputError(f"frames: expected a 1-D array of integer frame indices, got {f.dtype} {f.shape}")
    if f.shape[0] != n_pred:
        raise EvaluationInputError(f"frames: {f.shape[0]} frame indices for {n_pred} poses of pred")
    if f.size and (f[0] < 0 or np.any(np.diff(f) <= 0)):
        raise EvaluationInputError("frames: expected increasing frame indices, each >= 0 and held once")
    if f.size and f[-1] >= n_gt:
        raise EvaluationInputError(
            f"frames: frame {int(f[-1])} is past the end of gt ({n_gt} poses, frames 0-{n_gt - 1})"
        )
    return f.astype(np.int64)


def evaluate_odometry(
    gt_poses: Any, pred_poses: Any, config: OdometryEvalConfig | None = None, *, frames: Any = None
) -> dict[str, Any]:
    """Full KITTI odometry evaluation of one sequence.

    Args:
        gt_poses: (N, 4, 4) or (N, 3, 4) GT camera-to-world poses.
        pred_poses: (N, 4, 4) or (N, 3, 4) estimated camera-to-world poses (e.g. chained network
            output), or (M, ...) the poses of ``frames``.
        config: alignment mode, segment lengths, start spacing.
        frames: (M,) increasing GT frame indices the estimate holds (a frame-index pose file,
            :func:`umdepth.data.kitti_poses.read_pose_file`); None: every frame. See the module
            docstring for what is evaluated then.

    Returns:
        JSON-ready dict: ``t_err`` (%), ``r_err`` (deg/100 m), ``ate`` (m), ``rpe_trans`` (m/frame),
        ``rpe_rot`` (deg/frame), ``ate_5frame`` and ``ate_5frame_std`` (m, monodepth2 snippets),
        ``align``, ``scale`` (alignment scale), ``n_frames`` (evaluated), ``n_gt_frames``,
        ``n_segments``, ``gt_path_length`` (m), ``per_length`` ({"100": {"t_err", "r_err",
        "n_segments"}, ...}), ``warnings`` (list of str). When no segment fits (a short sequence),
        ``t_err``/``r_err`` are NaN and ``warnings`` says why.

    Raises:
        EvaluationInputError: shapes differ, fewer than 2 poses, non-finite values, a rotation
            block that is not a rotation (:func:`check_rotations`), or ``frames`` that do not fit.
    """
    cfg = config or OdometryEvalConfig()
    gt = as_pose_array(gt_poses, "gt")
    pred = as_pose_array(pred_poses, "pred")
    check_rotations(gt, "gt")
    check_rotations(pred, "pred")
    if frames is None:
        if gt.shape[0] != pred.shape[0]:
            raise EvaluationInputError(
                f"gt has {gt.shape[0]} poses but pred has {pred.shape[0]}: trajectories must have equal length"
            )
        held = np.arange(gt.shape[0])
    else:
        held = _held_frames(frames, gt.shape[0], pred.shape[0])
    if held.shape[0] < 2:
        raise EvaluationInputError(f"{'gt' if frames is None else 'pred'}: need at least 2 poses, got {held.shape[0]}")
    warnings: list[str] = []
    # the whole GT re-based at the first held frame: its path distances place the segments
    gt_r, pred_r = np.linalg.inv(gt[held[0]])[None] @ gt, rebase_to_first(pred)
    gt_held = gt_r[held]
    if cfg.align in ("7dof", "scale") and float(np.sum(pred_r[:, :3, 3] ** 2)) == 0.0:
        warnings.append("estimated trajectory has no translation: alignment scale left at 1")
    aligned, info = align_trajectory(gt_held, pred_r, cfg.align)
    seg = segment_errors(gt_r, aligned, tuple(cfg.segment_lengths), cfg.step_frames, None if frames is None else held)
    path = float(trajectory_distances(gt_r)[-1])
    nan = float("nan")
    if seg["t"].size:
        t_err = float(100.0 * np.mean(seg["t"]))
        r_err = float(np.degrees(np.mean(seg["r"])) * 100.0)
    else:
        t_err = r_err = nan
        if path > min(cfg.segment_lengths):
            warnings.append(f"no segment has both its ends among the {held.shape[0]} held frames; t_err/r_err are NaN")
        else:
            warnings.append(
                f"no segment fits: GT path length {path:.2f} m does not exceed the shortest segment length "
                f"{min(cfg.segment_lengths):g} m; t_err/r_err are NaN (pass shorter segment_lengths)"
            )
    per_length: dict[str, Any] = {}
    for length in cfg.segment_lengths:
        sel = seg["length"] == length
        per_length[f"{length:g}"] = {
            "t_err": float(100.0 * np.mean(seg["t"][sel])) if sel.any() else nan,
            "r_err": float(np.degrees(np.mean(seg["r"][sel])) * 100.0) if sel.any() else nan,
            "n_segments": int(sel.sum()),
        }
    rpe_t, rpe_r = relative_pose_error(gt_held, aligned)
    if np.all(np.diff(held) == 1):
        ate5, ate5_std = snippet_ate(gt[held], pred, cfg.snippet_frames)
    else:
        ate5 = ate5_std = nan
        warnings.append(
            f"the {cfg.snippet_frames}-frame snippet ATE needs consecutive frames; the estimate skips "
            f"{int(held[-1] - held[0] + 1 - held.shape[0])}: ate_5frame is NaN"
        )
    return {
        "t_err": t_err,
        "r_err": r_err,
        "ate": absolute_trajectory_error(gt_held, aligned),
        "rpe_trans": rpe_t,
        "rpe_rot": rpe_r,
        "ate_5frame": ate5,
        "ate_5frame_std": ate5_std,
        "align": cfg.align,
        "scale": float(info["scale"]),
        "n_frames": int(held.shape[0]),
        "n_gt_frames": int(gt.shape[0]),
        "n_segments": int(seg["t"].size),
        "gt_path_length": path,
        "segment_lengths": [float(x) for x in cfg.segment_lengths],
        "per_length": per_length,
        "warnings": warnings,
    }
