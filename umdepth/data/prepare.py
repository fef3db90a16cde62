"""The ``prepare`` stages: make each dataset ready for training and evaluation.

One function per dataset, each writing one output folder (a DVC output, ``persist: true``):

``prepare_kitti_raw`` -> ``<out>/``
    ``dataset/`` (synthetic source only: the rendered KITTI raw root), ``splits/{train,val,test}_files.txt``,
    ``gt_depths.npz`` (test split, velodyne GT, :mod:`umdepth.data.depth_gt`), ``val_gt_depths.npz``,
    ``truth.npz`` (synthetic only: dense depth + region masks of the test split), ``manifest.json``.
``prepare_odometry`` -> ``<out>/``
    ``dataset/`` (synthetic only), ``gt_poses/<NN>.txt`` for the test sequences, ``manifest.json``.
``prepare_cityscapes`` -> ``<out>/``
    ``dataset/`` (synthetic only), ``splits/test_files.txt``, ``gt_depths.npz``, ``truth.npz``
    (synthetic only), ``manifest.json``.

``manifest.json`` names the dataset root (relative to the output folder when it lies inside it, so
a moved checkout keeps working) and everything downstream stages need; they read it with
:func:`umdepth.data.manifest.read_manifest` instead of re-deriving paths from params. It holds only what the
data is: the run's timings and how much of the output this run rendered (none when it was complete already) are
in the returned dict, the stage's log and its MLflow run (:data:`umdepth.data.manifest.RUN_FIELDS`), so the
folder's DVC hash is the same for the same data, and ``dvc repro`` does not re-run the stages below a prepare
stage that wrote identical data.

Nothing already prepared is deleted: inputs are validated before anything is written, renderers are
idempotent (a complete output with the same config is a no-op, a partial one is completed, another
config's output is refused), and every artifact is replaced atomically.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from umdepth.atomic import write_bytes
from umdepth.config.data import CityscapesSource, DataConfig, KittiRawSource, OdometrySource
from umdepth.data.manifest import MANIFEST_VERSION, PrepareError, read_manifest, write_manifest
from umdepth.data.splits import read_cityscapes_split, read_split

__all__ = ["prepare_kitti_raw", "prepare_odometry", "prepare_cityscapes", "read_manifest", "PrepareError", "PREPARERS"]


def _root_ref(root: Path, out_dir: Path) -> str:
    root, out_dir = root.resolve(), out_dir.resolve()
    try:
        return str(root.relative_to(out_dir))
    except ValueError:
        return str(root)


def _require_dir(path: str | None, what: str, key: str) -> Path:
    if not path:
        raise PrepareError(f"{key}: expected the path of the {what}, got null")
    p = Path(path).expanduser()
    if not p.is_dir():
        raise PrepareError(f"{key}: {what} {p} not found (expected a folder)")
    return p


def _copy_split(src: str | None, dst: Path, key: str) -> None:
    if not src:
        raise PrepareError(f"{key}: expected a split file path, got null")
    p = Path(src).expanduser()
    if not p.is_file():
        raise PrepareError(f"{key}: split file {p} not found")
    write_bytes(dst, p.read_bytes())


def _check_kitti_images(root: Path, split_file: Path, ext: str) -> int:
    from umdepth.data.kitti_raw import image_path

    lines = read_split(split_file)
    for line in lines:
        img = image_path(root, line.folder, line.frame, line.side, ext)
        if not img.is_file():
            raise PrepareError(
                f"{split_file}: line '{line.folder} {line.frame} {line.side}' names {img}, which does not exist"
            )
    return len(lines)


def prepare_kitti_raw(data: DataConfig, out_dir: str | os.PathLike[str], *, progress: bool = True) -> dict[str, Any]:
    """Render (synthetic) or index (real) KITTI raw; write splits, GT depth and the manifest."""
    from umdepth.data.velodyne import export_kitti_gt

    src: KittiRawSource = data.kitti_raw
    out = Path(out_dir)
    splits = out / "splits"
    manifest: dict[str, Any] = {
        "version": MANIFEST_VERSION,
        "dataset": "kitti_raw",
        "source": src.source,
        "img_ext": src.img_ext,
    }
    t0 = time.perf_counter()
    if src.source == "synthetic":
        from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw

        syn = data.synthetic
        root = out / "dataset"
        summary = write_kitti_raw(
            root, splits, syn.kitti_raw, syn.scene, seed=syn.seed, workers=syn.workers, progress=progress
        )
        manifest["render"] = _summary_dict(summary)
        manifest["image_size"] = [syn.kitti_raw.height, syn.kitti_raw.width]
    else:
        root = _require_dir(src.root, "KITTI raw root", "data.kitti_raw.root")
        staged = {}
        for name, key in (("train", "train_split"), ("val", "val_split"), ("test", "test_split")):
            split_path = Path(getattr(src, key) or "")
            if not split_path.is_file():
                raise PrepareError(f"data.kitti_raw.{key}: split file {split_path} not found")
            staged[name] = _check_kitti_images(root, split_path, src.img_ext)
        for name, key in (("train", "train_split"), ("val", "val_split"), ("test", "test_split")):
            _copy_split(getattr(src, key), splits / f"{name}_files.txt", f"data.kitti_raw.{key}")
    manifest["dataset_root"] = _root_ref(root, out)
    counts = {}
    for name in ("train", "val", "test"):
        counts[name] = len(read_split(splits / f"{name}_files.txt"))
    manifest["splits"] = {name: f"splits/{name}_files.txt" for name in counts}
    manifest["counts"] = counts
    t_gt = time.perf_counter()
    export_kitti_gt(root, read_split(splits / "test_files.txt"), out / "gt_depths.npz", progress=progress)
    export_kitti_gt(root, read_split(splits / "val_files.txt"), out / "val_gt_depths.npz", progress=progress)
    manifest["gt"] = {
        "test": "gt_depths.npz",
        "val": "val_gt_depths.npz",
        "seconds": round(time.perf_counter() - t_gt, 3),
    }
    if src.source == "synthetic":
        from umdepth.data.synthetic.truth import gather_kitti_truth

        gather_kitti_truth(root, read_split(splits / "test_files.txt"), out / "truth.npz")
        manifest["truth"] = "truth.npz"
    manifest["seconds"] = round(time.perf_counter() - t0, 3)
    write_manifest(out, manifest)
    return manifest


def prepare_odometry(data: DataConfig, out_dir: str | os.PathLike[str], *, progress: bool = True) -> dict[str, Any]:
    """Render (synthetic) or index (real) KITTI Odometry; copy the test sequences' GT poses."""
    from umdepth.data.kitti_odometry import poses_path, sequence_dir
    from umdepth.data.kitti_poses import read_kitti_poses, write_kitti_poses

    src: OdometrySource = data.odometry
    out = Path(out_dir)
    manifest: dict[str, Any] = {
        "version": MANIFEST_VERSION,
        "dataset": "odometry",
        "source": src.source,
        "img_ext": src.img_ext,
    }
    t0 = time.perf_counter()
    if src.source == "synthetic":
        from umdepth.data.synthetic.write_odometry import write_odometry

        syn = data.synthetic
        root = out / "dataset"
        summary = write_odometry(root, syn.odometry, syn.scene, seed=syn.seed, workers=syn.workers, progress=progress)
        manifest["render"] = _summary_dict(summary)
    else:
        root = _require_dir(src.root, "KITTI Odometry root", "data.odometry.root")
    for seq in (*src.train_sequences, *src.test_sequences):
        if not sequence_dir(root, seq).is_dir():
            raise PrepareError(f"data.odometry: sequence {seq:02d} expected at {sequence_dir(root, seq)}, not found")
    frames = {}
    for seq in src.test_sequences:
        gt = read_kitti_poses(poses_path(root, seq))
        write_kitti_poses(out / "gt_poses" / f"{seq:02d}.txt", gt)
        frames[f"{seq:02d}"] = int(gt.shape[0])
    manifest.update(
        dataset_root=_root_ref(root, out),
        train_sequences=list(src.train_sequences),
        test_sequences=list(src.test_sequences),
        gt_poses={k: f"gt_poses/{k}.txt" for k in frames},
        test_frames=frames,
        seconds=round(time.perf_counter() - t0, 3),
    )
    write_manifest(out, manifest)
    return manifest


def prepare_cityscapes(data: DataConfig, out_dir: str | os.PathLike[str], *, progress: bool = True) -> dict[str, Any]:
    """Render (synthetic) or index (real) Cityscapes; write the test split, GT depth and the manifest."""
    from umdepth.data.cityscapes import export_cityscapes_gt

    src: CityscapesSource = data.cityscapes
    out = Path(out_dir)
    splits = out / "splits"
    manifest: dict[str, Any] = {"version": MANIFEST_VERSION, "dataset": "cityscapes", "source": src.source}
    t0 = time.perf_counter()
    if src.source == "synthetic":
        from umdepth.data.synthetic.write_cityscapes import write_cityscapes

        syn = data.synthetic
        root = out / "dataset"
        summary = write_cityscapes(
            root, splits, syn.cityscapes, syn.scene, seed=syn.seed, workers=syn.workers, progress=progress
        )
        manifest["render"] = _summary_dict(summary)
    else:
        root = _require_dir(src.root, "Cityscapes root", "data.cityscapes.root")
        _copy_split(src.test_split_file, splits / "test_files.txt", "data.cityscapes.test_split_file")
    lines = read_cityscapes_split(splits / "test_files.txt")
    export_cityscapes_gt(root, src.test_split, lines, out / "gt_depths.npz")
    manifest.update(
        dataset_root=_root_ref(root, out),
        splits={"test": "splits/test_files.txt"},
        counts={"test": len(lines)},
        train_split=src.train_split,
        test_split=src.test_split,
        gt={"test": "gt_depths.npz"},
    )
    if src.source == "synthetic":
        from umdepth.data.synthetic.truth import gather_cityscapes_truth

        gather_cityscapes_truth(root, src.test_split, lines, out / "truth.npz")
        manifest["truth"] = "truth.npz"
    manifest["seconds"] = round(time.perf_counter() - t0, 3)
    write_manifest(out, manifest)
    return manifest


def _summary_dict(summary: Any) -> dict[str, Any]:
    return {
        "frames_total": summary.frames_total,
        "frames_rendered": summary.frames_rendered,
        "images_written": summary.images_written,
        "seconds": round(summary.seconds, 3),
        "frames_per_s": round(summary.frames_per_second, 2) if summary.frames_rendered else None,
    }


PREPARERS = {"kitti_raw": prepare_kitti_raw, "odometry": prepare_odometry, "cityscapes": prepare_cityscapes}
