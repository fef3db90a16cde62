r"""Pose-net inference over KITTI Odometry sequences: relative poses -> KITTI-format trajectories.

For each pair of consecutive frames ``(i, i+1)`` of a sequence the pose net runs **in temporal order**,
``pose_net(I_i, I_{i+1})``, which by the pose net's convention (:mod:`umdepth.models.pose`) is
``T_{i+1 <- i}``: the transform mapping points of camera ``i`` into camera ``i+1``. These are
chained by :func:`umdepth.evaluation.odometry.chain_relative_poses` with
``convention="next_from_prev"``:

.. math::

    P_0 = I, \qquad P_{i+1} = P_i \, T_{i+1 \leftarrow i}^{-1} = P_i \, T_{i \leftarrow i+1}

so ``P_i = T_{0 <- i}`` is the pose of camera ``i`` in the first camera's frame (camera-to-world with
the world = camera 0), the convention of KITTI's ``poses/XX.txt``. Example: a camera driving forward
by ``d`` per frame sees the scene move by ``-d`` along z, the net outputs ``t = (0, 0, -d)`` and the
chained trajectory has ``P_k = [I | (0, 0, k d)]``.

The trajectory is of the camera the images come from (``image_2``); compare it with
:meth:`umdepth.data.kitti_odometry.KittiOdometryDataset.gt_poses` (same camera, re-based to
identity). Scale is the network's own (monocular): :func:`umdepth.evaluation.evaluate_odometry`
aligns it (7-DoF by default).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from umdepth.data.kitti_odometry import KittiOdometryDataset
from umdepth.data.kitti_poses import write_kitti_poses
from umdepth.evaluation.odometry import OdometryEvalConfig, chain_relative_poses, evaluate_odometry

__all__ = [
    "TRAJECTORY_CONVENTION",
    "relative_poses",
    "predict_trajectory",
    "sequence_dataset",
    "write_trajectories",
    "evaluate_trajectories",
]

#: How :func:`relative_poses` outputs relate consecutive frames (see the module docstring).
TRAJECTORY_CONVENTION = "next_from_prev"


@torch.no_grad()
def relative_poses(
    pose_net: nn.Module, dataset: Any, *, batch_size: int = 8, device: str | torch.device = "cpu", num_workers: int = 0
) -> np.ndarray:
    """``T_{i+1 <- i}`` of every item of ``dataset`` (each item = frames 0 and +1).

    Args:
        pose_net: a :class:`umdepth.models.pose.PoseNet` (``forward(earlier, later)`` -> vector with
            ``.matrix()``), or a module holding one at ``.pose``; run in eval mode (restored after).
        dataset: items with ``("color", 0, 0)`` and ``("color", 1, 0)`` in consecutive order (e.g.
            :func:`sequence_dataset`).
        batch_size, device, num_workers: inference settings (results do not depend on them).

    Returns:
        (N, 4, 4) float64, N = len(dataset).
    """
    net = getattr(pose_net, "pose", pose_net)
    was_training = net.training
    net.eval().to(device)
    out: list[np.ndarray] = []
    try:
        loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers)
        for batch in loader:
            for key in (("color", 0, 0), ("color", 1, 0)):
                if key not in batch:
                    raise KeyError(f"relative_poses: items need {key!r} (a dataset with frame_ids (0, 1))")
            earlier, later = batch[("color", 0, 0)].to(device), batch[("color", 1, 0)].to(device)
            out.append(net(earlier, later).matrix().double().cpu().numpy())
    finally:
        net.train(was_training)
    return np.concatenate(out) if out else np.zeros((0, 4, 4))


def predict_trajectory(pose_net: nn.Module, dataset: Any, **kwargs: Any) -> np.ndarray:
    """(N + 1, 4, 4) camera-to-first-camera poses ``P_i`` of the N + 1 frames of a sequence dataset."""
    return chain_relative_poses(relative_poses(pose_net, dataset, **kwargs), TRAJECTORY_CONVENTION)


def sequence_dataset(
    root: str | os.PathLike[str], seq: int, height: int, width: int, *, img_ext: str = "png", side: str = "l"
) -> KittiOdometryDataset:
    """Every consecutive pair of sequence ``seq`` in order, un-augmented: item i = frames (i, i+1)."""
    return KittiOdometryDataset(
        root,
        [seq],
        height,
        width,
        frame_ids=(0, 1),
        num_scales=1,
        is_train=False,
        img_ext=img_ext,
        side=side,
        edge_frames="skip",
    )  # type: ignore[arg-type]


def write_trajectories(
    pose_net: nn.Module,
    root: str | os.PathLike[str],
    sequences: Sequence[int],
    height: int,
    width: int,
    out_dir: str | os.PathLike[str],
    *,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    img_ext: str = "png",
) -> dict[int, Path]:
    """Predict and write ``<out_dir>/<NN>.txt`` (KITTI pose format, atomically) for each sequence.

    Returns:
        sequence -> trajectory file.
    """
    out = Path(out_dir)
    paths: dict[int, Path] = {}
    for seq in sequences:
        poses = predict_trajectory(
            pose_net, sequence_dataset(root, seq, height, width, img_ext=img_ext), batch_size=batch_size, device=device
        )
        paths[int(seq)] = out / f"{int(seq):02d}.txt"
        write_kitti_poses(paths[int(seq)], poses)
    return paths


def evaluate_trajectories(
    root: str | os.PathLike[str],
    trajectories: dict[int, str | os.PathLike[str]],
    config: OdometryEvalConfig | None = None,
) -> dict[str, Any]:
    """Table III numbers of written trajectories against the GT of ``root`` (image_2 camera).

    Returns:
        ``{"<NN>": evaluate_odometry(...) dict, ...}``.
    """
    from umdepth.data.kitti_poses import read_kitti_poses

    results: dict[str, Any] = {}
    for seq, path in trajectories.items():
        # the dataset only locates the files here: any valid size does
        gt = sequence_dataset(root, seq, 32, 64).gt_poses(int(seq), "image_2")
        results[f"{int(seq):02d}"] = evaluate_odometry(gt, read_kitti_poses(path), config)
    return results
