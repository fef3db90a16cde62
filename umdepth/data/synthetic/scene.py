"""A synthetic drive: the public API the dataset writers call (``make_drive``, ``Drive``, ``Frame``).

A drive is a deterministic function of ``(scene, rig, num_frames, seed, fps)``: the same arguments
give bit-identical frames, scans and flows in any process (``Drive`` pickles; its caches do not).

Poses are ``world_from_camera`` of the rectified image_02 camera (x right, y down, z forward);
the world frame has z up and the road at z = 0 (it is *not* the first camera's frame: a writer of
KITTI Odometry poses re-bases them on the first pose). Frame i is at ``timestamps[i] = i / fps``.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from umdepth.data.synthetic import lidar as _lidar
from umdepth.data.synthetic.flow import true_flow
from umdepth.data.synthetic.render import Geometry, camera_rays, shade_camera, textureless_mask, trace_camera
from umdepth.data.synthetic.rig import CAMERAS, Rig
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.traffic import MOVING_SPEED
from umdepth.data.synthetic.world import World, build_world
from umdepth.schema import from_dict, to_dict

__all__ = ["SceneConfig", "Frame", "Drive", "make_drive", "SENSORS"]

SENSORS = CAMERAS + ("image_00", "velodyne", "imu", "body")
_SS_OFFSETS = ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25))
_GEOMETRY_CACHE = 6


@dataclass(frozen=True, eq=False)
class Frame:
    """One rendered camera image and its per-pixel truth.

    Attributes:
        rgb: (H, W, 3) uint8, RGB order.
        depth: (H, W) float32 z-depth in metres in this camera; ``np.inf`` for sky.
        sky: (H, W) bool, rays that hit nothing.
        dynamic: (H, W) bool, pixels of vehicles that move independently at this instant.
        textureless: (H, W) bool, sky, plain (untextured) surfaces, the hood and fully hazed far surfaces.
        instance: (H, W) int32, 0 = static background (and the hood), > 0 = vehicle id stable across the drive.
        hood: (H, W) bool, the ego car's hood (all False unless ``Rig.hood``).
    """

    rgb: np.ndarray
    depth: np.ndarray
    sky: np.ndarray
    dynamic: np.ndarray
    textureless: np.ndarray
    instance: np.ndarray
    hood: np.ndarray


def _checked_scene(scene: SceneConfig) -> SceneConfig:
    if not isinstance(scene, SceneConfig):
        raise TypeError(f"make_drive: scene must be a SceneConfig, got {type(scene).__name__}")
    # bounds are enforced by from_dict; re-validate configs built directly in code
    return from_dict(SceneConfig, to_dict(scene), "scene")


def make_drive(scene: SceneConfig, rig: Rig, num_frames: int, seed: int, fps: float = 10.0) -> "Drive":
    """Build a drive of ``num_frames`` frames at ``fps`` through a world drawn from ``seed``.

    Args:
        scene: world and rendering knobs. rig: the sensor rig (image size, calibration).
        num_frames: >= 1. seed: an int >= 0. fps: frame rate in [0.1, 1000].

    Raises:
        ConfigError: a scene value is out of its bounds (message names the key).
        ValueError / TypeError: a bad num_frames, fps, seed or rig.
    """
    scene = _checked_scene(scene)
    if not isinstance(rig, Rig):
        raise TypeError(f"make_drive: rig must be a Rig, got {type(rig).__name__}")
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 1:
        raise ValueError(f"make_drive: num_frames must be an int >= 1, got {num_frames!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"make_drive: seed must be an int >= 0, got {seed!r}")
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and 0.1 <= fps <= 1000):
        raise ValueError(f"make_drive: fps must be a number in [0.1, 1000], got {fps!r}")
    num_frames, fps = int(num_frames), float(fps)
    world = build_world(scene, (num_frames - 1) / fps, int(seed))
    return Drive(world, rig, num_frames, fps, int(seed))


class Drive:
    """A rendered drive (see the module docstring); build it with :func:`make_drive`.

    Attributes:
        rig, num_frames, fps, seed.
        timestamps: (N,) float64 seconds. poses: (N, 4, 4) float64 world_from_camera of image_02.
    """

    def __init__(self, world: World, rig: Rig, num_frames: int, fps: float, seed: int):
        self._world = world
        self.rig = rig
        self.num_frames = num_frames
        self.fps = fps
        self.seed = seed
        self.timestamps = np.arange(num_frames, dtype=np.float64) / fps
        self.poses = self.pose_at(self.timestamps, "image_02")
        self._cache: OrderedDict = OrderedDict()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_cache"] = OrderedDict()
        return state

    def __len__(self) -> int:
        return self.num_frames

    @property
    def scene(self) -> SceneConfig:
        return self._world.scene

    @property
    def world(self) -> World:
        """The drive's world (road, layout, traffic, appearance); for truth exporters and tests."""
        return self._world

    # ------------------------------------------------------------------ poses
    def pose_at(self, t: np.ndarray | float, sensor: str = "image_02") -> np.ndarray:
        """world_from_sensor at time(s) ``t`` ((..., 4, 4) float64).

        ``sensor``: "image_02" / "image_03" (rectified cameras), "image_00" (rectified cam0, the frame
        of KITTI Odometry poses), "velodyne", "imu" or "body" (velodyne frame on the road surface).
        """
        body = self._world.ego.world_from_body(np.asarray(t, dtype=np.float64))
        if sensor in CAMERAS or sensor == "image_00":
            return body @ np.linalg.inv(self.rig.T_cam_body(sensor))
        if sensor == "velodyne":
            return body @ self._body_from_velo()
        if sensor == "imu":
            return body @ self._body_from_velo() @ self.rig.T_velo_imu
        if sensor == "body":
            return body
        raise ValueError(f"sensor: expected one of {SENSORS}, got {sensor!r}")

    def _body_from_velo(self) -> np.ndarray:
        m = np.eye(4)
        m[2, 3] = self.rig.velo_height
        return m

    @property
    def velo_poses(self) -> np.ndarray:
        """(N, 4, 4) world_from_velodyne at the frame times."""
        return self.pose_at(self.timestamps, "velodyne")

    @property
    def imu_poses(self) -> np.ndarray:
        """(N, 4, 4) world_from_imu at the frame times."""
        return self.pose_at(self.timestamps, "imu")

    def speed(self, i: int) -> float:
        """Ego speed (m/s) at frame ``i``."""
        return float(self._world.ego.speed.speed(self.timestamps[self._index(i)]))

    def vehicle_poses(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(instance ids (V,), world_from_object (V, 4, 4), moving (V,) bool) of every vehicle at frame ``i``."""
        w = self._world
        t = self.timestamps[self._index(i)]
        _, _, speed = w.traffic.states(w.road, w.ego, t)
        return w.traffic.instance.copy(), w.traffic.world_from_object(w.road, w.ego, t), speed > MOVING_SPEED

    # ------------------------------------------------------------------ rendering
    def _index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not (0 <= i < self.num_frames):
            raise IndexError(f"frame index must be an int in [0, {self.num_frames}), got {i!r}")
        return int(i)

    def _geometry(self, i: int, camera: str) -> Geometry:
        key = (i, camera)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        pose = self.pose_at(self.timestamps[i], camera)
        geo = trace_camera(self._world, self.rig, pose, float(self.timestamps[i]), camera_rays(self.rig))
        self._cache[key] = geo
        while len(self._cache) > _GEOMETRY_CACHE:
            self._cache.popitem(last=False)
        return geo

    def render(self, i: int, camera: str = "image_02") -> Frame:
        """Render frame ``i`` of ``camera`` ("image_02" or "image_03")."""
        i = self._index(i)
        if camera not in CAMERAS:
            raise ValueError(f"camera: expected one of {CAMERAS}, got {camera!r}")
        w, rig = self._world, self.rig
        geo = self._geometry(i, camera)
        if w.scene.supersample == 2:
            # colour: the mean of four offset rays; the labels (and the texture-less flag) stay the centre ray's
            pose = self.pose_at(self.timestamps[i], camera)
            plain = textureless_mask(w, geo)
            rgb = np.zeros((rig.height, rig.width, 3), np.float32)
            for off in _SS_OFFSETS:
                sub = trace_camera(w, rig, pose, float(self.timestamps[i]), camera_rays(rig, off), prims=geo.prims)
                rgb += shade_camera(w, rig, sub)[0]
            rgb /= len(_SS_OFFSETS)
        else:
            rgb, plain = shade_camera(w, rig, geo)
        rgb = rgb * 255.0
        if w.scene.pixel_noise_std > 0:
            noise_rng = np.random.default_rng([self.seed, i, CAMERAS.index(camera), 0x401])
            rgb = rgb + noise_rng.normal(0.0, w.scene.pixel_noise_std, rgb.shape)
        pid = geo.pid
        obj = pid >= 0
        safe = np.where(obj, pid, 0)
        prims = geo.prims
        instance = np.where(obj, prims.instance[safe] if len(prims) else 0, 0).astype(np.int32)
        dynamic = obj & (prims.moving[safe] if len(prims) else False)
        return Frame(
            rgb=np.clip(np.rint(rgb), 0, 255).astype(np.uint8),
            depth=geo.zbuf.copy(),
            sky=~np.isfinite(geo.zbuf),
            dynamic=np.asarray(dynamic, bool),
            textureless=plain,
            instance=instance,
            hood=geo.hood.copy(),
        )

    def lidar(self, i: int) -> np.ndarray:
        """(M, 4) float32 x, y, z, reflectance in the velodyne frame at frame ``i`` (see ``lidar.scan``)."""
        i = self._index(i)
        t = float(self.timestamps[i])
        noise_seed = int(np.random.SeedSequence([self.seed, i, 0x11DA]).generate_state(1)[0])
        return _lidar.scan(self._world, self.pose_at(t, "velodyne"), t, noise_seed=noise_seed)

    # ------------------------------------------------------------------ flow
    def _flow(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        i, j = self._index(i), self._index(j)
        key = ("flow", i, j)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        gi, gj = self._geometry(i, "image_02"), self._geometry(j, "image_02")
        w = self._world
        p_i, p_j = self.poses[i], self.poses[j]
        inv_pj = np.linalg.inv(p_j)
        transforms = [inv_pj @ p_i, np.eye(4)]  # 0: static, 1: hood
        motion = np.zeros(gi.zbuf.shape, np.int64)
        motion[gi.hood] = 1
        obj = gi.pid >= 0
        if obj.any() and len(w.traffic):
            inst = np.where(obj, gi.prims.instance[np.where(obj, gi.pid, 0)], 0)
            m_i = w.traffic.world_from_object(w.road, w.ego, self.timestamps[i])
            m_j = w.traffic.world_from_object(w.road, w.ego, self.timestamps[j])
            for vid in np.unique(inst[inst > 0]):
                v = int(vid) - 1
                transforms.append(inv_pj @ m_j[v] @ np.linalg.inv(m_i[v]) @ p_i)
                motion[inst == vid] = len(transforms) - 1
        transforms = np.stack(transforms)
        if i == j:  # exactly zero flow, not inv(P) @ P round-off
            transforms[:] = np.eye(4)
        out = true_flow(self.rig.K, gi.zbuf, motion, transforms, gj.zbuf)
        self._cache[key] = out
        while len(self._cache) > _GEOMETRY_CACHE:
            self._cache.popitem(last=False)
        return out

    def flow(self, i: int, j: int) -> np.ndarray:
        """(H, W, 2) float32 true optical flow (du, dv) of image_02 pixels from frame i to frame j."""
        return self._flow(i, j)[0].copy()

    def flow_valid(self, i: int, j: int) -> np.ndarray:
        """(H, W) bool: the flow's end point is in view and not occluded in frame j."""
        return self._flow(i, j)[1].copy()
