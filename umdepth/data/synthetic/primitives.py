"""The analytic primitives of the world, as column arrays: yaw-oriented boxes, vertical cylinders, spheres.

Every primitive is described by a centre, a yaw about the world z axis and half extents, which
for a box are its own and for the round shapes are those of their axis-aligned bounding box
(a cylinder of radius r and height h: (r, r, h/2); a sphere of radius r: (r, r, r)). One layout
therefore serves intersection, culling and screen-space bounds for all shapes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Primitives", "SHAPE_BOX", "SHAPE_CYLINDER", "SHAPE_SPHERE", "PrimitiveList"]

SHAPE_BOX, SHAPE_CYLINDER, SHAPE_SPHERE = 0, 1, 2


@dataclass(frozen=True, eq=False)
class Primitives:
    """N primitives.

    Attributes:
        shape: (N,) int8 SHAPE_*. center: (N, 3) float64 world. yaw: (N,) float64 rad.
        half: (N, 3) float64 half extents. material: (N,) int32 row of the material table.
        instance: (N,) int32 vehicle id (0 = static background). moving: (N,) bool, the instance
            moves independently at this instant.
    """

    shape: np.ndarray
    center: np.ndarray
    yaw: np.ndarray
    half: np.ndarray
    material: np.ndarray
    instance: np.ndarray
    moving: np.ndarray

    def __len__(self) -> int:
        return int(self.shape.shape[0])

    @property
    def radius(self) -> np.ndarray:
        """(N,) bounding-sphere radius."""
        return np.linalg.norm(self.half, axis=1)

    def take(self, idx: np.ndarray) -> "Primitives":
        return Primitives(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))

    @staticmethod
    def concat(parts: list["Primitives"]) -> "Primitives":
        parts = [p for p in parts if len(p)] or parts[:1]
        return Primitives(*(np.concatenate([getattr(p, f) for p in parts]) for f in Primitives.__dataclass_fields__))

    @staticmethod
    def empty() -> "Primitives":
        return Primitives(
            np.zeros(0, np.int8),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros(0, np.int32),
            np.zeros(0, np.int32),
            np.zeros(0, bool),
        )


class PrimitiveList:
    """Accumulates static primitives during layout, each with the arc length ``s`` it belongs to."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.s: list[float] = []

    def box(
        self, x: float, y: float, z: float, yaw: float, hx: float, hy: float, hz: float, material: int, *, s: float
    ) -> None:
        self.rows.append((0, x, y, z, yaw, hx, hy, hz, material))
        self.s.append(s)

    def cylinder(self, x: float, y: float, z0: float, z1: float, r: float, material: int, *, s: float) -> None:
        self.rows.append((1, x, y, 0.5 * (z0 + z1), 0.0, r, r, 0.5 * (z1 - z0), material))
        self.s.append(s)

    def sphere(self, x: float, y: float, z: float, r: float, material: int, *, s: float) -> None:
        self.rows.append((2, x, y, z, 0.0, r, r, r, material))
        self.s.append(s)

    def build(self) -> tuple[Primitives, np.ndarray]:
        """(primitives, (N,) arc length of each)."""
        if not self.rows:
            return Primitives.empty(), np.zeros(0)
        a = np.array(self.rows, dtype=np.float64)
        n = len(a)
        prims = Primitives(
            shape=a[:, 0].astype(np.int8),
            center=a[:, 1:4].copy(),
            yaw=a[:, 4].copy(),
            half=a[:, 5:8].copy(),
            material=a[:, 8].astype(np.int32),
            instance=np.zeros(n, np.int32),
            moving=np.zeros(n, bool),
        )
        return prims, np.asarray(self.s, dtype=np.float64)
