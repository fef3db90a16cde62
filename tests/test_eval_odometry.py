"""KITTI odometry evaluation and pose files (umdepth.evaluation.odometry, umdepth.data.kitti_poses)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from umdepth.data.kitti_poses import PoseFileError, read_kitti_poses, read_pose_file, write_kitti_poses
from umdepth.evaluation.cli import register
from umdepth.evaluation.depth_protocol import EvaluationInputError
from umdepth.evaluation.odometry import (
    OdometryEvalConfig,
    absolute_trajectory_error,
    align_trajectory,
    chain_relative_poses,
    evaluate_odometry,
    relative_from_absolute,
    relative_pose_error,
    segment_errors,
    snippet_ate,
    umeyama_alignment,
)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _motion(yaw: float, forward: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _rot_y(yaw)
    m[2, 3] = forward
    return m


def _drive(n: int, seed: int = 0) -> np.ndarray:
    """A car-like trajectory: ~1 m/frame forward with slowly varying yaw, small pitch and height noise."""
    rng = np.random.default_rng(seed)
    rel = []
    for i in range(n - 1):
        m = _motion(0.02 * math.sin(i / 40.0) + 0.002 * rng.standard_normal(), 1.0 + 0.1 * math.sin(i / 25.0))
        m[:3, :3] = m[:3, :3] @ _rot([1, 0, 0], 0.001 * rng.standard_normal())
        m[1, 3] = 0.01 * rng.standard_normal()
        rel.append(m)
    return chain_relative_poses(np.array(rel))


def _straight(n: int, step: float = 1.0) -> np.ndarray:
    return chain_relative_poses(np.array([_motion(0.0, step)] * (n - 1)))


# --- pose files ---
def test_pose_file_round_trip_is_bit_exact(tmp_path):
    poses = _drive(50)
    write_kitti_poses(tmp_path / "p.txt", poses)
    lines = (tmp_path / "p.txt").read_text().splitlines()
    assert len(lines) == 50 and all(len(line.split()) == 12 for line in lines)
    back = read_kitti_poses(tmp_path / "p.txt")
    assert back.dtype == np.float64 and back.shape == (50, 4, 4)
    np.testing.assert_array_equal(back, poses)


def test_pose_file_accepts_any_whitespace(tmp_path):
    (tmp_path / "w.txt").write_text("1 0 0 1.5\t0 1 0 0   0 0 1 2\n\n  1e0 0 0 2 0 1 0 0 0 0 1 3  \r\n")
    p = read_kitti_poses(tmp_path / "w.txt")
    assert p.shape == (2, 4, 4) and p[0, 0, 3] == 1.5 and p[1, 2, 3] == 3.0 and p[1, 3, 3] == 1.0


@pytest.mark.parametrize(
    "content, match",
    [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", r"bad\.txt:2: expected 12 numbers .* got 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 x 0 1 0 0 0 0 1 0\n", r"bad\.txt:2: .*non-numeric"),
        ("1 0 0 nan 0 1 0 0 0 0 1 0\n", r"bad\.txt:1: .*non-finite"),
        ("\n\n", r"bad\.txt: pose file holds no poses"),
        (
            "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n",
            r"bad\.txt:3: .*rotation block is not orthonormal \(max \|R\^T R - I\| = 3 > 0\.001\)",
        ),
        ("0 1 0 0 1 0 0 0 0 0 1 0\n", r"bad\.txt:1: .*rotation block is a reflection \(det -1\.0+\)"),
    ],
)
def test_bad_pose_lines_name_file_and_line(tmp_path, content, match):
    (tmp_path / "bad.txt").write_text(content)
    with pytest.raises(PoseFileError, match=match):
        read_kitti_poses(tmp_path / "bad.txt")


def test_pose_rotation_rounded_as_the_devkit_prints_is_accepted(tmp_path):
    poses = _drive(20)
    (tmp_path / "rounded.txt").write_text(
        "".join(" ".join(f"{v:e}" for v in p[:3].reshape(-1)) + "\n" for p in poses)
    )  # 7 digits, as poses/XX.txt
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "rounded.txt"), poses, atol=1e-5)


def test_missing_pose_file_and_bad_write_shape(tmp_path):
    with pytest.raises(PoseFileError, match="not found"):
        read_kitti_poses(tmp_path / "none.txt")
    with pytest.raises(PoseFileError, match=r"\(N, 4, 4\)"):
        write_kitti_poses(tmp_path / "x.txt", np.eye(4))
    assert not (tmp_path / "x.txt").exists()


# --- alignment ---
def test_umeyama_recovers_known_sim3_and_is_a_rotation():
    rng = np.random.default_rng(1)
    src = rng.standard_normal((200, 3)) * [20, 2, 50]
    rot, t, s = _rot([0.3, 1.0, -0.2], 0.7), np.array([3.0, -1.0, 10.0]), 2.5
    dst = s * src @ rot.T + t
    r_hat, t_hat, s_hat = umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(r_hat, rot, atol=1e-12)
    np.testing.assert_allclose(t_hat, t, atol=1e-10)
    assert s_hat == pytest.approx(s, rel=1e-12)
    r6, t6, s6 = umeyama_alignment(src, src @ rot.T + t, with_scale=False)
    np.testing.assert_allclose(r6, rot, atol=1e-12)
    np.testing.assert_allclose(t6, t, atol=1e-10)
    assert s6 == 1.0


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    src = rng.standard_normal((100, 3)) * [10, 3, 1]
    dst = src * [-1.0, 1.0, 1.0]  # a mirror image: the best orthogonal fit is a reflection
    cov = (dst - dst.mean(0)).T @ (src - src.mean(0))
    u, _, vt = np.linalg.svd(cov)
    assert np.linalg.det(u @ vt) < 0  # the naive SVD answer would be a reflection
    rot, _, s = umeyama_alignment(src, dst)
    assert np.linalg.det(rot) == pytest.approx(1.0) and s > 0
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_alignment_keeps_rotations_rigid():
    gt = _drive(120)
    pred = gt.copy()
    pred[:, :3, 3] *= 0.3
    out, info = align_trajectory(gt, pred, "7dof")
    np.testing.assert_allclose(
        out[:, :3, :3] @ np.transpose(out[:, :3, :3], (0, 2, 1)), np.broadcast_to(np.eye(3), (120, 3, 3)), atol=1e-12
    )
    assert info["scale"] == pytest.approx(1 / 0.3)
    with pytest.raises(EvaluationInputError, match="align"):
        align_trajectory(gt, pred, "sim3")


# --- evaluation ---
def test_identical_trajectory_has_zero_errors():
    gt = _drive(900)  # ~900 m: every devkit length 100..800 fits
    m = evaluate_odometry(gt, gt.copy())
    assert m["n_segments"] > 0 and all(m["per_length"][k]["n_segments"] > 0 for k in m["per_length"])
    for k in ("t_err", "r_err", "ate", "rpe_trans", "rpe_rot", "ate_5frame"):
        assert abs(m[k]) < 1e-6, k
    assert m["warnings"] == []


@pytest.mark.parametrize("factor", [0.013, 0.5, 3.7, 41.0])
@pytest.mark.parametrize("align", ["7dof", "scale"])
def test_scaled_trajectory_has_zero_error_after_scale_alignment(factor, align):
    gt = _drive(300)
    pred = gt.copy()
    pred[:, :3, 3] *= factor
    m = evaluate_odometry(gt, pred, OdometryEvalConfig(align=align, segment_lengths=(50.0, 100.0)))
    assert m["scale"] == pytest.approx(1.0 / factor, rel=1e-9)
    for k in ("t_err", "r_err", "ate", "rpe_trans", "ate_5frame"):
        assert abs(m[k]) < 1e-6, (k, m[k])


def test_sim3_transformed_trajectory_in_another_world_frame_is_recovered():
    gt = _drive(300, seed=3)
    world = np.eye(4)
    world[:3, :3] = _rot([1.0, 2.0, 0.5], 1.1)
    world[:3, 3] = [100.0, -5.0, 7.0]
    pred = world[None] @ gt
    pred[:, :3, 3] *= 0.25  # scale of a monocular estimate
    m = evaluate_odometry(gt, pred, OdometryEvalConfig(align="7dof", segment_lengths=(50.0, 100.0)))
    assert m["ate"] < 1e-8 and m["t_err"] < 1e-8
    assert m["r_err"] < 1e-5  # acos near 1 turns 1e-16 trace round-off into ~1e-8 rad: the devkit formula's floor


def test_constant_yaw_drift_gives_hand_computed_r_err():
    n, delta = 300, 0.001  # GT: straight at 1 m/frame; estimate: the same steps turning delta rad/frame
    gt = _straight(n)
    pred = chain_relative_poses(np.array([_motion(delta, 1.0)] * (n - 1)))
    lengths = (20.0, 50.0, 100.0)
    expected_r = []
    for first in range(0, n, 10):
        for length in lengths:
            last = first + int(length) + 1  # first frame with dist > dist[first] + L (strictly)
            if last < n:
                expected_r.append((last - first) * delta / length)
    for align in ("none", "7dof", "scale", "6dof"):  # rotation errors do not depend on the alignment
        m = evaluate_odometry(gt, pred, OdometryEvalConfig(align=align, segment_lengths=lengths))
        assert m["n_segments"] == len(expected_r)
        assert m["r_err"] == pytest.approx(np.degrees(np.mean(expected_r)) * 100.0, rel=1e-9)
    assert m["rpe_rot"] == pytest.approx(np.degrees(delta), rel=1e-6)


def test_constant_step_scale_drift_gives_hand_computed_t_err():
    n = 250
    gt, pred = _straight(n, 1.0), _straight(n, 1.1)
    lengths = (10.0, 30.0)
    expected = [
        0.1 * (int(length) + 1) / length
        for first in range(0, n, 10)
        for length in lengths
        if first + int(length) + 1 < n
    ]
    m = evaluate_odometry(gt, pred, OdometryEvalConfig(align="none", segment_lengths=lengths))
    assert m["t_err"] == pytest.approx(100.0 * np.mean(expected), rel=1e-9)
    assert m["r_err"] == pytest.approx(0.0, abs=1e-9)
    assert m["ate"] == pytest.approx(math.sqrt(np.mean((0.1 * np.arange(n)) ** 2)), rel=1e-9)


def test_segment_end_and_start_rule_matches_devkit_loop():
    gt = _drive(260, seed=5)
    seg = segment_errors(gt, gt, (30.0, 75.0), 7)
    dist = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))])
    expected = []
    for first in range(0, len(gt), 7):  # the devkit's loops, literally
        for length in (30.0, 75.0):
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + length), -1)
            if last != -1:
                expected.append((first, last, length))
    assert list(zip(seg["first"], seg["last"], seg["length"])) == expected


def test_short_sequence_gives_nan_and_warning_not_a_crash():
    gt = _straight(40)
    m = evaluate_odometry(gt, gt.copy())  # devkit lengths: nothing fits in 39 m
    assert math.isnan(m["t_err"]) and math.isnan(m["r_err"]) and m["n_segments"] == 0
    assert any("no segment fits" in w for w in m["warnings"])
    assert m["ate"] == pytest.approx(0.0, abs=1e-12)
    static = np.broadcast_to(np.eye(4), (10, 4, 4)).copy()  # a motionless estimate: no division by zero
    m2 = evaluate_odometry(gt[:10], static)
    assert math.isfinite(m2["ate"]) and any("no translation" in w for w in m2["warnings"])


def test_unequal_lengths_and_bad_shapes_fail_clearly():
    gt = _straight(20)
    scaled = gt.copy()
    scaled[4, :3, :3] *= 1.01
    with pytest.raises(
        EvaluationInputError, match=r"pred\[4\]: rotation block is not a rotation \(max \|R\^T R - I\| = 0\.0201"
    ):
        evaluate_odometry(gt, scaled)
    with pytest.raises(EvaluationInputError, match="gt has 20 poses but pred has 19"):
        evaluate_odometry(gt, gt[:19])
    with pytest.raises(EvaluationInputError, match=r"pred: expected poses of shape"):
        evaluate_odometry(gt, np.zeros((20, 4)))
    with pytest.raises(EvaluationInputError, match="at least 2"):
        evaluate_odometry(gt[:1], gt[:1])


# --- chaining and snippets ---
def test_chain_relative_poses_with_known_motion():
    delta = 0.1
    m = _motion(delta, 1.0)  # camera i+1 = camera i moved 1 m along its z, then turned by delta about y
    poses = chain_relative_poses(np.array([m, m]), "prev_from_next")
    np.testing.assert_allclose(poses[0], np.eye(4))
    np.testing.assert_allclose(poses[1][:3, 3], [0, 0, 1])
    np.testing.assert_allclose(poses[2][:3, 3], [math.sin(delta), 0, 1 + math.cos(delta)], atol=1e-15)
    np.testing.assert_allclose(poses[2][:3, :3], _rot_y(2 * delta), atol=1e-15)
    # a point fixed in camera 2 expressed in camera 1 is rel[1] applied to it (T_{1 from 2})
    x2 = np.array([0.3, -0.2, 5.0, 1.0])
    np.testing.assert_allclose(np.linalg.inv(poses[1]) @ poses[2] @ x2, m @ x2)
    same = chain_relative_poses(np.linalg.inv(np.array([m, m])), "next_from_prev")
    np.testing.assert_allclose(same, poses, atol=1e-14)
    with pytest.raises(EvaluationInputError, match="convention"):
        chain_relative_poses(np.array([m]), "forward")


def test_relative_from_absolute_inverts_chaining():
    gt = _drive(30)
    for conv in ("prev_from_next", "next_from_prev"):
        back = chain_relative_poses(relative_from_absolute(gt, conv), conv, start=gt[0])
        np.testing.assert_allclose(back, gt, atol=1e-10)


def _reference_snippet_ate(gt, pred_local, track_length=5):
    """monodepth2 evaluate_pose.py, literally (pred_local[k] = its network output for frames [k, k+1])."""

    def dump_xyz(transforms):
        xyzs, cam_to_world = [], np.eye(4)
        xyzs.append(cam_to_world[:3, 3])
        for t in transforms:
            cam_to_world = np.dot(cam_to_world, t)
            xyzs.append(cam_to_world[:3, 3])
        return xyzs

    def compute_ate(gtruth_xyz, pred_xyz_o):
        offset = gtruth_xyz[0] - pred_xyz_o[0]
        pred_xyz = pred_xyz_o + offset[None, :]
        scale = np.sum(gtruth_xyz * pred_xyz) / np.sum(pred_xyz**2)
        alignment_error = pred_xyz * scale - gtruth_xyz
        return np.sqrt(np.sum(alignment_error**2)) / gtruth_xyz.shape[0]

    gt_local = [np.linalg.inv(np.dot(np.linalg.inv(gt[i - 1]), gt[i])) for i in range(1, len(gt))]
    ates = []
    for i in range(0, len(gt) - 1):
        local_xyzs = np.array(dump_xyz(pred_local[i : i + track_length - 1]))
        gt_local_xyzs = np.array(dump_xyz(gt_local[i : i + track_length - 1]))
        ates.append(compute_ate(gt_local_xyzs, local_xyzs))
    return np.mean(ates), np.std(ates)


def test_snippet_ate_matches_monodepth2_reference():
    gt = _drive(60, seed=7)
    rng = np.random.default_rng(8)
    noisy = [_motion(0.01 * rng.standard_normal(), 0.2 * (1 + 0.1 * rng.standard_normal())) for _ in range(59)]
    pred = chain_relative_poses(np.array(noisy))
    ref = _reference_snippet_ate(gt, relative_from_absolute(pred, "next_from_prev"))
    ours = snippet_ate(gt, pred)
    assert ours == pytest.approx(ref, rel=1e-10)
    assert ours[0] > 0
    scaled = gt.copy()
    scaled[:, :3, 3] *= 0.2
    assert snippet_ate(gt, scaled)[0] == pytest.approx(0.0, abs=1e-12)


def test_ate_and_rpe_basics():
    gt = _straight(5)
    pred = gt.copy()
    pred[:, 0, 3] += 2.0
    assert absolute_trajectory_error(gt, pred) == pytest.approx(2.0)
    assert relative_pose_error(gt, pred) == pytest.approx((0.0, 0.0), abs=1e-12)


# --- CLI ---
def _parser():
    p = argparse.ArgumentParser(prog="umdepth")
    register(p.add_subparsers(dest="command", required=True))
    return p


def test_cli_odometry_prints_one_json_line_and_writes_metrics(tmp_path, capsys):
    gt = _drive(90)
    pred = gt.copy()
    pred[:, :3, 3] *= 0.5
    write_kitti_poses(tmp_path / "gt.txt", gt)
    write_kitti_poses(tmp_path / "est.txt", pred)
    out = tmp_path / "metrics" / "odom.json"
    args = _parser().parse_args(
        [
            "evaluate",
            "odometry",
            "--gt",
            str(tmp_path / "gt.txt"),
            "--pred",
            str(tmp_path / "est.txt"),
            "--json",
            "--out",
            str(out),
        ]
    )
    assert args.func(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    m = json.loads(lines[0])
    assert {"t_err", "r_err", "ate"} <= set(m) and m == json.loads(out.read_text())
    assert m["t_err"] is None and m["warnings"]  # < 100 m: no devkit segment; NaN is written as null
    args = _parser().parse_args(
        [
            "evaluate",
            "odometry",
            "--gt",
            str(tmp_path / "gt.txt"),
            "--pred",
            str(tmp_path / "est.txt"),
            "--lengths",
            "20",
            "40",
            "--align",
            "scale",
            "--json",
        ]
    )
    assert args.func(args) == 0
    m2 = json.loads(capsys.readouterr().out)
    assert m2["t_err"] == pytest.approx(0.0, abs=1e-6) and m2["align"] == "scale"


def test_cli_odometry_unequal_lengths_and_bad_line_name_the_files(tmp_path, capsys):
    gt = _drive(30)
    write_kitti_poses(tmp_path / "gt.txt", gt)
    write_kitti_poses(tmp_path / "short.txt", gt[:25])
    args = _parser().parse_args(
        ["evaluate", "odometry", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "short.txt")]
    )
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "short.txt has 25 poses" in err and "gt.txt has 30" in err
    (tmp_path / "broken.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0\n")
    args = _parser().parse_args(
        ["evaluate", "odometry", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "broken.txt")]
    )
    assert args.func(args) == 2
    assert "broken.txt:2:" in capsys.readouterr().err
    sheared = gt.copy()
    sheared[7, 0, 1] += 0.01  # a rotation block that is no rotation
    write_kitti_poses(tmp_path / "sheared.txt", sheared)
    args = _parser().parse_args(
        ["evaluate", "odometry", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "sheared.txt")]
    )
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "sheared.txt:8:" in err and "not orthonormal" in err
    args = _parser().parse_args(
        [
            "evaluate",
            "odometry",
            "--gt",
            str(tmp_path / "gt.txt"),
            "--pred",
            str(tmp_path / "gt.txt"),
            "--lengths",
            "-5",
        ]
    )
    assert args.func(args) == 2
    assert "odometry.segment_lengths" in capsys.readouterr().err


# --- kitti-odom-eval's frame-index format: 13 numbers a line, the frame index first ---
def _noisy(gt: np.ndarray, seed: int = 1) -> np.ndarray:
    """A drifting estimate of ``gt`` at 0.4x its scale (a monocular trajectory)."""
    rng = np.random.default_rng(seed)
    rel = relative_from_absolute(gt)
    for m in rel:
        m[:3, :3] = m[:3, :3] @ _rot(rng.standard_normal(3), 0.003)
        m[:3, 3] = m[:3, 3] * 0.4 * (1 + 0.03 * rng.standard_normal()) + 0.01 * rng.standard_normal(3)
    return chain_relative_poses(rel)


#: held frames of a 300-frame sequence: one run of missing frames, lone gaps, a late end
FRAMES = np.array([i for i in range(287) if not (40 <= i < 55 or i % 17 == 3)])


def test_frame_index_pose_file_round_trips_and_reads_a_hand_made_one(tmp_path):
    poses = _drive(300)[FRAMES]
    write_kitti_poses(tmp_path / "idx.txt", poses, frames=FRAMES)
    lines = (tmp_path / "idx.txt").read_text().splitlines()
    assert len(lines) == len(FRAMES) and all(len(line.split()) == 13 for line in lines) and lines[3].split()[0] == "4"
    back = read_pose_file(tmp_path / "idx.txt")
    assert back.indexed and back.frames.dtype == np.int64
    np.testing.assert_array_equal(back.frames, FRAMES)
    np.testing.assert_array_equal(back.poses, poses)
    # as kitti-odom-eval's readers write them: the index as a float, any whitespace
    (tmp_path / "hand.txt").write_text(
        "0 1 0 0 0 0 1 0 0 0 0 1 0\n5.0  1 0 0 0.5 0 1 0 0 0 0 1 4\n\n7\t1 0 0 1 0 1 0 0 0 0 1 6\n"
    )
    hand = read_pose_file(tmp_path / "hand.txt")
    assert hand.frames.tolist() == [0, 5, 7] and hand.poses[1, 0, 3] == 0.5 and hand.poses[2, 2, 3] == 6.0
    write_kitti_poses(tmp_path / "p12.txt", poses[:4])
    plain = read_pose_file(tmp_path / "p12.txt")
    assert not plain.indexed and plain.frames.tolist() == [0, 1, 2, 3]
    # the dense reader takes a frame-index file only when it holds every frame from 0
    write_kitti_poses(tmp_path / "all.txt", poses[:4], frames=np.arange(4))
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "all.txt"), poses[:4])
    with pytest.raises(PoseFileError, match=r"hand\.txt: frame-index pose file without frames 1-4 .*every frame"):
        read_kitti_poses(tmp_path / "hand.txt")


@pytest.mark.parametrize(
    "content, match",
    [
        (
            "0 1 0 0 0 0 1 0 0 0 0 1 0\n1 1 0 0 0 0 1 0 0 0 0 1\n",
            r"bad\.txt:2: expected 13 numbers \(a frame index and a 3x4 pose, as line 1\), got 12",
        ),
        (
            "1 0 0 0 0 1 0 0 0 0 1 0\n1 1 0 0 0 0 1 0 0 0 0 1 0\n",
            r"bad\.txt:2: expected 12 numbers \(a 3x4 pose, as line 1\), got 13",
        ),
        ("2.5 1 0 0 0 0 1 0 0 0 0 1 0\n", r"bad\.txt:1: the frame index 2\.5 is not a non-negative integer"),
        ("-1 1 0 0 0 0 1 0 0 0 0 1 0\n", r"bad\.txt:1: the frame index -1 is not a non-negative integer"),
        (
            "4 1 0 0 0 0 1 0 0 0 0 1 0\n4 1 0 0 0 0 1 0 0 0 0 1 0\n",
            r"bad\.txt:2: frame 4 after frame 4: frame indices must increase",
        ),
        ("0 1 0 0 0 0 1 0 0 0 0 1 0\n1 0 1 0 0 1 0 0 0 0 0 1 0\n", r"bad\.txt:2: .*reflection"),
    ],
)
def test_bad_frame_index_lines_name_file_and_line(tmp_path, content, match):
    (tmp_path / "bad.txt").write_text(content)
    with pytest.raises(PoseFileError, match=match):
        read_pose_file(tmp_path / "bad.txt")


@pytest.mark.parametrize("align", ["7dof", "scale", "6dof", "none"])
def test_held_frames_score_as_the_12_column_poses_restricted_to_them(align):
    gt = _drive(300, seed=3)
    pred = _noisy(gt)
    cfg = OdometryEvalConfig(align=align, segment_lengths=(50.0, 100.0))
    held = evaluate_odometry(gt, pred[FRAMES], cfg, frames=FRAMES)
    restricted = evaluate_odometry(gt[FRAMES], pred[FRAMES], cfg)
    # re-based at the first held frame, aligned over the held frames, ATE and RPE over them
    for key in ("scale", "ate", "rpe_trans", "rpe_rot"):
        assert held[key] == pytest.approx(restricted[key], rel=1e-12, abs=1e-12), key
    assert held["n_frames"] == len(FRAMES) and held["n_gt_frames"] == 300
    # segments: measured along the whole GT path, every step_frames GT frames, kept when both ends are held
    gt_r = np.linalg.inv(gt[FRAMES[0]])[None] @ gt
    pred_r = np.linalg.inv(pred[FRAMES[0]])[None] @ pred[FRAMES]
    aligned = np.broadcast_to(np.eye(4), gt.shape).copy()  # at the frames not held: never read below
    aligned[FRAMES] = align_trajectory(gt_r[FRAMES], pred_r, align)[0]
    every = segment_errors(gt_r, aligned, cfg.segment_lengths, 10)
    keep = np.isin(every["first"], FRAMES) & np.isin(every["last"], FRAMES)
    assert 0 < keep.sum() < keep.size and held["n_segments"] == keep.sum()
    assert held["t_err"] == pytest.approx(100.0 * np.mean(every["t"][keep]), rel=1e-12)
    assert held["r_err"] == pytest.approx(np.degrees(np.mean(every["r"][keep])) * 100.0, rel=1e-12)
    assert held["per_length"]["50"]["n_segments"] == int(np.sum(keep & (every["length"] == 50.0)))
    assert math.isnan(held["ate_5frame"]) and any(
        "consecutive" in w for w in held["warnings"]
    )  # snippets need every frame


def test_a_frame_index_file_holding_every_frame_scores_as_the_12_column_file(tmp_path):
    gt = _drive(300, seed=3)
    pred = _noisy(gt)
    cfg = OdometryEvalConfig(segment_lengths=(50.0, 100.0))
    dense = evaluate_odometry(gt, pred, cfg)
    indexed = evaluate_odometry(gt, pred, cfg, frames=np.arange(300))
    assert indexed == dense | {"n_gt_frames": 300}
    # a late start: re-based at the first held frame, snippets from the held run of frames
    late = evaluate_odometry(gt, pred[100:], cfg, frames=np.arange(100, 300))
    alone = evaluate_odometry(gt[100:], pred[100:], cfg)
    for key in ("scale", "ate", "rpe_trans", "rpe_rot", "ate_5frame", "t_err", "r_err"):  # 100: a segment start
        assert late[key] == pytest.approx(alone[key], rel=1e-12, abs=1e-12), key


def test_held_frames_that_do_not_fit_the_gt_fail_clearly():
    gt = _drive(30)
    with pytest.raises(EvaluationInputError, match=r"frames: frame 30 is past the end of gt \(30 poses, frames 0-29\)"):
        evaluate_odometry(gt, gt[:3], frames=np.array([0, 5, 30]))
    with pytest.raises(EvaluationInputError, match="frames: 3 frame indices for 2 poses of pred"):
        evaluate_odometry(gt, gt[:2], frames=np.array([0, 5, 6]))
    with pytest.raises(EvaluationInputError, match="frames: expected increasing frame indices"):
        evaluate_odometry(gt, gt[:3], frames=np.array([0, 6, 5]))


def test_cli_odometry_reads_the_frame_index_format(tmp_path, capsys):
    gt = _drive(300, seed=3)
    pred = _noisy(gt)
    write_kitti_poses(tmp_path / "gt.txt", gt)
    write_kitti_poses(tmp_path / "vo.txt", pred[FRAMES], frames=FRAMES)
    args = _parser().parse_args(
        [
            "evaluate",
            "odometry",
            "--gt",
            str(tmp_path / "gt.txt"),
            "--pred",
            str(tmp_path / "vo.txt"),
            "--lengths",
            "50",
            "100",
            "--json",
        ]
    )
    assert args.func(args) == 0
    m = json.loads(capsys.readouterr().out)
    expected = evaluate_odometry(
        read_kitti_poses(tmp_path / "gt.txt"),
        read_pose_file(tmp_path / "vo.txt").poses,
        OdometryEvalConfig(segment_lengths=(50.0, 100.0)),
        frames=FRAMES,
    )
    assert (
        m["n_frames"] == len(FRAMES)
        and m["t_err"] == pytest.approx(expected["t_err"])
        and m["ate"] == pytest.approx(expected["ate"])
    )
    args = _parser().parse_args(
        [
            "evaluate",
            "odometry",
            "--gt",
            str(tmp_path / "gt.txt"),
            "--pred",
            str(tmp_path / "vo.txt"),
            "--lengths",
            "50",
        ]
    )
    assert args.func(args) == 0
    assert f"{len(FRAMES)} of 300 frames" in capsys.readouterr().out
    write_kitti_poses(tmp_path / "past.txt", pred[:3], frames=np.array([0, 1, 400]))
    args = _parser().parse_args(
        ["evaluate", "odometry", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "past.txt")]
    )
    assert args.func(args) == 2
    assert "past.txt holds frame 400" in capsys.readouterr().err
