"""File formats of the real datasets: KITTI calib, velodyne + GT export, OXTS, timestamps, splits,
images, Cityscapes camera/disparity, augmentation operators."""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np
import pytest
import torch

from umdepth.data import augment, cityscapes, images, kitti_calib, oxts, splits, velodyne

# A real calib_cam_to_cam.txt excerpt layout (2011_09_26, values as in the KITTI release, rounded as KITTI writes them).
REAL_CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
{cams}"""
REAL_P_RECT_02 = (
    "7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 "
    "0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03"
)
REAL_R_RECT_00 = (
    "9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 "
    "7.402527e-03 4.351614e-03 9.999631e-01"
)
REAL_VELO_TO_CAM = (
    "calib_time: 15-Mar-2012 11:37:16\n"
    "R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 "
    "9.998621e-01 7.523790e-03 1.480755e-02\n"
    "T: -4.069766e-03 -7.631618e-02 -2.717806e-01\n"
    "delta_f: 0.000000e+00 0.000000e+00\n"
    "delta_c: 0.000000e+00 0.000000e+00\n"
)


def _real_cam_to_cam_text() -> str:
    blocks = []
    for c in range(4):
        s = f"{c:02d}"
        p_rect = REAL_P_RECT_02 if c == 2 else "7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0"
        blocks.append(
            f"S_{s}: 1.392000e+03 5.120000e+02\nK_{s}: 9.842439e+02 0 6.9e+02 0 9.808141e+02 2.331966e+02 0 0 1\n"
            f"D_{s}: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02\n"
            f"R_{s}: 1 0 0 0 1 0 0 0 1\nT_{s}: 0 0 0\nS_rect_{s}: 1.242000e+03 3.750000e+02\n"
            f"R_rect_{s}: {REAL_R_RECT_00}\nP_rect_{s}: {p_rect}\n"
        )
    return REAL_CAM_TO_CAM.format(cams="".join(blocks))


@pytest.fixture
def real_date_dir(tmp_path):
    d = tmp_path / "2011_09_26"
    d.mkdir()
    (d / kitti_calib.CAM_TO_CAM).write_text(_real_cam_to_cam_text())
    (d / kitti_calib.VELO_TO_CAM).write_text(REAL_VELO_TO_CAM)
    (d / kitti_calib.IMU_TO_VELO).write_text(
        "calib_time: 25-May-2012 16:47:16\nR: 1 0 0 0 1 0 0 0 1\nT: -8.086759e-01 3.195559e-01 -7.997231e-01\n"
    )
    return d


# ------------------------------------------------------------------ KITTI calibration


def test_real_calib_files_parse_with_calib_time_text(real_date_dir):
    calib = kitti_calib.read_kitti_raw_calib(real_date_dir)
    assert calib.cam_to_cam.calib_time == "09-Jan-2012 13:57:47"
    assert calib.image_size(2) == (375, 1242)
    np.testing.assert_allclose(calib.K(2)[0, 0], 721.5377)
    # camera 2 sits ~6 cm left of camera 0: t = K^-1 P[:, 3]
    offset = calib.T_cam_velo(2) @ np.linalg.inv(calib.R_rect_00 @ calib.velo_to_cam.matrix)
    np.testing.assert_allclose(offset[:3, 3], [0.0599, -0.0004, 0.0027], atol=2e-4)
    np.testing.assert_allclose(calib.T_velo_imu()[:3, 3], [-0.8086759, 0.3195559, -0.7997231])


def _random_cam_to_cam(rng) -> kitti_calib.CamToCamCalib:
    cams = tuple(
        kitti_calib.CameraCalib(
            S=rng.uniform(100, 2000, 2),
            K=rng.normal(size=(3, 3)),
            D=rng.normal(size=5),
            R=rng.normal(size=(3, 3)),
            T=rng.normal(size=3),
            S_rect=np.array([416.0, 128.0]),
            R_rect=rng.normal(size=(3, 3)),
            P_rect=rng.normal(size=(3, 4)),
        )  # fmt: skip
        for _ in range(4)
    )
    return kitti_calib.CamToCamCalib(calib_time="01-Jan-2011 00:00:00", corner_dist=0.0995, cameras=cams)


def test_raw_calib_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    cam = _random_cam_to_cam(rng)
    velo = kitti_calib.RigidCalib("t", rng.normal(size=(3, 3)), rng.normal(size=3), np.zeros(2), np.zeros(2))
    imu = kitti_calib.RigidCalib("t", rng.normal(size=(3, 3)), rng.normal(size=3))
    kitti_calib.write_kitti_raw_calib(tmp_path, kitti_calib.KittiRawCalib(cam, velo, imu))
    back = kitti_calib.read_kitti_raw_calib(tmp_path)
    assert back.cam_to_cam.calib_time == cam.calib_time
    for a, b in zip(cam.cameras, back.cam_to_cam.cameras):
        for name in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-11, err_msg=name)
    np.testing.assert_allclose(back.velo_to_cam.matrix, velo.matrix, rtol=1e-11)
    np.testing.assert_allclose(back.imu_to_velo.matrix, imu.matrix, rtol=1e-11)
    text = (tmp_path / kitti_calib.CAM_TO_CAM).read_text().splitlines()
    assert text[0] == "calib_time: 01-Jan-2011 00:00:00" and text[2].startswith("S_00: ")
    assert len(text[9].split(":")[1].split()) == 12 and text[9].startswith("P_rect_00:")


def test_odometry_calib_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    Tr = np.eye(4)
    Tr[:3] = rng.normal(size=(3, 4))
    calib = kitti_calib.OdometryCalib(P=tuple(rng.normal(size=(3, 4)) for _ in range(4)), Tr=Tr)
    kitti_calib.write_odometry_calib(tmp_path / "calib.txt", calib)
    lines = (tmp_path / "calib.txt").read_text().splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["P0", "P1", "P2", "P3", "Tr"]
    back = kitti_calib.read_odometry_calib(tmp_path / "calib.txt")
    for a, b in zip(calib.P, back.P):
        np.testing.assert_allclose(b, a, rtol=1e-11)
    np.testing.assert_allclose(back.Tr, Tr, rtol=1e-11)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("P_rect_02:", "P_rect_2:"), "missing key 'P_rect_02'"),
        (
            lambda t: t.replace("S_rect_02: 1.242000e+03 3.750000e+02", "S_rect_02: 1.242000e+03"),
            "'S_rect_02' must hold 2 numbers, got 1",
        ),
        (lambda t: t.replace("D_01: -3.728755e-01", "D_01: abc"), "'D_01' (line"),
        (lambda t: t + "no colon here\n", "expected 'key: values'"),
    ],
)
def test_malformed_cam_to_cam_names_file_and_key(real_date_dir, edit, message):
    path = real_date_dir / kitti_calib.CAM_TO_CAM
    path.write_text(edit(path.read_text()))
    with pytest.raises(kitti_calib.CalibError) as exc:
        kitti_calib.read_kitti_raw_calib(real_date_dir)
    assert str(path) in str(exc.value) and message in str(exc.value)


def test_missing_calib_file_is_named(tmp_path):
    with pytest.raises(kitti_calib.CalibError, match="calib_cam_to_cam.txt: calibration file not found"):
        kitti_calib.read_kitti_raw_calib(tmp_path)


def test_intrinsics_pyramid_scales_the_normalised_k():
    pyr = kitti_calib.intrinsics_pyramid(kitti_calib.KITTI_NORMALISED_K, 192, 640, 4)
    np.testing.assert_allclose(pyr[0][0][:3, :3], [[0.58 * 640, 0, 320], [0, 1.92 * 192, 96], [0, 0, 1]], rtol=1e-6)
    np.testing.assert_allclose(pyr[3][0][0, 0], 0.58 * 80, rtol=1e-6)
    np.testing.assert_allclose(pyr[2][0] @ pyr[2][1], np.eye(4), atol=1e-5)


# ------------------------------------------------------------------ velodyne + GT export


def test_velodyne_bin_round_trip_and_truncation(tmp_path):
    pts = np.random.default_rng(2).normal(size=(100, 4)).astype(np.float32)
    path = tmp_path / "0000000000.bin"
    velodyne.write_velodyne_bin(path, pts)
    assert path.stat().st_size == 1600
    np.testing.assert_array_equal(velodyne.read_velodyne_bin(path), pts)
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(velodyne.VelodyneError, match=r"0000000000\.bin: 1595 bytes is not a multiple of 16"):
        velodyne.read_velodyne_bin(path)
    with pytest.raises(velodyne.VelodyneError, match="velodyne scan not found"):
        velodyne.read_velodyne_bin(tmp_path / "missing.bin")


def _simple_projection(f=100.0, cx=50.0, cy=20.0) -> np.ndarray:
    """P · R_rect · velo2cam for an ideal rig: camera x = -velo y, camera y = -velo z, camera z = velo x."""
    P = np.array([[f, 0, cx, 0], [0, f, cy, 0], [0, 0, 1, 0.0]])
    velo2cam = np.array(
        [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0.3], [0, 0, 0, 1.0]]
    )  # camera 0.3 m behind the velodyne
    return P @ velo2cam


def test_projection_closed_form_index_offset_and_depth_kind():
    P = _simple_projection()
    pts = np.array([[10.0, 0.0, 0.0, 1.0], [-5.0, 0.0, 0.0, 1.0]])  # ahead on the axis; behind (dropped)
    vel = velodyne.project_velodyne(pts, P, (40, 100))
    assert np.count_nonzero(vel) == 1 and vel[19, 49] == pytest.approx(10.0)  # round(50) - 1, round(20) - 1
    cam = velodyne.project_velodyne(pts, P, (40, 100), depth="camera_z")
    assert cam[19, 49] == pytest.approx(10.3)  # camera z includes the 0.3 m offset
    exact = velodyne.project_velodyne(pts, P, (40, 100), pixel_offset=0)
    assert exact[20, 50] == pytest.approx(10.0)


def _point_at(col: float, row: float, depth: float, f=100.0, cx=50.0, cy=20.0) -> list[float]:
    # invert _simple_projection for a camera depth z = depth + 0.3
    z = depth + 0.3
    return [depth, -(col - cx) * z / f, -(row - cy) * z / f, 1.0]


def test_duplicates_keep_minimum_and_monodepth2_sub2ind_quirk():
    P, w = _simple_projection(), 100
    pts = np.array(
        [
            _point_at(11, 6, 7.0),
            _point_at(11, 6, 5.0),
            _point_at(11, 6, 9.0),  # same pixel (5, 10)
            _point_at(w, 4, 20.0),
            _point_at(1, 5, 30.0),  # pixels (3, 99) and (4, 0): one sub2ind key
        ]  # fmt: skip
    )
    for rule in ("monodepth2", "min"):
        m = velodyne.project_velodyne(pts, P, (40, w), duplicates=rule)
        assert m[5, 10] == pytest.approx(5.0)
    md2 = velodyne.project_velodyne(pts, P, (40, w), duplicates="monodepth2")
    true = velodyne.project_velodyne(pts, P, (40, w), duplicates="min")
    assert (true[3, 99], true[4, 0]) == (pytest.approx(20.0), pytest.approx(30.0))
    # monodepth2: r * (W - 1) + c - 1 merges (3, 99) and (4, 0); the first point's pixel gets the minimum
    assert (md2[3, 99], md2[4, 0]) == (pytest.approx(20.0), pytest.approx(30.0))
    md2_swapped = velodyne.project_velodyne(pts[[0, 1, 2, 4, 3]], P, (40, w), duplicates="monodepth2")
    assert (md2_swapped[3, 99], md2_swapped[4, 0]) == (pytest.approx(20.0), pytest.approx(20.0))


def _monodepth2_reference(points, P, shape):
    """The published export's algorithm, written out loop by loop (for the vectorised version to match)."""
    velo = points[points[:, 0] >= 0].astype(np.float64)
    velo[:, 3] = 1.0
    im = (P @ velo.T).T
    im[:, :2] = im[:, :2] / im[:, 2][..., None]
    im[:, 2] = velo[:, 0]
    im[:, 0] = np.round(im[:, 0]) - 1
    im[:, 1] = np.round(im[:, 1]) - 1
    ok = (im[:, 0] >= 0) & (im[:, 1] >= 0) & (im[:, 0] < shape[1]) & (im[:, 1] < shape[0])
    im = im[ok]
    depth = np.zeros(shape)
    for x, y, d in im:  # sequential assignment: the last point of a pixel wins
        depth[int(y), int(x)] = d
    inds = im[:, 1] * (shape[1] - 1) + im[:, 0] - 1
    for key, count in Counter(inds).items():
        if count > 1:
            pts = np.where(inds == key)[0]
            depth[int(im[pts[0], 1]), int(im[pts[0], 0])] = im[pts, 2].min()
    depth[depth < 0] = 0
    return depth


def test_vectorised_export_matches_the_reference_algorithm_on_dense_random_scans():
    rng = np.random.default_rng(3)
    P = _simple_projection(f=30.0, cx=12.0, cy=6.0)
    # a dense cloud on a 24x12 image forces many duplicates and edge-column collisions
    pts = np.c_[
        rng.uniform(-2, 30, 4000), rng.uniform(-15, 15, 4000), rng.uniform(-6, 6, 4000), rng.uniform(0, 1, 4000)
    ]
    got = velodyne.project_velodyne(pts.astype(np.float32), P, (12, 24))
    ref = _monodepth2_reference(pts.astype(np.float32), P, (12, 24))
    np.testing.assert_array_equal(got, ref.astype(np.float32))


def test_generate_depth_map_reads_calib_and_scan(real_date_dir, tmp_path):
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(2, 60, 3000), rng.uniform(-20, 20, 3000), rng.uniform(-2, 1, 3000), np.ones(3000)].astype(
        np.float32
    )
    velodyne.write_velodyne_bin(tmp_path / "scan.bin", pts)
    m = velodyne.generate_depth_map(real_date_dir, tmp_path / "scan.bin", cam=2)
    assert m.shape == (375, 1242) and m.dtype == np.float32
    calib = kitti_calib.read_kitti_raw_calib(real_date_dir)
    ref = _monodepth2_reference(pts, calib.velo_to_image(2), (375, 1242))
    np.testing.assert_array_equal(m, ref.astype(np.float32))


# ------------------------------------------------------------------ OXTS and timestamps


def test_oxts_packet_round_trip_and_errors(tmp_path):
    packet = np.arange(30, dtype=np.float64) * 1.123456789 + 49.0
    packet[25:] = [4, 10, 4, 4, 4]
    oxts.write_oxts_packet(tmp_path / "p.txt", packet)
    np.testing.assert_allclose(oxts.read_oxts_packet(tmp_path / "p.txt"), packet, rtol=1e-14)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(oxts.OxtsError, match=r"bad\.txt: expected 30 numbers"):
        oxts.read_oxts_packet(tmp_path / "bad.txt")
    oxts.write_oxts_dataformat(tmp_path / "dataformat.txt")
    assert [ln.split(":")[0] for ln in (tmp_path / "dataformat.txt").read_text().splitlines()] == list(oxts.OXTS_FIELDS)


def test_devkit_mercator_metric_near_origin():
    # 0.001 deg of latitude north of Karlsruhe is ~111.2 m north in the devkit's scaled Mercator
    pk = np.zeros((2, 30))
    pk[:, 0] = [49.0, 49.001]
    pk[:, 1] = 8.4
    T = oxts.oxts_to_poses(pk)
    np.testing.assert_allclose(T[1, :3, 3], [0.0, 111.32, 0.0], atol=0.1)


def test_poses_to_oxts_inverts_the_devkit():
    rng = np.random.default_rng(5)
    n = 20
    t = np.arange(n) / 10.0
    yaw = np.cumsum(rng.normal(0, 0.02, n))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = oxts.rotation_rpy(rng.normal(0, 0.01, n), rng.normal(0, 0.01, n), yaw + 1.0)
    T[:, :3, 3] = (
        np.c_[np.cumsum(10 * np.cos(yaw + 1.0)), np.cumsum(10 * np.sin(yaw + 1.0)), rng.normal(0, 0.05, n)] / 10
    )
    packets = oxts.poses_to_oxts(T, t, lat0=49.011, lon0=8.4237, alt0=115.0)
    back = oxts.oxts_to_poses(packets, origin="first_pose")
    np.testing.assert_allclose(back, np.linalg.inv(T[0]) @ T, atol=1e-6)
    speed = np.hypot(packets[:, 6], packets[:, 7])
    np.testing.assert_allclose(np.median(speed), 10.0, rtol=0.05)  # about 1 m per 0.1 s
    np.testing.assert_allclose(np.median(packets[:, 13]), 9.81, atol=0.2)  # az: gravity seen by a near-level IMU


def test_timestamps_round_trip_and_errors(tmp_path):
    ns = [1317042145964389445, 1317042146068419000]
    oxts.write_timestamps(tmp_path / "timestamps.txt", ns)
    assert (tmp_path / "timestamps.txt").read_text().splitlines()[0] == "2011-09-26 13:02:25.964389445"
    np.testing.assert_array_equal(oxts.read_timestamps(tmp_path / "timestamps.txt"), ns)
    (tmp_path / "bad.txt").write_text("2011-09-26 13:02:25.964389445\n2011/09/26 13:02\n")
    with pytest.raises(oxts.OxtsError, match=r"bad\.txt:2: expected 'YYYY-MM-DD HH:MM:SS.fffffffff'"):
        oxts.read_timestamps(tmp_path / "bad.txt")


# ------------------------------------------------------------------ splits


def test_split_round_trip_in_both_frame_formats(tmp_path):
    lines = [
        splits.SplitLine("2011_09_26/2011_09_26_drive_0002_sync", 69, "l"),
        splits.SplitLine("2011_09_26/2011_09_26_drive_0002_sync", 70, "r"),
    ]
    splits.write_split(tmp_path / "test_files.txt", lines, frame_digits=10)
    assert (tmp_path / "test_files.txt").read_text().splitlines()[
        0
    ] == "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l"
    assert splits.read_split(tmp_path / "test_files.txt") == lines
    splits.write_split(tmp_path / "train_files.txt", lines)
    assert (tmp_path / "train_files.txt").read_text().splitlines()[1] == "2011_09_26/2011_09_26_drive_0002_sync 70 r"
    assert splits.read_split(tmp_path / "train_files.txt") == lines


@pytest.mark.parametrize(
    "bad, message",
    [
        ("2011_09_26/x 12", "expected '<folder> <frame> <l|r>', got 2 fields"),
        ("2011_09_26/x 12 c", "side must be 'l' or 'r'"),
        ("2011_09_26/x -3 l", "frame must be a non-negative integer"),
    ],
)
def test_malformed_split_line_names_file_and_line(tmp_path, bad, message):
    path = tmp_path / "train_files.txt"
    path.write_text(f"2011_09_26/x 1 l\n\n{bad}\n")
    with pytest.raises(splits.SplitError) as exc:
        splits.read_split(path)
    assert f"{path}:3: " in str(exc.value) and message in str(exc.value)


def test_cityscapes_split_lines(tmp_path):
    path = tmp_path / "test_files.txt"
    lines = [splits.CityscapesSplitLine("leverkusen", 39, 19), splits.CityscapesSplitLine("bad-honnef", 1, 312)]
    splits.write_cityscapes_split(path, lines)
    assert path.read_text().splitlines()[0] == "leverkusen leverkusen_000039_000019"
    assert splits.read_cityscapes_split(path) == lines
    path.write_text("leverkusen mainz_000039_000019\n")
    with pytest.raises(splits.SplitError, match=r"test_files\.txt:1: expected 'leverkusen_<6 digits>_<6 digits>'"):
        splits.read_cityscapes_split(path)


# ------------------------------------------------------------------ images


def test_png_round_trip_is_rgb_and_atomic(tmp_path):
    img = np.zeros((4, 6, 3), np.uint8)
    img[..., 0] = 255  # pure red
    images.write_image(tmp_path / "a.png", img)
    np.testing.assert_array_equal(images.read_rgb(tmp_path / "a.png"), img)
    assert tuple(cv2.imread(str(tmp_path / "a.png"))[0, 0]) == (
        0,
        0,
        255,
    )  # stored as a real red PNG (BGR on disk for cv2)
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]  # no temporary left behind
    disp = np.arange(24, dtype=np.uint16).reshape(4, 6) * 2000
    images.write_image(tmp_path / "d.png", disp)
    np.testing.assert_array_equal(images.read_png_uint16(tmp_path / "d.png"), disp)


def test_corrupt_and_missing_images_are_named(tmp_path):
    images.write_image(tmp_path / "a.png", np.zeros((4, 6, 3), np.uint8))
    (tmp_path / "bad.png").write_bytes((tmp_path / "a.png").read_bytes()[:20])
    with pytest.raises(images.ImageError, match=r"bad\.png: cannot decode image"):
        images.read_rgb(tmp_path / "bad.png")
    with pytest.raises(FileNotFoundError, match=r"nope\.png: image not found"):
        images.read_rgb(tmp_path / "nope.png")
    with pytest.raises(images.ImageError, match="expected a single-channel 16-bit PNG"):
        images.read_png_uint16(tmp_path / "a.png")


def test_resize_is_area_when_shrinking():
    img = np.zeros((4, 4, 3), np.uint8)
    img[::2, ::2] = 255  # one bright pixel per 2x2 block
    np.testing.assert_array_equal(images.resize_image(img, 2, 2), np.full((2, 2, 3), 64, np.uint8))


# ------------------------------------------------------------------ Cityscapes files


def test_cityscapes_disparity_encoding_and_depth():
    d = np.array([[0.0, 1.0, 37.25], [np.inf, 300.0, 0.00390625]])
    p = cityscapes.encode_disparity(d)
    np.testing.assert_array_equal(p, [[0, 257, 9537], [0, 65535, 2]])
    np.testing.assert_allclose(cityscapes.decode_disparity(p), [[0, 1.0, 37.25], [0, 255.9921875, 0.00390625]])
    depth = cityscapes.disparity_to_depth(cityscapes.decode_disparity(p), fx=2262.52, baseline=0.209313)
    np.testing.assert_allclose(depth[0], [0.0, 2262.52 * 0.209313, 2262.52 * 0.209313 / 37.25], rtol=1e-6)


def test_cityscapes_camera_json_round_trip_and_errors(tmp_path):
    cam = cityscapes.CityscapesCamera(
        fx=2262.52, fy=2265.30, u0=1096.98, v0=513.137, baseline=0.209313, extrinsic={"pitch": 0.038, "x": 1.7}
    )
    cityscapes.write_camera(tmp_path / "c.json", cam)
    import json

    data = json.loads((tmp_path / "c.json").read_text())
    assert set(data) == {"extrinsic", "intrinsic"} and data["extrinsic"]["baseline"] == 0.209313
    back = cityscapes.read_camera(tmp_path / "c.json")
    assert (back.fx, back.u0, back.baseline) == (cam.fx, cam.u0, cam.baseline)
    (tmp_path / "bad.json").write_text('{"extrinsic": {}, "intrinsic": {"fx": 1, "fy": 1, "u0": 1, "v0": 1}}')
    with pytest.raises(cityscapes.CityscapesError, match=r"bad\.json: camera file lacks key 'baseline'"):
        cityscapes.read_camera(tmp_path / "bad.json")


# ------------------------------------------------------------------ augmentation operators


def test_colour_operators_closed_form():
    img = torch.rand(2, 3, 5, 7)
    np.testing.assert_allclose(augment.adjust_brightness(img, 0.5), img * 0.5, atol=1e-7)
    flat = torch.full((1, 3, 4, 4), 0.4)
    np.testing.assert_allclose(augment.adjust_contrast(flat, 1.2), flat, atol=1e-4)  # luma weights sum to 0.9999
    grey = torch.full((1, 3, 4, 4), 0.3)
    np.testing.assert_allclose(augment.adjust_saturation(grey, 0.8), grey, atol=1e-4)
    red = torch.zeros(1, 3, 2, 2)
    red[:, 0] = 1.0
    green = augment.adjust_hue(red, 1.0 / 3.0)  # 120 degrees: red -> green
    np.testing.assert_allclose(green[0, :, 0, 0], [0.0, 1.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(augment.adjust_hue(img, 0.0), img)


def test_sampled_augmentation_is_deterministic_and_in_range():
    cfg = augment.AugmentConfig(colour_prob=1.0, flip_prob=0.5)
    a = augment.sample_augmentation(cfg, torch.Generator().manual_seed(7))
    b = augment.sample_augmentation(cfg, torch.Generator().manual_seed(7))
    assert a == b and a.colour is not None
    assert sorted(a.colour.order) == [0, 1, 2, 3]
    assert 0.8 <= a.colour.brightness <= 1.2 and -0.1 <= a.colour.hue <= 0.1
    flips = [augment.sample_augmentation(cfg, torch.Generator().manual_seed(s)).flip for s in range(200)]
    assert 70 < sum(flips) < 130
    none = augment.sample_augmentation(
        augment.AugmentConfig(colour_prob=0.0, flip_prob=0.0), torch.Generator().manual_seed(1)
    )
    assert none == augment.NO_AUGMENTATION


def test_build_item_applies_one_jitter_and_one_flip_to_every_frame():
    rng = np.random.default_rng(6)
    frames = {f: rng.integers(0, 256, (16, 32, 3), dtype=np.uint8) for f in (0, -1, 1)}
    jitter = augment.ColourJitter(order=(3, 0, 2, 1), brightness=1.15, contrast=0.85, saturation=1.1, hue=0.05)
    item = augment.build_item(
        frames, kitti_calib.KITTI_NORMALISED_K, 16, 32, 2, augment.ItemAugmentation(flip=True, colour=jitter)
    )
    for f, raw in frames.items():
        expected = torch.from_numpy(raw[:, ::-1].copy()).permute(2, 0, 1).float() / 255
        torch.testing.assert_close(item[("color", f, 0)], expected)
        torch.testing.assert_close(item[("color_aug", f, 0)], augment.apply_colour_jitter(expected[None], jitter)[0])
        assert item[("color", f, 1)].shape == (3, 8, 16)
    assert bool(item["do_flip"])
    blank = augment.build_item({0: frames[0], -1: None}, kitti_calib.KITTI_NORMALISED_K, 16, 32, 1)
    assert not bool(blank[("valid", -1)]) and float(blank[("color_aug", -1, 0)].abs().sum()) == 0.0
