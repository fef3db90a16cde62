"""Vectorised ray casting of analytic primitives (yaw-oriented boxes, vertical cylinders, spheres).

Rays share one origin (a pinhole camera or a spinning LiDAR) and are laid out on a 2D grid. For
each primitive the caster works out the grid rectangle its rays can hit (for a pinhole: the
bounding box of its projected, near-plane-clipped corners; for a LiDAR: its azimuth span and a
conservative elevation span) and tests only those rays, updating a z-buffer in place. Primitives
run front to back and one is skipped outright when everything in its rectangle is already nearer
than its nearest possible hit. The ray parameter ``t`` is the z-buffer value: with pinhole rays
``K^-1 (u, v, 1)`` it is the camera z-depth, with unit LiDAR rays the range.

A ray exactly parallel to a box face (a direction component of exactly 0 in the box frame, e.g.
the horizon row of a level camera) gets a 1e-20 component instead, which keeps the slab test exact.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from umdepth.data.synthetic.primitives import SHAPE_BOX, SHAPE_CYLINDER, Primitives

__all__ = ["RayGrid", "pinhole_rects", "spherical_rects", "trace_primitives"]

_TINY = 1e-20
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(_CORNERS[a] != _CORNERS[b]) == 1])


class RayGrid:
    """World-frame ray directions on an (R, C) grid, with the per-ray terms the kernels reuse
    (computed on first use, so a grid that only boxes see never pays for the sphere terms).

    Attributes:
        origin: (3,) float64 world origin of every ray.
        dx, dy, dz: (R, C) float32 direction components (not necessarily unit length).
    """

    def __init__(self, origin: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray):
        self.origin, self.dx, self.dy, self.dz = origin, dx, dy, dz

    @cached_property
    def idz(self) -> np.ndarray:
        # a ray exactly parallel to the z slabs (dz == 0: the horizon row of a level camera) gets a
        # tiny dz instead, so 1/dz stays finite and the slab test decides inside/outside correctly
        return (1.0 / np.where(self.dz == 0, np.float32(_TINY), self.dz)).astype(np.float32)

    @cached_property
    def aidz(self) -> np.ndarray:
        return np.abs(self.idz)

    @cached_property
    def axy(self) -> np.ndarray:
        return self.dx * self.dx + self.dy * self.dy

    @cached_property
    def iaxy(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return (1.0 / self.axy).astype(np.float32)

    @cached_property
    def dd(self) -> np.ndarray:
        return self.axy + self.dz * self.dz

    @cached_property
    def idd(self) -> np.ndarray:
        return (1.0 / self.dd).astype(np.float32)

    def lean(self) -> "RayGrid":
        """The same rays without the cached per-ray terms (what a stored frame needs)."""
        return RayGrid(self.origin, self.dx, self.dy, self.dz)

    @property
    def shape(self) -> tuple[int, int]:
        return self.dx.shape  # type: ignore[return-value]

    @staticmethod
    def from_directions(origin: np.ndarray, dirs: np.ndarray) -> "RayGrid":
        """From (3, R, C) world directions."""
        d = np.asarray(dirs, dtype=np.float32)
        return RayGrid(
            np.asarray(origin, dtype=np.float64),
            np.ascontiguousarray(d[0]),
            np.ascontiguousarray(d[1]),
            np.ascontiguousarray(d[2]),
        )

    @staticmethod
    def rotated(origin: np.ndarray, R: np.ndarray, rays: np.ndarray) -> "RayGrid":
        """From (3, R, C) sensor-frame rays and the sensor-to-world rotation ``R`` (3, 3)."""
        r = np.asarray(R, dtype=np.float32)
        # explicit sums: tensordot/BLAS on a 3-row operand is many times slower than 9 fused passes
        out = []
        for i in range(3):
            a = rays[0] * r[i, 0]
            a += rays[1] * r[i, 1]
            a += rays[2] * r[i, 2]
            out.append(a)
        return RayGrid(np.asarray(origin, dtype=np.float64), *out)


def _corners(center_rel: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(N, 8, 3) world-frame corners relative to the ray origin."""
    local = _CORNERS[None] * half[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return center_rel[:, None, :] + np.stack([x, y, local[..., 2]], axis=-1)


def pinhole_rects(
    center_rel: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    R_world_cam: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    near: float = 0.05,
    margin: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel rectangles that can see each primitive, for a pinhole camera.

    Args:
        center_rel: (N, 3) primitive centres minus the camera centre (world axes).
        yaw, half: (N,), (N, 3) the primitives' yaw and half extents.
        R_world_cam: (3, 3) camera-to-world rotation. K: (3, 3) intrinsics. shape: (H, W).
        near: near-plane depth for clipping. margin: pixels added around each rectangle.

    Returns:
        rects: (N, 4) int64 (row0, row1, col0, col1), end-exclusive; valid: (N,) bool (non-empty and
        in front); zmin: (N,) float64 lower bound of the depth of any hit.
    """
    n = center_rel.shape[0]
    h, w = shape
    if n == 0:
        return np.zeros((0, 4), np.int64), np.zeros(0, bool), np.zeros(0)
    cam = _corners(center_rel, yaw, half) @ R_world_cam  # (N, 8, 3): row vectors times R = (R^T x)^T
    z = cam[..., 2]
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za > near) != (zb > near)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(crosses, (near - za) / (zb - za), 0.0)
    clip = a + lam[..., None] * (b - a)
    clip[..., 2] = near
    pts = np.concatenate([cam, clip], axis=1)  # (N, 20, 3)
    ok = np.concatenate([z > near, crosses], axis=1)
    zz = np.where(ok, pts[..., 2], 1.0)
    u = K[0, 0] * pts[..., 0] / zz + K[0, 1] * pts[..., 1] / zz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
    inf = np.inf
    umin = np.where(ok, u, inf).min(1)
    umax = np.where(ok, u, -inf).max(1)
    vmin = np.where(ok, v, inf).min(1)
    vmax = np.where(ok, v, -inf).max(1)
    valid = ok.any(1)
    with np.errstate(invalid="ignore"):
        c0 = np.clip(np.floor(np.nan_to_num(umin, posinf=w, neginf=0)) - margin, 0, w)
        c1 = np.clip(np.ceil(np.nan_to_num(umax, posinf=w, neginf=0)) + 1 + margin, 0, w)
        r0 = np.clip(np.floor(np.nan_to_num(vmin, posinf=h, neginf=0)) - margin, 0, h)
        r1 = np.clip(np.ceil(np.nan_to_num(vmax, posinf=h, neginf=0)) + 1 + margin, 0, h)
    rects = np.stack([r0, r1, c0, c1], axis=1).astype(np.int64)
    valid &= (rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])
    zmin = np.maximum(np.where(z > near, z, inf).min(1), near)
    zmin = np.where(np.any(z <= near, axis=1), near, zmin)
    return rects, valid, zmin


def spherical_rects(
    center_rel: np.ndarray,
    yaw: np.ndarray,
    half: np.ndarray,
    R_world_sensor: np.ndarray,
    elevations: np.ndarray,
    az0: float,
    az_step: float,
    n_az: int,
) -> tuple[list[list[tuple[int, int, int, int]]], np.ndarray]:
    """Grid rectangles that can see each primitive, for a spinning LiDAR.

    The grid's rows are the beams (``elevations`` in rad, strictly decreasing) and its columns the
    azimuths ``az0 + k * az_step`` (k < n_az) about the sensor's z axis. The azimuth span comes from
    the corners (exact for a convex body the z axis does not pierce); the elevation span is bounded
    conservatively from the nearest and farthest horizontal distance of the bounding cylinder.

    Returns:
        rects: per primitive a list of (row0, row1, col0, col1) end-exclusive (two when the span
        wraps through az0; empty when no beam can hit); tmin: (N,) lower bound of the hit range.
    """
    n = center_rel.shape[0]
    if n == 0:
        return [], np.zeros(0)
    sen = _corners(center_rel, yaw, half) @ R_world_sensor  # (N, 8, 3) in sensor axes
    c_sen = center_rel @ R_world_sensor
    az_c = np.arctan2(c_sen[:, 1], c_sen[:, 0])
    rel = np.angle(np.exp(1j * (np.arctan2(sen[..., 1], sen[..., 0]) - az_c[:, None])))
    amin, amax = az_c + rel.min(1), az_c + rel.max(1)
    rho_c = np.hypot(c_sen[:, 0], c_sen[:, 1])
    r_xy = np.linalg.norm(half, axis=1)  # bounding sphere radius: conservative for any tilt
    rho_min = np.maximum(rho_c - r_xy, 0.05)
    rho_max = rho_c + r_xy
    pierced = rho_c <= r_xy  # the sensor axis may pass through: all azimuths
    full_az = pierced | (amax - amin > np.pi)
    zmin, zmax = sen[..., 2].min(1), sen[..., 2].max(1)
    el_hi = np.arctan2(zmax, np.where(zmax > 0, rho_min, rho_max))
    el_lo = np.arctan2(zmin, np.where(zmin > 0, rho_max, rho_min))
    neg = -elevations  # ascending
    eps = 1e-4
    r0 = np.searchsorted(neg, -el_hi - eps, side="left")
    r1 = np.searchsorted(neg, -el_lo + eps, side="right")
    k0 = np.floor((amin - az0) / az_step).astype(np.int64) - 1
    k1 = np.ceil((amax - az0) / az_step).astype(np.int64) + 2
    out: list[list[tuple[int, int, int, int]]] = []
    for i in range(n):
        a, b = int(r0[i]), int(r1[i])
        if b <= a:
            out.append([])
            continue
        if full_az[i] or k1[i] - k0[i] >= n_az:
            out.append([(a, b, 0, n_az)])
            continue
        lo, hi = int(k0[i]) % n_az, int(k0[i]) % n_az + int(k1[i] - k0[i])
        out.append([(a, b, lo, hi)] if hi <= n_az else [(a, b, lo, n_az), (a, b, 0, hi - n_az)])
    tmin = np.maximum(np.linalg.norm(center_rel, axis=1) - np.linalg.norm(half, axis=1), 0.0)
    return out, tmin


def _box_t(dx, dy, idz, aidz, ox, oy, oz, c, s, hx, hy, hz):
    """Entry and exit parameters of rays against a yaw-rotated box (slab method, box frame)."""
    ix = dx * c
    ix += dy * s
    ix += _TINY  # an exactly parallel ray (0) would make 1/0 and NaNs; 1e-20 keeps the slab test exact
    np.reciprocal(ix, out=ix)
    iy = dy * c
    iy -= dx * s
    iy += _TINY
    np.reciprocal(iy, out=iy)
    a = ix * ox
    b = np.abs(ix)
    b *= hx
    near = a + b  # -(t_near_x)
    far = b - a
    a = iy * oy
    b = np.abs(iy)
    b *= hy
    np.minimum(near, a + b, out=near)
    b -= a
    np.minimum(far, b, out=far)
    a = idz * oz
    b = aidz * hz
    np.minimum(near, a + b, out=near)
    b -= a
    np.minimum(far, b, out=far)
    np.negative(near, out=near)
    return near, far


def trace_primitives(
    grid: RayGrid, prims: Primitives, rects: list, tmin: np.ndarray, zbuf: np.ndarray, pid: np.ndarray
) -> int:
    """Intersect the rays with the primitives, updating ``zbuf`` (nearest t) and ``pid`` in place.

    Args:
        grid: the rays. prims: N primitives (world frame).
        rects: per primitive a list of (row0, row1, col0, col1) rectangles of rays to test.
        tmin: (N,) lower bound of each primitive's hit parameter (front-to-back order and skipping).
        zbuf: (R, C) float32, initialised to inf (or to an earlier pass). pid: (R, C) int32.

    Returns:
        The number of primitives actually tested.
    """
    rel = prims.center - grid.origin
    cy_, sy_ = np.cos(prims.yaw), np.sin(prims.yaw)
    # box-frame ray origin: R(yaw)^T (0 - centre)
    ox = -(cy_ * rel[:, 0] + sy_ * rel[:, 1])
    oy = sy_ * rel[:, 0] - cy_ * rel[:, 1]
    cols = [
        prims.shape.tolist(),
        rel.tolist(),
        prims.half.tolist(),
        cy_.tolist(),
        sy_.tolist(),
        ox.tolist(),
        oy.tolist(),
    ]
    with np.errstate(divide="ignore", invalid="ignore"):
        return _trace_loop(grid, rects, tmin, zbuf, pid, cols)


def _trace_loop(grid, rects, tmin, zbuf, pid, cols) -> int:
    tested = 0
    for k in np.argsort(tmin, kind="stable").tolist():
        shape, (cx, cy, cz), (hx, hy, hz), c, s, oxk, oyk = (col[k] for col in cols)
        tk = float(tmin[k])
        for r0, r1, c0, c1 in rects[k]:
            zb = zbuf[r0:r1, c0:c1]
            if zb.max() <= tk:
                continue
            tested += 1
            dx, dy = grid.dx[r0:r1, c0:c1], grid.dy[r0:r1, c0:c1]
            if shape == SHAPE_BOX:
                t, tf = _box_t(dx, dy, grid.idz[r0:r1, c0:c1], grid.aidz[r0:r1, c0:c1], oxk, oyk, -cz, c, s, hx, hy, hz)
                hit = t < zb
                hit &= t > 0
                hit &= t <= tf
            elif shape == SHAPE_CYLINDER:
                t, hit = _cylinder_t(grid, (r0, r1, c0, c1), dx, dy, cx, cy, cz, hx, hz, zb)
            else:
                t, hit = _sphere_t(grid, (r0, r1, c0, c1), dx, dy, cx, cy, cz, hx, zb)
            np.copyto(zb, t, where=hit)
            np.copyto(pid[r0:r1, c0:c1], k, where=hit)
    return tested


def _cylinder_t(grid, rect, dx, dy, cx, cy, cz, r, hz, zb):
    r0, r1, c0, c1 = rect
    b = dx * cx
    b += dy * cy
    disc = b * b
    disc -= grid.axy[r0:r1, c0:c1] * (cx * cx + cy * cy - r * r)
    side = disc >= 0
    np.sqrt(np.maximum(disc, 0, out=disc), out=disc)
    t = b - disc
    t *= grid.iaxy[r0:r1, c0:c1]
    dz = grid.dz[r0:r1, c0:c1]
    z = t * dz
    side &= z >= cz - hz
    side &= z <= cz + hz
    side &= t > 0
    top = cz + hz
    if top < 0:  # the top cap faces the origin
        tt = grid.idz[r0:r1, c0:c1] * top
        px = tt * dx - cx
        py = tt * dy - cy
        cap = (px * px + py * py <= r * r) & (tt > 0) & ~side
        t = np.where(cap, tt, t)
        side |= cap
    side &= t < zb
    return t, side


def _sphere_t(grid, rect, dx, dy, cx, cy, cz, r, zb):
    r0, r1, c0, c1 = rect
    b = dx * cx
    b += dy * cy
    b += grid.dz[r0:r1, c0:c1] * cz
    disc = b * b
    disc -= grid.dd[r0:r1, c0:c1] * (cx * cx + cy * cy + cz * cz - r * r)
    hit = disc >= 0
    np.sqrt(np.maximum(disc, 0, out=disc), out=disc)
    t = b - disc
    t *= grid.idd[r0:r1, c0:c1]
    hit &= t > 0
    hit &= t < zb
    return t, hit
