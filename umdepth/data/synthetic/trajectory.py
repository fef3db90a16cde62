"""The ego car's motion: a smooth speed profile along the road and the body's small pitch and roll.

The body frame (x forward, y left, z up, origin on the road under the velodyne) follows the road
curve: position ``C(s(t))``, yaw ``theta(s(t))``. The speed ``v(t)`` moves between random targets
with a raised-cosine blend (so acceleration is continuous and bounded by ``max_accel``), and
``s(t)`` is its exact integral. The body pitches with the longitudinal acceleration (nose down when
braking), rolls outwards with the lateral acceleration ``v^2 kappa`` and rocks on road bumps that
are a function of position (so the same road shakes the car the same way).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from umdepth.data.synthetic.road import RoadCurve

__all__ = ["SpeedProfile", "EgoMotion", "draw_speed_profile", "rot_x", "rot_y", "rot_z"]


def rot_x(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about x by angles ``a`` (rad)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about y by angles ``a`` (rad); positive pitches the nose (+x) down."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about z (yaw) by angles ``a`` (rad)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """Speed knots ``v_k`` at times ``t0 + k * period``, blended by a raised cosine between knots."""

    t0: float
    period: float
    knots: np.ndarray  # (K,) m/s

    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = (np.asarray(t, dtype=np.float64) - self.t0) / self.period
        k = np.clip(np.floor(pos).astype(np.int64), 0, len(self.knots) - 2)
        return k, np.clip(pos - k, 0.0, 1.0)

    def speed(self, t: np.ndarray) -> np.ndarray:
        k, u = self._locate(t)
        v0, v1 = self.knots[k], self.knots[k + 1]
        return v0 + (v1 - v0) * 0.5 * (1.0 - np.cos(np.pi * u))

    def accel(self, t: np.ndarray) -> np.ndarray:
        k, u = self._locate(t)
        dv = self.knots[k + 1] - self.knots[k]
        return dv * np.pi / (2.0 * self.period) * np.sin(np.pi * u)

    def distance(self, t: np.ndarray) -> np.ndarray:
        """Exact integral of the speed from ``t0`` to ``t`` (m)."""
        k, u = self._locate(t)
        full = np.concatenate([[0.0], np.cumsum(0.5 * (self.knots[1:] + self.knots[:-1]) * self.period)])
        v0, dv = self.knots[k], self.knots[k + 1] - self.knots[k]
        part = self.period * (v0 * u + dv * (0.5 * u - np.sin(np.pi * u) / (2.0 * np.pi)))
        return full[k] + part


def draw_speed_profile(
    rng: np.random.Generator,
    t_start: float,
    t_end: float,
    speed_range: tuple[float, float],
    period: float,
    max_accel: float,
) -> SpeedProfile:
    """Random speed targets every ``period`` s covering [t_start, t_end], acceleration <= ``max_accel``."""
    n = int(np.ceil((t_end - t_start) / period)) + 2
    knots = np.empty(n)
    knots[0] = rng.uniform(*speed_range)
    max_dv = 2.0 * period * max_accel / np.pi  # peak of the raised-cosine acceleration
    for k in range(1, n):
        target = rng.uniform(*speed_range)
        knots[k] = knots[k - 1] + np.clip(target - knots[k - 1], -max_dv, max_dv)
    return SpeedProfile(t0=t_start, period=period, knots=knots)


@dataclass(frozen=True, eq=False)
class EgoMotion:
    """Body pose over time: ``world_from_body(t)`` from the road, the speed profile and the bumps.

    Attributes:
        road: the road the ego follows (its lane centre is d = 0).
        speed: the speed profile; ``s(t) = s_start + speed.distance(t) - speed.distance(0)``.
        s_start: arc length of the body at t = 0.
        pitch_per_accel, roll_per_lat_accel: rad per m/s^2.
        bump_wavelength, bump_phase: (2, M) wavelengths (m) and phases of the pitch (row 0) and roll
            (row 1) bump harmonics; bump_amp: (2, M) their amplitudes (rad).
    """

    road: RoadCurve
    speed: SpeedProfile
    s_start: float
    pitch_per_accel: float
    roll_per_lat_accel: float
    bump_wavelength: np.ndarray
    bump_phase: np.ndarray
    bump_amp: np.ndarray

    def s(self, t: np.ndarray) -> np.ndarray:
        """Arc length of the body at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)
        return self.s_start + self.speed.distance(t) - self.speed.distance(np.zeros(()))

    def time_at(self, s: float) -> float:
        """The time at which the body reaches arc length ``s`` (bisection; s(t) is increasing)."""
        lo, hi = self.speed.t0, self.speed.t0 + self.speed.period * (len(self.speed.knots) - 1)
        if s <= float(self.s(lo)):
            return lo
        if s >= float(self.s(hi)):
            return hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if float(self.s(mid)) < s:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def world_from_body(self, t: np.ndarray) -> np.ndarray:
        """(..., 4, 4) float64 body poses at times ``t``."""
        t = np.asarray(t, dtype=np.float64)
        s = self.s(t)
        x, y, th, kappa = self.road.eval(s)
        v = self.speed.speed(t)
        a = self.speed.accel(t)
        phase = 2.0 * np.pi * s[..., None, None] / self.bump_wavelength + self.bump_phase
        bumps = np.sum(self.bump_amp * np.sin(phase), axis=-1)  # (..., 2)
        pitch = -self.pitch_per_accel * a + bumps[..., 0]
        roll = self.roll_per_lat_accel * v * v * kappa + bumps[..., 1]
        out = np.zeros(t.shape + (4, 4))
        out[..., :3, :3] = rot_z(th) @ rot_y(pitch) @ rot_x(roll)
        out[..., 0, 3] = x
        out[..., 1, 3] = y
        out[..., 3, 3] = 1.0
        return out
