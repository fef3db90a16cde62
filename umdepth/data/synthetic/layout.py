"""Static content along the road: buildings (textured or plain), walls, poles, trees, roadside boxes.

All placements are in road coordinates (s, d) and turned into world primitives here. A building
is a box whose street face is the chord of the facade line between its two ends, pushed outwards
by the chord's sagitta on a bend so it never reaches into the sidewalk.
"""

from __future__ import annotations

import numpy as np

from umdepth.data.synthetic.materials import KIND_FACADE, KIND_FOLIAGE, KIND_GENERIC, MaterialBuilder
from umdepth.data.synthetic.primitives import PrimitiveList, Primitives
from umdepth.data.synthetic.road import CrossSection, RoadCurve
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.textures import TEX_FOLIAGE, TEX_GRAIN, TEX_PLASTER, TEX_STREAKS

__all__ = ["build_static", "StaticWorld"]

_FACADE_COLOURS = np.array(
    [
        [0.80, 0.74, 0.62],
        [0.70, 0.70, 0.68],
        [0.62, 0.34, 0.26],
        [0.85, 0.80, 0.55],
        [0.88, 0.87, 0.84],
        [0.45, 0.45, 0.48],
        [0.66, 0.52, 0.40],
        [0.55, 0.60, 0.62],
        [0.78, 0.62, 0.55],
        [0.40, 0.30, 0.25],
    ]
)
_PLAIN_COLOURS = np.array([[0.82, 0.80, 0.76], [0.60, 0.62, 0.64], [0.74, 0.70, 0.60], [0.50, 0.50, 0.50]])


class StaticWorld:
    """Static primitives sorted by arc length, so a frame selects its neighbourhood by bisection.

    Attributes:
        prims: the primitives (instance 0, not moving). s_pos: (N,) sorted arc length of each centre.
        reach: the largest along-road half extent of any primitive (widens a selection window).
    """

    def __init__(self, prims: Primitives, s_pos: np.ndarray):
        order = np.argsort(s_pos, kind="stable")
        self.prims = prims.take(order)
        self.s_pos = s_pos[order]
        self.reach = float(self.prims.radius.max()) if len(self.prims) else 0.0

    def near(self, s_lo: float, s_hi: float) -> Primitives:
        """Primitives whose centre lies in [s_lo - reach, s_hi + reach]."""
        a = np.searchsorted(self.s_pos, s_lo - self.reach)
        b = np.searchsorted(self.s_pos, s_hi + self.reach, side="right")
        return self.prims.take(np.arange(a, b))


def _box_on_facade(
    out: PrimitiveList,
    road: RoadCurve,
    s_a: float,
    s_b: float,
    d_face: float,
    side: int,
    depth: float,
    height: float,
    material: int,
    z0: float = 0.0,
) -> None:
    p0, p1 = road.point(np.array([s_a, s_b]), d_face)
    u = p1 - p0
    length = float(np.hypot(*u))
    u /= length
    n_out = side * np.array([-u[1], u[0]])
    q = road.point(np.linspace(s_a, s_b, 9), d_face)
    push = max(0.0, float(np.max((q - p0) @ n_out)))
    c = 0.5 * (p0 + p1) + n_out * (push + 0.5 * depth)
    out.box(
        c[0],
        c[1],
        z0 + 0.5 * height,
        float(np.arctan2(u[1], u[0])),
        0.5 * length,
        0.5 * depth,
        0.5 * height,
        material,
        s=0.5 * (s_a + s_b),
    )


def _facade_material(rng: np.random.Generator, mats: MaterialBuilder, scene: SceneConfig, plain: bool) -> int:
    ts, cs = scene.texture_scale, scene.texture_contrast
    if plain:
        col = _PLAIN_COLOURS[rng.integers(len(_PLAIN_COLOURS))] + rng.uniform(-0.03, 0.03, 3)
        return mats.add(KIND_GENERIC, col, plain=True)
    col = _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))] + rng.uniform(-0.04, 0.04, 3)
    glass = np.array([0.13, 0.16, 0.20]) + rng.uniform(-0.03, 0.05, 3)
    floor_h = rng.uniform(2.8, 3.6)
    win_w = rng.uniform(0.9, 1.6)
    spacing = win_w + rng.uniform(0.8, 2.2)
    win_h = rng.uniform(1.1, min(1.9, floor_h - 0.9))
    return mats.add(
        KIND_FACADE,
        col,
        alt=glass,
        tex=TEX_PLASTER,
        texel=rng.uniform(0.02, 0.035) * ts,
        contrast=rng.uniform(0.15, 0.3) * cs,
        params=(floor_h, win_w, win_h, spacing),
    )


def _blocked(road: RoadCurve, s_a: float, s_b: float, clearance: float) -> float | None:
    """The cross street that [s_a, s_b] would overlap (with ``clearance``), or None."""
    for sc in road.cross_streets:
        if s_b > sc - road.cross_half_width - clearance and s_a < sc + road.cross_half_width + clearance:
            return float(sc)
    return None


def _row(
    out: PrimitiveList,
    rng: np.random.Generator,
    road: RoadCurve,
    mats: MaterialBuilder,
    scene: SceneConfig,
    s_lo: float,
    s_hi: float,
    d_face0: float,
    side: int,
    back: bool,
) -> None:
    """One row of buildings along a side (``side`` -1 right, +1 left) between ``s_lo`` and ``s_hi``.

    The front row leaves random gaps (``building_density``), half of them closed by a garden wall;
    the back row stands 14-26 m further out without gaps. Cross streets stay clear.
    """
    clearance = scene.sidewalk_width + 1.0
    s = s_lo + rng.uniform(0.0, 10.0)
    while s < s_hi:
        occupied = back or rng.random() < scene.building_density
        length = rng.uniform(15.0, 40.0) if back else (rng.uniform(8.0, 26.0) if occupied else rng.uniform(4.0, 12.0))
        sc = _blocked(road, s, s + length, clearance)
        if sc is not None:
            s = sc + road.cross_half_width + clearance + rng.uniform(0.0, 1.0)
            continue
        setback = rng.uniform(*scene.building_setback)
        d_face = d_face0 + side * (setback + (rng.uniform(14.0, 26.0) if back else 0.0))
        if occupied:
            plain = rng.random() < scene.plain_wall_fraction
            lo, hi = scene.building_height
            height = rng.uniform(lo, hi) * (rng.uniform(1.2, 1.8) if back else 1.0)
            depth = rng.uniform(8.0, 16.0)
            _box_on_facade(
                out, road, s, s + length, d_face, side, depth, height, _facade_material(rng, mats, scene, plain)
            )
            s += length + (0.0 if back else rng.uniform(0.0, 2.5))
        else:
            # a gap: a low garden wall along the facade line half of the time
            if rng.random() < 0.5:
                plain = rng.random() < scene.plain_wall_fraction
                mat = (
                    mats.add(KIND_GENERIC, _PLAIN_COLOURS[rng.integers(len(_PLAIN_COLOURS))], plain=True)
                    if plain
                    else mats.add(
                        KIND_GENERIC,
                        _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))],
                        tex=TEX_STREAKS,
                        texel=0.02 * scene.texture_scale,
                        contrast=0.3 * scene.texture_contrast,
                    )
                )
                _box_on_facade(out, road, s, s + length, d_face0, side, 0.35, rng.uniform(1.0, 2.4), mat)
            s += length


def _along(rng: np.random.Generator, s_lo: float, s_hi: float, per_100m: float) -> np.ndarray:
    """Jittered regular positions with mean density ``per_100m``."""
    if per_100m <= 0:
        return np.zeros(0)
    step = 100.0 / per_100m
    pos = np.arange(s_lo + rng.uniform(0, step), s_hi, step)
    return pos + rng.uniform(-0.3, 0.3, pos.size) * step


def build_static(
    rng: np.random.Generator,
    road: RoadCurve,
    xs: CrossSection,
    scene: SceneConfig,
    s_lo: float,
    s_hi: float,
    mats: MaterialBuilder,
) -> StaticWorld:
    """Lay out everything static between arc lengths ``s_lo`` and ``s_hi``.

    Args:
        rng: generator (consumed in a fixed order: the layout is a function of its state).
        road, xs: the road curve and its cross-section.
        scene: the knobs (densities, heights, plain-wall fraction, texture scale/contrast).
        s_lo, s_hi: the stretch to fill.
        mats: material collector (ground materials already in it).

    Returns:
        The static world.
    """
    out = PrimitiveList()
    ts, cs = scene.texture_scale, scene.texture_contrast
    for side, kerb in ((-1, xs.kerb_right), (1, xs.kerb_left)):
        d_face = kerb + side * scene.sidewalk_width
        _row(out, rng, road, mats, scene, s_lo, s_hi, d_face, side, back=False)
        if scene.back_row:
            _row(out, rng, road, mats, scene, s_lo, s_hi, d_face + side * 2.0, side, back=True)
        # poles near the kerb
        metal = mats.add(KIND_GENERIC, (0.45, 0.46, 0.48), tex=TEX_STREAKS, texel=0.01 * ts, contrast=0.35 * cs)
        for s in _along(rng, s_lo, s_hi, 0.5 * scene.poles_per_100m):
            if road.in_cross_street(np.array([s]), 1.0)[0]:
                continue
            x, y = road.point(np.array([s]), kerb + side * 0.5)[0]
            out.cylinder(x, y, 0.0, rng.uniform(5.0, 8.0), rng.uniform(0.08, 0.14), metal, s=s)
        # trees: a trunk and a round crown kept above the parked vans
        bark = mats.add(KIND_GENERIC, (0.36, 0.27, 0.20), tex=TEX_STREAKS, texel=0.012 * ts, contrast=0.45 * cs)
        for s in _along(rng, s_lo, s_hi, 0.5 * scene.trees_per_100m):
            if road.in_cross_street(np.array([s]), 2.5)[0]:
                continue
            x, y = road.point(np.array([s]), kerb + side * rng.uniform(1.0, max(1.1, scene.sidewalk_width - 2.0)))[0]
            h = rng.uniform(2.2, 3.6)
            r = rng.uniform(1.4, 2.6)
            zc = max(h + 0.5 * r, 2.6 + r)
            out.cylinder(x, y, 0.0, zc - 0.5 * r, rng.uniform(0.12, 0.25), bark, s=s)
            leaf = mats.add(
                KIND_FOLIAGE,
                np.array([0.20, 0.36, 0.14]) + rng.uniform(-0.05, 0.05, 3),
                alt=(0.42, 0.58, 0.25),
                tex=TEX_FOLIAGE,
                texel=rng.uniform(0.02, 0.04) * ts,
                contrast=0.5 * cs,
            )
            out.sphere(x, y, zc, r, leaf, s=s)
        # roadside boxes: cabinets and bins, near the kerb or against the facade line
        for s in _along(rng, s_lo, s_hi, 0.5 * scene.boxes_per_100m):
            if road.in_cross_street(np.array([s]), 1.5)[0]:
                continue
            d = kerb + side * (rng.uniform(0.5, 1.0) if rng.random() < 0.5 else scene.sidewalk_width - 0.6)
            x, y = road.point(np.array([s]), d)[0]
            _, _, th, _ = road.eval(np.array([s]))
            col = rng.uniform(0.2, 0.75, 3)
            mat = mats.add(
                KIND_GENERIC,
                col,
                tex=TEX_GRAIN if rng.random() < 0.5 else TEX_STREAKS,
                texel=0.008 * ts,
                contrast=0.35 * cs,
            )
            hz = rng.uniform(0.4, 0.8)
            out.box(x, y, hz, float(th[0]), rng.uniform(0.25, 0.7), rng.uniform(0.2, 0.4), hz, mat, s=s)
    return StaticWorld(*out.build())
