"""Camera rendering: trace a rectified pinhole camera through the world and shade what it sees.

The ray of pixel (col, row) goes through (u, v) = (col, row) (pixel centres at integer
coordinates, the KITTI calibration convention), with direction ``K^-1 (u, v, 1)`` in the camera
frame, so the hit parameter is directly the z-depth. With ``supersample = 2`` the colour averages
four rays at (+-1/4, +-1/4) px offsets while depth and masks stay those of the centre ray, so the
labels are exact per pixel and only the colour is anti-aliased at edges.

The ego car's hood (``Rig.hood``) is a surface rigid with the camera: a horizontal plate 0.35 m
below the optical centre whose front edge is curved, drawn in plain dark paint.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from umdepth.data.synthetic.ground import GroundHits, trace_ground
from umdepth.data.synthetic.primitives import Primitives
from umdepth.data.synthetic.raycast import RayGrid, pinhole_rects, trace_primitives
from umdepth.data.synthetic.rig import Rig
from umdepth.data.synthetic.shading import HAZE_TEXTURELESS, haze_weight, shade_hits
from umdepth.data.synthetic.world import World

__all__ = ["Geometry", "trace_camera", "shade_camera", "textureless_mask", "camera_rays", "hood_layer", "HoodLayer"]

_SHADE_BAND = 16384  # rays shaded per call
_HOOD_DROP, _HOOD_HALF_WIDTH, _HOOD_NEAR, _HOOD_FAR, _HOOD_BULGE = 0.35, 0.95, 0.3, 2.4, 0.5


@lru_cache(maxsize=16)
def _rays_cached(key: tuple) -> np.ndarray:
    w, h, fx, fy, cx, cy, skew, du, dv = key
    u = np.arange(w, dtype=np.float64) + du
    v = np.arange(h, dtype=np.float64) + dv
    uu, vv = np.meshgrid(u, v)
    y = (vv - cy) / fy
    x = (uu - cx - skew * y) / fx
    out = np.stack([x, y, np.ones_like(x)]).astype(np.float32)
    out.setflags(write=False)
    return out


def camera_rays(rig: Rig, offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(3, H, W) float32 camera-frame rays ``K^-1 (u + du, v + dv, 1)`` (z component 1)."""
    k = rig.K
    return _rays_cached(
        (rig.width, rig.height, k[0, 0], k[1, 1], k[0, 2], k[1, 2], k[0, 1], float(offset[0]), float(offset[1]))
    )


@dataclass(frozen=True, eq=False)
class HoodLayer:
    """The hood as seen by one rig: mask, z-depth and colour (H, W[, 3])."""

    mask: np.ndarray
    depth: np.ndarray
    rgb: np.ndarray


@lru_cache(maxsize=8)
def _hood_cached(key: tuple) -> HoodLayer:
    w, h, fx, fy, cx, cy = key
    rig_rays = _rays_cached((w, h, fx, fy, cx, cy, 0.0, 0.0, 0.0))
    x, y = rig_rays[0].astype(np.float64), rig_rays[1].astype(np.float64)
    # Above the horizon t is inf; on the principal column (an integral cx, e.g. Cityscapes' 2048 width) x is 0
    # and inf * 0 is NaN there, which fails every test of the mask below: the hood never reaches those rays.
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(y > 0, _HOOD_DROP / y, np.inf)
        hx = t * x
        front = _HOOD_FAR - _HOOD_BULGE * (hx / _HOOD_HALF_WIDTH) ** 2
    mask = (np.abs(hx) < _HOOD_HALF_WIDTH) & (t > _HOOD_NEAR) & (t < front)
    depth = np.where(mask, t, np.inf).astype(np.float32)
    # dark paint, brighter towards the front edge (a smooth, texture-less gradient)
    g = np.clip((t - _HOOD_NEAR) / (_HOOD_FAR - _HOOD_NEAR), 0, 1)
    col = np.array([0.10, 0.11, 0.13], np.float32)[None, None] * (0.8 + 0.6 * g[..., None]).astype(np.float32)
    rgb = np.where(mask[..., None], col, 0.0).astype(np.float32)
    for a in (mask, depth, rgb):
        a.setflags(write=False)
    return HoodLayer(mask, depth, rgb)


def hood_layer(rig: Rig) -> HoodLayer:
    """The hood layer of ``rig`` (all-False mask when ``rig.hood`` is off)."""
    if not rig.hood:
        z = np.zeros((rig.height, rig.width), bool)
        return HoodLayer(z, np.full(z.shape, np.inf, np.float32), np.zeros(z.shape + (3,), np.float32))
    k = rig.K
    return _hood_cached((rig.width, rig.height, k[0, 0], k[1, 1], k[0, 2], k[1, 2]))


@dataclass(eq=False)
class Geometry:
    """What one camera ray grid hit: the z-buffer, primitive ids, ground hits and the frame's primitives."""

    grid: RayGrid
    zbuf: np.ndarray  # (H, W) float32 (inf = sky)
    pid: np.ndarray  # (H, W) int32 (-1 = ground or sky)
    ground: GroundHits
    prims: Primitives
    hood: np.ndarray  # (H, W) bool


def trace_camera(
    world: World, rig: Rig, world_from_cam: np.ndarray, t: float, rays: np.ndarray, prims: Primitives | None = None
) -> Geometry:
    """Cast the camera rays ``rays`` (3, H, W) from pose ``world_from_cam`` at time ``t``."""
    R = world_from_cam[:3, :3]
    origin = world_from_cam[:3, 3].astype(np.float64)
    h, w = rays.shape[1:]
    grid = RayGrid.rotated(origin, R, rays)
    scene = world.scene
    s_cam = float(world.road.project(origin[:1], origin[1:2], float(world.ego.s(t)))[0][0])
    if prims is None:
        prims = world.primitives_at(t, s_cam - 40.0, s_cam + 2.0 * scene.max_depth, origin, scene.max_depth)
    rects, valid, zmin = pinhole_rects(prims.center - origin, prims.yaw, prims.half, R, rig.K, (h, w))
    rect_lists = [[tuple(r)] if ok else [] for r, ok in zip(rects.tolist(), valid.tolist())]
    zbuf = np.full((h, w), np.inf, np.float32)
    pid = np.full((h, w), -1, np.int32)
    hood = hood_layer(rig)
    if rig.hood:
        zbuf = np.where(hood.mask, hood.depth, zbuf).astype(np.float32)
        pid = np.where(hood.mask, -2, pid).astype(np.int32)
    trace_primitives(grid, prims, rect_lists, zmin, zbuf, pid)
    flat_z = zbuf.reshape(-1)
    ground = trace_ground(
        origin,
        grid.dx.reshape(-1),
        grid.dy.reshape(-1),
        grid.dz.reshape(-1),
        flat_z,
        world.road,
        world.xs,
        s_cam,
        scene.max_depth,
    )
    flat_z[ground.index] = ground.t
    pid.reshape(-1)[ground.index] = -1
    return Geometry(grid=grid.lean(), zbuf=zbuf, pid=pid, ground=ground, prims=prims, hood=hood.mask & (pid == -2))


def shade_camera(world: World, rig: Rig, geo: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) float32 colour and (H, W) texture-less mask of a traced camera grid."""
    h, w = geo.zbuf.shape
    g = geo.grid
    pid = geo.pid.reshape(-1)
    dx, dy, dz, zb = g.dx.reshape(-1), g.dy.reshape(-1), g.dz.reshape(-1), geo.zbuf.reshape(-1)
    rgb = np.empty((h * w, 3), np.float32)
    plain = np.empty(h * w, bool)
    # shade in bands of rows: temporaries stay small enough for the allocator to recycle them
    # instead of mapping fresh pages for every array (a large share of the cost otherwise)
    step = max(1, _SHADE_BAND // w) * w
    for lo in range(0, h * w, step):
        hi = min(lo + step, h * w)
        rgb[lo:hi], plain[lo:hi] = shade_hits(
            (dx[lo:hi], dy[lo:hi], dz[lo:hi]),
            g.origin,
            zb[lo:hi],
            pid[lo:hi],
            geo.ground.band(lo, hi),
            geo.prims,
            world.materials,
            world.bank,
            world.lighting,
            world.road,
            world.xs,
            1.0 / float(rig.K[0, 0]),
        )
    rgb = rgb.reshape(h, w, 3)
    plain = plain.reshape(h, w)
    if geo.hood.any():
        layer = hood_layer(rig)
        rgb = np.where(geo.hood[..., None], layer.rgb, rgb)
        plain = plain | geo.hood
    return rgb, plain


def textureless_mask(world: World, geo: Geometry) -> np.ndarray:
    """(H, W) bool texture-less mask of a traced grid without shading it (same rule as ``shade_camera``:
    sky, plain materials, the hood, surfaces hazed at least ``HAZE_TEXTURELESS``)."""
    g = geo.grid
    rng = geo.zbuf * np.sqrt(g.dx * g.dx + g.dy * g.dy + g.dz * g.dz)
    out = ~np.isfinite(geo.zbuf) | (haze_weight(rng, world.lighting) >= HAZE_TEXTURELESS) | geo.hood
    obj = geo.pid >= 0
    if obj.any():
        out[obj] |= world.materials.plain[geo.prims.material[geo.pid[obj]]]
    return out
