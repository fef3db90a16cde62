"""The synthetic world's KITTI-raw drives rendered in memory, as :class:`umdepth.evaluation.mechanisms.MotionFrame`.

For choosing and checking the motion-mask settings without writing a layout (``benchmarks/bench_mechanisms.py``).
The evaluation stages read the prepared layout instead (:func:`umdepth.evaluation.mechanisms.layout_frames`),
so they do not import this module or the renderer behind it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from umdepth.evaluation.mechanisms import MotionFrame

__all__ = ["world_frames"]


def world_frames(synthetic: Any, *, split: str = "test", max_frames: int | None = None) -> list[MotionFrame]:
    """Frames of the synthetic KITTI raw rendered in memory (the drives ``umdepth prepare kitti_raw`` writes).

    Args:
        synthetic: a :class:`umdepth.config.synthetic.SyntheticConfig` (seed, scene, kitti_raw sizes).
        split: ``"test"``: the test split's lines; ``"train"``: every interior frame of the other drives on the
            left camera (to choose a setting without looking at the test split).
        max_frames: keep only the first this many lines (None: all).

    Raises:
        ValueError: an unknown ``split``.
    """
    from umdepth.data.splits import SplitLine, format_split_line
    from umdepth.data.synthetic import Rig, make_drive
    from umdepth.data.synthetic.write_kitti_raw import kitti_raw_drives, kitti_raw_splits
    from umdepth.seeding import derive_seed

    cfg = synthetic.kitti_raw
    if split == "test":
        lines = kitti_raw_splits(cfg, synthetic.seed)["test"]
    elif split == "train":
        interior = range(1, cfg.frames_per_drive - 1)
        lines = [SplitLine(p.folder, i, "l") for p in kitti_raw_drives(cfg) if not p.is_test for i in interior]
    else:
        raise ValueError(f"world_frames: split: expected 'test' or 'train', got {split!r}")
    lines = lines[:max_frames]
    rig = Rig.kitti_like(cfg.width, cfg.height)
    drives = {}
    for plan in kitti_raw_drives(cfg):
        if any(ln.folder == plan.folder for ln in lines):
            seed = derive_seed(synthetic.seed, "kitti_raw", plan.folder)
            drives[plan.folder] = make_drive(synthetic.scene, rig, cfg.frames_per_drive, seed, fps=cfg.fps)
    out, previous = [], {}
    for ln in lines:
        drive = drives[ln.folder]
        source = previous.get((ln.folder, ln.frame - 1)) or drive.render(ln.frame - 1)
        target = drive.render(ln.frame)
        previous = {(ln.folder, ln.frame): target}  # consecutive lines reuse the render
        out.append(
            MotionFrame(
                name=format_split_line(ln, 10),
                rgb_t=target.rgb,
                rgb_s=source.rgb,
                flow=drive.flow(ln.frame, ln.frame - 1),
                depth=target.depth,
                dynamic=target.dynamic,
                K=np.asarray(rig.K, dtype=np.float64)[:3, :3],
                T_source_from_target=np.linalg.inv(drive.poses[ln.frame - 1]) @ drive.poses[ln.frame],
            )
        )
    return out
