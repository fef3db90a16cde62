"""Vehicles: parked ones and independently moving ones (oncoming, overtaking, crossing, same speed).

A vehicle is a rigid body made of boxes (a car: body + cabin; a van or bus: one tall box), each
with a textured paint material whose pattern adds glass, pillars and a dark bumper band. Its pose
``world_from_object(t)`` is an analytic function of time:

- ``lane``: constant speed along a lane of the road (negative speed = oncoming, heading flipped);
- ``follow``: ``s(t) = s_ego(t) + gap`` in a lane -- it moves exactly at the ego's speed, the classic
  case that self-supervised depth gets wrong (it looks static relative to the camera);
- ``cross``: straight across the road along a cross street, timed to pass ahead of the ego;
- ``parked``: fixed in a parking strip (an instance, but never dynamic).

Vehicles are drawn one by one and rejected when they would overlap an accepted vehicle or the ego
at any sampled instant of the drive, so nothing drives through anything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from umdepth.data.synthetic.materials import KIND_VEHICLE, MaterialBuilder
from umdepth.data.synthetic.primitives import SHAPE_BOX, Primitives
from umdepth.data.synthetic.road import CrossSection, RoadCurve
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.textures import TEX_GRAIN, TEX_STREAKS
from umdepth.data.synthetic.trajectory import EgoMotion

__all__ = [
    "Traffic",
    "build_traffic",
    "MOVING_SPEED",
    "MODE_LANE",
    "MODE_FOLLOW",
    "MODE_CROSS",
    "MODE_PARKED",
    "PART_BODY",
    "PART_CABIN",
    "PART_TALL",
]

MODE_LANE, MODE_FOLLOW, MODE_CROSS, MODE_PARKED = range(4)
PART_BODY, PART_CABIN, PART_TALL = 0, 1, 2
_PAINT = np.array(
    [
        [0.90, 0.90, 0.88],
        [0.70, 0.71, 0.73],
        [0.12, 0.12, 0.13],
        [0.65, 0.10, 0.10],
        [0.15, 0.25, 0.55],
        [0.30, 0.45, 0.30],
        [0.85, 0.70, 0.20],
        [0.45, 0.30, 0.20],
        [0.35, 0.38, 0.42],
    ]
)
MOVING_SPEED = 0.05  # m/s: a vehicle slower than this is not "dynamic"


@dataclass(frozen=True, eq=False)
class Traffic:
    """All vehicles of a drive (V vehicles made of P box parts).

    Attributes:
        mode: (V,) MODE_*. instance: (V,) int32 ids 1..V, stable over the drive.
        lane_d: (V,) lateral offset (lane / follow / parked), or offset along the road tangent (cross).
        s_ref: (V,) arc length at t = 0 (lane), gap to the ego (follow), position (parked) or the
            cross street's arc length (cross).
        speed: (V,) signed speed along the road (lane) or across it (cross); 0 otherwise.
        l_ref: (V,) cross: lateral position at t = 0 (along the road normal).
        yaw_offset: (V,) added to the road heading (pi for oncoming, small jitter for parked).
        length: (V,) vehicle length (m).
        part_vehicle: (P,) owning vehicle. part_center, part_half: (P, 3) in the vehicle frame
            (x forward, y left, z up, origin on the ground at the vehicle's centre).
        part_material: (P,) material rows.
    """

    mode: np.ndarray
    instance: np.ndarray
    lane_d: np.ndarray
    s_ref: np.ndarray
    speed: np.ndarray
    l_ref: np.ndarray
    yaw_offset: np.ndarray
    length: np.ndarray
    part_vehicle: np.ndarray
    part_center: np.ndarray
    part_half: np.ndarray
    part_material: np.ndarray

    def __len__(self) -> int:
        return int(self.mode.shape[0])

    def states(self, road: RoadCurve, ego: EgoMotion, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vehicle positions (V, 2), yaws (V,) and world speeds (V,) at time ``t``."""
        return _states(road, ego, self.mode, self.lane_d, self.s_ref, self.speed, self.l_ref, self.yaw_offset, t)

    def world_from_object(self, road: RoadCurve, ego: EgoMotion, t: float) -> np.ndarray:
        """(V, 4, 4) float64 vehicle poses at time ``t``."""
        xy, yaw, _ = self.states(road, ego, t)
        out = np.zeros((len(self), 4, 4))
        c, s = np.cos(yaw), np.sin(yaw)
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
        out[:, 2, 2] = out[:, 3, 3] = 1.0
        out[:, :2, 3] = xy
        return out

    def primitives(self, road: RoadCurve, ego: EgoMotion, t: float) -> Primitives:
        """The vehicles' box parts in the world at time ``t``."""
        if len(self) == 0:
            return Primitives.empty()
        xy, yaw, speed = self.states(road, ego, t)
        v = self.part_vehicle
        c, s = np.cos(yaw[v]), np.sin(yaw[v])
        lc = self.part_center
        center = np.stack(
            [xy[v, 0] + c * lc[:, 0] - s * lc[:, 1], xy[v, 1] + s * lc[:, 0] + c * lc[:, 1], lc[:, 2]], axis=1
        )
        return Primitives(
            shape=np.full(v.size, SHAPE_BOX, np.int8),
            center=center,
            yaw=yaw[v],
            half=self.part_half.copy(),
            material=self.part_material.copy(),
            instance=self.instance[v],
            moving=speed[v] > MOVING_SPEED,
        )


def _states(road, ego, mode, lane_d, s_ref, speed, l_ref, yaw_offset, t):
    """Positions, yaws and world speeds; ``t`` is a scalar or broadcasts with the per-vehicle arrays."""
    t = np.asarray(t, dtype=np.float64)
    cross = mode == MODE_CROSS
    s = np.where(mode == MODE_LANE, s_ref + speed * t, np.where(mode == MODE_FOLLOW, ego.s(t) + s_ref, s_ref))
    x, y, th, _ = road.eval(s)
    sn, cs = np.sin(th), np.cos(th)
    along = np.where(cross, l_ref + speed * t, lane_d)  # offset along the normal N
    tang = np.where(cross, lane_d, 0.0)  # offset along the tangent T
    px = x + cs * tang - sn * along
    py = y + sn * tang + cs * along
    yaw = th + np.where(cross, np.sign(speed) * 0.5 * np.pi, yaw_offset)
    world_speed = np.where(mode == MODE_FOLLOW, ego.speed.speed(t), np.abs(speed))
    world_speed = np.where(mode == MODE_PARKED, 0.0, world_speed)
    return np.stack([px, py], axis=1), yaw, world_speed


class _Builder:
    def __init__(self, rng, road, ego, mats, scene, times):
        self.rng, self.road, self.ego, self.mats, self.scene = rng, road, ego, mats, scene
        self.times = times
        self.ego_s = ego.s(times)
        self.ego_xy = road.point(self.ego_s, 0.0)
        self.rows: list[tuple] = []  # (mode, lane_d, s_ref, speed, l_ref, yaw_offset, length)
        self.paths: list[np.ndarray] = []  # (T, 2) positions over the sampled times
        self.parts: list[tuple] = []

    def _path(self, row) -> tuple[np.ndarray, np.ndarray]:
        """Positions (T, 2) and lane arc lengths (T,) of a candidate over the sampled times."""
        mode, lane_d, s_ref, speed, l_ref, yaw_offset, _ = row
        full = [np.full(self.times.size, v, dtype=np.float64) for v in (lane_d, s_ref, speed, l_ref, yaw_offset)]
        xy, _, _ = _states(self.road, self.ego, np.full(self.times.size, mode), *full, self.times)
        if mode == MODE_LANE:
            s_lane = s_ref + speed * self.times
        elif mode == MODE_FOLLOW:
            s_lane = self.ego_s + s_ref
        else:
            s_lane = np.full(self.times.size, s_ref)
        return xy, s_lane

    def try_add(self, row, kind: str) -> bool:
        mode, lane_d, _, _, _, _, length = row
        xy, s_lane = self._path(row)
        ego_len = 4.6
        if mode == MODE_CROSS:
            if np.min(np.hypot(*(xy - self.ego_xy).T)) < 0.5 * (length + ego_len) + 1.0:
                return False
        elif abs(lane_d) < 1.0 and np.min(np.abs(s_lane - self.ego_s)) < 0.5 * (length + ego_len) + 2.0:
            return False
        for other, path in zip(self.rows, self.paths):
            o_mode, o_d, *_, o_len = other
            gap = 0.5 * (length + o_len)
            if mode == MODE_CROSS or o_mode == MODE_CROSS:
                if np.min(np.hypot(*(xy - path[0]).T)) < gap + 0.8:
                    return False
            elif abs(lane_d - o_d) < 1.0 and np.min(np.abs(s_lane - path[1])) < gap + 1.5:
                return False
        self.rows.append(row)
        self.paths.append((xy, s_lane))
        self._add_parts(len(self.rows) - 1, kind, length)
        return True

    def _add_parts(self, v: int, kind: str, length: float) -> None:
        rng, ts, cs = self.rng, self.scene.texture_scale, self.scene.texture_contrast
        paint = _PAINT[rng.integers(len(_PAINT))] + rng.uniform(-0.04, 0.04, 3)
        glass = np.array([0.07, 0.08, 0.10]) + rng.uniform(0, 0.04, 3)
        tex = TEX_GRAIN if rng.random() < 0.5 else TEX_STREAKS
        texel = rng.uniform(0.006, 0.012) * ts
        contrast = rng.uniform(0.25, 0.4) * cs
        if kind == "car":
            width = rng.uniform(1.7, 1.9)
            h_body = rng.uniform(0.65, 0.85)
            z0 = 0.22
            h_cab = rng.uniform(0.45, 0.6)
            body = self.mats.add(
                KIND_VEHICLE, paint, alt=glass, tex=tex, texel=texel, contrast=contrast, params=(PART_BODY, 0, 0, 0)
            )
            cab = self.mats.add(
                KIND_VEHICLE, paint, alt=glass, tex=tex, texel=texel, contrast=contrast, params=(PART_CABIN, 0, 0, 0)
            )
            self.parts.append((v, (0.0, 0.0, z0 + 0.5 * h_body), (0.5 * length, 0.5 * width, 0.5 * h_body), body))
            cab_len = rng.uniform(0.45, 0.6) * length
            self.parts.append(
                (
                    v,
                    (-0.08 * length, 0.0, z0 + h_body + 0.5 * h_cab),
                    (0.5 * cab_len, 0.5 * width - 0.06, 0.5 * h_cab),
                    cab,
                )
            )
        else:
            width = rng.uniform(1.9, 2.05) if kind == "van" else rng.uniform(2.35, 2.5)
            height = rng.uniform(1.8, 2.3) if kind == "van" else rng.uniform(2.7, 3.2)
            z0 = 0.25 if kind == "van" else 0.35
            mat = self.mats.add(
                KIND_VEHICLE,
                paint,
                alt=glass,
                tex=tex,
                texel=texel,
                contrast=contrast,
                params=(PART_TALL, 1.2 if kind == "van" else 1.6, 0, 0),
            )
            self.parts.append((v, (0.0, 0.0, z0 + 0.5 * height), (0.5 * length, 0.5 * width, 0.5 * height), mat))

    def kind(self, allow_bus: bool = True) -> tuple[str, float]:
        r = self.rng.random()
        if r < 0.72 or (not allow_bus and r >= 0.92):
            return "car", float(self.rng.uniform(3.8, 4.8))
        if r < 0.92:
            return "van", float(self.rng.uniform(4.8, 5.6))
        return "bus", float(self.rng.uniform(8.0, 11.0))

    def build(self) -> Traffic:
        n = len(self.rows)
        cols = list(zip(*self.rows)) if n else [[] for _ in range(7)]
        parts = list(zip(*self.parts)) if self.parts else [[], [], [], []]
        return Traffic(
            mode=np.array(cols[0], dtype=np.int8),
            instance=np.arange(1, n + 1, dtype=np.int32),
            lane_d=np.array(cols[1], dtype=np.float64),
            s_ref=np.array(cols[2], dtype=np.float64),
            speed=np.array(cols[3], dtype=np.float64),
            l_ref=np.array(cols[4], dtype=np.float64),
            yaw_offset=np.array(cols[5], dtype=np.float64),
            length=np.array(cols[6], dtype=np.float64),
            part_vehicle=np.array(parts[0], dtype=np.int64),
            part_center=np.array(parts[1], dtype=np.float64).reshape(-1, 3),
            part_half=np.array(parts[2], dtype=np.float64).reshape(-1, 3),
            part_material=np.array(parts[3], dtype=np.int32),
        )


def build_traffic(
    rng: np.random.Generator,
    road: RoadCurve,
    xs: CrossSection,
    ego: EgoMotion,
    scene: SceneConfig,
    mats: MaterialBuilder,
    t_end: float,
    s_lo: float,
    s_hi: float,
) -> Traffic:
    """Draw the drive's vehicles.

    Args:
        rng: generator. road, xs: the street. ego: the ego motion. scene: densities.
        mats: material collector. t_end: time of the last frame (s).
        s_lo, s_hi: the stretch of street to fill with parked vehicles.

    Returns:
        The traffic; same-speed vehicles first, then crossing, oncoming, overtaking and parked ones.
    """
    times = np.linspace(-1.0, t_end + 1.0, max(8, int(np.ceil((t_end + 2.0) / 0.1)) + 1))
    b = _Builder(rng, road, ego, mats, scene, times)
    travelled = float(ego.s(t_end) - ego.s(0.0))
    lanes_same = [xs.lane_centre(k) for k in range(xs.lanes_same)]
    oncoming = [xs.lane_centre(k) for k in xs.oncoming_lanes]

    def count(per_100m: float) -> int:
        if per_100m <= 0:
            return 0
        return max(1, int(rng.poisson(per_100m * travelled / 100.0)))

    # same-speed vehicles: ego lane first, then the next lane (or farther ahead in the ego lane)
    for k in range(scene.same_speed_vehicles):
        lane = lanes_same[min(k, len(lanes_same) - 1)]
        for _ in range(10):
            kind, length = b.kind(allow_bus=False)
            gap = rng.uniform(*scene.same_speed_gap) if lane == 0.0 else rng.uniform(6.0, 18.0)
            gap += 16.0 * (k if lane == 0.0 else 0)
            if b.try_add((MODE_FOLLOW, lane, gap, 0.0, 0.0, 0.0, length), kind):
                break
    # crossing vehicles at the cross streets ahead
    for sc in road.cross_streets:
        if not (ego.s(0.0) + 30.0 < sc < ego.s(t_end) + 40.0) or rng.random() >= scene.crossing_probability:
            continue
        for _ in range(6):
            kind, length = b.kind(allow_bus=False)
            t_x = ego.time_at(float(sc) - rng.uniform(25.0, 45.0))
            v = rng.uniform(5.0, 9.0) * rng.choice([-1.0, 1.0])
            if b.try_add(
                (MODE_CROSS, np.sign(v) * 0.5 * road.cross_half_width, float(sc), v, -v * t_x, 0.0, length), kind
            ):
                break
    # oncoming: meet the ego at a random time of the drive
    for _ in range(count(scene.oncoming_per_100m) if oncoming else 0):
        for _ in range(6):
            kind, length = b.kind()
            t_m = rng.uniform(0.0, t_end + 5.0)
            v = rng.uniform(7.0, 14.0)
            s_m = float(ego.s(t_m))
            lane = oncoming[rng.integers(len(oncoming))]
            if b.try_add((MODE_LANE, lane, s_m + v * t_m, -v, 0.0, np.pi, length), kind):
                break
    # overtaking (or being overtaken) in the other same-direction lanes
    for _ in range(count(scene.overtaking_per_100m) if len(lanes_same) > 1 else 0):
        for _ in range(6):
            kind, length = b.kind()
            t_p = rng.uniform(0.1 * t_end, t_end)
            v_ego = float(ego.speed.speed(t_p))
            v = v_ego + rng.uniform(3.0, 6.0) if rng.random() < 0.7 else max(3.0, v_ego - rng.uniform(3.0, 5.0))
            lane = lanes_same[1 + rng.integers(len(lanes_same) - 1)]
            if b.try_add((MODE_LANE, lane, float(ego.s(t_p)) - v * t_p, v, 0.0, 0.0, length), kind):
                break
    # parked along both kerbs
    if scene.parked_per_100m > 0 and xs.parking_width >= 1.8:
        mean_gap = 200.0 / scene.parked_per_100m
        for d, flip in ((xs.parking_right, 0.0), (xs.parking_left, np.pi)):
            s = s_lo + rng.uniform(0.0, mean_gap)
            while s < s_hi:
                kind, length = b.kind(allow_bus=False)
                sc = s + 0.5 * length
                if not road.in_cross_street(np.array([sc]), 0.5 * length + 2.0)[0]:
                    jitter = np.deg2rad(rng.uniform(-2.5, 2.5))
                    b.try_add((MODE_PARKED, d + rng.uniform(-0.15, 0.15), sc, 0.0, 0.0, flip + jitter, length), kind)
                s += length + rng.uniform(0.8, 2.5) + rng.exponential(max(mean_gap - 5.5, 0.1))
    return b.build()
