"""Ray casting of the ground: a road at z = 0 with raised sidewalks (a two-level height field).

In road coordinates the sidewalk region is ``d`` beyond either kerb line and outside every cross
street's carriageway; it stands ``kerb_height`` above the road. A ray going down first meets the
plane ``z = kerb_height`` at ``q``: above a sidewalk it hits the sidewalk there. Otherwise it goes
on to the road plane at ``p``: over the road it hits the road there; if ``p`` is under a sidewalk,
the ray entered the sidewalk's vertical kerb face between ``q`` and ``p``, found by interpolating the
road coordinates linearly along that short segment (an approximation that is at most a few
millimetres off for the bends used here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from umdepth.data.synthetic.road import CrossSection, RoadCurve

__all__ = ["GroundHits", "trace_ground", "GROUND_ROAD", "GROUND_TOP", "GROUND_KERB", "GROUND_FAR"]

GROUND_ROAD, GROUND_TOP, GROUND_KERB, GROUND_FAR = 0, 1, 2, 3


@dataclass
class GroundHits:
    """Ground hits of a subset of rays.

    Attributes:
        index: (M,) flat index of the ray. t: (M,) float32 ray parameter. kind: (M,) int8 GROUND_*.
        s, d: (M,) float64 road coordinates of the hit. x, y, z: (M,) float64 world position.
        normal: (M, 3) float32 world normal (up, or horizontal on a kerb face).
    """

    index: np.ndarray
    t: np.ndarray
    kind: np.ndarray
    s: np.ndarray
    d: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    normal: np.ndarray

    def band(self, lo: int, hi: int) -> "GroundHits":
        """The hits of rays ``lo <= index < hi``, re-indexed from ``lo`` (``index`` is sorted)."""
        a, b = np.searchsorted(self.index, [lo, hi])
        return GroundHits(self.index[a:b] - lo, *(getattr(self, f)[a:b] for f in list(self.__dataclass_fields__)[1:]))


def _sidewalk(road: RoadCurve, xs: CrossSection, s: np.ndarray, d: np.ndarray) -> np.ndarray:
    return ((d < xs.kerb_right) | (d > xs.kerb_left)) & ~road.in_cross_street(s)


def _crossing(a: np.ndarray, b: np.ndarray, level: float) -> np.ndarray:
    """Fraction along a->b where the linear interpolation crosses ``level`` (clipped to [0, 1])."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (level - a) / (b - a)
    return np.clip(np.nan_to_num(lam, nan=0.0), 0.0, 1.0)


def _osculating_guess(road: RoadCurve, s0: float, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Arc length of points measured on the osculating circle of the road at ``s0`` (exact where the
    curvature is constant between ``s0`` and the point): a starting point that Newton refines in 1-2 steps."""
    x0, y0, th0, k0 = (float(v) for v in road.eval(np.array(s0)))
    ex, ey = px - x0, py - y0
    a = ex * np.cos(th0) + ey * np.sin(th0)
    if abs(k0) < 1e-7:
        return s0 + a
    b = ey * np.cos(th0) - ex * np.sin(th0)
    return s0 + np.arctan2(k0 * a, 1.0 - k0 * b) / k0


def _kerb_faces(
    road: RoadCurve, xs: CrossSection, sq: np.ndarray, dq: np.ndarray, sp: np.ndarray, dp: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a ray segment from q (over the carriageway, at kerb height) to p (under a sidewalk, at
    road level) enters the sidewalk's kerb face, and that face's normal.

    The point is inside the sidewalk once both hold: ``d`` beyond a kerb line and ``s`` outside every
    cross street; each condition's crossing fraction comes from interpolating the road coordinates
    linearly between q and p, and the later of the two is the entry.

    Returns:
        lam: (M,) fraction along q -> p; nx, ny: (M,) world normal (points back to the carriageway).
    """
    lam_d = np.where(
        (dq < xs.kerb_right) | (dq > xs.kerb_left),
        0.0,
        np.where(dp < xs.kerb_right, _crossing(dq, dp, xs.kerb_right), _crossing(dq, dp, xs.kerb_left)),
    )
    lam_s = np.zeros(sq.size)
    sign_s = np.ones(sq.size)
    if road.cross_streets.size:
        j = np.clip(np.searchsorted(road.cross_streets, sq), 0, road.cross_streets.size - 1)
        cands = np.stack([road.cross_streets[np.maximum(j - 1, 0)], road.cross_streets[j]])
        sc = cands[np.argmin(np.abs(cands - sq), axis=0), np.arange(sq.size)]
        lam_s = np.where(
            road.in_cross_street(sq), _crossing(np.abs(sq - sc), np.abs(sp - sc), road.cross_half_width), 0.0
        )
        sign_s = np.sign(sc - sq)
    lam = np.maximum(lam_d, lam_s)
    _, _, th, _ = road.eval(sq + lam * (sp - sq))
    on_d = lam_d >= lam_s
    # a d-kerb faces +N on the right side of the street and -N on the left; an s-kerb faces the cross street
    sgn_d = np.where(dq + lam * (dp - dq) < 0.5 * (xs.kerb_left + xs.kerb_right), 1.0, -1.0)
    nx = np.where(on_d, -np.sin(th) * sgn_d, np.cos(th) * sign_s)
    ny = np.where(on_d, np.cos(th) * sgn_d, np.sin(th) * sign_s)
    return lam, nx, ny


def trace_ground(
    origin: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    dz: np.ndarray,
    zbuf: np.ndarray,
    road: RoadCurve,
    xs: CrossSection,
    s_origin: float,
    far: float,
) -> GroundHits:
    """Hit the rays (flattened) against the ground where that is nearer than ``zbuf``.

    Args:
        origin: (3,) world origin of the rays (above the road, over the carriageway).
        dx, dy, dz: (N,) float32 world ray directions. zbuf: (N,) current nearest t.
        road, xs: the street. s_origin: the origin's arc length (seeds the projection).
        far: beyond this distance from the origin the ground is a featureless plane (GROUND_FAR):
            it is fully hazed there, so its road coordinates are never needed.

    Returns:
        The hits (rays that go up, or hit something else first, are absent).
    """
    ox, oy, oz = (float(v) for v in origin)
    kh = xs.kerb_height
    down = np.flatnonzero(dz < 0)
    with np.errstate(divide="ignore"):
        inv = 1.0 / dz[down].astype(np.float64)
    t_top = (kh - oz) * inv
    t_road = -oz * inv
    keep = t_top < zbuf[down]
    down, inv, t_top, t_road = down[keep], inv[keep], t_top[keep], t_road[keep]
    ddx, ddy = dx[down].astype(np.float64), dy[down].astype(np.float64)
    rng_scale = np.sqrt(ddx * ddx + ddy * ddy + dz[down].astype(np.float64) ** 2)
    is_far = t_road * rng_scale > far
    n = down.size
    kind = np.full(n, GROUND_FAR, np.int8)
    t = t_road.copy()
    s = np.full(n, s_origin)
    d = np.zeros(n)
    nx, ny = np.zeros(n), np.zeros(n)
    near = np.flatnonzero(~is_far)
    if near.size:
        qx, qy = ox + t_top[near] * ddx[near], oy + t_top[near] * ddy[near]
        sq, dq = road.project(qx, qy, _osculating_guess(road, s_origin, qx, qy))
        top = _sidewalk(road, xs, sq, dq)
        kind[near[top]] = GROUND_TOP
        t[near[top]] = t_top[near[top]]
        s[near[top]], d[near[top]] = sq[top], dq[top]
        low = near[~top]
        if low.size:
            px, py = ox + t_road[low] * ddx[low], oy + t_road[low] * ddy[low]
            # first-order move of q's foot point along the short segment q -> p seeds Newton
            sql, dql = sq[~top], dq[~top]
            _, _, c, sn, k = road.frame(sql)
            step = ((px - qx[~top]) * c + (py - qy[~top]) * sn) / np.maximum(1.0 - k * dql, 0.2)
            sp, dp = road.project(px, py, sql + step)
            under = _sidewalk(road, xs, sp, dp)
            road_hit = low[~under]
            kind[road_hit] = GROUND_ROAD
            s[road_hit], d[road_hit] = sp[~under], dp[~under]
            kerb = low[under]
            if kerb.size:
                lam, nxk, nyk = _kerb_faces(road, xs, sq[~top][under], dq[~top][under], sp[under], dp[under])
                t[kerb] = t_top[kerb] + lam * (t_road[kerb] - t_top[kerb])
                s[kerb] = sq[~top][under] + lam * (sp[under] - sq[~top][under])
                d[kerb] = dq[~top][under] + lam * (dp[under] - dq[~top][under])
                kind[kerb] = GROUND_KERB
                nx[kerb], ny[kerb] = nxk, nyk
    hit = t < zbuf[down]
    idx = down[hit]
    t, kind, s, d, nx, ny = t[hit], kind[hit], s[hit], d[hit], nx[hit], ny[hit]
    x = ox + t * ddx[hit]
    y = oy + t * ddy[hit]
    z = oz + t * dz[idx].astype(np.float64)
    normal = np.zeros((idx.size, 3), np.float32)
    flat = kind != GROUND_KERB
    normal[flat, 2] = 1.0
    normal[~flat, 0] = nx[~flat]
    normal[~flat, 1] = ny[~flat]
    return GroundHits(index=idx, t=t.astype(np.float32), kind=kind, s=s, d=d, x=x, y=y, z=z, normal=normal)
