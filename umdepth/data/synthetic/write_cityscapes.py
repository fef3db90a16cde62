"""Write the synthetic world in the Cityscapes layout (30-frame snippets, annotated frame 19).

For each split and city, ``sequences_per_city`` snippets of ``frames_per_sequence`` frames are written
to ``leftImg8bit_sequence``; the annotated frame of each snippet also gets, as in the real dataset,
``camera/..._camera.json`` and ``disparity/..._disparity.png`` (16-bit, ``p = d·256 + 1``, computed from
the true depth as ``d = fx·baseline/depth``; sky = 0, invalid). ``<splits_dir>/test_files.txt`` lists
the annotated test frames in ManyDepth's format. Sidecar truth goes to ``<root>/umdepth_truth``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from umdepth.data.cityscapes import (
    CityscapesCamera,
    camera_path,
    disparity_path,
    image_path,
    write_camera,
    write_disparity,
)
from umdepth.data.images import write_image
from umdepth.data.splits import CityscapesSplitLine, format_cityscapes_split_line
from umdepth.data.synthetic.config import SyntheticCityscapesConfig
from umdepth.data.synthetic.truth import cityscapes_truth_path, save_frame_truth
from umdepth.data.synthetic.write_kitti_raw import (
    PNG_LEVEL,
    FrameTask,
    WriteSummary,
    check_manifest,
    check_text,
    render_frames,
    write_manifest,
    write_text_checked,
)
from umdepth.schema import to_dict
from umdepth.seeding import derive_seed

__all__ = ["cityscapes_camera_from_rig", "depth_to_disparity", "cityscapes_snippets", "write_cityscapes"]


def cityscapes_camera_from_rig(rig: Any) -> CityscapesCamera:
    """Camera json values of a rig: intrinsics, baseline, and the camera's mounting in the body frame."""
    K = rig.K
    body_from_cam = np.linalg.inv(rig.T_cam_body("image_02"))
    forward = body_from_cam[:3, 2]  # camera z axis in the body frame (x forward, y left, z up)
    right = body_from_cam[:3, 0]
    x, y, z = (float(v) for v in body_from_cam[:3, 3])
    extrinsic = {
        "pitch": float(np.arcsin(-forward[2])),  # positive: looking down
        "roll": float(np.arcsin(-right[2])),
        "yaw": float(np.arctan2(forward[1], forward[0])),
        "x": x,
        "y": y,
        "z": z,
    }
    return CityscapesCamera(
        fx=float(K[0, 0]),
        fy=float(K[1, 1]),
        u0=float(K[0, 2]),
        v0=float(K[1, 2]),
        baseline=float(rig.baseline),
        extrinsic=extrinsic,
    )


def depth_to_disparity(depth: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """``fx·baseline/depth`` where depth is finite and positive, 0 elsewhere (sky)."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    return np.where(ok, fx * baseline / np.where(ok, d, 1.0), 0.0)


def cityscapes_snippets(config: SyntheticCityscapesConfig) -> list[tuple[str, str, int]]:
    """(split, city, sequence) of every snippet."""
    out = []
    for split, cities in (("train", config.train_cities), ("val", config.val_cities), ("test", config.test_cities)):
        out += [(split, city, s) for city in cities for s in range(config.sequences_per_city)]
    return out


def _frame_outputs(
    root: Path, split: str, line: CityscapesSplitLine, annotated: bool, config: SyntheticCityscapesConfig
) -> list[tuple[str, Path]]:
    out = [("image", image_path(root, split, line))]
    if annotated:
        out += [("camera", camera_path(root, split, line)), ("disparity", disparity_path(root, split, line))]
    if annotated or config.truth == "all":
        out.append(("truth", cityscapes_truth_path(root, split, line)))
    return out


def _render_cityscapes_frame(drive: Any, i: int, outputs: dict[str, Path]) -> int:
    frame = drive.render(i, camera="image_02")
    cam = cityscapes_camera_from_rig(drive.rig)
    for kind, path in outputs.items():
        if kind == "image":
            write_image(path, frame.rgb, png_compression=PNG_LEVEL)
        elif kind == "camera":
            write_camera(path, cam)
        elif kind == "disparity":
            write_disparity(path, depth_to_disparity(frame.depth, cam.fx, cam.baseline))
        elif kind == "truth":
            flow = valid = None
            if i > 0:
                flow, valid = drive.flow(i, i - 1), drive.flow_valid(i, i - 1)
            save_frame_truth(path, frame, flow, valid)
    return len(outputs)


def write_cityscapes(
    root: str | os.PathLike[str],
    splits_dir: str | os.PathLike[str],
    config: SyntheticCityscapesConfig,
    scene: Any,
    *,
    seed: int,
    workers: int = 2,
    progress: bool = True,
) -> WriteSummary:
    """Render the Cityscapes-like snippets into ``root`` and ``test_files.txt`` into ``splits_dir``.

    Raises:
        LayoutError: ``root`` holds another config's output (nothing is changed).
    """
    from umdepth.data.synthetic import Rig, make_drive

    t0 = time.perf_counter()
    root, splits_dir = Path(root), Path(splits_dir)
    manifest_config = {"seed": seed, "scene": to_dict(scene), "cityscapes": to_dict(config)}
    snippets = cityscapes_snippets(config)
    total = len(snippets) * config.frames_per_sequence
    test_lines = [
        CityscapesSplitLine(city, s, config.annotated_frame) for split, city, s in snippets if split == "test"
    ]

    def outputs(split: str, city: str, s: int) -> list[tuple[tuple[str, Path], ...]]:
        return [
            tuple(_frame_outputs(root, split, CityscapesSplitLine(city, s, i), i == config.annotated_frame, config))
            for i in range(config.frames_per_sequence)
        ]

    split_file = splits_dir / "test_files.txt"
    split_text = "".join(format_cityscapes_split_line(ln) + "\n" for ln in test_lines)
    complete = check_manifest(root, "cityscapes", manifest_config)
    if check_text(split_file, split_text) and complete:  # check_text raises on a foreign split file
        if all(p.is_file() for sn in snippets for outs in outputs(*sn) for _, p in outs):
            return WriteSummary(root, total, 0, 0, time.perf_counter() - t0)
    root.mkdir(parents=True, exist_ok=True)
    write_manifest(root, "cityscapes", manifest_config, complete=False)

    rig = Rig.cityscapes_like(config.width, config.height)
    drives: dict[str, Any] = {}
    tasks: list[FrameTask] = []
    for split, city, s in snippets:
        missing = [tuple((k, p) for k, p in outs if not p.is_file()) for outs in outputs(split, city, s)]
        if not any(missing):
            continue
        key = f"{split}/{city}_{s:06d}"
        drives[key] = make_drive(
            scene, rig, config.frames_per_sequence, derive_seed(seed, "cityscapes", key), fps=config.fps
        )
        tasks += [FrameTask(_render_cityscapes_frame, key, i, outs) for i, outs in enumerate(missing) if outs]
    written = render_frames(tasks, drives, workers=workers, progress=progress, desc="render Cityscapes")
    written += write_text_checked(split_file, split_text)
    write_manifest(root, "cityscapes", manifest_config, complete=True)
    return WriteSummary(root, total, len(tasks), written, time.perf_counter() - t0)
