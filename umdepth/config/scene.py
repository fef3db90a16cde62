"""``SceneConfig``: every knob of the synthetic driving world, with bounds (re-exported by ``scene``)."""

from __future__ import annotations

from dataclasses import dataclass

from umdepth.config.schema import ConfigError, spec

__all__ = ["SceneConfig"]


@dataclass(frozen=True)
class SceneConfig:
    """The synthetic world's content and rendering options; defaults are the embedded CPU default."""

    # ---- road geometry
    lane_width: float = spec(3.5, min=2.5, max=5.0, doc="width of a traffic lane (m)")
    lanes_same_direction: int = spec(
        2, min=1, max=3, doc="lanes in the ego's direction; the ego drives in the rightmost"
    )
    lanes_oncoming: int = spec(1, min=0, max=3, doc="lanes of oncoming traffic")
    parking_width: float = spec(2.2, min=0.0, max=4.0, doc="parking strip along each kerb (m)")
    sidewalk_width: float = spec(4.0, min=1.5, max=10.0, doc="sidewalk from the kerb to the facade line (m)")
    kerb_height: float = spec(0.15, min=0.0, max=0.4, doc="height of the sidewalk above the road (m)")
    straight_length: tuple[float, float] = spec(
        (50.0, 160.0), min=10.0, max=2000.0, doc="(min, max) length of a straight (m)"
    )
    turn_angle_deg: tuple[float, float] = spec(
        (15.0, 75.0), min=0.0, max=120.0, doc="(min, max) heading change of a turn"
    )
    min_turn_radius: float = spec(60.0, min=35.0, max=1000.0, doc="smallest radius of curvature of the ego lane (m)")
    cross_street_spacing: float = spec(
        110.0, min=0.0, max=5000.0, doc="mean spacing of cross streets on straights (m); 0 = none"
    )
    cross_street_width: float = spec(9.0, min=5.0, max=20.0, doc="carriageway width of a cross street (m)")
    # ---- ego speed
    speed_range: tuple[float, float] = spec((8.0, 14.0), min=1.0, max=30.0, doc="(min, max) ego speed (m/s)")
    speed_change_period: float = spec(5.0, min=1.0, max=60.0, doc="seconds between speed targets")
    max_accel: float = spec(1.5, min=0.1, max=5.0, doc="largest longitudinal acceleration (m/s^2)")
    pitch_per_accel_deg: float = spec(0.3, min=0.0, max=3.0, doc="body pitch per m/s^2 of acceleration (deg)")
    roll_per_lat_accel_deg: float = spec(
        0.25, min=0.0, max=3.0, doc="body roll per m/s^2 of lateral acceleration (deg)"
    )
    bump_deg: float = spec(0.15, min=0.0, max=2.0, doc="amplitude of road-bump pitch and roll (deg)")
    # ---- traffic
    oncoming_per_100m: float = spec(5.0, min=0.0, max=20.0, doc="oncoming vehicles met per 100 m of ego travel")
    overtaking_per_100m: float = spec(1.0, min=0.0, max=10.0, doc="vehicles that overtake (or are overtaken) per 100 m")
    crossing_probability: float = spec(
        0.9, min=0.0, max=1.0, doc="chance that a vehicle crosses ahead at a cross street"
    )
    same_speed_vehicles: int = spec(1, min=0, max=2, doc="vehicles ahead that move exactly at the ego's speed")
    same_speed_gap: tuple[float, float] = spec(
        (8.0, 16.0), min=7.0, max=100.0, doc="(min, max) distance ahead (m) of the same-speed vehicle in the ego lane"
    )
    parked_per_100m: float = spec(7.0, min=0.0, max=40.0, doc="parked vehicles per 100 m of street (both kerbs)")
    # ---- buildings and street furniture
    building_density: float = spec(0.85, min=0.0, max=1.0, doc="fraction of the frontage lined with buildings")
    building_height: tuple[float, float] = spec((6.0, 22.0), min=2.0, max=100.0, doc="(min, max) building height (m)")
    building_setback: tuple[float, float] = spec(
        (0.0, 2.0), min=0.0, max=20.0, doc="(min, max) facade set back from the sidewalk (m)"
    )
    back_row: bool = spec(True, doc="a second row of buildings behind the first (fills the gaps)")
    plain_wall_fraction: float = spec(
        0.2, min=0.0, max=1.0, doc="fraction of buildings and walls that are texture-less"
    )
    trees_per_100m: float = spec(6.0, min=0.0, max=50.0, doc="trees per 100 m of street (both sides)")
    poles_per_100m: float = spec(4.0, min=0.0, max=50.0, doc="poles per 100 m of street (both sides)")
    boxes_per_100m: float = spec(3.0, min=0.0, max=50.0, doc="roadside boxes (cabinets, bins) per 100 m")
    # ---- appearance
    texture_scale: float = spec(1.0, min=0.25, max=4.0, doc="multiplies every texel size (larger = coarser texture)")
    texture_contrast: float = spec(1.0, min=0.0, max=3.0, doc="multiplies every material's texture contrast")
    sun_azimuth_deg: float = spec(135.0, min=-360.0, max=360.0, doc="sun azimuth in the world frame (deg)")
    sun_elevation_deg: float = spec(40.0, min=5.0, max=90.0, doc="sun elevation (deg)")
    ambient: float = spec(0.5, min=0.0, max=1.5, doc="ambient (sky) light")
    sun_strength: float = spec(0.65, min=0.0, max=1.5, doc="direct sun light on a surface facing it")
    max_depth: float = spec(
        150.0, min=20.0, max=1000.0, doc="objects farther than this are culled; haze reaches the sky colour here (m)"
    )
    haze_start: float = spec(0.6, min=0.0, max=1.0, doc="haze begins at this fraction of max_depth")
    supersample: int = spec(
        1,
        choices=(1, 2),
        doc="2 = average 2x2 offset samples per pixel for the colour (depth/masks from the centre ray)",
    )
    pixel_noise_std: float = spec(0.0, min=0.0, max=20.0, doc="Gaussian sensor noise (8-bit levels), seeded per frame")
    # ---- LiDAR
    lidar_azimuth_step_deg: float = spec(0.4, min=0.05, max=2.0, doc="azimuth step of the spinning LiDAR (deg)")
    lidar_max_range: float = spec(120.0, min=10.0, max=300.0, doc="returns beyond this range are dropped (m)")
    lidar_min_range: float = spec(2.5, min=0.0, max=10.0, doc="returns closer than this are dropped (m)")
    lidar_noise_std: float = spec(0.0, min=0.0, max=0.5, doc="Gaussian range noise (m), seeded per scan")

    def validate(self) -> None:
        """Cross-field checks (ranges given as (min, max) must be ordered)."""
        ranges = ("straight_length", "turn_angle_deg", "speed_range", "building_height", "building_setback")
        for name in (*ranges, "same_speed_gap"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ConfigError(f"{name}: expected (min, max) with min <= max, got {[lo, hi]}")
