"""The sensor rig on the synthetic car: a rectified stereo pair, a velodyne and an IMU, KITTI style.

Frames (all right-handed):

- ``velodyne``: x forward, y left, z up; it sits ``velo_height`` metres above the road, level with
  the car body (the body frame is the velodyne frame dropped to the road surface).
- ``cam0`` (unrectified): x right, y down, z forward; ``T_cam0_velo`` maps velodyne points into it.
- rectified ``image_02`` / ``image_03``: cam0 rotated by ``R_rect_00``, then shifted by
  ``t = K^-1 P_rect_0x[:, 3]`` (KITTI's ``P = K [I | t]``). The two share K and orientation;
  image_03 sits ``baseline`` metres to the right of image_02, so a point at depth z has the
  disparity ``fx * baseline / z``.

Pixel convention: pixel (col, row) is centred at (u, v) = (col, row) -- OpenCV/KITTI calibration
style; the renderer casts the ray of pixel (col, row) through exactly that point.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["Rig", "CAMERAS"]

CAMERAS = ("image_02", "image_03")

# KITTI raw 2011_09_26 calibration (calib_cam_to_cam.txt / calib_velo_to_cam.txt / calib_imu_to_velo.txt),
# re-orthonormalised: the published matrices are rotations only to ~1e-6.
_KITTI_R_RECT_00 = np.array(
    [
        [9.999239e-01, 9.837760e-03, -7.445048e-03],
        [-9.869795e-03, 9.999421e-01, -4.278459e-03],
        [7.402527e-03, 4.351614e-03, 9.999631e-01],
    ]
)
_KITTI_R_CAM0_VELO = np.array(
    [
        [7.533745e-03, -9.999714e-01, -6.166020e-04],
        [1.480249e-02, 7.280733e-04, -9.998902e-01],
        [9.998621e-01, 7.523790e-03, 1.480755e-02],
    ]
)
_KITTI_T_CAM0_VELO = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
_KITTI_R_VELO_IMU = np.array(
    [
        [9.999976e-01, 7.553071e-04, -2.035826e-03],
        [-7.854027e-04, 9.998898e-01, -1.482298e-02],
        [2.024406e-03, 1.482454e-02, 9.998881e-01],
    ]
)
_KITTI_T_VELO_IMU = np.array([-8.086759e-01, 3.195559e-01, -7.997231e-01])
# K^-1 P_rect_02[:, 3] of 2011_09_26: image_02 sits ~6 cm left of cam0 (x grows to the right, so +x here).
_KITTI_T_RECT_02 = np.array([5.985e-02, -3.6e-04, 2.75e-03])


def _orthonormal(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    out = u @ vt
    if np.linalg.det(out) < 0:  # pragma: no cover - the inputs are proper rotations
        raise ValueError("expected a proper rotation")
    return out


def _rt(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def _check(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"Rig.{name}: expected a finite {shape} array, got shape {arr.shape}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Rig:
    """Intrinsics and extrinsics of the synthetic car (KITTI conventions; see the module docstring).

    Attributes:
        width, height: image size in pixels.
        P_rect_02, P_rect_03: (3, 4) rectified projections ``K [I | t]`` with a shared K.
        R_rect_00: (3, 3) rectifying rotation (small, non-identity, as in KITTI).
        T_cam0_velo: (4, 4) unrectified cam0 <- velodyne.
        T_velo_imu: (4, 4) velodyne <- IMU.
        hood: render the ego car's bonnet in the bottom of the image (Cityscapes has one).
        velo_height: height of the velodyne origin above the road in metres.
    """

    width: int
    height: int
    P_rect_02: np.ndarray
    P_rect_03: np.ndarray
    R_rect_00: np.ndarray
    T_cam0_velo: np.ndarray
    T_velo_imu: np.ndarray
    hood: bool = False
    velo_height: float = 1.73

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 8:
                raise ValueError(f"Rig.{name}: expected an int >= 8, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name, shape in (
            ("P_rect_02", (3, 4)),
            ("P_rect_03", (3, 4)),
            ("R_rect_00", (3, 3)),
            ("T_cam0_velo", (4, 4)),
            ("T_velo_imu", (4, 4)),
        ):
            object.__setattr__(self, name, _check(name, getattr(self, name), shape))
        if not np.allclose(self.P_rect_02[:, :3], self.P_rect_03[:, :3]):
            raise ValueError("Rig: P_rect_02 and P_rect_03 must share K (their left 3x3 blocks differ)")
        k = self.P_rect_02[:, :3]
        if k[2, 2] != 1.0 or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError(f"Rig: P_rect_02[:, :3] must be an upper-triangular K with K[2,2] = 1, got {k.tolist()}")
        if self.baseline <= 0:
            raise ValueError(f"Rig: image_03 must sit right of image_02 (baseline > 0), got {self.baseline:.4f} m")
        if not (0.3 <= float(self.velo_height) <= 5.0):
            raise ValueError(f"Rig.velo_height: expected 0.3..5 m, got {self.velo_height!r}")
        object.__setattr__(self, "velo_height", float(self.velo_height))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Rig):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    def __hash__(self) -> int:
        return hash(
            (self.width, self.height, self.hood, self.velo_height, self.P_rect_02.tobytes(), self.P_rect_03.tobytes())
        )

    # ------------------------------------------------------------------ derived geometry
    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsics shared by image_02 and image_03."""
        return self.P_rect_02[:, :3].copy()

    def t_rect(self, camera: str = "image_02") -> np.ndarray:
        """(3,) translation ``K^-1 P[:, 3]`` of a rectified camera relative to rectified cam0."""
        return np.linalg.solve(self.P_rect_02[:, :3], self._P(camera)[:, 3])

    @property
    def baseline(self) -> float:
        """Distance in metres from image_02 to image_03 (image_03 is to the right)."""
        return float(self.t_rect("image_02")[0] - self.t_rect("image_03")[0])

    def _P(self, camera: str) -> np.ndarray:
        if camera == "image_02":
            return self.P_rect_02
        if camera == "image_03":
            return self.P_rect_03
        if camera == "image_00":  # the rectified reference camera: P_rect_00 = K [I | 0]
            return np.hstack([self.P_rect_02[:, :3], np.zeros((3, 1))])
        raise ValueError(f"camera: expected one of {CAMERAS + ('image_00',)}, got {camera!r}")

    def T_cam_velo(self, camera: str = "image_02") -> np.ndarray:
        """(4, 4) rectified camera <- velodyne: ``[I | K^-1 P[:, 3]] @ R_rect_00 @ T_cam0_velo``.

        ``camera`` is "image_02", "image_03" or "image_00" (rectified cam0, the frame of KITTI
        Odometry's ground-truth poses).
        """
        shift = _rt(np.eye(3), self.t_rect(camera))
        rect = _rt(self.R_rect_00, np.zeros(3))
        return shift @ rect @ self.T_cam0_velo

    def T_cam_body(self, camera: str = "image_02") -> np.ndarray:
        """(4, 4) rectified camera <- body (the velodyne frame dropped to the road surface)."""
        return self.T_cam_velo(camera) @ _rt(np.eye(3), np.array([0.0, 0.0, -self.velo_height]))

    @property
    def camera_height(self) -> float:
        """Height of the image_02 optical centre above the road on a level car, in metres."""
        body_from_cam = np.linalg.inv(self.T_cam_body("image_02"))
        return float(body_from_cam[2, 3])

    # ------------------------------------------------------------------ presets
    @classmethod
    def kitti_like(cls, width: int, height: int, baseline: float = 0.54) -> "Rig":
        """KITTI's rig with its intrinsics scaled to (width, height).

        K is monodepth2's normalised KITTI K ``[[0.58, 0, 0.5], [0, 1.92, 0.5]]`` with row 0 times
        ``width`` and row 1 times ``height``, so a loader that assumes that K is exactly right.
        """
        k = np.array([[0.58 * width, 0.0, 0.5 * width], [0.0, 1.92 * height, 0.5 * height], [0.0, 0.0, 1.0]])
        return cls._build(width, height, k, baseline, hood=False, velo_height=1.73)

    @classmethod
    def cityscapes_like(cls, width: int, height: int, baseline: float = 0.209) -> "Rig":
        """A Cityscapes-like rig: fx = 2262/2048 W, fy = 2262/1024 H, cx = 0.5356 W, cy = 0.5011 H.

        The normalisation is Cityscapes' full 2048x1024 frame (the evaluation crops the bottom quarter,
        where the ego car's hood is); the camera sits ~1.22 m above the road behind the windscreen.
        """
        k = np.array(
            [
                [2262.0 / 2048 * width, 0.0, 1097.0 / 2048 * width],
                [0.0, 2262.0 / 1024 * height, 513.1 / 1024 * height],
                [0.0, 0.0, 1.0],
            ]
        )
        return cls._build(width, height, k, baseline, hood=True, velo_height=1.30)

    @classmethod
    def _build(cls, width: int, height: int, k: np.ndarray, baseline: float, hood: bool, velo_height: float) -> "Rig":
        t2 = _KITTI_T_RECT_02
        t3 = t2 - np.array([baseline, 0.0, 0.0])
        return cls(
            width=width,
            height=height,
            P_rect_02=k @ np.hstack([np.eye(3), t2[:, None]]),
            P_rect_03=k @ np.hstack([np.eye(3), t3[:, None]]),
            R_rect_00=_orthonormal(_KITTI_R_RECT_00),
            T_cam0_velo=_rt(_orthonormal(_KITTI_R_CAM0_VELO), _KITTI_T_CAM0_VELO),
            T_velo_imu=_rt(_orthonormal(_KITTI_R_VELO_IMU), _KITTI_T_VELO_IMU),
            hood=hood,
            velo_height=velo_height,
        )
