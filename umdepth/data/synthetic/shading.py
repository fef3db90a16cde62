"""Surface colour: textured albedo, procedural patterns, Lambertian light from a fixed sun, haze, sky.

Everything a surface shows is a function of the surface point in its own frame (world for the
static scene, the vehicle's frame for a vehicle) and of its world normal; nothing depends on the
viewing direction except the haze, which grows with distance only beyond ``haze_start * max_depth``
(aerial perspective, so culling at ``max_depth`` is invisible). Static surfaces therefore keep their
colour from frame to frame -- the premise of photometric self-supervision -- up to that haze.
The sky is a smooth gradient over the world elevation of the ray: texture-less and at infinity.

Patterns (lane markings, sidewalk tiles, windows, vehicle glass) are drawn with an analytic
coverage ``clip((half_width - |x|) / footprint + 1/2, 0, 1)``, i.e. box-filtered at the pixel's
footprint on the surface, and fade to their mean once the footprint exceeds the pattern's scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from umdepth.data.synthetic.ground import GROUND_KERB, GROUND_ROAD, GROUND_TOP, GroundHits
from umdepth.data.synthetic.materials import (
    GROUND_ASPHALT,
    GROUND_MARKING,
    GROUND_SIDEWALK,
    GROUND_YARD,
    KIND_FACADE,
    KIND_FOLIAGE,
    KIND_VEHICLE,
    P_ALT,
    P_BASE,
    P_CONTRAST,
    P_KIND,
    P_PARAMS,
    P_TEX,
    P_TEXEL,
    MaterialTable,
)
from umdepth.data.synthetic.materials import GROUND_KERB as MAT_KERB
from umdepth.data.synthetic.primitives import SHAPE_BOX, SHAPE_CYLINDER, SHAPE_SPHERE, Primitives
from umdepth.data.synthetic.road import CrossSection, RoadCurve
from umdepth.data.synthetic.textures import TextureBank
from umdepth.data.synthetic.traffic import PART_BODY, PART_CABIN, PART_TALL

__all__ = ["Lighting", "sky_colour", "shade_hits", "coverage", "object_normals", "haze_weight", "HAZE_TEXTURELESS"]

_HORIZON = np.array([0.80, 0.85, 0.90], np.float32)
_ZENITH = np.array([0.38, 0.56, 0.84], np.float32)


@dataclass(frozen=True)
class Lighting:
    """Fixed sun and ambient light, haze range.

    Attributes:
        sun: (3,) unit world vector towards the sun. ambient, sun_strength: light levels.
        haze_start, max_depth: haze ramps from 0 at ``haze_start`` to 1 at ``max_depth`` (m, range).
    """

    sun: np.ndarray
    ambient: float
    sun_strength: float
    haze_start: float
    max_depth: float

    @staticmethod
    def from_angles(
        azimuth_deg: float,
        elevation_deg: float,
        ambient: float,
        sun_strength: float,
        haze_start: float,
        max_depth: float,
    ) -> "Lighting":
        az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
        sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], np.float32)
        return Lighting(sun, ambient, sun_strength, haze_start, max_depth)


def coverage(x: np.ndarray, half_width: float | np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Box-filtered indicator of ``|x| < half_width`` for a pixel footprint (same units)."""
    out = np.abs(x)
    np.subtract(half_width, out, out=out)
    out /= footprint
    out += 0.5
    return np.clip(out, 0.0, 1.0, out=out)


def _hash01(*keys: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) of integer-valued keys (FNV-1a + a final mix)."""
    h = np.full(np.shape(keys[0]), 2166136261, dtype=np.uint32)
    for k in keys:
        h ^= np.asarray(k).astype(np.int64).astype(np.uint32)
        h *= np.uint32(16777619)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    return h.astype(np.float32) * np.float32(2.0**-32)


HAZE_TEXTURELESS = 0.95  # surfaces hazed at least this much count as texture-less


def haze_weight(rng: np.ndarray, light: Lighting) -> np.ndarray:
    """Haze weight in [0, 1] at ranges ``rng`` (m): smoothstep from ``haze_start`` to ``max_depth``."""
    h = np.clip((rng - light.haze_start) / max(light.max_depth - light.haze_start, 1e-6), 0.0, 1.0)
    return h * h * (3.0 - 2.0 * h)


def sky_colour(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """(N, 3) float32 sky colour of world ray directions: a gradient over elevation."""
    e = dz / np.sqrt(dx * dx + dy * dy + dz * dz)
    w = np.sqrt(np.clip(e, 0.0, 1.0)).astype(np.float32)[:, None]
    return _HORIZON + (_ZENITH - _HORIZON) * w


@dataclass
class _ObjectHits:
    """Hit geometry on primitives (M hits), all float32 except ``axis`` (int8: face normal axis)."""

    lx: np.ndarray  # local (primitive-frame) hit coordinates
    ly: np.ndarray
    lz: np.ndarray
    hx: np.ndarray  # half extents
    hy: np.ndarray
    hz: np.ndarray
    axis: np.ndarray
    sign: np.ndarray
    nx: np.ndarray  # world normal
    ny: np.ndarray
    nz: np.ndarray
    u: np.ndarray  # texture coordinates (m)
    v: np.ndarray


def _object_geometry(
    prims: Primitives, k: np.ndarray, t: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, origin: np.ndarray
) -> _ObjectHits:
    """Local coordinates, face and world normal of hits at parameters ``t`` along rays ``d`` on primitives ``k``."""
    tab = np.empty((len(prims), 9), np.float32)
    tab[:, 0:3] = prims.center - origin
    tab[:, 3] = np.cos(prims.yaw)
    tab[:, 4] = np.sin(prims.yaw)
    tab[:, 5:8] = prims.half
    tab[:, 8] = prims.shape
    row = tab[k]
    qx = dx * t - row[:, 0]
    qy = dy * t - row[:, 1]
    qz = dz * t - row[:, 2]
    cs, sn = row[:, 3], row[:, 4]
    lx = cs * qx + sn * qy
    ly = cs * qy - sn * qx
    lz = qz
    hx, hy, hz = row[:, 5], row[:, 6], row[:, 7]
    ax, ay, az = np.abs(lx) / hx, np.abs(ly) / hy, np.abs(lz) / hz
    axis = np.where(ax >= ay, np.where(ax >= az, 0, 2), np.where(ay >= az, 1, 2)).astype(np.int8)
    on_x, on_y, on_z = axis == 0, axis == 1, axis == 2
    sign = np.sign(np.where(on_x, lx, np.where(on_y, ly, lz))).astype(np.float32)
    nx = np.where(on_x, cs, np.where(on_y, -sn, 0.0)).astype(np.float32) * sign
    ny = np.where(on_x, sn, np.where(on_y, cs, 0.0)).astype(np.float32) * sign
    nz = np.where(on_z, sign, 0.0).astype(np.float32)
    # texture coordinates on a box face: the two in-face axes; the horizontal one runs from a corner
    u = np.where(on_x, ly + hy, lx + hx)
    u = np.where(on_z, lx, u)
    v = np.where(on_z, ly, lz + hz)
    shape = row[:, 8]
    r = np.flatnonzero(shape != SHAPE_BOX)
    if r.size:
        rad = hx[r]
        u[r] = np.arctan2(qy[r], qx[r]) * rad
        v[r] = qz[r] + hz[r]
        sph = shape[r] == SHAPE_SPHERE
        cap = (shape[r] == SHAPE_CYLINDER) & (np.abs(qz[r] - hz[r]) <= 1e-3)
        side = ~sph & ~cap
        nx[r] = np.where(side | sph, qx[r] / rad, 0.0)
        ny[r] = np.where(side | sph, qy[r] / rad, 0.0)
        nz[r] = np.where(sph, qz[r] / rad, np.where(cap, 1.0, 0.0))
        axis[r] = np.where(cap, 2, 0)
    return _ObjectHits(lx, ly, lz, hx, hy, hz, axis, sign, nx, ny, nz, u, v)


def object_normals(
    prims: Primitives, k: np.ndarray, t: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, origin: np.ndarray
) -> np.ndarray:
    """(M, 3) float32 world normals of the hits at ``t`` along rays ``d`` (from ``origin``) on primitives ``k``."""
    g = _object_geometry(prims, k, t, dx, dy, dz, origin)
    return np.stack([g.nx, g.ny, g.nz], axis=1)


def _facade(
    albedo: np.ndarray,
    mt: np.ndarray,
    mat_id: np.ndarray,
    along: np.ndarray,
    up: np.ndarray,
    fp: np.ndarray,
    axis: np.ndarray,
) -> np.ndarray:
    """Window grid (glass, frames) on the vertical faces of facade materials; returns the new albedo."""
    floor_h, win_w, win_h, spacing = (mt[:, P_PARAMS + j] for j in range(4))
    fl = np.floor(up / floor_h)
    zin = up - fl * floor_h
    ground = fl == 0
    sill = np.where(ground, 0.35, 0.9).astype(np.float32)
    wh = np.where(ground, floor_h - 0.8, win_h)
    zc = zin - (sill + 0.5 * wh)
    wi = np.floor(along / spacing)
    uc = along - wi * spacing - 0.5 * spacing
    glass_cov = coverage(zc, 0.5 * wh, fp) * coverage(uc, 0.5 * win_w, fp)
    frame_cov = coverage(zc, 0.5 * wh + 0.09, fp) * coverage(uc, 0.5 * win_w + 0.09, fp)
    # past the pattern's scale, fade to the mean coverage (band limit)
    fade = np.clip(fp / (0.25 * np.minimum(win_w, spacing - win_w)) - 1.0, 0.0, 1.0)
    mean_g = (win_w / spacing) * (wh / floor_h)
    glass_cov += (mean_g - glass_cov) * fade
    frame_cov += (mean_g * 1.3 - frame_cov) * fade
    frame_cov *= axis != 2  # roofs have no windows
    glass_cov *= axis != 2
    lit = _hash01(mat_id, fl, wi, axis)
    glass = mt[:, P_ALT : P_ALT + 3] * (0.55 + 1.1 * lit)[:, None]
    frame = albedo * 0.6 + 0.3
    col = albedo + (frame - albedo) * frame_cov[:, None]
    col += (glass - col) * glass_cov[:, None]
    return col


def _vehicle(albedo: np.ndarray, mt: np.ndarray, g: _ObjectHits, fp: np.ndarray, tex: np.ndarray) -> np.ndarray:
    """Glass, pillars, bumpers, lights and plates on vehicle parts; returns the new albedo."""
    lx, ly, lz, hx, hy, hz = g.lx, g.ly, g.lz, g.hx, g.hy, g.hz
    part = mt[:, P_PARAMS].astype(np.int64)
    vert = g.axis != 2
    side = g.axis == 1
    endf = g.axis == 0
    body = part == PART_BODY
    cab = part == PART_CABIN
    tall = part == PART_TALL
    dark = np.where((body | tall) & vert, coverage(lz + hz, 0.18, fp), 0.0)
    seam = np.maximum(coverage(lx - 0.4 * hx, 0.012, fp), coverage(lx + 0.4 * hx, 0.012, fp))
    dark = np.maximum(dark, np.where(body & side, seam, 0.0)).astype(np.float32)
    band_cab = coverage(lz, hz - 0.06, fp)
    glass = np.where(cab & side, band_cab * coverage(lx, hx - 0.12, fp) * (1.0 - coverage(lx, 0.05, fp)), 0.0)
    glass = np.where(cab & endf, band_cab * coverage(ly, hy - 0.08, fp), glass)
    pitch = np.maximum(mt[:, P_PARAMS + 1], 0.5)
    w = np.mod(lx + hx, pitch)
    pillar = coverage(np.minimum(w, pitch - w), 0.07, fp)
    glass = np.where(tall & side, coverage(lz - (hz - 0.55), 0.33, fp) * (1.0 - pillar), glass)
    glass = np.where(tall & endf, coverage(lz - (hz - 0.6), 0.42, fp) * coverage(ly, hy - 0.12, fp), glass).astype(
        np.float32
    )
    alt = mt[:, P_ALT : P_ALT + 3]
    col = albedo + (alt * 1.2 - albedo) * dark[:, None]
    col += (alt * (1.0 + 0.5 * tex)[:, None] - col) * glass[:, None]
    e = np.flatnonzero(body & endf)  # lights and a plate on the ends of the body
    if e.size:
        lamp = coverage(np.abs(ly[e]) - (hy[e] - 0.3), 0.16, fp[e]) * coverage(lz[e] - (hz[e] - 0.16), 0.08, fp[e])
        lamp_col = np.where((g.sign[e] > 0)[:, None], np.float32([0.95, 0.95, 0.85]), np.float32([0.75, 0.08, 0.06]))
        plate = coverage(ly[e], 0.26, fp[e]) * coverage(lz[e] - (-hz[e] + 0.32), 0.06, fp[e])
        c = col[e]
        c += (lamp_col - c) * lamp[:, None]
        c += (np.float32([0.92, 0.92, 0.85]) - c) * plate[:, None]
        col[e] = c
    return col


def _marking_coverage(xs: CrossSection, road: RoadCurve, s: np.ndarray, d: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Coverage of the lane markings (dashed separators, solid edge and centre lines) at road points."""
    dashed, solid = xs.lane_lines()
    s = s.astype(np.float32)
    d = d.astype(np.float32)
    cov = np.zeros(s.size, np.float32)
    dash_s = coverage(np.mod(s, np.float32(9.0)) - 1.5, 1.5, fp)
    for dl in dashed:
        np.maximum(cov, coverage(d - dl, 0.06, fp) * dash_s, out=cov)
    for dl in solid:
        np.maximum(cov, coverage(d - dl, 0.075, fp), out=cov)
    cov[road.in_cross_street(s, -0.5)] = 0.0
    cov *= 1.0 - 0.5 * np.clip(fp / 0.12 - 1.0, 0.0, 1.0)  # lines narrower than the footprint fade out
    return cov


def _ground_materials(g: GroundHits, xs: CrossSection, road: RoadCurve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Material row and texture coordinates (m) of ground hits."""
    m = np.full(g.t.size, GROUND_ASPHALT, np.int64)
    top = g.kind == GROUND_TOP
    kerb_face = g.kind == GROUND_KERB
    dist_kerb = np.minimum(np.abs(g.d - xs.kerb_right), np.abs(g.d - xs.kerb_left))
    if road.cross_streets.size:
        j = np.clip(np.searchsorted(road.cross_streets, g.s), 1, road.cross_streets.size) - 1
        near_c = np.minimum(
            np.abs(g.s - road.cross_streets[j]),
            np.abs(g.s - road.cross_streets[np.minimum(j + 1, road.cross_streets.size - 1)]),
        )
        beyond = (g.d < xs.kerb_right) | (g.d > xs.kerb_left)
        dist_kerb = np.where(beyond, np.minimum(dist_kerb, np.abs(near_c - road.cross_half_width)), dist_kerb)
    outer = (g.d < xs.kerb_right - xs.sidewalk_width) | (g.d > xs.kerb_left + xs.sidewalk_width)
    m[top] = GROUND_SIDEWALK
    m[top & outer] = GROUND_YARD
    m[top & (dist_kerb < 0.3)] = MAT_KERB
    m[kerb_face] = MAT_KERB
    # kerb faces: texture along the road and up the face; everything else in world x, y
    u = np.where(kerb_face, g.s, g.x).astype(np.float32)
    v = np.where(kerb_face, g.z * 3.0, g.y).astype(np.float32)
    return m, u, v


def _sidewalk_tiles(
    albedo: np.ndarray, grout_col: np.ndarray, s: np.ndarray, d: np.ndarray, fp: np.ndarray
) -> np.ndarray:
    """40 cm paving tiles with per-tile brightness and grout lines, in road coordinates."""
    ts = 0.4
    gs = np.mod(s, ts).astype(np.float32)
    gd = np.mod(d, ts).astype(np.float32)
    grout = np.maximum(coverage(np.minimum(gs, ts - gs), 0.012, fp), coverage(np.minimum(gd, ts - gd), 0.012, fp))
    grout *= 1.0 - 0.7 * np.clip(fp / 0.05 - 1.0, 0.0, 1.0)
    tile = 0.8 + 0.4 * _hash01(np.floor(s / ts), np.floor(d / ts))
    tile += (1.0 - tile) * np.clip(fp / 0.2 - 1.0, 0.0, 1.0)
    a = albedo * tile[:, None]
    a += (grout_col - a) * grout[:, None]
    return a


def shade_hits(
    dirs: tuple[np.ndarray, np.ndarray, np.ndarray],
    origin: np.ndarray,
    zbuf: np.ndarray,
    pid: np.ndarray,
    ground: GroundHits,
    prims: Primitives,
    mats: MaterialTable,
    bank: TextureBank,
    light: Lighting,
    road: RoadCurve,
    xs: CrossSection,
    pix_angle: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour every ray of a grid.

    Args:
        dirs: flat (N,) float32 world ray direction components. origin: (3,) world ray origin.
        zbuf: (N,) nearest hit parameter (inf = none). pid: (N,) primitive index, or < 0 for none.
        ground: ground hits (their rays have pid < 0 and a finite zbuf). prims: the frame's primitives.
        mats, bank, light: appearance. road, xs: the street (markings, tiles).
        pix_angle: angle subtended by one pixel (rad): sets the texture footprint.

    Returns:
        rgb: (N, 3) float32 in [0, 1]; plain: (N,) bool (texture-less: sky, plain materials, full haze).
    """
    dx, dy, dz = dirs
    n = zbuf.size
    rgb = np.empty((n, 3), np.float32)
    plain = np.ones(n, bool)
    hit_obj = np.flatnonzero(pid >= 0)
    sel = np.concatenate([hit_obj, ground.index])
    no, ng = hit_obj.size, ground.index.size
    is_hit = np.zeros(n, bool)
    is_hit[sel] = True
    sky = np.flatnonzero(~is_hit)
    rgb[sky] = sky_colour(dx[sky], dy[sky], dz[sky])
    if sel.size == 0:
        return rgb, plain
    dxs, dys, dzs = dx[sel], dy[sel], dz[sel]
    dn = np.sqrt(dxs * dxs + dys * dys + dzs * dzs)
    t = zbuf[sel]
    rng = t * dn
    # ---- geometry: normals, materials, texture coordinates
    k = pid[hit_obj]
    g = _object_geometry(prims, k, t[:no], dxs[:no], dys[:no], dzs[:no], origin)
    m_g, u_g, v_g = _ground_materials(ground, xs, road)
    nx = np.concatenate([g.nx, ground.normal[:, 0]])
    ny = np.concatenate([g.ny, ground.normal[:, 1]])
    nz = np.concatenate([g.nz, ground.normal[:, 2]])
    m = np.concatenate([prims.material[k].astype(np.int64), m_g])
    u = np.concatenate([g.u, u_g])
    v = np.concatenate([g.v, v_g])
    cosi = np.abs(nx * dxs + ny * dys + nz * dzs) / dn
    fp = rng * np.float32(pix_angle) / np.sqrt(np.maximum(cosi, 0.04))  # geometric mean of the two footprint axes
    mt = mats.packed[m]
    inv_texel = 1.0 / mt[:, P_TEXEL]
    tex = bank.lookup(mt[:, P_TEX].astype(np.int32), u * inv_texel, v * inv_texel, fp * inv_texel)
    albedo = mt[:, P_BASE : P_BASE + 3] * (1.0 + mt[:, P_CONTRAST] * tex)[:, None]
    # ---- patterns
    kind = mt[:, P_KIND]
    f = np.flatnonzero(kind[:no] == KIND_FACADE)
    if f.size:
        along = np.where(g.axis[f] == 0, g.ly[f] + g.hy[f], g.lx[f] + g.hx[f])
        albedo[f] = _facade(albedo[f], mt[f], m[f], along, g.lz[f] + g.hz[f], fp[f], g.axis[f])
    vh = np.flatnonzero(kind[:no] == KIND_VEHICLE)
    if vh.size:
        gv = _ObjectHits(*(getattr(g, name)[vh] for name in g.__dataclass_fields__))
        albedo[vh] = _vehicle(albedo[vh], mt[vh], gv, fp[vh], tex[vh])
    fo = np.flatnonzero(kind == KIND_FOLIAGE)
    if fo.size:
        w = np.clip(0.5 + 1.2 * tex[fo] * mt[fo, P_CONTRAST], 0.0, 1.0)[:, None]
        base = mt[fo, P_BASE : P_BASE + 3]
        albedo[fo] = base + (mt[fo, P_ALT : P_ALT + 3] - base) * w
    if ng:
        road_px = np.flatnonzero(ground.kind == GROUND_ROAD)
        if road_px.size:
            r = no + road_px
            cov = _marking_coverage(xs, road, ground.s[road_px], ground.d[road_px], fp[r])
            mark = mats.base[GROUND_MARKING] * (1.0 + mats.contrast[GROUND_MARKING] * tex[r])[:, None]
            albedo[r] += (mark - albedo[r]) * cov[:, None]
        walk = np.flatnonzero(m_g == GROUND_SIDEWALK)
        if walk.size:
            w = no + walk
            albedo[w] = _sidewalk_tiles(albedo[w], mats.alt[GROUND_SIDEWALK], ground.s[walk], ground.d[walk], fp[w])
    np.clip(albedo, 0.0, 1.0, out=albedo)
    # ---- Lambertian light from the sun plus a sky-dependent ambient term
    lam = np.maximum(nx * light.sun[0] + ny * light.sun[1] + nz * light.sun[2], 0.0)
    shade = light.ambient * (0.8 + 0.2 * nz) + light.sun_strength * lam
    col = albedo * shade[:, None]
    # ---- haze towards the sky colour of the same direction
    h = haze_weight(rng, light)
    hz = np.flatnonzero(h > 0)
    if hz.size:
        col[hz] += (sky_colour(dxs[hz], dys[hz], dzs[hz]) - col[hz]) * h[hz, None]
    rgb[sel] = col
    is_plain = h >= HAZE_TEXTURELESS
    is_plain[:no] |= mats.plain[m[:no]]
    plain[sel] = is_plain
    return rgb, plain
