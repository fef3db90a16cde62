"""A 64-beam spinning LiDAR (HDL-64E-like) cast into the same world the cameras see.

Beams: 32 upper lasers evenly from +2.0 to -8.33 deg and 32 lower ones from -8.87 to -24.8 deg
(the HDL-64E's two blocks); azimuth every ``lidar_azimuth_step_deg`` over 360 deg. The scan is
taken at one instant, the frame's timestamp, from the velodyne pose of that instant, with the
vehicles where they are at that instant: a motion-compensated scan (KITTI's raw scans are not
compensated; the renderer's truth is exact instead). Only real hits between
``lidar_min_range`` and ``lidar_max_range`` are returned; the reflectance is the hit material's
albedo luminance times ``0.35 + 0.65 |cos(incidence)|``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from umdepth.data.synthetic import materials as M
from umdepth.data.synthetic.ground import GROUND_KERB, GROUND_ROAD, trace_ground
from umdepth.data.synthetic.raycast import RayGrid, spherical_rects, trace_primitives
from umdepth.data.synthetic.shading import object_normals
from umdepth.data.synthetic.world import World

__all__ = ["beam_elevations", "sensor_rays", "scan"]


def beam_elevations() -> np.ndarray:
    """(64,) beam elevations in radians, strictly decreasing."""
    return np.deg2rad(np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.8, 32)]))


@lru_cache(maxsize=4)
def sensor_rays(az_step_deg: float) -> tuple[np.ndarray, float, float]:
    """(3, 64, A) float32 unit rays in the velodyne frame, the first azimuth and the step (rad)."""
    n_az = int(round(360.0 / az_step_deg))
    step = 2.0 * np.pi / n_az
    az0 = -np.pi
    az = az0 + step * np.arange(n_az)
    el = beam_elevations()
    ce = np.cos(el)[:, None]
    rays = np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.sin(el)[:, None] * np.ones((1, n_az))])
    rays = rays.astype(np.float32)
    rays.setflags(write=False)
    return rays, az0, step


def scan(world: World, world_from_velo: np.ndarray, t: float, noise_seed: int | None = None) -> np.ndarray:
    """One LiDAR sweep at time ``t`` from pose ``world_from_velo``.

    Args:
        world: the world. world_from_velo: (4, 4) velodyne pose. t: time (vehicle positions).
        noise_seed: seeds the range noise (used only when ``lidar_noise_std > 0``).

    Returns:
        (M, 4) float32 x, y, z, reflectance in the velodyne frame, ordered by azimuth then beam.
    """
    scene = world.scene
    rays, az0, step = sensor_rays(float(scene.lidar_azimuth_step_deg))
    n_beam, n_az = rays.shape[1:]
    R = world_from_velo[:3, :3]
    origin = world_from_velo[:3, 3].astype(np.float64)
    grid = RayGrid.rotated(origin, R, rays)
    max_r = scene.lidar_max_range
    s0 = float(world.road.project(origin[:1], origin[1:2], float(world.ego.s(t)))[0][0])
    prims = world.primitives_at(t, s0 - 2.0 * max_r, s0 + 2.0 * max_r, origin, max_r)
    rects, tmin = spherical_rects(prims.center - origin, prims.yaw, prims.half, R, beam_elevations(), az0, step, n_az)
    zbuf = np.full((n_beam, n_az), np.inf, np.float32)
    pid = np.full((n_beam, n_az), -1, np.int32)
    trace_primitives(grid, prims, rects, tmin, zbuf, pid)
    flat_z, flat_p = zbuf.reshape(-1), pid.reshape(-1)
    ground = trace_ground(
        origin,
        grid.dx.reshape(-1),
        grid.dy.reshape(-1),
        grid.dz.reshape(-1),
        flat_z,
        world.road,
        world.xs,
        s0,
        max_r * 1.5,
    )
    flat_z[ground.index] = ground.t
    flat_p[ground.index] = -1
    # reflectance from the hit material
    lum = world.materials.luminance
    refl = np.zeros(flat_z.size, np.float32)
    obj = np.flatnonzero(flat_p >= 0)
    refl[obj] = lum[prims.material[flat_p[obj]]]
    gmat = np.full(ground.index.size, M.GROUND_SIDEWALK)
    gmat[ground.kind == GROUND_ROAD] = M.GROUND_ASPHALT
    outer = (ground.d < world.xs.kerb_right - scene.sidewalk_width) | (
        ground.d > world.xs.kerb_left + scene.sidewalk_width
    )
    gmat[(ground.kind != GROUND_ROAD) & outer] = M.GROUND_YARD
    gmat[ground.kind == GROUND_KERB] = M.GROUND_KERB
    dashed, solid = world.xs.lane_lines()
    lines = np.concatenate([dashed, solid])
    on_line = np.zeros(ground.index.size, bool)
    for dl in lines:
        on_line |= np.abs(ground.d - dl) < 0.07
    on_line &= (ground.kind == GROUND_ROAD) & ~world.road.in_cross_street(ground.s)
    gmat[on_line] = M.GROUND_MARKING
    refl[ground.index] = lum[gmat]
    dirs = np.stack([grid.dx.reshape(-1), grid.dy.reshape(-1), grid.dz.reshape(-1)], axis=1)  # unit rays
    refl[ground.index] *= 0.35 + 0.65 * np.abs(np.sum(ground.normal * dirs[ground.index], axis=1))
    if obj.size:
        normals = object_normals(prims, flat_p[obj], flat_z[obj], dirs[obj, 0], dirs[obj, 1], dirs[obj, 2], origin)
        refl[obj] *= 0.35 + 0.65 * np.abs(np.sum(normals * dirs[obj], axis=1))
    # points in the velodyne frame, ordered by azimuth then beam
    order = np.arange(flat_z.size).reshape(n_beam, n_az).T.reshape(-1)
    r = flat_z[order].astype(np.float64)
    if scene.lidar_noise_std > 0 and noise_seed is not None:
        r = r + np.random.default_rng(noise_seed).normal(0.0, scene.lidar_noise_std, r.size)
    keep = np.isfinite(r) & (r <= max_r) & (r >= scene.lidar_min_range)
    d = rays.reshape(3, -1)[:, order][:, keep]
    pts = np.empty((int(keep.sum()), 4), np.float32)
    pts[:, :3] = (d * r[keep]).T
    pts[:, 3] = np.clip(refl[order][keep], 0.0, 1.0)
    return pts
