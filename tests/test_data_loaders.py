"""Dataset loaders on a tiny synthetic world: item keys and shapes, augmentation consistency,
missing neighbours, GT sources, and every bad-input error."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import umdepth.data.synthetic as synthetic
from umdepth.data import augment, cityscapes, kitti_calib, kitti_odometry, splits, velodyne
from umdepth.data.depth_gt import load_depth_gt
from umdepth.data.images import ImageError, read_rgb, resize_image
from umdepth.data.kitti_raw import KittiRawDataset, image_path
from umdepth.data.synthetic.config import SyntheticCityscapesConfig, SyntheticKittiRawConfig, SyntheticOdometryConfig
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.write_cityscapes import write_cityscapes
from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw
from umdepth.data.synthetic.write_odometry import write_odometry
from umdepth.seeding import derive_seed

H, W = 64, 128
RAW = SyntheticKittiRawConfig(
    dates=("2011_09_26",),
    drives_per_date=2,
    frames_per_drive=4,
    width=W,
    height=H,
    test_drives=1,
    val_fraction=0.0,
    lidar="test",
    truth_flow=False,
)
ODOM = SyntheticOdometryConfig(train_frames=3, test_frames=4, min_test_path_m=0.0, width=W, height=H)
CITY = SyntheticCityscapesConfig(
    train_cities=("aachen",), val_cities=("frankfurt",), test_cities=("berlin",),
    sequences_per_city=1, frames_per_sequence=6, annotated_frame=3, width=W, height=H,
)  # fmt: skip
ALWAYS = augment.AugmentConfig(colour_prob=1.0, flip_prob=1.0)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("world")
    write_kitti_raw(base / "kitti", base / "splits", RAW, SceneConfig(), seed=5, workers=0, progress=False)
    write_odometry(base / "odom", ODOM, SceneConfig(), seed=5, workers=0, progress=False)
    write_cityscapes(base / "cs", base / "cs_splits", CITY, SceneConfig(), seed=5, workers=0, progress=False)
    return base


@pytest.fixture
def test_lines(world):
    return splits.read_split(world / "splits" / "test_files.txt")


# ------------------------------------------------------------------ KITTI raw


def test_kitti_raw_item_keys_and_shapes(world, test_lines):
    ds = KittiRawDataset(
        world / "kitti", test_lines, 32, 64, frame_ids=(0, -1, 1, "s"), num_scales=4, depth_gt="velodyne"
    )
    item = ds[0]
    for f in (0, -1, 1, "s"):
        for s in range(4):
            assert (
                item[("color", f, s)].shape == (3, 32 // 2**s, 64 // 2**s)
                and item[("color", f, s)].dtype == torch.float32
            )
            assert item[("color_aug", f, s)].shape == item[("color", f, s)].shape
        assert bool(item[("valid", f)])
    for s in range(4):
        K = item[("K", s)]
        assert (
            K.shape == (4, 4)
            and K[0, 0] == pytest.approx(0.58 * 64 / 2**s)
            and K[1, 2] == pytest.approx(0.5 * 32 / 2**s)
        )
        torch.testing.assert_close(K @ item[("inv_K", s)], torch.eye(4), atol=1e-5, rtol=0)
    assert item["depth_gt"].shape == (1, H, W) and float(item["depth_gt"].max()) > 0
    assert item["truth_depth"].shape == (1, H, W) and item["truth_dynamic"].dtype == torch.bool
    assert item["name"] == splits.format_split_line(test_lines[0], 10)
    assert item["stereo_T"][0, 3] == pytest.approx(-0.1)  # left image: partner to the right
    c0 = item[("color", 0, 0)]
    assert 0.0 <= float(c0.min()) and float(c0.max()) <= 1.0
    raw = read_rgb(image_path(world / "kitti", test_lines[0].folder, test_lines[0].frame, "l"))
    np.testing.assert_allclose(c0.permute(1, 2, 0).numpy(), resize_image(raw, 32, 64) / 255.0, atol=1e-6)
    batch = next(iter(DataLoader(ds, batch_size=2)))
    assert batch[("color_aug", -1, 2)].shape == (2, 3, 8, 16) and batch["depth_gt"].shape == (2, 1, H, W)


def test_per_date_calib_k_matches_the_fixed_k_of_the_synthetic_rig(world, test_lines):
    fixed = KittiRawDataset(world / "kitti", test_lines, 32, 64, num_scales=1)[0]
    calib = KittiRawDataset(world / "kitti", test_lines, 32, 64, num_scales=1, intrinsics="calib")[0]
    torch.testing.assert_close(calib[("K", 0)], fixed[("K", 0)])


def test_gt_artifact_equals_on_the_fly_projection(world, test_lines, tmp_path):
    velodyne.export_kitti_gt(world / "kitti", test_lines, tmp_path / "gt.npz")
    from_artifact = KittiRawDataset(world / "kitti", test_lines, 32, 64, depth_gt=tmp_path / "gt.npz")
    on_the_fly = KittiRawDataset(world / "kitti", test_lines, 32, 64, depth_gt="velodyne")
    for i in range(len(test_lines)):
        torch.testing.assert_close(from_artifact[i]["depth_gt"], on_the_fly[i]["depth_gt"])
    assert len(load_depth_gt(tmp_path / "gt.npz")) == len(test_lines)


def test_augmentation_is_one_per_item_and_reproducible(world, test_lines):
    ds = KittiRawDataset(
        world / "kitti", test_lines, 32, 64, is_train=True, augment=ALWAYS, seed=11, depth_gt="velodyne"
    )
    plain = KittiRawDataset(world / "kitti", test_lines, 32, 64, depth_gt="velodyne")
    item, ref = ds[1], plain[1]
    aug = ds.augmentation(1)
    assert aug.flip and aug.colour is not None and bool(item["do_flip"])
    for f in (0, -1, 1):
        for s in (0, 2):
            torch.testing.assert_close(item[("color", f, s)], ref[("color", f, s)].flip(-1))  # flip hits "color" too
            torch.testing.assert_close(
                item[("color_aug", f, s)], augment.apply_colour_jitter(item[("color", f, s)][None], aug.colour)[0]
            )
    torch.testing.assert_close(item["depth_gt"], ref["depth_gt"].flip(-1))
    torch.testing.assert_close(item["truth_sky"], ref["truth_sky"].flip(-1))
    again = ds[1]
    torch.testing.assert_close(again[("color_aug", -1, 1)], item[("color_aug", -1, 1)])
    ds.set_epoch(1)
    assert ds.augmentation(1) != aug
    assert not bool(plain[1]["do_flip"]) and plain.augmentation(1) == augment.NO_AUGMENTATION


def test_missing_neighbour_policies(world):
    folder = splits.read_split(world / "splits" / "test_files.txt")[0].folder
    first = [splits.SplitLine(folder, 0, "l")]
    blank = KittiRawDataset(world / "kitti", first, 32, 64, missing_neighbour="blank")
    gone = re.escape(str(image_path(world / "kitti", folder, -1, "l")))
    with pytest.warns(
        UserWarning, match=rf"{gone}: image of frame -1 of item 0 \({folder} 0000000000 l\) not found; using a blank"
    ):
        item = blank[0]
    assert (
        not bool(item[("valid", -1)]) and float(item[("color", -1, 0)].abs().sum()) == 0.0 and bool(item[("valid", 1)])
    )
    current = KittiRawDataset(world / "kitti", first, 32, 64, missing_neighbour="current")
    with pytest.warns(UserWarning, match="using a copy of frame 0"):
        item = current[0]
    assert not bool(item[("valid", -1)])
    torch.testing.assert_close(item[("color", -1, 0)], item[("color", 0, 0)])
    with pytest.raises(FileNotFoundError, match=r"image of frame -1 of item 0 \(.* 0000000000 l\) not found"):
        KittiRawDataset(world / "kitti", first, 32, 64, missing_neighbour="error")[0]


def test_a_missing_neighbour_is_an_error_by_default_naming_path_item_and_the_opt_in(world):
    folder = splits.read_split(world / "splits" / "test_files.txt")[0].folder
    missing = image_path(world / "kitti", folder, -1, "l")
    with pytest.raises(FileNotFoundError) as info:
        KittiRawDataset(world / "kitti", [splits.SplitLine(folder, 0, "l")], 32, 64)[0]
    message = str(info.value)
    assert str(missing) in message and f"{folder} 0000000000 l" in message and "frame -1" in message
    assert "missing_neighbour='blank'" in message
    odom = kitti_odometry.KittiOdometryDataset(world / "odom", [9], 32, 64, num_scales=1, edge_frames="keep")
    with pytest.raises(FileNotFoundError, match=r"09 000000"):
        odom[0]
    # the pipeline's own lists (split files without drive edges, edge_frames="skip") never miss one
    train = splits.read_split(world / "splits" / "train_files.txt")
    assert all(
        bool(KittiRawDataset(world / "kitti", train, 32, 64, num_scales=1)[i][("valid", -1)]) for i in range(len(train))
    )
    assert bool(kitti_odometry.KittiOdometryDataset(world / "odom", [9], 32, 64, num_scales=1)[0][("valid", -1)])


def test_a_blank_neighbour_warns_once_per_missing_file(world, recwarn):
    folder = splits.read_split(world / "splits" / "train_files.txt")[
        0
    ].folder  # a drive no other test reads at its edges
    last = RAW.frames_per_drive - 1
    lines = [splits.SplitLine(folder, 0, "l"), splits.SplitLine(folder, last, "l")]
    for _ in range(2):  # a second copy of the dataset (e.g. one per evaluated model) does not repeat it
        ds = KittiRawDataset(world / "kitti", lines, 32, 64, num_scales=1, missing_neighbour="blank")
        for _ in range(3):
            for i in range(len(ds)):
                ds[i]
    messages = [str(w.message) for w in recwarn if "using a blank" in str(w.message)]
    assert len(messages) == 2  # frame -1 of the first item, frame +1 of the last: once each, not once per access
    assert f"{-1:010d}.png" in messages[0] and f"{last + 1:010d}.png" in messages[1]


def test_kitti_raw_bad_inputs_name_the_file(world, tmp_path, test_lines):
    with pytest.raises(FileNotFoundError, match="nowhere: KITTI raw root folder not found"):
        KittiRawDataset(tmp_path / "nowhere", test_lines, 32, 64)
    missing = [splits.SplitLine(test_lines[0].folder, 99, "l")]
    with pytest.raises(FileNotFoundError, match=r"image_02/data/0000000099\.png: image named by the split not found"):
        KittiRawDataset(world / "kitti", missing, 32, 64)
    bad_split = tmp_path / "bad_files.txt"
    bad_split.write_text(f"{test_lines[0].folder} 1\n")
    with pytest.raises(splits.SplitError, match=r"bad_files\.txt:1: "):
        KittiRawDataset(world / "kitti", bad_split, 32, 64)
    # corrupt copies of the world: a truncated PNG, a truncated scan, a malformed calib file
    root = tmp_path / "kitti"
    shutil.copytree(world / "kitti", root)
    ln = test_lines[0]
    png = image_path(root, ln.folder, ln.frame + 1, "l")
    png.write_bytes(png.read_bytes()[:100])
    with pytest.raises(ImageError, match=rf"{png.name}: cannot decode image"):
        KittiRawDataset(root, [ln], 32, 64)[0]
    scan = velodyne.velodyne_path(root, ln.folder, ln.frame)
    scan.write_bytes(scan.read_bytes()[:-3])
    with pytest.raises(velodyne.VelodyneError, match=rf"{scan.name}: \d+ bytes is not a multiple of 16"):
        KittiRawDataset(root, [ln], 32, 64, frame_ids=(0,), depth_gt="velodyne")[0]
    calib = root / "2011_09_26" / kitti_calib.CAM_TO_CAM
    calib.write_text(calib.read_text().replace("P_rect_02:", "P_rect_2:"))
    with pytest.raises(kitti_calib.CalibError, match=r"calib_cam_to_cam\.txt: missing key 'P_rect_02'"):
        KittiRawDataset(root, [ln], 32, 64, frame_ids=(0,), intrinsics="calib")[0]
    with pytest.raises(ValueError, match="divisible by 2\\*\\*\\(num_scales-1\\) = 8"):
        KittiRawDataset(world / "kitti", test_lines, 30, 64)


# ------------------------------------------------------------------ KITTI Odometry


def test_odometry_items_carry_gt_relative_poses(world):
    ds = kitti_odometry.KittiOdometryDataset(world / "odom", [0, 9], 32, 64, num_scales=2)
    assert len(ds) == (ODOM.train_frames - 2) + (ODOM.test_frames - 2)
    item = ds[len(ds) - 1]  # sequence 09, frame test_frames - 2
    assert item["name"] == f"09 {ODOM.test_frames - 2:06d}" and item[("color", 1, 1)].shape == (3, 16, 32)
    rig = synthetic.Rig.kitti_like(W, H)
    drive = synthetic.make_drive(SceneConfig(), rig, ODOM.test_frames, derive_seed(5, "odometry", 9), fps=ODOM.fps)
    i = ODOM.test_frames - 2
    expected = np.linalg.inv(drive.poses[i]) @ drive.poses[i - 1]  # T_0_from_-1
    np.testing.assert_allclose(item[("pose_gt", -1)].numpy(), expected, atol=1e-5)
    flipped = kitti_odometry.KittiOdometryDataset(
        world / "odom", [9], 32, 64, num_scales=1, is_train=True, augment=ALWAYS, seed=0
    )[0]
    plain = kitti_odometry.KittiOdometryDataset(world / "odom", [9], 32, 64, num_scales=1)[0]
    F = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
    torch.testing.assert_close(flipped[("pose_gt", 1)], F @ plain[("pose_gt", 1)] @ F)
    with pytest.raises(FileNotFoundError, match=r"sequences/11: odometry sequence folder not found"):
        kitti_odometry.KittiOdometryDataset(world / "odom", [11], 32, 64)
    assert kitti_odometry.KittiOdometryDataset(world / "odom", [9], 32, 64, intrinsics="calib")[0][("K", 0)][
        0, 0
    ] == pytest.approx(0.58 * 64)


# ------------------------------------------------------------------ Cityscapes


def test_cityscapes_items_crop_k_lookup_and_gt(world):
    test = splits.read_cityscapes_split(world / "cs_splits" / "test_files.txt")
    ds = cityscapes.CityscapesDataset(world / "cs", "test", 48, 128, frame_ids=(0, -1), num_scales=2, split_lines=test)
    item = ds[0]
    crop_h = int(H * 0.75)
    assert item[("color", 0, 0)].shape == (3, 48, 128) and item["depth_gt"].shape == (1, crop_h, W)
    cam = cityscapes.read_camera(cityscapes.camera_path(world / "cs", "test", test[0]))
    assert item[("K", 0)][0, 0] == pytest.approx(cam.fx / W * 128, rel=1e-5)
    assert item[("K", 0)][1, 1] == pytest.approx(cam.fy / crop_h * 48, rel=1e-5)  # normalised by the cropped height
    lookup = splits.CityscapesSplitLine("berlin", 0, CITY.annotated_frame - 2)  # ManyDepth: frame - 2
    raw = read_rgb(cityscapes.image_path(world / "cs", "test", lookup))[:crop_h]
    np.testing.assert_allclose(
        item[("color", -1, 0)].permute(1, 2, 0).numpy(), resize_image(raw, 48, 128) / 255.0, atol=1e-6
    )
    dense = item["truth_depth"][0].numpy()
    gt = item["depth_gt"][0].numpy()
    ok = (dense > 0) & (dense < 80)
    assert np.median(np.abs(gt[ok] - dense[ok]) / dense[ok]) < 0.01
    train = cityscapes.CityscapesDataset(world / "cs", "train", 48, 128, num_scales=1)
    assert len(train) == CITY.frames_per_sequence - 4  # frames with f - 2 and f + 2 in the snippet
    assert "depth_gt" not in train[1] and bool(train[0][("valid", 1)])  # enumerated frames: no GT by default
    with pytest.raises(cityscapes.CityscapesError, match=r"aachen_000000_000002_disparity\.png"):
        cityscapes.CityscapesDataset(world / "cs", "train", 48, 128, num_scales=1, load_gt=True)[
            0
        ]  # only annotated frames have one


def test_cityscapes_gt_export_and_errors(world, tmp_path):
    test = splits.read_cityscapes_split(world / "cs_splits" / "test_files.txt")
    cityscapes.export_cityscapes_gt(world / "cs", "test", test, tmp_path / "gt.npz")
    gt = load_depth_gt(tmp_path / "gt.npz")
    assert gt.names == ("berlin_000000_000003",) and gt[0].shape == (H, W)  # full size, as ManyDepth's files
    with pytest.raises(FileNotFoundError, match="Cityscapes root folder not found"):
        cityscapes.CityscapesDataset(tmp_path / "none", "test", 48, 128)
    with pytest.raises(
        FileNotFoundError,
        match=r"leftImg8bit_sequence/test/berlin/berlin_000007_000003_leftImg8bit\.png: image named by the split",
    ):
        cityscapes.CityscapesDataset(
            world / "cs", "test", 48, 128, split_lines=[splits.CityscapesSplitLine("berlin", 7, 3)]
        )
