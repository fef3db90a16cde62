"""Surface materials: albedo, texture, and the procedural pattern drawn on top (windows, panels).

A material's albedo at a surface point is ``base * (1 + contrast * tex(u / texel, v / texel))``
(clipped), where ``(u, v)`` are metres in the surface's own coordinates, then a pattern of its
``kind`` may paint parts with ``alt`` (facade windows, a vehicle's glass and bumpers, foliage
highlights). ``plain`` materials have contrast 0 and no pattern: they are the texture-less walls.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from umdepth.data.synthetic.textures import TEX_ASPHALT, TEX_GRAIN, TEX_PLASTER

__all__ = [
    "MaterialTable",
    "MaterialBuilder",
    "KIND_GENERIC",
    "KIND_FACADE",
    "KIND_VEHICLE",
    "KIND_FOLIAGE",
    "GROUND_ASPHALT",
    "GROUND_MARKING",
    "GROUND_SIDEWALK",
    "GROUND_KERB",
    "GROUND_YARD",
    "N_GROUND",
    "P_BASE",
    "P_ALT",
    "P_TEXEL",
    "P_CONTRAST",
    "P_KIND",
    "P_TEX",
    "P_PARAMS",
]

KIND_GENERIC, KIND_FACADE, KIND_VEHICLE, KIND_FOLIAGE = range(4)
# The ground's materials occupy the first rows of every table, in this order.
GROUND_ASPHALT, GROUND_MARKING, GROUND_SIDEWALK, GROUND_KERB, GROUND_YARD = range(5)
N_GROUND = 5
# columns of MaterialTable.packed
P_BASE, P_ALT, P_TEXEL, P_CONTRAST, P_KIND, P_TEX, P_PARAMS = 0, 3, 6, 7, 8, 9, 10


@dataclass(frozen=True, eq=False)
class MaterialTable:
    """Column arrays, one row per material.

    Attributes:
        kind: (M,) int8 pattern kind. base, alt: (M, 3) float32 albedos in [0, 1].
        tex: (M,) int64 texture index. texel: (M,) float32 metres per texel. contrast: (M,) float32.
        plain: (M,) bool (texture-less). params: (M, 4) float32 kind-specific pattern parameters
            (facade: floor height, window width, window height, window spacing).
        packed: (M, 14) float32 columns ``P_*`` of the above (derived).
    """

    kind: np.ndarray
    base: np.ndarray
    alt: np.ndarray
    tex: np.ndarray
    texel: np.ndarray
    contrast: np.ndarray
    plain: np.ndarray
    params: np.ndarray

    def __post_init__(self) -> None:
        # one float32 row per material: a single gather fetches everything the shader needs
        packed = np.concatenate(
            [
                self.base,
                self.alt,
                self.texel[:, None],
                self.contrast[:, None],
                self.kind[:, None],
                self.tex[:, None],
                self.params,
            ],
            axis=1,
        ).astype(np.float32)
        object.__setattr__(self, "packed", packed)

    @property
    def luminance(self) -> np.ndarray:
        """(M,) float32 mean albedo luminance (used as LiDAR reflectance)."""
        return (self.base @ np.array([0.299, 0.587, 0.114], dtype=np.float32)).astype(np.float32)


@dataclass
class MaterialBuilder:
    """Collects materials while the world is laid out; ``build()`` freezes them into a table."""

    rows: list[tuple] = field(default_factory=list)

    def add(
        self,
        kind: int,
        base: tuple[float, float, float] | np.ndarray,
        *,
        alt=(0.0, 0.0, 0.0),
        tex: int = TEX_GRAIN,
        texel: float = 0.02,
        contrast: float = 0.2,
        plain: bool = False,
        params=(0.0, 0.0, 0.0, 0.0),
    ) -> int:
        """Append a material; returns its index."""
        if plain:
            contrast = 0.0
        self.rows.append(
            (kind, tuple(np.clip(base, 0, 1)), tuple(np.clip(alt, 0, 1)), tex, texel, contrast, plain, tuple(params))
        )
        return len(self.rows) - 1

    def add_ground(self, rng: np.random.Generator, texture_scale: float, contrast_scale: float) -> None:
        """The five ground materials, in the GROUND_* order (colours jittered by ``rng``)."""
        if self.rows:
            raise RuntimeError("ground materials must be added first")
        j = rng.uniform(-0.03, 0.03, size=3)
        self.add(
            KIND_GENERIC,
            np.array([0.33, 0.33, 0.34]) + j,
            tex=TEX_ASPHALT,
            texel=0.012 * texture_scale,
            contrast=0.28 * contrast_scale,
        )
        self.add(
            KIND_GENERIC,
            (0.88, 0.88, 0.84),
            tex=TEX_ASPHALT,
            texel=0.012 * texture_scale,
            contrast=0.08 * contrast_scale,
        )
        self.add(
            KIND_GENERIC,
            np.array([0.55, 0.53, 0.50]) + j,
            alt=(0.42, 0.41, 0.39),
            tex=TEX_PLASTER,
            texel=0.02 * texture_scale,
            contrast=0.22 * contrast_scale,
        )
        self.add(
            KIND_GENERIC, (0.68, 0.67, 0.64), tex=TEX_GRAIN, texel=0.01 * texture_scale, contrast=0.18 * contrast_scale
        )
        self.add(
            KIND_GENERIC,
            np.array([0.30, 0.40, 0.20]) + j,
            tex=TEX_ASPHALT,
            texel=0.03 * texture_scale,
            contrast=0.35 * contrast_scale,
        )

    def build(self) -> MaterialTable:
        cols = list(zip(*self.rows))
        return MaterialTable(
            kind=np.array(cols[0], dtype=np.int8),
            base=np.array(cols[1], dtype=np.float32),
            alt=np.array(cols[2], dtype=np.float32),
            tex=np.array(cols[3], dtype=np.int64),
            texel=np.array(cols[4], dtype=np.float32),
            contrast=np.array(cols[5], dtype=np.float32),
            plain=np.array(cols[6], dtype=bool),
            params=np.array(cols[7], dtype=np.float32),
        )
