"""Odometry: pose-net inference chained into KITTI trajectories (closed forms for a constant-motion
stub, GT replay gives ATE 0), and the odometry run end to end: the student recipe on sequences 00-08,
the pose net saved alone, trajectories of 09/10 written and scored."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from umdepth.data.kitti_odometry import KittiOdometryDataset
from umdepth.data.kitti_poses import read_kitti_poses
from umdepth.data.synthetic.config import SyntheticOdometryConfig
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.write_odometry import write_odometry
from umdepth.evaluation.odometry import OdometryEvalConfig
from umdepth.geometry.pose import mat_to_pose_vec
from umdepth.models.build import CostVolumeConfig, PoseConfig, StudentConfig, TeacherConfig
from umdepth.models.encoders import EncoderConfig
from umdepth.models.flow import DISFlow
from umdepth.models.pbu_hrnet import PBUHRNetConfig
from umdepth.models.pose import PoseVector
from umdepth.training import TrainConfig, seed_everything, train
from umdepth.training.checkpoint import CheckpointError, save_weights
from umdepth.training.flow_cache import compute_flow_cache
from umdepth.training.odometry_inference import (
    TRAJECTORY_CONVENTION,
    evaluate_trajectories,
    predict_trajectory,
    relative_poses,
    sequence_dataset,
    write_trajectories,
)
from umdepth.training.student_step import StudentItems, make_student_step
from umdepth.training.student_system import build_student_system, load_pose_net, save_pose_net

ODOM = SyntheticOdometryConfig(train_frames=3, test_frames=7, min_test_path_m=0.0, width=128, height=64)


@pytest.fixture(autouse=True)
def _restore_torch_settings():
    """train() sets threads and deterministic algorithms process-wide: put them back for other tests."""
    threads, det, warn = (
        torch.get_num_threads(),
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
    )
    yield
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(det, warn_only=warn)


@pytest.fixture(scope="module")
def odom(tmp_path_factory):
    root = tmp_path_factory.mktemp("odom_world") / "odom"
    write_odometry(root, ODOM, SceneConfig(), seed=4, workers=0, progress=False)
    return root


class ConstantPose(nn.Module):
    """Pose-net stub: the same (axisangle, translation) for every pair, i.e. T_{later <- earlier} = [R | t]."""

    def __init__(self, axisangle, translation) -> None:
        super().__init__()
        self.register_buffer("aa", torch.tensor([axisangle], dtype=torch.float32))
        self.register_buffer("t", torch.tensor([translation], dtype=torch.float32))

    def forward(self, earlier, later):
        b = earlier.shape[0]
        return PoseVector(self.aa.expand(b, 3), self.t.expand(b, 3))


class ReplayPose(nn.Module):
    """Pose-net stub that returns the given relative poses in call order."""

    def __init__(self, rel: np.ndarray) -> None:
        super().__init__()
        self.rel, self.pos = torch.from_numpy(rel).float(), 0

    def forward(self, earlier, later):
        b = earlier.shape[0]
        aa, t = mat_to_pose_vec(self.rel[self.pos : self.pos + b])
        self.pos += b
        return PoseVector(aa, t)


def test_forward_motion_chains_to_the_closed_form(odom):
    ds = sequence_dataset(odom, 9, 32, 64)
    n = len(ds) + 1
    assert n == ODOM.test_frames and TRAJECTORY_CONVENTION == "next_from_prev"
    d = 0.8  # camera drives forward 0.8 per frame: points move by -0.8 along z in the later camera
    poses = predict_trajectory(ConstantPose([0.0, 0.0, 0.0], [0.0, 0.0, -d]), ds, batch_size=4)
    expected = np.tile(np.eye(4), (n, 1, 1))
    expected[:, 2, 3] = d * np.arange(n)
    assert np.allclose(poses, expected, atol=1e-6)


def test_yaw_motion_chains_to_the_closed_form_and_does_not_depend_on_batching(odom):
    ds = sequence_dataset(odom, 9, 32, 64)
    theta = 0.05
    poses = predict_trajectory(ConstantPose([0.0, theta, 0.0], [0.0, 0.0, 0.0]), ds, batch_size=1)
    for k, P in enumerate(poses):  # P_k = R_y(-k theta)
        c, s = math.cos(-k * theta), math.sin(-k * theta)
        assert np.allclose(P[:3, :3], [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-5) and np.allclose(
            P[:3, 3], 0, atol=1e-6
        )
    stub = ConstantPose([0.0, theta, 0.0], [0.1, 0.0, -0.5])
    T = relative_poses(stub, ds, batch_size=3)
    assert np.allclose(T, relative_poses(stub, ds, batch_size=8)) and T.shape == (len(ds), 4, 4)
    chained = predict_trajectory(stub, ds, batch_size=3)
    assert np.allclose(chained, [np.linalg.matrix_power(np.linalg.inv(T[0]), k) for k in range(len(ds) + 1)], atol=1e-5)


def test_replaying_the_ground_truth_motion_gives_the_ground_truth_trajectory(odom, tmp_path):
    gt = KittiOdometryDataset(odom, [10], 32, 64, frame_ids=(0, 1)).gt_poses(10, "image_2")
    rel = np.linalg.inv(gt[1:]) @ gt[:-1]  # T_{i+1 <- i} = P_{i+1}^-1 P_i
    paths = write_trajectories(ReplayPose(rel), odom, [10], 32, 64, tmp_path, batch_size=2)
    est = read_kitti_poses(paths[10])
    assert est.shape == gt.shape and np.allclose(est, gt, atol=1e-4)
    metrics = evaluate_trajectories(odom, paths, OdometryEvalConfig(segment_lengths=(1.0,)))
    assert metrics["10"]["ate"] < 1e-3 and metrics["10"]["n_frames"] == ODOM.test_frames


def test_relative_poses_needs_pairs(odom):
    ds = KittiOdometryDataset(odom, [9], 32, 64, frame_ids=(0, -1))
    with pytest.raises(KeyError, match="frame_ids \\(0, 1\\)"):
        relative_poses(ConstantPose([0, 0, 0], [0, 0, 0]), ds)


def test_odometry_run_trains_saves_the_pose_net_and_writes_09_10(odom, tmp_path):
    teacher = TeacherConfig(encoder=EncoderConfig(name="resnet18", width=0.0625), decoder_channels=(4, 4, 8, 8, 16))
    pose_cfg = PoseConfig(encoder=EncoderConfig(name="resnet18", width=0.0625, num_input_images=2), hidden_channels=8)
    student = StudentConfig(
        encoder=EncoderConfig(name="groupmamba", stem_channels=8, dims=(16, 16, 16, 16), depths=(1, 1, 1, 1)),
        pbu=PBUHRNetConfig(
            channels=(4, 4, 8, 8, 8, 8),
            n_bins=8,
            bin_width_hidden=8,
            bin_logit_hidden=8,
            prompt_size=(2, 4),
            refine_hidden=4,
        ),
        cost_volume=CostVolumeConfig(num_depth_bins=8),
    )
    seed_everything(0)
    system = build_student_system(teacher, pose_cfg, student)
    train_set = KittiOdometryDataset(odom, range(9), 64, 64, frame_ids=(0, -1, 1), is_train=True, seed=0)
    assert len(train_set) == 9  # one interior frame per 3-frame sequence
    compute_flow_cache(
        KittiOdometryDataset(odom, range(9), 64, 64), DISFlow("ultrafast"), tmp_path / "flow", progress=False
    )
    cfg = TrainConfig(
        epochs=1, steps_per_epoch=2, batch_size=2, lr=1e-3, freeze_at=None, threads=1, device="cpu", progress=False
    )
    train(
        system,
        make_student_step(system),
        StudentItems(train_set, tmp_path / "flow", seed=0),
        cfg,
        tmp_path / "run",
        stage="train_odometry",
    )
    save_pose_net(system, tmp_path / "pose.pt", pose_cfg, {"stage": "train_odometry"})
    net = load_pose_net(tmp_path / "pose.pt")
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), system.pose.state_dict().values()))
    paths = write_trajectories(net, odom, [9, 10], 64, 64, tmp_path / "traj")
    assert sorted(p.name for p in paths.values()) == ["09.txt", "10.txt"]
    assert all(read_kitti_poses(p).shape == (ODOM.test_frames, 4, 4) for p in paths.values())
    metrics = evaluate_trajectories(odom, paths, OdometryEvalConfig(segment_lengths=(1.0,)))
    assert set(metrics) == {"09", "10"} and all(np.isfinite(m["ate"]) for m in metrics.values())
    save_weights(tmp_path / "not_pose.pt", net.state_dict(), {})
    with pytest.raises(CheckpointError, match="pose_config"):
        load_pose_net(tmp_path / "not_pose.pt")
    with pytest.raises(FileNotFoundError, match="do not exist"):
        load_pose_net(tmp_path / "nope.pt")
