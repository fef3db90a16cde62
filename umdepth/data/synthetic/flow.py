"""True optical flow between two frames of one camera, from rendered depth and known motions.

A pixel of frame i with depth z is lifted to the camera point ``z K^-1 (u, v, 1)``, moved by the
transform that carries its surface from time i to time j, and projected into frame j:

- static surfaces: ``T_ji = P_j^-1 P_i`` (camera poses ``P = world_from_camera``);
- a vehicle k: ``P_j^-1 M_k(t_j) M_k(t_i)^-1 P_i`` (``M_k = world_from_object``);
- the hood (rigid with the camera): identity;
- sky (at infinity): only the rotation of ``T_ji`` acts on the ray direction.

On static surfaces this is the paper's rigid flow (eq. (11)) evaluated with the true depth and
pose; on vehicles it is the true motion that the flow network of eq. (10) estimates, so with
these two the motion mask of eq. (12) marks exactly the independently moving pixels.

A flow vector is *valid* when its end point lies inside frame j, in front of the camera, and is
not occluded there: the inverse depth of frame j, bilinearly interpolated at the end point, must
match ``1 / z_j`` within ``rel_tol`` (inverse depth is affine in the pixel coordinates on a plane,
so the interpolation is exact on each face; it fails across depth edges, which is conservative).
"""

from __future__ import annotations

import numpy as np

__all__ = ["true_flow", "bilinear"]


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` (H, W[, C]) at float pixel coordinates (clamped to the image)."""
    h, w = img.shape[:2]
    u = np.clip(u, 0.0, w - 1.0)
    v = np.clip(v, 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u).astype(np.int64), w - 2)
    v0 = np.minimum(np.floor(v).astype(np.int64), h - 2)
    fu, fv = u - u0, v - v0
    if img.ndim == 3:
        fu, fv = fu[..., None], fv[..., None]
    a = img[v0, u0] * (1 - fu) + img[v0, u0 + 1] * fu
    b = img[v0 + 1, u0] * (1 - fu) + img[v0 + 1, u0 + 1] * fu
    return a * (1 - fv) + b * fv


def true_flow(
    K: np.ndarray,
    depth_i: np.ndarray,
    motion_id: np.ndarray,
    transforms: np.ndarray,
    depth_j: np.ndarray,
    rel_tol: float = 0.015,
    abs_tol: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Flow of every pixel of frame i into frame j and its validity.

    Args:
        K: (3, 3) intrinsics. depth_i, depth_j: (H, W) z-depths of frames i and j (inf = sky).
        motion_id: (H, W) int index into ``transforms`` of the motion of each pixel's surface.
        transforms: (T, 4, 4) camera_j <- camera_i transforms (T_ji of static points, of a vehicle, ...).
            Sky pixels use only the rotation of their transform.
        rel_tol, abs_tol: tolerance of the inverse-depth occlusion test.

    Returns:
        flow: (H, W, 2) float32 (du, dv) in pixels; valid: (H, W) bool.
    """
    h, w = depth_i.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    uu, vv = uu.ravel(), vv.ravel()
    k_inv = np.linalg.inv(K)
    # explicit 3x3 algebra throughout: BLAS on (3, N) operands spins up threads for nothing
    ray = [k_inv[r, 0] * uu + k_inv[r, 1] * vv + k_inv[r, 2] for r in range(3)]
    z = depth_i.ravel().astype(np.float64)
    sky = ~np.isfinite(z)
    scale = np.where(sky, 1.0, z)
    pts = [c * scale for c in ray]
    mid = motion_id.ravel()
    out = [np.empty(h * w) for _ in range(3)]
    for m in np.unique(mid):
        sel = np.flatnonzero(mid == m)
        T = transforms[m]
        p = [c[sel] for c in pts]
        shift = np.where(sky[sel], 0.0, 1.0)  # directions at infinity only rotate
        for r in range(3):
            out[r][sel] = T[r, 0] * p[0] + T[r, 1] * p[1] + T[r, 2] * p[2] + T[r, 3] * shift
    zj = out[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = [K[r, 0] * out[0] + K[r, 1] * out[1] + K[r, 2] * out[2] for r in range(3)]
        uj, vj = proj[0] / proj[2], proj[1] / proj[2]
    flow = np.stack([uj - uu, vj - vv], axis=1).reshape(h, w, 2).astype(np.float32)
    front = zj > 1e-3
    eps = 1e-6  # round-off of the identity warp must not push border pixels out
    inside = front & (uj >= -eps) & (uj <= w - 1 + eps) & (vj >= -eps) & (vj <= h - 1 + eps)
    inv_j = np.where(np.isfinite(depth_j), 1.0 / np.maximum(depth_j, 1e-6), 0.0)
    sample = bilinear(inv_j, np.where(inside, uj, 0.0), np.where(inside, vj, 0.0))
    with np.errstate(divide="ignore"):
        expect = np.where(sky, 0.0, 1.0 / np.maximum(zj, 1e-6))
    agree = np.abs(sample - expect) <= rel_tol * expect + abs_tol
    valid = (inside & agree).reshape(h, w)
    flow[~np.isfinite(flow)] = 0.0
    return flow, valid
