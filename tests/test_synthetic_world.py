"""The procedurally rendered driving world: calibration, determinism, truth masks, LiDAR/stereo/flow
consistency with the rendered depth, the trajectory, and closed-form checks of the ray caster."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from umdepth.data.synthetic import Drive, Frame, Rig, SceneConfig, make_drive
from umdepth.data.synthetic.flow import bilinear
from umdepth.data.synthetic.primitives import SHAPE_BOX, SHAPE_CYLINDER, SHAPE_SPHERE, Primitives
from umdepth.data.synthetic.raycast import RayGrid, pinhole_rects, spherical_rects, trace_primitives
from umdepth.data.synthetic.road import build_curve
from umdepth.data.synthetic.textures import TextureBank, make_textures
from umdepth.data.synthetic.traffic import MODE_FOLLOW, MODE_PARKED
from umdepth.data.synthetic.trajectory import draw_speed_profile
from umdepth.schema import ConfigError, from_dict

W, H = 208, 64


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.kitti_like(W, H)


@pytest.fixture(scope="module")
def drive(rig: Rig) -> Drive:
    return make_drive(SceneConfig(), rig, 40, seed=3)


def _inv_depth(depth: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(depth), 1.0 / depth, 0.0)


def _sample_depth(depth: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Depth at sub-pixel points: bilinear in inverse depth (exact on planes)."""
    return 1.0 / np.maximum(bilinear(_inv_depth(depth), u, v), 1e-12)


# ---------------------------------------------------------------------------------------------- rig
def test_kitti_like_rig_matches_the_normalised_kitti_intrinsics(rig: Rig) -> None:
    np.testing.assert_allclose(rig.K, [[0.58 * W, 0, 0.5 * W], [0, 1.92 * H, 0.5 * H], [0, 0, 1]])
    assert rig.baseline == pytest.approx(0.54)
    assert not np.allclose(rig.R_rect_00, np.eye(3))
    np.testing.assert_allclose(rig.R_rect_00 @ rig.R_rect_00.T, np.eye(3), atol=1e-12)
    # T_cam_velo is exactly [I | K^-1 P[:, 3]] @ R_rect_00 @ T_cam0_velo, for both cameras
    for cam, P in (("image_02", rig.P_rect_02), ("image_03", rig.P_rect_03)):
        shift = np.eye(4)
        shift[:3, 3] = np.linalg.solve(P[:, :3], P[:, 3])
        rect = np.eye(4)
        rect[:3, :3] = rig.R_rect_00
        np.testing.assert_allclose(rig.T_cam_velo(cam), shift @ rect @ rig.T_cam0_velo, atol=1e-12)
    # image_03 sits `baseline` to the right of image_02: the same point has x smaller by b in image_03
    p = np.array([1.0, 2.0, 3.0, 1.0])
    dx = (rig.T_cam_velo("image_02") @ p)[0] - (rig.T_cam_velo("image_03") @ p)[0]
    assert dx == pytest.approx(0.54)
    assert rig.camera_height == pytest.approx(1.65, abs=0.02)
    city = Rig.cityscapes_like(256, 128)
    assert city.hood and city.baseline == pytest.approx(0.209)
    assert city.K[0, 0] == pytest.approx(2262 / 2048 * 256)


def test_rig_rejects_bad_calibration(rig: Rig) -> None:
    with pytest.raises(ValueError, match="P_rect_02"):
        Rig(W, H, np.eye(3), rig.P_rect_03, rig.R_rect_00, rig.T_cam0_velo, rig.T_velo_imu)
    other = rig.P_rect_03.copy()
    other[0, 0] += 1.0
    with pytest.raises(ValueError, match="share K"):
        Rig(W, H, rig.P_rect_02, other, rig.R_rect_00, rig.T_cam0_velo, rig.T_velo_imu)
    with pytest.raises(ValueError, match="camera"):
        rig.T_cam_velo("image_05")
    with pytest.raises(ValueError, match="width"):
        Rig(4, H, rig.P_rect_02, rig.P_rect_03, rig.R_rect_00, rig.T_cam0_velo, rig.T_velo_imu)
    with pytest.raises(ValueError, match="baseline"):  # image_03 left of image_02
        Rig(W, H, rig.P_rect_03, rig.P_rect_02, rig.R_rect_00, rig.T_cam0_velo, rig.T_velo_imu)
    with pytest.raises(ValueError, match="velo_height"):
        Rig(W, H, rig.P_rect_02, rig.P_rect_03, rig.R_rect_00, rig.T_cam0_velo, rig.T_velo_imu, velo_height=-1.0)


# ---------------------------------------------------------------------------------------------- config / args
def test_scene_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"scene\.lane_width"):
        from_dict(SceneConfig, {"lane_width": 1.0}, "scene")
    with pytest.raises(ConfigError, match=r"scene\.speed_range"):
        from_dict(SceneConfig, {"speed_range": [9.0, 5.0]}, "scene")
    with pytest.raises(ConfigError, match=r"scene\.supersample"):
        from_dict(SceneConfig, {"supersample": 3}, "scene")


def test_make_drive_rejects_bad_arguments(rig: Rig) -> None:
    with pytest.raises(ConfigError, match="max_depth"):
        make_drive(SceneConfig(max_depth=1.0), rig, 5, seed=0)
    with pytest.raises(ValueError, match="num_frames"):
        make_drive(SceneConfig(), rig, 0, seed=0)
    with pytest.raises(ValueError, match="seed"):
        make_drive(SceneConfig(), rig, 5, seed=-1)
    with pytest.raises(ValueError, match="fps"):
        make_drive(SceneConfig(), rig, 5, seed=0, fps=0.0)
    with pytest.raises(TypeError, match="scene"):
        make_drive({"lane_width": 3.5}, rig, 5, seed=0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="rig"):
        make_drive(SceneConfig(), "kitti", 5, seed=0)  # type: ignore[arg-type]


def test_render_rejects_bad_index_and_camera(drive: Drive) -> None:
    with pytest.raises(IndexError, match="frame index"):
        drive.render(drive.num_frames)
    with pytest.raises(ValueError, match="camera"):
        drive.render(0, "image_01")
    with pytest.raises(ValueError, match="sensor"):
        drive.pose_at(0.0, "gps")


# ---------------------------------------------------------------------------------------------- determinism
def test_same_seed_same_arrays_different_seed_different(rig: Rig, drive: Drive) -> None:
    again = make_drive(SceneConfig(), rig, 40, seed=3)
    a, b = drive.render(7), again.render(7)
    for name in Frame.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(drive.lidar(7), again.lidar(7))
    np.testing.assert_array_equal(drive.flow(7, 8), again.flow(7, 8))
    np.testing.assert_array_equal(drive.poses, again.poses)
    other = make_drive(SceneConfig(), rig, 40, seed=4)
    assert not np.array_equal(other.render(7).rgb, a.rgb)
    # a pickled drive (worker processes) renders the same frame
    clone = pickle.loads(pickle.dumps(drive))
    np.testing.assert_array_equal(clone.render(7).rgb, a.rgb)


# ---------------------------------------------------------------------------------------------- frames
def test_frame_contract(drive: Drive) -> None:
    f = drive.render(5)
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (H, W) and f.depth.dtype == np.float32
    for name in ("sky", "dynamic", "textureless", "hood"):
        assert getattr(f, name).shape == (H, W) and getattr(f, name).dtype == bool, name
    assert f.instance.shape == (H, W) and f.instance.dtype == np.int32
    assert f.sky.any() and (~f.sky).any()
    assert np.all(np.isinf(f.depth[f.sky])) and np.all(np.isfinite(f.depth[~f.sky]))
    assert np.all(f.depth[~f.sky] > 0)
    assert np.all(f.textureless[f.sky])
    assert not np.any(f.dynamic & (f.instance == 0))
    assert f.instance.min() >= 0 and not f.hood.any()
    # the sky is a smooth gradient: no texture in it
    rows = [r for r in range(H) if f.sky[r].sum() > 20]
    assert all(np.ptp(f.rgb[r][f.sky[r]].astype(int), axis=0).max() <= 2 for r in rows)


def test_texture_less_walls_exist_and_are_flat() -> None:
    rig = Rig.kitti_like(W, H)
    d = make_drive(SceneConfig(plain_wall_fraction=1.0, trees_per_100m=0.0, poles_per_100m=0.0), rig, 3, seed=1)
    f = d.render(0)
    walls = f.textureless & ~f.sky & (f.depth < 60)
    assert walls.mean() > 0.05
    # a plain wall is one colour per face (Lambertian, constant albedo): tiny local variation
    g = f.rgb.astype(np.float32).mean(-1)
    inner = walls[1:-1, 1:-1] & walls[:-2, 1:-1] & walls[2:, 1:-1] & walls[1:-1, :-2] & walls[1:-1, 2:]
    lap = np.abs(4 * g[1:-1, 1:-1] - g[:-2, 1:-1] - g[2:, 1:-1] - g[1:-1, :-2] - g[1:-1, 2:])
    textured = ~f.textureless[1:-1, 1:-1] & ~f.sky[1:-1, 1:-1]
    assert np.median(lap[inner]) < 0.5 * np.median(lap[textured])


def test_hood_is_rendered_for_cityscapes_rig() -> None:
    rig = Rig.cityscapes_like(128, 64)
    f = make_drive(SceneConfig(), rig, 2, seed=2).render(0)
    assert f.hood[-1].mean() > 0.5 and not f.hood[: H // 2].any()
    assert np.all(f.textureless[f.hood]) and np.all(f.instance[f.hood] == 0) and not f.dynamic[f.hood].any()
    assert np.all(f.depth[f.hood] < 3.0)


def test_moving_vehicles_including_one_at_ego_speed(drive: Drive) -> None:
    traffic = drive.world.traffic
    dyn_frames = [i for i in range(0, drive.num_frames, 4) if drive.render(i).dynamic.any()]
    assert len(dyn_frames) >= 5
    follow = np.flatnonzero(traffic.mode == MODE_FOLLOW)
    assert follow.size >= 1
    _, _, moving = drive.vehicle_poses(10)
    assert moving[follow].all()
    _, _, speed = traffic.states(drive.world.road, drive.world.ego, drive.timestamps[10])
    assert speed[follow[0]] == pytest.approx(drive.speed(10))
    # it is visible, flagged dynamic, and stays at (nearly) the same place relative to the camera
    vid = traffic.instance[follow[0]]
    centres = []
    for i in (10, 20):
        f = drive.render(i)
        mask = f.instance == vid
        assert mask.sum() > 10 and f.dynamic[mask].all()
        _, m, _ = drive.vehicle_poses(i)
        centres.append((np.linalg.inv(drive.poses[i]) @ m[follow[0]][:, 3])[:3])
    assert np.linalg.norm(centres[0] - centres[1]) < 0.05 * np.linalg.norm(centres[0])
    # parked vehicles are instances but never dynamic
    parked = traffic.instance[traffic.mode == MODE_PARKED]
    assert parked.size > 0
    f = drive.render(0)
    assert not f.dynamic[np.isin(f.instance, parked)].any()


# ---------------------------------------------------------------------------------------------- LiDAR
def test_lidar_scan_pattern(drive: Drive) -> None:
    pts = drive.lidar(0)
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 4
    rng = np.linalg.norm(pts[:, :3], axis=1)
    assert rng.max() <= drive.scene.lidar_max_range + 1e-3 and rng.min() >= drive.scene.lidar_min_range - 1e-3
    el = np.degrees(np.arcsin(pts[:, 2] / rng))
    assert el.max() <= 2.0 + 1e-3 and el.min() >= -24.8 - 1e-3
    az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    assert np.histogram(az, bins=8, range=(-180, 180))[0].min() > 0  # 360 degrees of returns
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0
    # the road under the car: near returns from below have z ~ -velo_height
    below = (rng < 8.0) & (el < -15.0)
    assert np.median(pts[below, 2]) == pytest.approx(-drive.rig.velo_height, abs=0.05)


def lidar_vs_render(drive: Drive, i: int) -> dict[str, float]:
    """Project frame i's scan with the KITTI recipe ``P_rect_02 R_rect_00 T_cam0_velo`` and compare
    each point's camera z with the rendered depth at its pixel (nearest pixel, and bilinear in inverse
    depth; 'smooth' = points whose 2x2 pixel neighbourhood lies on one plane, i.e. no depth edge)."""
    rig = drive.rig
    pts = drive.lidar(i).astype(np.float64)
    homo = np.c_[pts[:, :3], np.ones(len(pts))]
    rect = np.eye(4)
    rect[:3, :3] = rig.R_rect_00
    uvz = (rig.P_rect_02 @ rect @ rig.T_cam0_velo @ homo.T).T
    z = (rig.T_cam_velo("image_02") @ homo.T)[2]
    u, v = uvz[:, 0] / uvz[:, 2], uvz[:, 1] / uvz[:, 2]
    ok = (z > 1.0) & (u >= 0) & (u <= rig.width - 1) & (v >= 0) & (v <= rig.height - 1)
    u, v, z = u[ok], v[ok], z[ok]
    depth = drive.render(i).depth.astype(np.float64)
    nearest = depth[np.rint(v).astype(int), np.rint(u).astype(int)]
    rel = np.abs(_sample_depth(depth, u, v) - z) / z
    u0 = np.minimum(np.floor(u).astype(int), rig.width - 2)
    v0 = np.minimum(np.floor(v).astype(int), rig.height - 2)
    inv = _inv_depth(depth)
    quad = np.stack([inv[v0, u0], inv[v0 + 1, u0 + 1], inv[v0, u0 + 1], inv[v0 + 1, u0]])
    # one plane under the 2x2 neighbourhood: inverse depth is affine there, so its diagonals agree
    smooth = (quad.min(0) > 0) & (np.abs(quad[0] + quad[1] - quad[2] - quad[3]) <= 1e-3 * quad.max(0))
    return {
        "points": float(ok.sum()),
        "median_abs_dz_nearest_m": float(np.median(np.abs(nearest - z))),
        "within_1pct": float(np.mean(rel < 0.01)),
        "smooth_fraction": float(smooth.mean()),
        "within_1pct_smooth": float(np.mean(rel[smooth] < 0.01)),
    }


def test_lidar_lands_on_pixels_with_matching_rendered_depth(drive: Drive) -> None:
    r = lidar_vs_render(drive, 12)
    print(
        f"LiDAR vs render depth ({W}x{H}): {r['points']:.0f} points in view; median |dz| at the nearest pixel "
        f"{r['median_abs_dz_nearest_m']:.3f} m; within 1%: {100 * r['within_1pct']:.1f}% of all, "
        f"{100 * r['within_1pct_smooth']:.2f}% of the {100 * r['smooth_fraction']:.0f}% on one plane (no depth edge)"
    )
    assert r["points"] > 1000
    assert r["median_abs_dz_nearest_m"] < 0.25
    # what disagrees: points across depth edges (the LiDAR sits 0.27 m behind and 8 cm above the camera,
    # so it sees round edges the camera does not) and the 15 cm kerb faces, under a pixel at this size
    assert r["within_1pct"] > 0.85 and r["within_1pct_smooth"] > 0.95


# ---------------------------------------------------------------------------------------------- stereo
def test_stereo_depths_agree_through_the_disparity(drive: Drive) -> None:
    left, right = drive.render(9, "image_02"), drive.render(9, "image_03")
    fx, b = drive.rig.K[0, 0], drive.rig.baseline
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    ok = np.isfinite(left.depth) & (left.depth < 60)
    z = left.depth[ok].astype(np.float64)
    u3 = uu[ok] - fx * b / z
    inside = (u3 >= 0) & (u3 <= W - 1)
    z3 = _sample_depth(right.depth, u3[inside], vv[ok][inside])
    rel = np.abs(z3 - z[inside]) / z[inside]
    assert np.mean(rel < 0.01) > 0.9  # the rest: occlusions seen by one camera only
    assert not np.array_equal(left.rgb, right.rgb)


# ---------------------------------------------------------------------------------------------- flow
def test_true_flow_warps_frame_j_onto_frame_i(drive: Drive) -> None:
    i, j = 10, 11
    flow, valid = drive.flow(i, j), drive.flow_valid(i, j)
    assert flow.shape == (H, W, 2) and flow.dtype == np.float32 and valid.dtype == bool
    fi, fj = drive.render(i), drive.render(j)
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    warped = bilinear(fj.rgb.astype(np.float64), uu + flow[..., 0], vv + flow[..., 1])
    err = np.abs(warped - fi.rgb).mean(-1)
    zero = np.abs(fj.rgb.astype(np.float64) - fi.rgb).mean(-1)
    static = valid & ~fi.dynamic & ~fi.sky
    assert valid.mean() > 0.6 and static.sum() > 1000
    assert err[static].mean() < 0.3 * zero[static].mean()
    # object motion is in the flow too (where it shows: a car at the ego's speed keeps its place in the image)
    moving = valid & fi.dynamic & (np.hypot(flow[..., 0], flow[..., 1]) > 0.5)
    if moving.sum() > 20:
        assert err[moving].mean() < 0.5 * zero[moving].mean()
    # occlusion: the identity pair is all valid with zero flow
    np.testing.assert_allclose(drive.flow(i, i), 0.0, atol=1e-9)
    assert drive.flow_valid(i, i).all()


def test_static_flow_equals_depth_and_relative_pose(drive: Drive) -> None:
    i, j = 14, 16
    f = drive.render(i)
    flow = drive.flow(i, j)
    K = drive.rig.K
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    static = ~f.dynamic & ~f.sky
    rays = np.linalg.solve(K, np.stack([uu[static], vv[static], np.ones(static.sum())]))
    pts = np.vstack([rays * f.depth[static], np.ones(static.sum())])
    T_ji = np.linalg.inv(drive.poses[j]) @ drive.poses[i]
    q = K @ (T_ji @ pts)[:3]
    expect = np.stack([q[0] / q[2] - uu[static], q[1] / q[2] - vv[static]], axis=1)
    np.testing.assert_allclose(flow[static], expect, atol=2e-3)
    # sky: rotation-only flow
    sky = f.sky
    rot = K @ T_ji[:3, :3] @ np.linalg.solve(K, np.stack([uu[sky], vv[sky], np.ones(sky.sum())]))
    np.testing.assert_allclose(
        flow[sky], np.stack([rot[0] / rot[2] - uu[sky], rot[1] / rot[2] - vv[sky]], 1), atol=2e-3
    )


# ---------------------------------------------------------------------------------------------- trajectory
def test_trajectory_is_smooth_and_matches_speed(drive: Drive) -> None:
    assert drive.timestamps.dtype == np.float64 and drive.poses.shape == (40, 4, 4)
    np.testing.assert_allclose(drive.timestamps, np.arange(40) / 10.0)
    p = drive.poses[:, :3, 3]
    length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
    speeds = np.array([drive.speed(i) for i in range(40)])
    assert length == pytest.approx(np.trapezoid(speeds, drive.timestamps), rel=0.01)
    lo, hi = drive.scene.speed_range
    assert lo - 1e-9 <= speeds.min() and speeds.max() <= hi + 1e-9
    accel = np.diff(p, 2, axis=0) * 100.0  # m/s^2 at 10 Hz
    assert np.abs(accel).max() < 4.0
    R = drive.poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    cam_up = -R[:, :, 1]  # camera -y is up
    assert np.all(cam_up[:, 2] > np.cos(np.radians(3.0)))  # small pitch/roll only


def test_long_drive_covers_odometry_lengths_with_turns(rig: Rig) -> None:
    d = make_drive(SceneConfig(), rig, 200, seed=11)
    p = d.poses[:, :3, 3]
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).sum() > 150.0
    long = make_drive(SceneConfig(), rig, 1500, seed=11)
    fwd = long.poses[:, :3, 2]
    yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    assert np.ptp(yaw) > np.radians(15)  # it turns
    assert np.abs(np.diff(yaw)).max() < np.radians(3)  # smoothly


# ---------------------------------------------------------------------------------------------- building blocks
def _grid(h: int = 24, w: int = 32, f: float = 20.0) -> tuple[RayGrid, np.ndarray, np.ndarray]:
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    cam = np.stack([(uu - w / 2) / f, (vv - h / 2) / f, np.ones_like(uu)])
    # camera looking along world +x, level: cam x -> world -y, cam y -> world -z, cam z -> world +x
    R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
    return RayGrid.from_directions(np.zeros(3), np.tensordot(R, cam, axes=1)), K, R


def _prims(rows: list[tuple]) -> Primitives:
    a = np.array(rows, dtype=np.float64)
    n = len(rows)
    return Primitives(
        a[:, 0].astype(np.int8),
        a[:, 1:4],
        a[:, 4],
        a[:, 5:8],
        np.zeros(n, np.int32),
        np.zeros(n, np.int32),
        np.zeros(n, bool),
    )


def test_ray_caster_closed_form_depths() -> None:
    grid, _, _ = _grid()
    h, w = grid.shape
    # a wall facing the camera 10 m ahead, a sphere of radius 1 at 5 m, a cylinder of radius 0.5 at 7 m
    prims = _prims(
        [
            (SHAPE_BOX, 10.5, 0, 0, 0.0, 0.5, 50, 50),
            (SHAPE_SPHERE, 5, 2, 0, 0, 1, 1, 1),
            (SHAPE_CYLINDER, 7, -2, 0, 0, 0.5, 0.5, 3),
        ]
    )
    full = [[(0, h, 0, w)]] * 3
    z = np.full((h, w), np.inf, np.float32)
    pid = np.full((h, w), -1, np.int32)
    trace_primitives(grid, prims, full, np.zeros(3), z, pid)
    cx, cy = w // 2, h // 2
    assert pid[cy, 0] == 0 and z[cy, 0] == pytest.approx(10.0, abs=1e-5)  # the wall: z-depth is constant
    assert z[0, 0] == pytest.approx(10.0, abs=1e-5)  # the horizon row (dz = 0 exactly) hits too

    def first_root(centre: np.ndarray, r: float, ray: np.ndarray) -> float:
        # |t ray - centre|^2 = r^2, smallest root; t is the z-depth because ray = R K^-1 (u, v, 1)
        a, b, c = ray @ ray, ray @ centre, centre @ centre - r * r
        return (b - np.sqrt(b * b - a * c)) / a

    # the sphere (world y = +2 is camera -x: left of centre) and the cylinder's side (2D in x, y)
    us = int(round(cx - 20 * 2 / 5))
    ray = np.array([grid.dx[cy, us], grid.dy[cy, us], grid.dz[cy, us]], dtype=np.float64)
    assert pid[cy, us] == 1 and z[cy, us] == pytest.approx(first_root(np.array([5.0, 2, 0]), 1.0, ray), abs=1e-4)
    uc = int(round(cx + 20 * 2 / 7))
    ray = np.array([grid.dx[cy, uc], grid.dy[cy, uc], 0.0])
    assert pid[cy, uc] == 2 and z[cy, uc] == pytest.approx(first_root(np.array([7.0, -2, 0]), 0.5, ray), abs=1e-4)


def test_screen_rectangles_are_conservative() -> None:
    """Culling by rectangles gives exactly the full-grid result (pinhole and spherical grids)."""
    rng = np.random.default_rng(0)
    n = 40
    rows = []
    for _ in range(n):
        shape = rng.integers(3)
        c = rng.uniform([-3, -15, -2], [40, 15, 3])
        hs = rng.uniform(0.2, 3, 3)
        if shape == SHAPE_CYLINDER:
            hs[1] = hs[0]
        elif shape == SHAPE_SPHERE:
            hs[:] = hs[0]
        rows.append((shape, *c, rng.uniform(-np.pi, np.pi) if shape == 0 else 0.0, *hs))
    prims = _prims(rows)
    grid, K, R = _grid(48, 64, 30.0)
    out = []
    for rects in ([[(0, 48, 0, 64)]] * n, None):
        if rects is None:
            r, valid, zmin = pinhole_rects(prims.center, prims.yaw, prims.half, R, K, (48, 64))
            rects = [[tuple(x)] if ok else [] for x, ok in zip(r.tolist(), valid.tolist())]
        else:
            zmin = np.zeros(n)
        z = np.full((48, 64), np.inf, np.float32)
        pid = np.full((48, 64), -1, np.int32)
        trace_primitives(grid, prims, rects, zmin, z, pid)
        out.append((z, pid))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    # spherical (LiDAR) grid
    el = np.radians(np.linspace(2, -24.8, 16))
    az0, step, n_az = -np.pi, 2 * np.pi / 90, 90
    az = az0 + step * np.arange(n_az)
    dirs = np.stack(
        [np.cos(el)[:, None] * np.cos(az), np.cos(el)[:, None] * np.sin(az), np.sin(el)[:, None] * np.ones(n_az)]
    )
    sgrid = RayGrid.from_directions(np.zeros(3), dirs)
    rects, tmin = spherical_rects(prims.center, prims.yaw, prims.half, np.eye(3), el, az0, step, n_az)
    res = []
    for rr, tt in ((rects, tmin), ([[(0, 16, 0, n_az)]] * n, np.zeros(n))):
        z = np.full((16, n_az), np.inf, np.float32)
        pid = np.full((16, n_az), -1, np.int32)
        trace_primitives(sgrid, prims, rr, tt, z, pid)
        res.append(z)
    np.testing.assert_array_equal(res[0], res[1])
    assert np.isfinite(res[0]).mean() > 0.05


def test_texture_lookup_is_exact_at_texels_and_the_mean_when_minified() -> None:
    tex = make_textures(1, size=64)
    bank = TextureBank(tex)
    u, v = np.array([0.5, 10.5, 63.5, 64.5 + 3]), np.array([0.5, 3.5, 7.5, 1.5])
    np.testing.assert_allclose(bank.lookup(2, u, v, np.ones(4)), tex[2, [0, 3, 7, 1], [0, 10, 63, 3]], atol=1e-6)
    np.testing.assert_allclose(bank.lookup(1, u, v, np.full(4, 1e6)), tex[1].mean(), atol=1e-6)
    with pytest.raises(ValueError, match="power of two"):
        TextureBank(np.zeros((1, 48, 48), np.float32))


def test_road_projection_round_trip_and_speed_integral() -> None:
    rng = np.random.default_rng(5)
    road = build_curve(
        rng,
        800.0,
        start_straight=50.0,
        straight_length=(30.0, 80.0),
        turn_angle_deg=(40.0, 80.0),
        min_turn_radius=40.0,
        cross_street_spacing=0.0,
        cross_half_width=4.0,
    )
    assert np.abs(road.kappa).max() <= 1 / 40.0 + 1e-9
    s = rng.uniform(20.0, 780.0, 500)
    d = rng.uniform(-20.0, 20.0, 500)
    p = road.point(s, d)
    s_hat, d_hat = road.project(p[:, 0], p[:, 1], s + rng.uniform(-8, 8, 500))
    np.testing.assert_allclose(s_hat, s, atol=2e-3)
    np.testing.assert_allclose(d_hat, d, atol=2e-3)
    prof = draw_speed_profile(rng, 0.0, 30.0, (5.0, 15.0), 4.0, 1.0)
    t = np.linspace(0.0, 30.0, 30001)
    np.testing.assert_allclose(prof.distance(t[-1:]) - prof.distance(t[:1]), np.trapezoid(prof.speed(t), t), rtol=1e-6)
    assert np.abs(prof.accel(t)).max() <= 1.0 + 1e-9


def test_ground_height_field_sidewalk_kerb_and_road() -> None:
    from umdepth.data.synthetic.ground import GROUND_KERB, GROUND_ROAD, GROUND_TOP, trace_ground
    from umdepth.data.synthetic.road import CrossSection

    road = build_curve(
        np.random.default_rng(0),
        300.0,
        start_straight=300.0,
        straight_length=(300.0, 300.0),
        turn_angle_deg=(0.0, 0.0),
        min_turn_radius=60.0,
        cross_street_spacing=0.0,
        cross_half_width=4.0,
    )
    xs = CrossSection(3.5, 2, 1, 2.2, 4.0, 0.15)
    # a fan of rays from 1.65 m above the ego lane, looking to the right (-y) and down
    az = np.radians(np.linspace(-80.0, -10.0, 300))
    el = np.radians(np.linspace(-40.0, -2.0, 200))
    A, E = np.meshgrid(az, el)
    dx, dy, dz = (np.cos(E) * np.cos(A)).ravel(), (np.cos(E) * np.sin(A)).ravel(), np.sin(E).ravel()
    origin = np.array([100.0, 0.0, 1.65])
    hits = trace_ground(
        origin,
        dx.astype(np.float32),
        dy.astype(np.float32),
        dz.astype(np.float32),
        np.full(dx.size, np.inf, np.float32),
        road,
        xs,
        100.0,
        150.0,
    )
    assert hits.index.size == dx.size  # every downward ray hits the ground
    road_px, top_px, kerb_px = (hits.kind == k for k in (GROUND_ROAD, GROUND_TOP, GROUND_KERB))
    assert road_px.any() and top_px.any() and kerb_px.any()
    np.testing.assert_allclose(hits.z[road_px], 0.0, atol=1e-6)
    np.testing.assert_allclose(hits.z[top_px], 0.15, atol=1e-6)
    assert np.all(hits.d[road_px] >= xs.kerb_right - 1e-6) and np.all(hits.d[top_px] <= xs.kerb_right + 1e-6)
    # on a straight road the kerb face is exact: the vertical plane d = kerb_right between 0 and 0.15 m
    np.testing.assert_allclose(hits.d[kerb_px], xs.kerb_right, atol=1e-6)
    assert np.all((hits.z[kerb_px] > -1e-6) & (hits.z[kerb_px] < 0.15 + 1e-6))
    np.testing.assert_allclose(hits.normal[kerb_px], np.broadcast_to([0.0, 1.0, 0.0], (kerb_px.sum(), 3)), atol=1e-6)


def test_supersampling_changes_colour_only_and_noise_is_seeded() -> None:
    rig = Rig.kitti_like(104, 32)
    plain = make_drive(SceneConfig(), rig, 3, seed=2).render(1)
    ss = make_drive(SceneConfig(supersample=2), rig, 3, seed=2).render(1)
    np.testing.assert_array_equal(ss.depth, plain.depth)
    np.testing.assert_array_equal(ss.instance, plain.instance)
    np.testing.assert_array_equal(ss.textureless, plain.textureless)  # same rule without shading the centre
    diff = np.abs(ss.rgb.astype(int) - plain.rgb).mean()
    assert 0 < diff < 8  # anti-aliased edges, same picture
    noisy = SceneConfig(pixel_noise_std=3.0, lidar_noise_std=0.02)
    a, b = make_drive(noisy, rig, 3, seed=2), make_drive(noisy, rig, 3, seed=2)
    np.testing.assert_array_equal(a.render(1).rgb, b.render(1).rgb)
    assert np.abs(a.render(1).rgb.astype(int) - plain.rgb).mean() > 1.0
    np.testing.assert_array_equal(a.lidar(1), b.lidar(1))
    assert not np.array_equal(a.lidar(1), make_drive(SceneConfig(), rig, 3, seed=2).lidar(1))
