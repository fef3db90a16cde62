"""The synthetic world written in the real layouts: structure, consistency with the renderer's truth,
idempotence, partial completion, and that nothing prepared is ever deleted."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

import umdepth.data.synthetic as synthetic
from umdepth.data import cityscapes, kitti_calib, kitti_odometry, oxts, splits, velodyne
from umdepth.data.depth_gt import load_depth_gt
from umdepth.data.kitti_poses import read_kitti_poses
from umdepth.data.synthetic import truth as truth_mod
from umdepth.data.synthetic.config import (
    SyntheticCityscapesConfig,
    SyntheticConfig,
    SyntheticKittiRawConfig,
    SyntheticOdometryConfig,
)
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.write_cityscapes import write_cityscapes
from umdepth.data.synthetic.write_kitti_raw import MANIFEST, LayoutError, kitti_raw_drives, write_kitti_raw
from umdepth.data.synthetic.write_odometry import write_odometry
from umdepth.schema import ConfigError, from_dict
from umdepth.seeding import derive_seed

SCENE = SceneConfig()
RAW = SyntheticKittiRawConfig(
    dates=("2011_09_26",),
    drives_per_date=2,
    frames_per_drive=4,
    width=128,
    height=64,
    test_drives=1,
    val_fraction=0.25,
    truth="all",
)
ODOM = SyntheticOdometryConfig(train_frames=3, test_frames=4, min_test_path_m=0.0, width=64, height=32)
CITY = SyntheticCityscapesConfig(
    train_cities=("aachen",), val_cities=("frankfurt",), test_cities=("berlin",),
    sequences_per_city=1, frames_per_sequence=7, annotated_frame=4, width=64, height=32,
)  # fmt: skip


@pytest.fixture(scope="module")
def raw_world(tmp_path_factory):
    base = tmp_path_factory.mktemp("raw")
    summary = write_kitti_raw(base / "kitti", base / "splits", RAW, SCENE, seed=3, workers=0, progress=False)
    return base, summary


def _files(root):
    return {p: p.stat().st_mtime_ns for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ KITTI raw


def test_kitti_raw_layout_and_splits(raw_world):
    base, summary = raw_world
    root = base / "kitti"
    assert summary.frames_rendered == 2 * 4
    drive = root / "2011_09_26" / "2011_09_26_drive_0001_sync"
    for rel in ("image_02/data/0000000003.png", "image_03/data/0000000000.png", "velodyne_points/data/0000000002.bin",
                "velodyne_points/timestamps_start.txt", "oxts/data/0000000003.txt", "oxts/dataformat.txt",
                "umdepth_truth/image_02/0000000001.npz", "image_02/timestamps.txt"):  # fmt: skip
        assert (drive / rel).is_file(), rel
    for name in (kitti_calib.CAM_TO_CAM, kitti_calib.VELO_TO_CAM, kitti_calib.IMU_TO_VELO):
        assert (root / "2011_09_26" / name).is_file()
    train, val, test = (splits.read_split(base / "splits" / f"{s}_files.txt") for s in ("train", "val", "test"))
    assert (base / "splits" / "test_files.txt").read_text().splitlines()[
        0
    ] == "2011_09_26/2011_09_26_drive_0002_sync 0000000001 l"
    assert {ln.frame for ln in train + val} <= {1, 2} and {ln.frame for ln in test} == {
        1,
        2,
    }  # first/last frames excluded
    assert {ln.folder for ln in test}.isdisjoint({ln.folder for ln in train + val})
    assert len(val) == 1 and len(train) == 1


def test_calib_files_describe_the_rig(raw_world):
    root = raw_world[0] / "kitti"
    calib = kitti_calib.read_kitti_raw_calib(root / "2011_09_26")
    rig = synthetic.Rig.kitti_like(RAW.width, RAW.height)
    np.testing.assert_allclose(calib.T_cam_velo(2), rig.T_cam_velo("image_02"), atol=1e-10)
    np.testing.assert_allclose(calib.T_cam_velo(3), rig.T_cam_velo("image_03"), atol=1e-10)
    np.testing.assert_allclose(calib.T_velo_imu(), rig.T_velo_imu, atol=1e-10)
    assert calib.image_size(2) == (RAW.height, RAW.width)


def test_oxts_reconstructs_the_camera_trajectory(raw_world):
    root = raw_world[0] / "kitti"
    plan = kitti_raw_drives(RAW)[0]
    rig = synthetic.Rig.kitti_like(RAW.width, RAW.height)
    drive = synthetic.make_drive(
        SCENE, rig, RAW.frames_per_drive, derive_seed(3, "kitti_raw", plan.folder), fps=RAW.fps
    )
    packets = oxts.read_oxts_dir(root / plan.folder / "oxts")
    T_w_imu = oxts.oxts_to_poses(packets, origin="first_pose")
    calib = kitti_calib.read_kitti_raw_calib(root / plan.date)
    T_cam_imu = calib.T_cam_velo(2) @ calib.T_velo_imu()
    cams = T_w_imu @ np.linalg.inv(T_cam_imu)
    rel_oxts = np.linalg.inv(cams[0]) @ cams
    poses = np.asarray(drive.poses)
    rel_true = np.linalg.inv(poses[0]) @ poses
    assert np.abs(rel_oxts[:, :3, 3] - rel_true[:, :3, 3]).max() < 0.01  # < 1 cm
    np.testing.assert_allclose(rel_oxts[:, :3, :3], rel_true[:, :3, :3], atol=1e-6)
    stamps = oxts.read_timestamps(root / plan.folder / "oxts" / "timestamps.txt")
    np.testing.assert_allclose(np.diff(stamps) / 1e9, np.diff(drive.timestamps), atol=1e-6)


def test_lidar_gt_export_agrees_with_the_dense_truth(raw_world):
    base = raw_world[0]
    root = base / "kitti"
    test = splits.read_split(base / "splits" / "test_files.txt")
    velodyne.export_kitti_gt(root, test, base / "gt_vel.npz")
    velodyne.export_kitti_gt(root, test, base / "gt_vel0.npz", pixel_offset=0)
    protocol, nearest = load_depth_gt(base / "gt_vel.npz"), load_depth_gt(base / "gt_vel0.npz")
    assert protocol.names == tuple(splits.format_split_line(ln, 10) for ln in test)
    # the protocol's -1 moves every depth one pixel up-left (away from the first/last columns, where
    # monodepth2's sub2ind merges (r, W-1) with (r+1, 0))
    np.testing.assert_array_equal(protocol[0][:-1, 1:-2], nearest[0][1:, 2:-1])
    calib = kitti_calib.read_kitti_raw_calib(root / "2011_09_26")
    exact = []
    for ln in test:
        # sub-pixel: the dense depth interpolated at each point's exact projection equals its camera z
        dense = truth_mod.load_frame_truth(truth_mod.kitti_truth_path(root, ln.folder, ln.frame)).depth
        pts = velodyne.read_velodyne_bin(velodyne.velodyne_path(root, ln.folder, ln.frame))
        pts = pts[pts[:, 0] >= 0]
        proj = np.c_[pts[:, :3], np.ones(len(pts))] @ calib.velo_to_image(2).T
        u, v, z = proj[:, 0] / proj[:, 2], proj[:, 1] / proj[:, 2], proj[:, 2]
        ok = (u >= 0) & (v >= 0) & (u <= RAW.width - 1) & (v <= RAW.height - 1)
        finite = np.where(np.isfinite(dense), dense, 0.0).astype(np.float32)
        sampled = cv2.remap(finite, u[ok].astype(np.float32)[None], v[ok].astype(np.float32)[None], cv2.INTER_LINEAR)[0]
        exact.append(np.abs(sampled - z[ok]) / z[ok])
    assert np.median(np.concatenate(exact)) < 5e-4  # calib files, scan and render describe one geometry
    fig = truth_mod.lidar_gt_agreement(root, test)
    assert fig["points"] > 200
    # at the nearest pixel the ground's slope within one pixel dominates at 128x64
    assert fig["camz_nearest_pixel_median_rel"] < 0.01 and fig["camz_nearest_pixel_within_1pct"] > 0.55
    assert fig["camz_protocol_pixels_median_rel"] > fig["camz_nearest_pixel_median_rel"]  # the -1 costs accuracy
    # velodyne x is measured from the scanner, ~0.27 m behind the cameras: x > camera z
    assert 0.2 < fig["velx_minus_camz_median_m"] < 0.35


def test_truth_gathering_and_sidecar_contents(raw_world):
    base = raw_world[0]
    root = base / "kitti"
    test = splits.read_split(base / "splits" / "test_files.txt")
    truth_mod.gather_kitti_truth(root, test, base / "truth.npz")
    t = truth_mod.load_truth_artifact(base / "truth.npz")
    assert t["depth"].shape == (len(test), RAW.height, RAW.width) and t["depth"].dtype == np.float32
    assert t["sky"].dtype == bool and t["dynamic"].shape == t["depth"].shape
    assert np.all(t["depth"][t["sky"]] == 0) and np.all(t["depth"][~t["sky"]] > 0)
    first = truth_mod.load_frame_truth(truth_mod.kitti_truth_path(root, test[0].folder, 0))
    later = truth_mod.load_frame_truth(truth_mod.kitti_truth_path(root, test[0].folder, 1))
    assert first.flow is None and later.flow.shape == (RAW.height, RAW.width, 2) and later.flow_valid.dtype == bool


def test_rerun_is_a_no_op_and_partial_output_is_completed(raw_world, tmp_path):
    base = raw_world[0]
    root, splits_dir = tmp_path / "kitti", tmp_path / "splits"
    shutil.copytree(base / "kitti", root)
    shutil.copytree(base / "splits", splits_dir)
    before = _files(root)
    again = write_kitti_raw(root, splits_dir, RAW, SCENE, seed=3, workers=0, progress=False)
    assert (again.frames_rendered, again.images_written) == (0, 0) and _files(root) == before
    image = root / "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000002.png"
    original = image.read_bytes()
    image.unlink()
    (root / "2011_09_26/2011_09_26_drive_0002_sync/oxts/data/0000000000.txt").unlink()
    redo = write_kitti_raw(root, splits_dir, RAW, SCENE, seed=3, workers=0, progress=False)
    assert redo.frames_rendered == 1 and redo.images_written == 2
    assert image.read_bytes() == original  # deterministic
    after = _files(root)
    assert set(after) == set(before) and all(
        after[p] == before[p] for p in before if p.name not in (image.name, "0000000000.txt", MANIFEST)
    )


def test_failing_rerun_deletes_nothing(raw_world, tmp_path, monkeypatch):
    base = raw_world[0]
    root, splits_dir = tmp_path / "kitti", tmp_path / "splits"
    shutil.copytree(base / "kitti", root)
    shutil.copytree(base / "splits", splits_dir)
    (root / "2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000001.png").unlink()
    before = _files(root)

    def broken(*args, **kwargs):
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(synthetic, "make_drive", broken)
    with pytest.raises(RuntimeError, match="renderer crashed"):
        write_kitti_raw(root, splits_dir, RAW, SCENE, seed=3, workers=0, progress=False)
    assert set(before) <= set(_files(root))
    assert json.loads((root / MANIFEST).read_text())["complete"] is False


def test_another_config_or_a_foreign_folder_is_refused(raw_world, tmp_path):
    base = raw_world[0]
    root = tmp_path / "kitti"
    shutil.copytree(base / "kitti", root)
    before = _files(root)
    with pytest.raises(
        LayoutError, match=r"written with another config \(kitti_raw\.frames_per_drive: 4 \(on disk\) vs 5"
    ):
        write_kitti_raw(
            root,
            tmp_path / "s",
            SyntheticKittiRawConfig(**{**RAW.__dict__, "frames_per_drive": 5}),
            SCENE,
            seed=3,
            workers=0,
            progress=False,
        )
    with pytest.raises(LayoutError, match=r"seed: 3 \(on disk\) vs 4"):
        write_kitti_raw(root, tmp_path / "s", RAW, SCENE, seed=4, workers=0, progress=False)
    assert _files(root) == before
    stale = tmp_path / "stale_splits"
    stale.mkdir()
    (stale / "test_files.txt").write_text("2011_09_26/2011_09_26_drive_0009_sync 0000000001 l\n")
    with pytest.raises(LayoutError, match=r"stale_splits/test_files\.txt: exists with other content"):
        write_kitti_raw(root, stale, RAW, SCENE, seed=3, workers=0, progress=False)
    assert _files(root) == before
    foreign = tmp_path / "real_kitti"
    (foreign / "2011_09_26").mkdir(parents=True)
    with pytest.raises(LayoutError, match="not empty but has no umdepth_layout.json"):
        write_kitti_raw(foreign, tmp_path / "s", RAW, SCENE, seed=3, workers=0, progress=False)


def test_process_pool_renders_the_same_bytes(raw_world, tmp_path):
    base = raw_world[0]
    small = SyntheticKittiRawConfig(
        **{**RAW.__dict__, "stereo": False, "lidar": "none", "truth": "test", "truth_flow": False}
    )
    write_kitti_raw(tmp_path / "kitti", tmp_path / "splits", small, SCENE, seed=3, workers=2, progress=False)
    for rel in (
        "2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000003.png",
        "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000000.png",
    ):
        assert (tmp_path / "kitti" / rel).read_bytes() == (base / "kitti" / rel).read_bytes()


# ------------------------------------------------------------------ KITTI Odometry


def test_odometry_layout_and_poses(tmp_path):
    root = tmp_path / "odom"
    write_odometry(root, ODOM, SCENE, seed=3, workers=0, progress=False)
    for seq in range(11):
        d = kitti_odometry.sequence_dir(root, seq)
        n = ODOM.test_frames if seq in (9, 10) else ODOM.train_frames
        assert (d / "image_2" / f"{n - 1:06d}.png").is_file() and not (d / "image_2" / f"{n:06d}.png").exists()
        assert len(kitti_odometry.read_times(d / "times.txt")) == n
        poses = read_kitti_poses(kitti_odometry.poses_path(root, seq))
        assert poses.shape == (n, 4, 4)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    assert [
        ln.split(":")[0] for ln in (kitti_odometry.sequence_dir(root, 9) / "calib.txt").read_text().splitlines()
    ] == ["P0", "P1", "P2", "P3", "Tr"]
    assert kitti_odometry.read_times(kitti_odometry.sequence_dir(root, 9) / "times.txt")[0] == 0.0
    # the devkit's poses are of camera 0; converted to image_2 they are the renderer's image_02 poses
    rig = synthetic.Rig.kitti_like(ODOM.width, ODOM.height)
    drive = synthetic.make_drive(SCENE, rig, ODOM.test_frames, derive_seed(3, "odometry", 9), fps=ODOM.fps)
    ds = kitti_odometry.KittiOdometryDataset(root, [9], 32, 64)
    true = np.linalg.inv(drive.poses[0]) @ np.asarray(drive.poses)
    np.testing.assert_allclose(ds.gt_poses(9), true, atol=1e-9)


def test_short_test_sequences_are_refused_before_rendering(tmp_path):
    with pytest.raises(LayoutError, match=r"sequence 09 drives \d+ m in 4 frames, less than min_test_path_m = 100 m"):
        write_odometry(
            tmp_path / "odom",
            SyntheticOdometryConfig(**{**ODOM.__dict__, "min_test_path_m": 100.0}),
            SCENE,
            seed=3,
            workers=0,
            progress=False,
        )
    assert not (tmp_path / "odom").exists()


# ------------------------------------------------------------------ Cityscapes


def test_cityscapes_layout_camera_and_disparity(tmp_path):
    root = tmp_path / "cs"
    write_cityscapes(root, tmp_path / "splits", CITY, SCENE, seed=3, workers=0, progress=False)
    for split, city in (("train", "aachen"), ("val", "frankfurt"), ("test", "berlin")):
        frames = cityscapes.list_sequences(root, split)[(city, 0)]
        assert frames == list(range(CITY.frames_per_sequence))
        ann = splits.CityscapesSplitLine(city, 0, CITY.annotated_frame)
        assert (
            cityscapes.camera_path(root, split, ann).is_file() and cityscapes.disparity_path(root, split, ann).is_file()
        )
        assert not cityscapes.camera_path(
            root, split, splits.CityscapesSplitLine(city, 0, 0)
        ).exists()  # like the real dataset
    assert (tmp_path / "splits" / "test_files.txt").read_text() == "berlin berlin_000000_000004\n"
    line = splits.CityscapesSplitLine("berlin", 0, CITY.annotated_frame)
    cam = cityscapes.read_camera(cityscapes.camera_path(root, "test", line))
    rig = synthetic.Rig.cityscapes_like(CITY.width, CITY.height)
    assert cam.fx == pytest.approx(rig.K[0, 0]) and cam.baseline == pytest.approx(rig.baseline)
    assert 1.0 < cam.extrinsic["z"] < 2.0  # camera height above the road
    depth = cityscapes.read_gt_depth(root, "test", line)
    dense = truth_mod.load_frame_truth(truth_mod.cityscapes_truth_path(root, "test", line)).depth
    ok = np.isfinite(dense) & (dense < 80)
    assert np.all(depth[~np.isfinite(dense)] == 0)
    # 1/256 px disparity steps: relative error <= d / (disparity * 256 * 2) + rounding
    np.testing.assert_allclose(depth[ok], dense[ok], rtol=0.05)
    assert np.median(np.abs(depth[ok] - dense[ok]) / dense[ok]) < 0.005
    again = write_cityscapes(root, tmp_path / "splits", CITY, SCENE, seed=3, workers=0, progress=False)
    assert again.frames_rendered == 0


# ------------------------------------------------------------------ configs


def test_synthetic_config_validation():
    cfg = from_dict(
        SyntheticConfig, {"seed": 1, "kitti_raw": {"frames_per_drive": 5}, "cityscapes": {"width": 256, "height": 128}}
    )
    assert cfg.kitti_raw.frames_per_drive == 5 and cfg.scene == SceneConfig()
    with pytest.raises(ConfigError, match=r"kitti_raw\.frames_per_drive: expected int >= 3 and <= 10000, got 2"):
        from_dict(SyntheticConfig, {"kitti_raw": {"frames_per_drive": 2}})
    with pytest.raises(ConfigError, match=r"cityscapes\.width: expected 2 x height = 512"):
        from_dict(SyntheticConfig, {"cityscapes": {"width": 416}})
    with pytest.raises(ConfigError, match=r"kitti_raw\.dates: expected YYYY_MM_DD"):
        from_dict(SyntheticConfig, {"kitti_raw": {"dates": ["2011-09-26"]}})
    with pytest.raises(ConfigError, match=r"kitti_raw\.test_drives: expected fewer than the 2 drives"):
        from_dict(SyntheticConfig, {"kitti_raw": {"dates": ["2011_09_26"], "drives_per_date": 2, "test_drives": 2}})


def test_embedded_default_budget():
    cfg = SyntheticConfig()
    raw, odo, cs = cfg.kitti_raw, cfg.odometry, cfg.cityscapes
    raw_frames = len(raw.dates) * raw.drives_per_date * raw.frames_per_drive
    images = raw_frames * (2 if raw.stereo else 1) + (9 * odo.train_frames + 2 * odo.test_frames) * (
        2 if odo.stereo else 1
    )
    images += (
        (len(cs.train_cities) + len(cs.val_cities) + len(cs.test_cities))
        * cs.sequences_per_city
        * cs.frames_per_sequence
    )
    assert 1500 <= images <= 2500 and 250 <= raw_frames <= 400
