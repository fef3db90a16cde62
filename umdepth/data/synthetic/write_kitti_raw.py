"""Write the synthetic world in the KITTI raw layout, with monodepth2 split files and sidecar truth.

Also holds the machinery the three layout writers share: the layout manifest (what config a folder
was written with), per-drive seeds, and the process pool that renders missing frames.

Every writer is deterministic and idempotent:

- ``<root>/umdepth_layout.json`` records the layout kind and its full config (seed, scene, sizes);
  a folder written with another config is an error (nothing is overwritten or deleted);
- a re-run with the same config on a complete folder checks that every file exists and returns
  without writing; an interrupted run is completed by rendering only the frames with a missing file;
- every file is written atomically, so a crash never leaves a half-written image or scan.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from umdepth.atomic import write_json, write_text
from umdepth.data.images import write_image
from umdepth.data.kitti_calib import (
    CAM_TO_CAM,
    IMU_TO_VELO,
    VELO_TO_CAM,
    CameraCalib,
    CamToCamCalib,
    RigidCalib,
    write_cam_to_cam,
    write_rigid_calib,
)
from umdepth.data.oxts import poses_to_oxts, rotation_rpy, write_oxts_dataformat, write_oxts_packet, write_timestamps
from umdepth.data.splits import SplitLine, format_split_line
from umdepth.data.synthetic.config import SyntheticKittiRawConfig
from umdepth.data.synthetic.truth import kitti_truth_path, save_frame_truth
from umdepth.data.velodyne import velodyne_path, write_velodyne_bin
from umdepth.schema import to_dict
from umdepth.seeding import derive_seed

__all__ = [
    "LayoutError",
    "WriteSummary",
    "check_manifest",
    "write_manifest",
    "render_frames",
    "write_text_checked",
    "check_text",
    "FrameTask",
    "kitti_raw_calib_from_rig",
    "kitti_raw_drives",
    "kitti_raw_splits",
    "write_kitti_raw",
    "MANIFEST",
    "PNG_LEVEL",
]

MANIFEST = "umdepth_layout.json"
FORMAT_VERSION = 1
PNG_LEVEL = 1  # zlib level of rendered PNGs: 25 % faster than OpenCV's default 3 for 4 % more bytes
GREY_BASELINE = 0.537  # metres between KITTI's grey cameras 00 and 01 (only written to the calib file)


class LayoutError(RuntimeError):
    """A layout folder holds another config's output, or a writer's input is inconsistent."""


@dataclass(frozen=True)
class WriteSummary:
    """What one writer call did (for logs and throughput figures)."""

    root: Path
    frames_total: int
    frames_rendered: int
    images_written: int
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return self.frames_rendered / self.seconds if self.seconds > 0 else float("nan")


# --------------------------------------------------------------------------- shared machinery


def _canonical(obj: Any) -> Any:
    return json.loads(json.dumps(obj, sort_keys=True))


def _first_difference(old: Any, new: Any, path: str = "") -> str:
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new)):
            if old.get(k) != new.get(k):
                return _first_difference(old.get(k), new.get(k), f"{path}.{k}" if path else k)
    return f"{path or '<root>'}: {old!r} (on disk) vs {new!r} (requested)"


def check_manifest(root: Path, layout: str, config: dict[str, Any]) -> bool:
    """Whether ``root`` holds a *complete* ``layout`` written with ``config``.

    Raises:
        LayoutError: the folder was written for another layout kind or another config.
    """
    path = root / MANIFEST
    if not path.is_file():
        if root.is_dir() and any(root.iterdir()):
            raise LayoutError(
                f"{root}: folder is not empty but has no {MANIFEST}; "
                f"refusing to write a synthetic {layout} layout into it"
            )
        return False
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise LayoutError(f"{path}: unreadable layout manifest ({exc})") from None
    if manifest.get("layout") != layout:
        raise LayoutError(f"{path}: folder holds a {manifest.get('layout')!r} layout, not {layout!r}")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise LayoutError(
            f"{path}: layout format version {manifest.get('format_version')!r}, this code writes {FORMAT_VERSION}; "
            "write to another folder"
        )
    old, new = manifest.get("config"), _canonical(config)
    if old != new:
        raise LayoutError(
            f"{path}: folder was written with another config ({_first_difference(old, new)}); "
            "nothing was changed: write to another folder or remove this one yourself"
        )
    return bool(manifest.get("complete"))


def write_manifest(root: Path, layout: str, config: dict[str, Any], *, complete: bool) -> None:
    write_json(
        root / MANIFEST,
        {"layout": layout, "format_version": FORMAT_VERSION, "config": _canonical(config), "complete": complete},
    )


@dataclass(frozen=True)
class FrameTask:
    """Render frame ``index`` of drive ``drive_key`` and write ``outputs`` (kind -> path) with ``fn``."""

    fn: Callable[[Any, int, dict[str, Path]], int]
    drive_key: str
    index: int
    outputs: tuple[tuple[str, Path], ...]


_WORKER_DRIVES: dict[str, Any] = {}


def _init_worker(drives: dict[str, Any]) -> None:
    # Renderers are numpy code: one thread per process, the pool gives the parallelism.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover - cv2 is a dependency
        pass
    _WORKER_DRIVES.clear()
    _WORKER_DRIVES.update(drives)


def _run_task(task: FrameTask) -> int:
    return task.fn(_WORKER_DRIVES[task.drive_key], task.index, dict(task.outputs))


_WRITER_MODULES = [
    "umdepth.data.synthetic",
    "umdepth.data.synthetic.write_kitti_raw",
    "umdepth.data.synthetic.write_odometry",
    "umdepth.data.synthetic.write_cityscapes",
]


def _pool_context() -> mp.context.BaseContext:
    """``forkserver`` where available, else ``spawn``; never a plain ``fork``.

    The caller may hold threads (torch, tqdm) that ``fork`` does not copy safely. A fork server is a
    clean single-threaded process started once per program that has imported the writers, so each
    worker starts in milliseconds instead of re-importing torch (~1.5 s under ``spawn``).
    """
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_WRITER_MODULES)
        return ctx
    return mp.get_context("spawn")  # pragma: no cover - platforms without fork


def render_frames(
    tasks: Sequence[FrameTask], drives: dict[str, Any], *, workers: int, progress: bool, desc: str
) -> int:
    """Run frame tasks in a pool of ``workers`` processes (``<= 1``: in this process); returns files written."""
    if not tasks:
        return 0
    from tqdm import tqdm

    drives = {k: drives[k] for k in {t.drive_key for t in tasks}}  # ship only the drives with work

    bar = tqdm(total=len(tasks), desc=desc, unit="frame", disable=not progress)
    written = 0
    try:
        if workers <= 1:
            for task in tasks:
                written += task.fn(drives[task.drive_key], task.index, dict(task.outputs))
                bar.update()
        else:
            chunk = max(1, min(8, len(tasks) // (4 * workers)))
            with ProcessPoolExecutor(
                max_workers=workers, mp_context=_pool_context(), initializer=_init_worker, initargs=(drives,)
            ) as pool:
                for n in pool.map(_run_task, tasks, chunksize=chunk):
                    written += n
                    bar.update()
    finally:
        bar.close()
    return written


def _missing(outputs: Iterable[tuple[str, Path]]) -> tuple[tuple[str, Path], ...]:
    return tuple((k, p) for k, p in outputs if not p.is_file())


def _write_if_missing(path: Path, write: Callable[[Path], None]) -> int:
    if path.is_file():
        return 0
    write(path)
    return 1


def check_text(path: Path, text: str) -> bool:
    """Whether ``path`` holds exactly ``text`` (False if missing).

    Split files live outside the layout root, where no manifest guards them: an existing file with
    other content (another config's split) is an error, never overwritten.
    """
    if not path.is_file():
        return False
    if path.read_text(encoding="utf-8") != text:
        raise LayoutError(
            f"{path}: exists with other content than this config's split; nothing was changed: "
            "use another splits folder or remove it yourself"
        )
    return True


def write_text_checked(path: Path, text: str) -> int:
    """Write ``text`` unless ``path`` already holds it (1 if written); see :func:`check_text`."""
    if check_text(path, text):
        return 0
    write_text(path, text)
    return 1


def _split_texts(config: SyntheticKittiRawConfig, splits_dir: Path, seed: int) -> dict[Path, str]:
    return {
        splits_dir / f"{name}_files.txt": "".join(
            format_split_line(ln, 10 if name == "test" else 0) + "\n" for ln in lines
        )
        for name, lines in kitti_raw_splits(config, seed).items()
    }


# --------------------------------------------------------------------------- KITTI raw specifics


def kitti_raw_calib_from_rig(rig: Any, calib_time: str) -> tuple[CamToCamCalib, RigidCalib, RigidCalib]:
    """The three per-date calibration files of a rig (KITTI's structure; ideal, undistorted cameras).

    Rectified cameras 00/01 (grey) get ``P = K [I | t]`` with t = 0 and ``-GREY_BASELINE`` in x; cameras
    02/03 take the rig's projections. Unrectified parameters describe ideal cameras: ``K_xx`` = the
    rectified K, ``D_xx`` = 0, ``R_rect_xx`` = ``R_rect_00``, ``R_xx`` = I and ``T_xx`` = the rectified
    offset rotated back into camera 0 (so ``R_rect_xx · (R_xx X + T_xx)`` is the rectified frame).
    """
    K = rig.K
    w, h = float(rig.width), float(rig.height)
    R_rect = np.asarray(rig.R_rect_00)
    P00 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P01 = K @ np.hstack([np.eye(3), np.array([[-GREY_BASELINE], [0.0], [0.0]])])
    cams = []
    for P in (P00, P01, np.asarray(rig.P_rect_02), np.asarray(rig.P_rect_03)):
        t_rect = np.linalg.solve(K, P[:, 3])
        cams.append(
            CameraCalib(
                S=np.array([w, h]),
                K=K.copy(),
                D=np.zeros(5),
                R=np.eye(3),
                T=R_rect.T @ t_rect,
                S_rect=np.array([w, h]),
                R_rect=R_rect.copy(),
                P_rect=P.copy(),
            )  # fmt: skip
        )
    cam_to_cam = CamToCamCalib(calib_time=calib_time, corner_dist=9.95e-2, cameras=tuple(cams))  # type: ignore[arg-type]
    T_cv = np.asarray(rig.T_cam0_velo)
    velo = RigidCalib(calib_time, T_cv[:3, :3].copy(), T_cv[:3, 3].copy(), np.zeros(2), np.zeros(2))
    T_vi = np.asarray(rig.T_velo_imu)
    imu = RigidCalib(calib_time, T_vi[:3, :3].copy(), T_vi[:3, 3].copy())
    return cam_to_cam, velo, imu


@dataclass(frozen=True)
class DrivePlan:
    date: str
    number: int
    is_test: bool

    @property
    def folder(self) -> str:
        return f"{self.date}/{self.date}_drive_{self.number:04d}_sync"


def kitti_raw_drives(config: SyntheticKittiRawConfig) -> list[DrivePlan]:
    """Every drive of the layout; the test drives are the last drives of the dates, taken round-robin."""
    order = [(k, d) for k in reversed(range(config.drives_per_date)) for d in range(len(config.dates))]
    test = set(order[: config.test_drives])
    return [
        DrivePlan(date, k + 1, (k, d) in test)
        for d, date in enumerate(config.dates)
        for k in range(config.drives_per_date)
    ]


def kitti_raw_splits(config: SyntheticKittiRawConfig, seed: int) -> dict[str, list[SplitLine]]:
    """train / val / test lines in monodepth2's format.

    Train and val take the interior frames (1 .. N-2: the first and last lack a neighbour) of the
    non-test drives, each frame once on a side drawn at random when stereo (``l`` otherwise); val is a
    random ``val_fraction`` of them. Test takes every ``test_frame_step``-th interior frame of the test
    drives on side ``l`` (as Eigen's test split).
    """
    rng = np.random.default_rng(derive_seed(seed, "kitti_raw", "splits"))
    interior = range(1, config.frames_per_drive - 1)
    pool: list[SplitLine] = []
    test: list[SplitLine] = []
    for plan in kitti_raw_drives(config):
        if plan.is_test:
            test += [SplitLine(plan.folder, i, "l") for i in interior[:: config.test_frame_step]]
        else:
            for i in interior:
                side = ("l", "r")[int(rng.integers(2))] if config.stereo else "l"
                pool.append(SplitLine(plan.folder, i, side))  # type: ignore[arg-type]
    n_val = int(round(config.val_fraction * len(pool)))
    if config.val_fraction > 0 and len(pool) > 1:
        n_val = min(max(n_val, 1), len(pool) - 1)  # a requested val split is never empty, train never emptied
    val_idx = set(rng.choice(len(pool), size=n_val, replace=False).tolist()) if n_val else set()
    train = [ln for i, ln in enumerate(pool) if i not in val_idx]
    val = [ln for i, ln in enumerate(pool) if i in val_idx]
    if not train:
        raise LayoutError("kitti_raw: no training frames (more drives or frames per drive are needed)")
    return {"train": train, "val": val, "test": test}


def _kitti_frame_outputs(
    root: Path, plan: DrivePlan, i: int, config: SyntheticKittiRawConfig
) -> list[tuple[str, Path]]:
    d = root / plan.folder
    out = [("image_02", d / "image_02" / "data" / f"{i:010d}.png")]
    if config.stereo:
        out.append(("image_03", d / "image_03" / "data" / f"{i:010d}.png"))
    if config.lidar == "all" or (config.lidar == "test" and plan.is_test):
        out.append(("velodyne", velodyne_path(root, plan.folder, i)))
    if config.truth == "all" or plan.is_test:
        out.append(("truth", kitti_truth_path(root, plan.folder, i, "image_02")))
    return out


def _render_kitti_frame(drive: Any, i: int, outputs: dict[str, Path], truth_flow: bool = True) -> int:
    written = 0
    left = None
    if "image_02" in outputs or "truth" in outputs:
        left = drive.render(i, camera="image_02")
    if "image_02" in outputs:
        write_image(outputs["image_02"], left.rgb, png_compression=PNG_LEVEL)
        written += 1
    if "image_03" in outputs:
        write_image(outputs["image_03"], drive.render(i, camera="image_03").rgb, png_compression=PNG_LEVEL)
        written += 1
    if "velodyne" in outputs:
        write_velodyne_bin(outputs["velodyne"], drive.lidar(i))
        written += 1
    if "truth" in outputs:
        flow = valid = None
        if truth_flow and i > 0:
            flow, valid = drive.flow(i, i - 1), drive.flow_valid(i, i - 1)
        save_frame_truth(outputs["truth"], left, flow, valid)
        written += 1
    return written


def _render_kitti_frame_no_flow(drive: Any, i: int, outputs: dict[str, Path]) -> int:
    return _render_kitti_frame(drive, i, outputs, truth_flow=False)


def enu_from_world(T_world_imu0: np.ndarray, heading: float) -> np.ndarray:
    """(4, 4) local east-north-up frame of a drive: origin at the IMU of frame 0, z = the world's up.

    The synthetic world is z-up (the road lies in its x-y plane) but its x axis is arbitrary: this
    rotates about z so that frame 0's IMU faces ``heading`` (rad, 0 = east, counter-clockwise), keeping
    its true roll and pitch.
    """
    R0 = T_world_imu0[:3, :3]
    yaw0 = np.arctan2(R0[1, 0], R0[0, 0])
    T = np.eye(4)
    T[:3, :3] = rotation_rpy(0.0, 0.0, heading - yaw0)
    T[:3, 3] = -T[:3, :3] @ T_world_imu0[:3, 3]
    return T


def _drive_start_ns(date: str, number: int) -> int:
    """KITTI-like wall clock of a drive: its date at 13:00 plus 10 minutes per drive number."""
    import datetime as dt

    day = dt.datetime.strptime(date, "%Y_%m_%d")
    start = day + dt.timedelta(hours=13, minutes=10 * number)
    return int((start - dt.datetime(1970, 1, 1)).total_seconds()) * 1_000_000_000


def _write_drive_metadata(root: Path, plan: DrivePlan, drive: Any, config: SyntheticKittiRawConfig, seed: int) -> int:
    """Timestamps of every sensor and the OXTS packets of one drive (only files that are missing)."""
    d = root / plan.folder
    rng = np.random.default_rng(derive_seed(seed, "kitti_raw", plan.folder, "geo"))
    start = _drive_start_ns(plan.date, plan.number)
    stamps = start + np.round(np.asarray(drive.timestamps, dtype=np.float64) * 1e9).astype(np.int64)
    written = 0
    cams = ["image_02"] + (["image_03"] if config.stereo else [])
    for cam in cams:
        written += _write_if_missing(d / cam / "timestamps.txt", lambda p: write_timestamps(p, stamps))
    has_lidar = config.lidar == "all" or (config.lidar == "test" and plan.is_test)
    if has_lidar:
        half_scan = int(0.5e9 / config.fps)  # the scanner turns once per frame; the camera fires mid-sweep
        written += _write_if_missing(d / "velodyne_points" / "timestamps.txt", lambda p: write_timestamps(p, stamps))
        written += _write_if_missing(
            d / "velodyne_points" / "timestamps_start.txt", lambda p: write_timestamps(p, stamps - half_scan)
        )
        written += _write_if_missing(
            d / "velodyne_points" / "timestamps_end.txt", lambda p: write_timestamps(p, stamps + half_scan)
        )
    oxts_dir = d / "oxts"
    written += _write_if_missing(oxts_dir / "timestamps.txt", lambda p: write_timestamps(p, stamps))
    written += _write_if_missing(oxts_dir / "dataformat.txt", write_oxts_dataformat)
    packet_paths = [oxts_dir / "data" / f"{i:010d}.txt" for i in range(drive.num_frames)]
    if any(not p.is_file() for p in packet_paths):
        rig = drive.rig
        T_cam_imu = rig.T_cam_velo("image_02") @ rig.T_velo_imu
        T_world_imu = np.asarray(drive.poses) @ T_cam_imu
        T_enu = enu_from_world(T_world_imu[0], heading=float(rng.uniform(-np.pi, np.pi)))
        # a base position in Karlsruhe, different per drive
        lat0, lon0 = 49.0069 + rng.uniform(-0.02, 0.02), 8.4037 + rng.uniform(-0.03, 0.03)
        packets = poses_to_oxts(
            T_enu @ T_world_imu, np.asarray(drive.timestamps, dtype=np.float64), lat0=lat0, lon0=lon0, alt0=115.0
        )
        for p, packet in zip(packet_paths, packets):
            written += _write_if_missing(p, lambda q, pk=packet: write_oxts_packet(q, pk))
    return written


def _drive_metadata_files(root: Path, plan: DrivePlan, config: SyntheticKittiRawConfig) -> list[Path]:
    """Per-drive text files: sensor timestamps and OXTS packets."""
    d = root / plan.folder
    files = [d / cam / "timestamps.txt" for cam in ("image_02", "image_03")[: 2 if config.stereo else 1]]
    if config.lidar == "all" or (config.lidar == "test" and plan.is_test):
        files += [d / "velodyne_points" / f"timestamps{s}.txt" for s in ("", "_start", "_end")]
    files += [d / "oxts" / "timestamps.txt", d / "oxts" / "dataformat.txt"]
    return files + [d / "oxts" / "data" / f"{i:010d}.txt" for i in range(config.frames_per_drive)]


def _expected_kitti_files(root: Path, splits_dir: Path, config: SyntheticKittiRawConfig) -> list[Path]:
    files = [splits_dir / f"{s}_files.txt" for s in ("train", "val", "test")]
    for date in config.dates:
        files += [root / date / name for name in (CAM_TO_CAM, VELO_TO_CAM, IMU_TO_VELO)]
    for plan in kitti_raw_drives(config):
        files += _drive_metadata_files(root, plan, config)
        for i in range(config.frames_per_drive):
            files += [p for _, p in _kitti_frame_outputs(root, plan, i, config)]
    return files


def write_kitti_raw(
    root: str | os.PathLike[str],
    splits_dir: str | os.PathLike[str],
    config: SyntheticKittiRawConfig,
    scene: Any,
    *,
    seed: int,
    workers: int = 2,
    progress: bool = True,
) -> WriteSummary:
    """Render the synthetic KITTI raw dataset into ``root`` and its splits into ``splits_dir``.

    Args:
        root: raw root (date folders go under it); created if missing.
        splits_dir: folder for ``train_files.txt``, ``val_files.txt``, ``test_files.txt``.
        config: layout sizes.
        scene: the renderer's ``SceneConfig``.
        seed: master seed (each drive derives its own).
        workers: render processes.
        progress: show a tqdm bar.

    Raises:
        LayoutError: ``root`` holds a layout written with another config (nothing is changed).
    """
    from umdepth.data.synthetic import Rig, make_drive

    t0 = time.perf_counter()
    root, splits_dir = Path(root), Path(splits_dir)
    manifest_config = {"seed": seed, "scene": to_dict(scene), "kitti_raw": to_dict(config)}
    plans = kitti_raw_drives(config)
    total = len(plans) * config.frames_per_drive
    split_texts = _split_texts(config, splits_dir, seed)
    complete = check_manifest(root, "kitti_raw", manifest_config)
    splits_ok = all([check_text(p, text) for p, text in split_texts.items()])  # raises on a foreign split
    if complete and splits_ok and all(p.is_file() for p in _expected_kitti_files(root, splits_dir, config)):
        return WriteSummary(root, total, 0, 0, time.perf_counter() - t0)
    root.mkdir(parents=True, exist_ok=True)
    write_manifest(root, "kitti_raw", manifest_config, complete=False)

    rig = Rig.kitti_like(config.width, config.height)
    written = 0
    for date in config.dates:
        cam_to_cam, velo, imu = kitti_raw_calib_from_rig(rig, calib_time=f"{date.replace('_', '-')} 12:00:00")
        written += _write_if_missing(root / date / CAM_TO_CAM, lambda p: write_cam_to_cam(p, cam_to_cam))
        written += _write_if_missing(root / date / VELO_TO_CAM, lambda p: write_rigid_calib(p, velo))
        written += _write_if_missing(root / date / IMU_TO_VELO, lambda p: write_rigid_calib(p, imu))

    drives: dict[str, Any] = {}
    tasks: list[FrameTask] = []
    fn = _render_kitti_frame if config.truth_flow else _render_kitti_frame_no_flow
    for plan in plans:
        frame_outputs = [_missing(_kitti_frame_outputs(root, plan, i, config)) for i in range(config.frames_per_drive)]
        if not any(frame_outputs) and all(p.is_file() for p in _drive_metadata_files(root, plan, config)):
            continue  # complete drive: not even its trajectory is rebuilt
        drive = make_drive(
            scene, rig, config.frames_per_drive, derive_seed(seed, "kitti_raw", plan.folder), fps=config.fps
        )
        written += _write_drive_metadata(root, plan, drive, config, seed)
        if any(frame_outputs):
            drives[plan.folder] = drive
            tasks += [FrameTask(fn, plan.folder, i, outs) for i, outs in enumerate(frame_outputs) if outs]
    written += render_frames(tasks, drives, workers=workers, progress=progress, desc="render KITTI raw")

    for path, text in split_texts.items():
        written += write_text_checked(path, text)
    write_manifest(root, "kitti_raw", manifest_config, complete=True)
    return WriteSummary(root, total, len(tasks), written, time.perf_counter() - t0)
