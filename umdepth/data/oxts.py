"""KITTI raw GPS/IMU (OXTS) packets, their timestamps, and poses from and to them.

``<drive>/oxts/data/<10 digits>.txt`` holds one line of the 30 fields of :data:`OXTS_FIELDS`.
Poses follow the KITTI devkit (``convertOxtsToPose.m``; pykitti does the same): a Mercator projection
scaled by ``cos(lat_0)`` of the *first* packet gives metric east/north, altitude is up, and the
orientation is ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` of the IMU frame (x forward, y left, z up).
The devkit then expresses every pose relative to the first one.

Timestamps (``timestamps.txt`` of every sensor folder) are lines ``YYYY-MM-DD HH:MM:SS.fffffffff``;
they are held as integer nanoseconds since the Unix epoch so no precision is lost.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from umdepth.atomic import atomic_open, write_text

__all__ = [
    "OxtsError",
    "OXTS_FIELDS",
    "EARTH_RADIUS",
    "read_oxts_packet",
    "read_oxts_dir",
    "write_oxts_packet",
    "write_oxts_dataformat",
    "oxts_to_poses",
    "poses_to_oxts",
    "format_timestamp",
    "parse_timestamp",
    "read_timestamps",
    "write_timestamps",
    "rotation_rpy",
    "rpy_from_rotation",
]

OXTS_FIELDS: tuple[str, ...] = (
    "lat", "lon", "alt", "roll", "pitch", "yaw",
    "vn", "ve", "vf", "vl", "vu",
    "ax", "ay", "az", "af", "al", "au",
    "wx", "wy", "wz", "wf", "wl", "wu",
    "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode", "orimode",
)  # fmt: skip
_FIELD_DOC = {
    "lat": "latitude of the oxts-unit (deg)",
    "lon": "longitude of the oxts-unit (deg)",
    "alt": "altitude of the oxts-unit (m)",
    "roll": "roll angle (rad), 0 = level, positive = left side up, range: -pi .. +pi",
    "pitch": "pitch angle (rad), 0 = level, positive = front down, range: -pi/2 .. +pi/2",
    "yaw": "heading (rad), 0 = east, positive = counter clockwise, range: -pi .. +pi",
    "vn": "velocity towards north (m/s)",
    "ve": "velocity towards east (m/s)",
    "vf": "forward velocity, i.e. parallel to earth-surface (m/s)",
    "vl": "leftward velocity, i.e. parallel to earth-surface (m/s)",
    "vu": "upward velocity, i.e. perpendicular to earth-surface (m/s)",
    "ax": "acceleration in x, i.e. in direction of vehicle front (m/s^2)",
    "ay": "acceleration in y, i.e. in direction of vehicle left (m/s^2)",
    "az": "acceleration in z, i.e. in direction of vehicle top (m/s^2)",
    "af": "forward acceleration (m/s^2)",
    "al": "leftward acceleration (m/s^2)",
    "au": "upward acceleration (m/s^2)",
    "wx": "angular rate around x (rad/s)",
    "wy": "angular rate around y (rad/s)",
    "wz": "angular rate around z (rad/s)",
    "wf": "angular rate around forward axis (rad/s)",
    "wl": "angular rate around leftward axis (rad/s)",
    "wu": "angular rate around upward axis (rad/s)",
    "pos_accuracy": "position accuracy (north/east in m)",
    "vel_accuracy": "velocity accuracy (north/east in m/s)",
    "navstat": "navigation status",
    "numsats": "number of satellites tracked by primary GPS receiver",
    "posmode": "position mode of primary GPS receiver",
    "velmode": "velocity mode of primary GPS receiver",
    "orimode": "orientation mode of primary GPS receiver",
}
EARTH_RADIUS = 6378137.0  # metres, the devkit's value
GRAVITY = 9.81
_INT_FIELDS = frozenset({"navstat", "numsats", "posmode", "velmode", "orimode"})


class OxtsError(ValueError):
    """An OXTS packet or timestamp file is missing or malformed; the message names the file."""


# --------------------------------------------------------------------------- packets


def read_oxts_packet(path: str | os.PathLike[str]) -> np.ndarray:
    """Read one packet: (30,) float64 in :data:`OXTS_FIELDS` order."""
    path = Path(path)
    if not path.is_file():
        raise OxtsError(f"{path}: OXTS packet not found")
    text = path.read_text(encoding="utf-8").split()
    if len(text) != len(OXTS_FIELDS):
        raise OxtsError(
            f"{path}: expected {len(OXTS_FIELDS)} numbers ({' '.join(OXTS_FIELDS[:3])} ...), got {len(text)}"
        )
    try:
        return np.array([float(v) for v in text], dtype=np.float64)
    except ValueError:
        raise OxtsError(f"{path}: OXTS packet holds non-numeric text") from None


def read_oxts_dir(oxts_dir: str | os.PathLike[str]) -> np.ndarray:
    """Read every packet of ``<drive>/oxts`` (``data/*.txt`` in name order): (N, 30) float64."""
    data_dir = Path(oxts_dir) / "data"
    files = sorted(data_dir.glob("*.txt"))
    if not files:
        raise OxtsError(f"{data_dir}: no OXTS packets (*.txt) found")
    return np.stack([read_oxts_packet(f) for f in files])


def write_oxts_packet(path: str | os.PathLike[str], packet: np.ndarray) -> None:
    """Write one packet line atomically (15 significant digits: sub-millimetre in lat/lon)."""
    values = np.asarray(packet, dtype=np.float64).reshape(-1)
    if values.size != len(OXTS_FIELDS):
        raise OxtsError(f"{path}: packet must have {len(OXTS_FIELDS)} values, got {values.size}")
    parts = [str(int(round(v))) if name in _INT_FIELDS else f"{v:.15g}" for name, v in zip(OXTS_FIELDS, values)]
    write_text(path, " ".join(parts) + "\n")


def write_oxts_dataformat(path: str | os.PathLike[str]) -> None:
    """Write ``oxts/dataformat.txt``: one ``name: description`` line per field."""
    write_text(path, "".join(f"{name}: {_FIELD_DOC[name]}\n" for name in OXTS_FIELDS))


# --------------------------------------------------------------------------- rotations


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    # Right-handed rotation about ``axis``; for y the sign pattern flips (x = z × y order).
    sign = -1.0 if axis == 1 else 1.0
    R[..., i, j] = -s * sign
    R[..., j, i] = s * sign
    return R


def rotation_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(…, 3, 3) ``Rz(yaw) · Ry(pitch) · Rx(roll)``, the devkit's IMU orientation."""
    return _rot(2, np.asarray(yaw)) @ _rot(1, np.asarray(pitch)) @ _rot(0, np.asarray(roll))


def rpy_from_rotation(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`rotation_rpy` (pitch in [-pi/2, pi/2])."""
    R = np.asarray(R)
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return roll, pitch, yaw


def _log_so3(R: np.ndarray) -> np.ndarray:
    """(…, 3) rotation vectors of (…, 3, 3) rotations (angles below pi)."""
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.sin(angle)
    # angle / (2 sin angle) -> 1/2 as angle -> 0
    factor = np.where(sin > 1e-9, angle / (2.0 * np.where(sin > 1e-9, sin, 1.0)), 0.5)
    return w * factor[..., None]


# --------------------------------------------------------------------------- poses


def _mercator(lat: np.ndarray, lon: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    tx = scale * lon * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    return tx, ty


def _inverse_mercator(tx: np.ndarray, ty: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    lon = tx * 180.0 / (scale * np.pi * EARTH_RADIUS)
    lat = 360.0 / np.pi * np.arctan(np.exp(ty / (scale * EARTH_RADIUS))) - 90.0
    return lat, lon


def oxts_to_poses(
    packets: np.ndarray, *, origin: Literal["first_pose", "first_position", "none"] = "first_pose"
) -> np.ndarray:
    """IMU poses ``T_world_from_imu`` from OXTS packets, as the KITTI devkit computes them.

    Args:
        packets: (N, 30) packets (at least lat, lon, alt, roll, pitch, yaw in columns 0..5).
        origin: ``"first_pose"``: every pose relative to the first (``inv(T_0) · T_i``, the devkit's
            ``convertOxtsToPose``); ``"first_position"``: translation relative to the first packet,
            rotation absolute (pykitti); ``"none"``: scaled-Mercator metres.

    Returns:
        (N, 4, 4) float64.
    """
    p = np.asarray(packets, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 6:
        raise OxtsError(f"packets must be (N, >=6) lat, lon, alt, roll, pitch, yaw, got shape {p.shape}")
    scale = np.cos(p[0, 0] * np.pi / 180.0)
    tx, ty = _mercator(p[:, 0], p[:, 1], scale)
    T = np.tile(np.eye(4), (p.shape[0], 1, 1))
    T[:, :3, :3] = rotation_rpy(p[:, 3], p[:, 4], p[:, 5])
    T[:, :3, 3] = np.stack([tx, ty, p[:, 2]], -1)
    if origin == "first_pose":
        T = np.linalg.inv(T[0]) @ T
    elif origin == "first_position":
        T[:, :3, 3] -= T[0, :3, 3]
    elif origin != "none":
        raise ValueError(f"origin must be 'first_pose', 'first_position' or 'none', got {origin!r}")
    return T


def poses_to_oxts(
    T_enu_imu: np.ndarray,
    times: np.ndarray,
    *,
    lat0: float,
    lon0: float,
    alt0: float,
) -> np.ndarray:
    """OXTS packets for a metric IMU trajectory in a local east-north-up frame (inverse of the devkit).

    The trajectory's origin (ENU (0, 0, 0)) is placed at ``(lat0, lon0, alt0)``; positions are turned into
    latitude/longitude by the inverse of the devkit's scaled Mercator, with the scale ``cos(lat0)``, so
    :func:`oxts_to_poses` returns the same metric poses. Velocities, accelerations (specific force,
    i.e. including gravity, as an IMU measures it) and angular rates come from central finite
    differences over ``times``.

    Args:
        T_enu_imu: (N, 4, 4) IMU poses in ENU metres (IMU x forward, y left, z up).
        times: (N,) seconds.
        lat0, lon0, alt0: geodetic position of the ENU origin.

    Returns:
        (N, 30) packets.
    """
    T = np.asarray(T_enu_imu, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    n = T.shape[0]
    if T.shape[1:] != (4, 4) or t.shape != (n,):
        raise OxtsError(f"T_enu_imu must be (N, 4, 4) and times (N,), got {T.shape} and {t.shape}")
    scale = np.cos(lat0 * np.pi / 180.0)
    mx0, my0 = _mercator(np.asarray(lat0), np.asarray(lon0), scale)
    pos = T[:, :3, 3]
    lat, lon = _inverse_mercator(mx0 + pos[:, 0], my0 + pos[:, 1], scale)
    R = T[:, :3, :3]
    roll, pitch, yaw = rpy_from_rotation(R)

    grad = (lambda x: np.gradient(x, t, axis=0)) if n > 1 else (lambda x: np.zeros_like(x))
    vel = grad(pos)  # ENU
    acc = grad(vel) + np.array([0.0, 0.0, GRAVITY])  # specific force in ENU
    R_heading = rotation_rpy(np.zeros(n), np.zeros(n), yaw)  # earth-surface-parallel frame
    body = lambda v: np.einsum("nji,nj->ni", R, v)  # noqa: E731 - R^T v
    level = lambda v: np.einsum("nji,nj->ni", R_heading, v)  # noqa: E731
    omega_body = np.zeros((n, 3))
    if n > 1:
        lo = np.r_[0, np.arange(n - 2), n - 2]
        hi = np.r_[1, np.arange(2, n), n - 1]
        rel = np.einsum("nji,njk->nik", R[lo], R[hi])  # R_lo^T R_hi
        omega_body = _log_so3(rel) / (t[hi] - t[lo])[:, None]
    omega_level = np.einsum("nij,nj->ni", np.einsum("nji,njk->nik", R_heading, R), omega_body)

    out = np.zeros((n, len(OXTS_FIELDS)))
    cols = {name: i for i, name in enumerate(OXTS_FIELDS)}
    out[:, cols["lat"]], out[:, cols["lon"]], out[:, cols["alt"]] = lat, lon, alt0 + pos[:, 2]
    out[:, cols["roll"]], out[:, cols["pitch"]], out[:, cols["yaw"]] = roll, pitch, yaw
    out[:, cols["vn"]], out[:, cols["ve"]] = vel[:, 1], vel[:, 0]
    out[:, [cols["vf"], cols["vl"], cols["vu"]]] = level(vel)
    out[:, [cols["ax"], cols["ay"], cols["az"]]] = body(acc)
    out[:, [cols["af"], cols["al"], cols["au"]]] = level(acc)
    out[:, [cols["wx"], cols["wy"], cols["wz"]]] = omega_body
    out[:, [cols["wf"], cols["wl"], cols["wu"]]] = omega_level
    out[:, cols["pos_accuracy"]] = 0.05
    out[:, cols["vel_accuracy"]] = 0.02
    out[:, cols["navstat"]] = 4
    out[:, cols["numsats"]] = 10
    out[:, cols["posmode"]] = 4
    out[:, cols["velmode"]] = 4
    out[:, cols["orimode"]] = 4
    return out


# --------------------------------------------------------------------------- timestamps

_EPOCH = _dt.datetime(1970, 1, 1)


def format_timestamp(ns: int) -> str:
    """``YYYY-MM-DD HH:MM:SS.fffffffff`` of integer nanoseconds since the Unix epoch (naive, as KITTI)."""
    seconds, frac = divmod(int(ns), 1_000_000_000)
    stamp = _EPOCH + _dt.timedelta(seconds=seconds)
    return f"{stamp:%Y-%m-%d %H:%M:%S}.{frac:09d}"


def parse_timestamp(text: str, where: str = "<timestamp>") -> int:
    """Integer nanoseconds of a ``YYYY-MM-DD HH:MM:SS[.f…]`` KITTI timestamp (up to 9 fraction digits)."""
    s = text.strip()
    head, _, frac = s.partition(".")
    try:
        stamp = _dt.datetime.strptime(head, "%Y-%m-%d %H:%M:%S")
        if (frac and not frac.isdigit()) or len(frac) > 9:
            raise ValueError
    except ValueError:
        raise OxtsError(f"{where}: expected 'YYYY-MM-DD HH:MM:SS.fffffffff', got {s[:40]!r}") from None
    seconds = int((stamp - _EPOCH).total_seconds())
    return seconds * 1_000_000_000 + int(frac.ljust(9, "0") or 0)


def read_timestamps(path: str | os.PathLike[str]) -> np.ndarray:
    """(N,) int64 nanoseconds of a KITTI ``timestamps.txt``."""
    path = Path(path)
    if not path.is_file():
        raise OxtsError(f"{path}: timestamps file not found")
    with open(path, encoding="utf-8") as fh:
        values = [parse_timestamp(line, f"{path}:{i}") for i, line in enumerate(fh, start=1) if line.strip()]
    return np.asarray(values, dtype=np.int64)


def write_timestamps(path: str | os.PathLike[str], ns: Sequence[int] | np.ndarray) -> None:
    """Write a KITTI ``timestamps.txt`` (one line per frame), atomically."""
    with atomic_open(path, "w") as fh:
        fh.write("".join(format_timestamp(int(v)) + "\n" for v in ns))
