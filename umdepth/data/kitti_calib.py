"""KITTI calibration text files: raw-dataset per-date calibration and odometry ``calib.txt``.

All KITTI calibration files share one text format: one ``key: v v v ...`` line per entry, numbers
separated by blanks. Real raw-dataset files also hold a ``calib_time: 09-Jan-2012 13:57:47`` line
whose value is text, not numbers; it is kept as a string.

Raw dataset, per date folder (``<root>/<date>/``):

- ``calib_cam_to_cam.txt``: ``calib_time``, ``corner_dist`` and for each camera ``xx`` in 00..03:
  ``S_xx`` (2: unrectified width, height), ``K_xx`` (9), ``D_xx`` (5), ``R_xx`` (9), ``T_xx`` (3),
  ``S_rect_xx`` (2: rectified width, height), ``R_rect_xx`` (9), ``P_rect_xx`` (12);
- ``calib_velo_to_cam.txt``: ``calib_time``, ``R`` (9), ``T`` (3), ``delta_f`` (2), ``delta_c`` (2):
  maps velodyne points into the *unrectified* camera 0 frame;
- ``calib_imu_to_velo.txt``: ``calib_time``, ``R`` (9), ``T`` (3): maps IMU points into velodyne.

Odometry, per sequence (``sequences/<NN>/calib.txt``): ``P0`` .. ``P3`` and ``Tr`` (12 numbers each;
``Tr`` maps velodyne points into the rectified camera 0 frame).

A rectified camera ``c`` sees a velodyne point ``X`` at ``P_rect_0c · R_rect_00 · [R|T] · X``
(:meth:`KittiRawCalib.velo_to_image`), the product the community GT export uses.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from umdepth.atomic import atomic_open

__all__ = [
    "CalibError",
    "CameraCalib",
    "CamToCamCalib",
    "RigidCalib",
    "KittiRawCalib",
    "OdometryCalib",
    "CAM_TO_CAM",
    "VELO_TO_CAM",
    "IMU_TO_VELO",
    "read_calib_file",
    "read_cam_to_cam",
    "read_rigid_calib",
    "read_kitti_raw_calib",
    "write_cam_to_cam",
    "write_rigid_calib",
    "write_kitti_raw_calib",
    "read_odometry_calib",
    "write_odometry_calib",
    "KITTI_NORMALISED_K",
    "intrinsics_pyramid",
    "normalise_intrinsics",
]

CAM_TO_CAM = "calib_cam_to_cam.txt"
VELO_TO_CAM = "calib_velo_to_cam.txt"
IMU_TO_VELO = "calib_imu_to_velo.txt"

# Keys whose value is text in real files; every other key must hold numbers.
_TEXT_KEYS = frozenset({"calib_time"})

# monodepth2/ManyDepth use this fixed intrinsics matrix for all of KITTI raw (row 0 is divided by
# the image width, row 1 by the height), not the per-date calibration.
KITTI_NORMALISED_K = np.array(
    [[0.58, 0.0, 0.5, 0.0], [0.0, 1.92, 0.5, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
    dtype=np.float32,
)


class CalibError(ValueError):
    """A calibration file is missing, malformed or lacks a key; the message names file and key."""


def read_calib_file(path: str | os.PathLike[str]) -> dict[str, np.ndarray | str]:
    """Parse a KITTI ``key: v v v`` calibration file.

    Args:
        path: the text file.

    Returns:
        key -> float64 array of the numbers on its line (``calib_time`` -> its text).

    Raises:
        CalibError: the file is missing, a line has no ``key:``, a key repeats, or a numeric key holds
            text that is not a number.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibError(f"{path}: calibration file not found")
    data: dict[str, np.ndarray | str] = {}
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            key, sep, value = line.partition(":")
            key = key.strip()
            if not sep or not key:
                raise CalibError(f"{path}:{lineno}: expected 'key: values', got {line.strip()[:80]!r}")
            if key in data:
                raise CalibError(f"{path}:{lineno}: key {key!r} appears twice")
            if key in _TEXT_KEYS:
                data[key] = value.strip()
                continue
            try:
                data[key] = np.array([float(v) for v in value.split()], dtype=np.float64)
            except ValueError:
                raise CalibError(
                    f"{path}: key {key!r} (line {lineno}) must hold numbers, got {value.strip()[:80]!r}"
                ) from None
    return data


def _take(data: dict[str, np.ndarray | str], path: Path, key: str, count: int) -> np.ndarray:
    """The numbers of ``key``, checked to be exactly ``count`` finite values."""
    if key not in data:
        raise CalibError(f"{path}: missing key {key!r} (expected {count} numbers)")
    value = data[key]
    if isinstance(value, str) or value.size != count:
        got = "text" if isinstance(value, str) else f"{value.size} numbers"
        raise CalibError(f"{path}: key {key!r} must hold {count} numbers, got {got}")
    if not np.isfinite(value).all():
        raise CalibError(f"{path}: key {key!r} holds a non-finite number")
    return value


def _fmt(values: np.ndarray) -> str:
    # 12 significant decimals (like the odometry files) so a write/read round trip is lossless
    # to float64 precision far below any pixel effect.
    return " ".join(f"{v:.12e}" for v in np.asarray(values, dtype=np.float64).reshape(-1))


@dataclass(frozen=True)
class CameraCalib:
    """One camera of ``calib_cam_to_cam.txt`` (unrectified and rectified parameters)."""

    S: np.ndarray  # (2,) unrectified image size (width, height)
    K: np.ndarray  # (3, 3) unrectified intrinsics
    D: np.ndarray  # (5,) distortion
    R: np.ndarray  # (3, 3) rotation camera 0 -> this camera (unrectified)
    T: np.ndarray  # (3,) translation camera 0 -> this camera (unrectified)
    S_rect: np.ndarray  # (2,) rectified image size (width, height)
    R_rect: np.ndarray  # (3, 3) rectifying rotation
    P_rect: np.ndarray  # (3, 4) projection of the rectified camera (from rectified camera 0 coordinates)

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) of the rectified image, as ``S_rect`` gives it (monodepth2 casts to int)."""
        return int(self.S_rect[1]), int(self.S_rect[0])


@dataclass(frozen=True)
class CamToCamCalib:
    """The whole of ``calib_cam_to_cam.txt``: four cameras 00..03."""

    calib_time: str
    corner_dist: float
    cameras: tuple[CameraCalib, CameraCalib, CameraCalib, CameraCalib]


@dataclass(frozen=True)
class RigidCalib:
    """A rigid transform file (``calib_velo_to_cam.txt`` or ``calib_imu_to_velo.txt``).

    ``delta_f`` / ``delta_c`` exist only in the velodyne file (None for the IMU file).
    """

    calib_time: str
    R: np.ndarray  # (3, 3)
    T: np.ndarray  # (3,)
    delta_f: np.ndarray | None = None
    delta_c: np.ndarray | None = None

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous transform ``[R T; 0 0 0 1]``."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.T
        return m


def read_cam_to_cam(path: str | os.PathLike[str]) -> CamToCamCalib:
    """Read and check ``calib_cam_to_cam.txt`` (every key of all four cameras must be present)."""
    path = Path(path)
    data = read_calib_file(path)
    cams = []
    for c in range(4):
        s = f"{c:02d}"
        cams.append(
            CameraCalib(
                S=_take(data, path, f"S_{s}", 2),
                K=_take(data, path, f"K_{s}", 9).reshape(3, 3),
                D=_take(data, path, f"D_{s}", 5),
                R=_take(data, path, f"R_{s}", 9).reshape(3, 3),
                T=_take(data, path, f"T_{s}", 3),
                S_rect=_take(data, path, f"S_rect_{s}", 2),
                R_rect=_take(data, path, f"R_rect_{s}", 9).reshape(3, 3),
                P_rect=_take(data, path, f"P_rect_{s}", 12).reshape(3, 4),
            )
        )
    calib_time = data.get("calib_time", "")
    return CamToCamCalib(
        calib_time=str(calib_time),
        corner_dist=float(_take(data, path, "corner_dist", 1)[0]),
        cameras=tuple(cams),  # type: ignore[arg-type]
    )


def read_rigid_calib(path: str | os.PathLike[str], *, with_deltas: bool) -> RigidCalib:
    """Read ``calib_velo_to_cam.txt`` (``with_deltas=True``) or ``calib_imu_to_velo.txt``."""
    path = Path(path)
    data = read_calib_file(path)
    R = _take(data, path, "R", 9).reshape(3, 3)
    T = _take(data, path, "T", 3)
    df = _take(data, path, "delta_f", 2) if with_deltas else None
    dc = _take(data, path, "delta_c", 2) if with_deltas else None
    return RigidCalib(calib_time=str(data.get("calib_time", "")), R=R, T=T, delta_f=df, delta_c=dc)


def write_cam_to_cam(path: str | os.PathLike[str], calib: CamToCamCalib) -> None:
    """Write ``calib_cam_to_cam.txt`` in KITTI's key order, atomically."""
    lines = [f"calib_time: {calib.calib_time}", f"corner_dist: {_fmt(np.array([calib.corner_dist]))}"]
    for c, cam in enumerate(calib.cameras):
        s = f"{c:02d}"
        lines += [
            f"S_{s}: {_fmt(cam.S)}",
            f"K_{s}: {_fmt(cam.K)}",
            f"D_{s}: {_fmt(cam.D)}",
            f"R_{s}: {_fmt(cam.R)}",
            f"T_{s}: {_fmt(cam.T)}",
            f"S_rect_{s}: {_fmt(cam.S_rect)}",
            f"R_rect_{s}: {_fmt(cam.R_rect)}",
            f"P_rect_{s}: {_fmt(cam.P_rect)}",
        ]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def write_rigid_calib(path: str | os.PathLike[str], calib: RigidCalib) -> None:
    """Write a velodyne-to-camera or IMU-to-velodyne file, atomically."""
    lines = [f"calib_time: {calib.calib_time}", f"R: {_fmt(calib.R)}", f"T: {_fmt(calib.T)}"]
    if calib.delta_f is not None:
        lines.append(f"delta_f: {_fmt(calib.delta_f)}")
    if calib.delta_c is not None:
        lines.append(f"delta_c: {_fmt(calib.delta_c)}")
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


@dataclass(frozen=True)
class KittiRawCalib:
    """The three calibration files of one KITTI raw date folder."""

    cam_to_cam: CamToCamCalib
    velo_to_cam: RigidCalib
    imu_to_velo: RigidCalib | None

    def camera(self, cam: int) -> CameraCalib:
        if cam not in (0, 1, 2, 3):
            raise CalibError(f"camera index must be 0..3, got {cam}")
        return self.cam_to_cam.cameras[cam]

    def image_size(self, cam: int = 2) -> tuple[int, int]:
        """(height, width) of rectified camera ``cam`` (from ``S_rect_0c``)."""
        return self.camera(cam).image_size

    def K(self, cam: int = 2) -> np.ndarray:
        """(3, 3) intrinsics of rectified camera ``cam`` (the left 3x3 of ``P_rect_0c``)."""
        return self.camera(cam).P_rect[:, :3].copy()

    @property
    def R_rect_00(self) -> np.ndarray:
        """(4, 4) rectifying rotation of camera 0, padded (the ``R_cam2rect`` of the GT export)."""
        m = np.eye(4)
        m[:3, :3] = self.cam_to_cam.cameras[0].R_rect
        return m

    def velo_to_image(self, cam: int = 2) -> np.ndarray:
        """(3, 4) ``P_rect_0c · R_rect_00 · [R|T]``: velodyne point -> homogeneous pixel of camera ``cam``."""
        return self.camera(cam).P_rect @ self.R_rect_00 @ self.velo_to_cam.matrix

    def T_cam_velo(self, cam: int = 2) -> np.ndarray:
        """(4, 4) velodyne -> rectified camera ``cam`` (metric; includes the camera's offset from camera 0).

        ``P_rect_0c = K [I | t_c]`` with ``t_c = K⁻¹ P_rect_0c[:, 3]`` the offset of camera ``c`` from the
        rectified camera 0.
        """
        P = self.camera(cam).P_rect
        offset = np.eye(4)
        offset[:3, 3] = np.linalg.solve(P[:, :3], P[:, 3])
        return offset @ self.R_rect_00 @ self.velo_to_cam.matrix

    def T_velo_imu(self) -> np.ndarray:
        """(4, 4) IMU -> velodyne."""
        if self.imu_to_velo is None:
            raise CalibError(f"{IMU_TO_VELO} was not read for this date")
        return self.imu_to_velo.matrix


def read_kitti_raw_calib(date_dir: str | os.PathLike[str], *, imu: bool = True) -> KittiRawCalib:
    """Read the calibration files of a KITTI raw date folder (``<root>/<date>``).

    Args:
        date_dir: folder holding ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt`` and (if ``imu``)
            ``calib_imu_to_velo.txt``.
        imu: also read the IMU-to-velodyne file.
    """
    d = Path(date_dir)
    return KittiRawCalib(
        cam_to_cam=read_cam_to_cam(d / CAM_TO_CAM),
        velo_to_cam=read_rigid_calib(d / VELO_TO_CAM, with_deltas=True),
        imu_to_velo=read_rigid_calib(d / IMU_TO_VELO, with_deltas=False) if imu else None,
    )


def write_kitti_raw_calib(date_dir: str | os.PathLike[str], calib: KittiRawCalib) -> None:
    """Write the three calibration files of a date folder, each atomically."""
    d = Path(date_dir)
    write_cam_to_cam(d / CAM_TO_CAM, calib.cam_to_cam)
    write_rigid_calib(d / VELO_TO_CAM, calib.velo_to_cam)
    if calib.imu_to_velo is not None:
        write_rigid_calib(d / IMU_TO_VELO, calib.imu_to_velo)


@dataclass(frozen=True)
class OdometryCalib:
    """``sequences/<NN>/calib.txt``: four rectified projections and velodyne -> rectified camera 0."""

    P: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # each (3, 4)
    Tr: np.ndarray  # (4, 4)

    def K(self, cam: int = 2) -> np.ndarray:
        return self.P[cam][:, :3].copy()

    def T_cam_cam0(self, cam: int = 2) -> np.ndarray:
        """(4, 4) rectified camera 0 -> rectified camera ``cam`` (a pure translation ``K⁻¹ P[:, 3]``)."""
        m = np.eye(4)
        m[:3, 3] = np.linalg.solve(self.P[cam][:, :3], self.P[cam][:, 3])
        return m


def read_odometry_calib(path: str | os.PathLike[str]) -> OdometryCalib:
    """Read an odometry ``calib.txt`` (keys ``P0``..``P3``, ``Tr``; 12 numbers each)."""
    path = Path(path)
    data = read_calib_file(path)
    P = tuple(_take(data, path, f"P{c}", 12).reshape(3, 4) for c in range(4))
    Tr = np.eye(4)
    Tr[:3, :] = _take(data, path, "Tr", 12).reshape(3, 4)
    return OdometryCalib(P=P, Tr=Tr)  # type: ignore[arg-type]


def write_odometry_calib(path: str | os.PathLike[str], calib: OdometryCalib) -> None:
    """Write an odometry ``calib.txt`` (``%.12e`` numbers, as the real files), atomically."""
    lines = [f"P{c}: {_fmt(calib.P[c])}" for c in range(4)] + [f"Tr: {_fmt(calib.Tr[:3, :])}"]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def normalise_intrinsics(K: np.ndarray, width: float, height: float) -> np.ndarray:
    """(4, 4) float32 intrinsics with row 0 divided by ``width`` and row 1 by ``height``.

    Args:
        K: (3, 3) or (3, 4) / (4, 4) pixel intrinsics of an image ``width`` x ``height``.
    """
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = np.asarray(K, dtype=np.float64)[:3, :3]
    out[0, :] /= width
    out[1, :] /= height
    return out.astype(np.float32)


def intrinsics_pyramid(
    K_norm: np.ndarray, height: int, width: int, num_scales: int
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Pixel intrinsics for each scale of an image pyramid, as monodepth2 builds them.

    Scale ``s`` has size ``(height // 2**s, width // 2**s)``; its K is the normalised K with row 0
    multiplied by the width and row 1 by the height of that scale.

    Args:
        K_norm: (4, 4) normalised intrinsics (see :func:`normalise_intrinsics`).
        height, width: size of scale 0.
        num_scales: number of scales.

    Returns:
        scale -> ((4, 4) K, (4, 4) inv_K), float32.
    """
    out = {}
    for s in range(num_scales):
        K = np.asarray(K_norm, dtype=np.float64).copy()
        K[0, :] *= width // (2**s)
        K[1, :] *= height // (2**s)
        out[s] = (K.astype(np.float32), np.linalg.pinv(K).astype(np.float32))
    return out
