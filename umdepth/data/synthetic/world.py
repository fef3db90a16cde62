"""The world of one drive: road, ego motion, static layout, traffic and appearance, built from a seed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from umdepth.data.synthetic.layout import StaticWorld, build_static
from umdepth.data.synthetic.materials import MaterialBuilder, MaterialTable
from umdepth.data.synthetic.primitives import Primitives
from umdepth.data.synthetic.road import CrossSection, RoadCurve, build_curve
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.shading import Lighting
from umdepth.data.synthetic.textures import TextureBank, make_textures
from umdepth.data.synthetic.traffic import Traffic, build_traffic
from umdepth.data.synthetic.trajectory import EgoMotion, draw_speed_profile

__all__ = ["World", "build_world"]

_MARGIN_BACK = 150.0  # street laid out behind the start (the LiDAR looks backwards)


@dataclass(eq=False)
class World:
    """Everything needed to render a drive; picklable (the texture bank is rebuilt lazily per process)."""

    scene: SceneConfig
    road: RoadCurve
    xs: CrossSection
    ego: EgoMotion
    static: StaticWorld
    traffic: Traffic
    materials: MaterialTable
    lighting: Lighting
    texture_seed: int
    _bank: TextureBank | None = field(default=None, repr=False)

    @property
    def bank(self) -> TextureBank:
        if self._bank is None:
            self._bank = TextureBank(make_textures(self.texture_seed))
        return self._bank

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_bank"] = None
        return state

    def primitives_at(self, t: float, s_lo: float, s_hi: float, origin: np.ndarray, max_range: float) -> Primitives:
        """Static primitives near [s_lo, s_hi] plus the vehicles at time ``t``, within ``max_range`` of ``origin``."""
        prims = Primitives.concat([self.static.near(s_lo, s_hi), self.traffic.primitives(self.road, self.ego, t)])
        dist = np.linalg.norm(prims.center - origin, axis=1) - prims.radius
        return prims.take(np.flatnonzero(dist < max_range))


def build_world(scene: SceneConfig, duration: float, seed: int) -> World:
    """Draw a world for a drive of ``duration`` seconds from ``seed`` (deterministic)."""
    seeds = np.random.SeedSequence([int(seed), 0x5EED]).spawn(5)
    rng_road, rng_speed, rng_layout, rng_traffic, rng_look = (np.random.default_rng(s) for s in seeds)
    xs = CrossSection(
        scene.lane_width,
        scene.lanes_same_direction,
        scene.lanes_oncoming,
        scene.parking_width,
        scene.sidewalk_width,
        scene.kerb_height,
    )
    speed = draw_speed_profile(
        rng_speed, -2.0, duration + 2.0, scene.speed_range, scene.speed_change_period, scene.max_accel
    )
    travel = float(speed.distance(np.array(duration + 2.0)) - speed.distance(np.array(-2.0)))
    ahead = max(scene.max_depth, scene.lidar_max_range) * 2.0 + 60.0
    road = build_curve(
        rng_road,
        _MARGIN_BACK + travel + ahead,
        start_straight=_MARGIN_BACK + 40.0,
        straight_length=scene.straight_length,
        turn_angle_deg=scene.turn_angle_deg,
        min_turn_radius=scene.min_turn_radius,
        cross_street_spacing=scene.cross_street_spacing,
        cross_half_width=0.5 * scene.cross_street_width,
    )
    bumps_wl = rng_speed.uniform(4.0, 25.0, size=(2, 3))
    bumps_ph = rng_speed.uniform(0.0, 2 * np.pi, size=(2, 3))
    bumps_amp = np.deg2rad(scene.bump_deg) * rng_speed.dirichlet(np.ones(3), size=2)
    ego = EgoMotion(
        road=road,
        speed=speed,
        s_start=_MARGIN_BACK,
        pitch_per_accel=np.deg2rad(scene.pitch_per_accel_deg),
        roll_per_lat_accel=np.deg2rad(scene.roll_per_lat_accel_deg),
        bump_wavelength=bumps_wl,
        bump_phase=bumps_ph,
        bump_amp=bumps_amp,
    )
    mats = MaterialBuilder()
    mats.add_ground(rng_look, scene.texture_scale, scene.texture_contrast)
    s_lo = 5.0
    s_hi = float(ego.s(duration)) + ahead - 20.0
    static = build_static(rng_layout, road, xs, scene, s_lo, s_hi, mats)
    traffic = build_traffic(rng_traffic, road, xs, ego, scene, mats, duration, s_lo, s_hi)
    light = Lighting.from_angles(
        scene.sun_azimuth_deg,
        scene.sun_elevation_deg,
        scene.ambient,
        scene.sun_strength,
        scene.haze_start * scene.max_depth,
        scene.max_depth,
    )
    return World(
        scene=scene,
        road=road,
        xs=xs,
        ego=ego,
        static=static,
        traffic=traffic,
        materials=mats.build(),
        lighting=light,
        texture_seed=int(rng_look.integers(2**31)),
    )
