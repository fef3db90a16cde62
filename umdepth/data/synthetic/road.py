"""The road: a smooth plane curve (the ego lane's centre line) and the street cross-section around it.

Everything on and beside the road is placed in road coordinates (s, d): s is the arc length along
the ego lane's centre line, d the signed lateral offset (positive to the left of the driving
direction). The curve is built from straights and turns whose curvature rises and falls as
``sin^2`` (so heading, and thus the camera's yaw rate, is smooth), sampled every ``ds`` metres;
positions between samples are interpolated linearly (error below ``kappa * ds^2 / 8``, < 1 mm here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RoadCurve", "CrossSection", "build_curve"]


@dataclass(frozen=True)
class CrossSection:
    """Lateral layout of the street relative to the ego lane centre (d = 0), in metres.

    Right-hand traffic: the ego drives in the rightmost of ``lanes_same`` lanes, oncoming lanes are
    to its left, a parking strip lines each kerb, and the sidewalks run from each kerb outwards.
    """

    lane_width: float
    lanes_same: int
    lanes_oncoming: int
    parking_width: float
    sidewalk_width: float
    kerb_height: float

    @property
    def kerb_right(self) -> float:
        """d of the right kerb line (negative)."""
        return -(0.5 * self.lane_width + self.parking_width)

    @property
    def kerb_left(self) -> float:
        """d of the left kerb line (positive)."""
        return (self.lanes_same + self.lanes_oncoming - 0.5) * self.lane_width + self.parking_width

    def lane_centre(self, k: int) -> float:
        """d of lane k: 0 is the ego lane, 1..lanes_same-1 same direction, then oncoming lanes."""
        return k * self.lane_width

    @property
    def oncoming_lanes(self) -> tuple[int, ...]:
        return tuple(range(self.lanes_same, self.lanes_same + self.lanes_oncoming))

    @property
    def parking_right(self) -> float:
        return -(0.5 * self.lane_width + 0.5 * self.parking_width)

    @property
    def parking_left(self) -> float:
        return self.kerb_left - 0.5 * self.parking_width

    def lane_lines(self) -> tuple[np.ndarray, np.ndarray]:
        """(d of dashed lane separators, d of solid lines): edge lines and the centre line are solid."""
        n = self.lanes_same + self.lanes_oncoming
        edges = (np.arange(n + 1) - 0.5) * self.lane_width
        centre = (self.lanes_same - 0.5) * self.lane_width
        dashed = np.array([e for e in edges[1:-1] if abs(e - centre) > 1e-6])
        solid = np.array([edges[0], edges[-1]] + ([centre] if self.lanes_oncoming > 0 else []))
        return dashed, solid


@dataclass(frozen=True, eq=False)
class RoadCurve:
    """A sampled plane curve ``C(s)`` with heading ``theta(s)`` and curvature ``kappa(s)``.

    Attributes:
        s0: arc length of the first sample; ds: sample spacing (m).
        xy: (n, 2) float64 positions; theta: (n,) heading (rad, unwrapped); kappa: (n,) curvature (1/m).
        cross_streets: (k,) arc lengths of perpendicular cross streets (on straights).
        cross_half_width: half width of a cross street's carriageway (m).
    """

    s0: float
    ds: float
    xy: np.ndarray
    theta: np.ndarray
    kappa: np.ndarray
    cross_streets: np.ndarray
    cross_half_width: float

    def __post_init__(self) -> None:
        # per sample: value and forward difference of x, y, cos, sin, kappa (rows, for contiguous gathers)
        c, s = np.cos(self.theta), np.sin(self.theta)
        cols = [self.xy[:, 0], self.xy[:, 1], c, s, self.kappa]
        table = np.empty((10, len(self.theta)))
        for j, col in enumerate(cols):
            table[2 * j] = col
            table[2 * j + 1, :-1] = np.diff(col)
            table[2 * j + 1, -1] = table[2 * j + 1, -2]
        object.__setattr__(self, "_table", table)

    @property
    def s_end(self) -> float:
        return self.s0 + self.ds * (len(self.theta) - 1)

    def _interp(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = (np.asarray(s, dtype=np.float64) - self.s0) / self.ds
        i0 = np.clip(np.floor(pos).astype(np.int64), 0, len(self.theta) - 2)
        return i0, pos - i0

    def eval(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, heading and curvature at arc lengths ``s``.

        Args:
            s: (...) arc lengths (clamped to the sampled range; outside it the curve continues straight).

        Returns:
            x, y, theta, kappa: each shaped like ``s``, float64.
        """
        i0, f = self._interp(s)
        x = self.xy[i0, 0] + f * (self.xy[i0 + 1, 0] - self.xy[i0, 0])
        y = self.xy[i0, 1] + f * (self.xy[i0 + 1, 1] - self.xy[i0, 1])
        th = self.theta[i0] + f * (self.theta[i0 + 1] - self.theta[i0])
        k = self.kappa[i0] + f * (self.kappa[i0 + 1] - self.kappa[i0])
        return x, y, th, k

    def frame(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """x, y, cos(theta), sin(theta), kappa at ``s`` (cos/sin interpolated linearly: |error| < (kappa ds)^2 / 8)."""
        i0, f = self._interp(s)
        tab = self._table
        return tuple(np.take(tab[2 * j], i0) + f * np.take(tab[2 * j + 1], i0) for j in range(5))

    def point(self, s: np.ndarray, d: np.ndarray | float = 0.0) -> np.ndarray:
        """(..., 2) world position of road coordinates (s, d): ``C(s) + d N(s)``."""
        x, y, th, _ = self.eval(s)
        d = np.asarray(d, dtype=np.float64)
        return np.stack([x - d * np.sin(th), y + d * np.cos(th)], axis=-1)

    def project(
        self, px: np.ndarray, py: np.ndarray, s_guess: np.ndarray | float, iters: int = 8, tol: float = 0.02
    ) -> tuple[np.ndarray, np.ndarray]:
        """Road coordinates (s, d) of world points by Newton's method on the foot-point condition.

        Solves ``(p - C(s)) . T(s) = 0``; its derivative is ``-(1 - kappa d)``. Steps are clamped to
        25 m so a poor guess cannot jump across a bend; a point stops iterating once its step is
        below ``tol`` (Newton's error after such a step is ~ kappa * tol^2, well below a millimetre).
        Points farther from the curve than the radius of a bend have no unique foot point: they get
        one of them (behind the buildings, where nothing on the road depends on it).

        Args:
            px, py: (N,) world coordinates (float64). s_guess: (N,) or scalar initial arc length.

        Returns:
            s, d: (N,) float64.
        """
        px = np.asarray(px, dtype=np.float64)
        py = np.asarray(py, dtype=np.float64)
        s = np.array(np.broadcast_to(np.asarray(s_guess, dtype=np.float64), px.shape))
        d = np.zeros_like(px)
        idx = None  # None = all points (saves gathers on the first pass)
        for _ in range(iters):
            ss = s if idx is None else s[idx]
            x, y, c, sn, k = self.frame(ss)
            ex = (px if idx is None else px[idx]) - x
            ey = (py if idx is None else py[idx]) - y
            dd = ey * c - ex * sn
            step = ex * c + ey * sn
            step /= np.maximum(1.0 - k * dd, 0.2)
            np.clip(step, -25.0, 25.0, out=step)
            if idx is None:
                s += step
                d[:] = dd
                idx = np.flatnonzero(np.abs(step) > tol)
            else:
                s[idx] = ss + step
                d[idx] = dd
                idx = idx[np.abs(step) > tol]
            if idx.size == 0:
                break
        return s, d

    def in_cross_street(self, s: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: ``s`` lies within a cross street's carriageway (widened by ``margin``)."""
        s = np.asarray(s, dtype=np.float64)
        if self.cross_streets.size == 0:
            return np.zeros(s.shape, dtype=bool)
        j = np.clip(np.searchsorted(self.cross_streets, s), 1, self.cross_streets.size) - 1
        near = np.minimum(
            np.abs(s - self.cross_streets[j]),
            np.abs(s - self.cross_streets[np.minimum(j + 1, self.cross_streets.size - 1)]),
        )
        return near < self.cross_half_width + margin


def build_curve(
    rng: np.random.Generator,
    length: float,
    *,
    start_straight: float,
    straight_length: tuple[float, float],
    turn_angle_deg: tuple[float, float],
    min_turn_radius: float,
    cross_street_spacing: float,
    cross_half_width: float,
    ds: float = 0.5,
) -> RoadCurve:
    """Draw a road of at least ``length`` metres: straights alternating with smooth turns.

    Args:
        rng: the generator the layout is drawn from.
        length: total arc length to cover, from s = 0.
        start_straight: the first straight is at least this long (the drive starts inside it).
        straight_length: (min, max) length of a straight.
        turn_angle_deg: (min, max) absolute heading change of one turn; its sign is random.
        min_turn_radius: the peak curvature of a turn is at most 1 / this.
        cross_street_spacing: mean spacing of cross streets on straights (0 disables them).
        cross_half_width: half width of a cross street's carriageway.
        ds: sample spacing.

    Returns:
        The curve, starting at the origin heading along +x.
    """
    pieces: list[tuple[str, float, float]] = []  # (kind, start, length[, peak kappa])
    kappa_peak: list[float] = []
    s = 0.0
    first = True
    while s < length:
        ls = float(rng.uniform(*straight_length))
        if first:
            ls = max(ls, start_straight)
            first = False
        pieces.append(("straight", s, ls))
        kappa_peak.append(0.0)
        s += ls
        angle = np.deg2rad(rng.uniform(*turn_angle_deg)) * rng.choice([-1.0, 1.0])
        # sin^2 profile: heading change = kappa_peak * L / 2, and kappa_peak <= 1 / R_min.
        lt = max(float(rng.uniform(30.0, 90.0)), 2.0 * abs(angle) * min_turn_radius)
        pieces.append(("turn", s, lt))
        kappa_peak.append(2.0 * angle / lt)
        s += lt
    pieces.append(("straight", s, 100.0))  # end on a straight: extrapolation beyond stays straight
    kappa_peak.append(0.0)
    s += 100.0
    n = int(np.ceil(s / ds)) + 1
    s_grid = np.arange(n) * ds
    kappa = np.zeros(n)
    cross: list[float] = []
    for (kind, start, ln), kp in zip(pieces, kappa_peak):
        if kind == "turn":
            m = (s_grid >= start) & (s_grid <= start + ln)
            kappa[m] = kp * np.sin(np.pi * (s_grid[m] - start) / ln) ** 2
        elif cross_street_spacing > 0:
            # cross streets keep clear of the bends (margin) and of each other
            margin = cross_half_width + 12.0
            pos = start + margin + float(rng.exponential(cross_street_spacing * 0.5))
            while pos < start + ln - margin:
                cross.append(pos)
                pos += max(float(rng.exponential(cross_street_spacing)), 2 * margin)
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    c, sn = np.cos(theta), np.sin(theta)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * ds)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (sn[1:] + sn[:-1]) * ds)])
    return RoadCurve(
        s0=0.0,
        ds=ds,
        xy=np.stack([x, y], axis=1),
        theta=theta,
        kappa=kappa,
        cross_streets=np.array(sorted(cross)),
        cross_half_width=cross_half_width,
    )
