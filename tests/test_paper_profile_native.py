"""Dry run of the paper profile at the image sizes the real datasets have (slow: `make test-slow`).

The paper profile reads real KITTI raw (``data/kitti_raw`` + the Eigen / Eigen-Zhou split files),
KITTI Odometry and Cityscapes. Those are not shipped, so this test renders the synthetic world in
their layouts at their *native* sizes into the paper profile's paths of a scratch copy of the
repository (each size is one synthetic layout of its own, merged into the real folder structure):

- KITTI raw: one date per real calibration size (2011_09_26 1242x375, 2011_09_29 1238x374,
  2011_09_30 1226x370, 2011_10_03 1241x376: odd widths, 375 and 370 rows), two drives each, stereo,
  velodyne, the calibration files of each date; the images converted to JPEG (``img_ext: jpg``, as
  monodepth2's copies); ``data/splits/eigen_zhou/{train,val}_files.txt`` and ``data/splits/eigen/test_files.txt``;
- KITTI Odometry: sequences 00-02 at 1241x376, 03 at 1242x375, 04-10 at 1226x370 (as the real ones);
- Cityscapes: 2048x1024 snippets with camera / disparity files and ``data/splits/cityscapes/test_files.txt``.

The synthetic sidecar truth and layout manifests are removed: the stages see what a real download
looks like. The profile ``paper-native-dryrun`` (written into the copy) is ``paper`` with two training
steps of batch 2 and its real networks (GroupMamba-T, 128-bin PBU-HRNet, ResNet18 teacher and pose at
640x192; 416x128 Cityscapes), no ImageNet weights (the files are not shipped: random init), the CPU
DIS flow instead of RPKNet on CUDA, and one seed. Two departures depend on the machine: a CPU without
native bf16 trains in fp32 (``paper-fp32``), and the 1024x320 runs of Table I are left out when less
than ``HIRES_MIN_GIB`` of memory is available (see :func:`dryrun_overlay`). Every stage of the graph
then runs with `dvc repro --single-item`, one at a time, in the graph's order: the GT export, the
Garg / Eigen crop and the evaluation run at the native sizes. About 27 minutes on 2 cores.

Reported (printed, and written to ``paper_native_dryrun.json`` in the test's tmp dir): per stage the
wall time, the peak resident memory of its largest process, and for the training stages the time of
the first and of the second (warm) step, from the loop's logged throughput.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.repo_copy import BIN, copy_repo

#: KITTI raw dates at their real calibration sizes (S_rect_02 of each date's calib_cam_to_cam.txt).
KITTI_DATES: dict[str, tuple[int, int]] = {
    "2011_09_26": (1242, 375),
    "2011_09_29": (1238, 374),
    "2011_09_30": (1226, 370),
    "2011_10_03": (1241, 376),
}
#: KITTI Odometry image sizes of the sequences (width, height) -> sequences.
ODOMETRY_SIZES: dict[tuple[int, int], tuple[int, ...]] = {
    (1241, 376): (0, 1, 2),
    (1242, 375): (3,),
    (1226, 370): (4, 5, 6, 7, 8, 9, 10),
}
CITYSCAPES_SIZE = (2048, 1024)
PROFILE = "paper-native-dryrun"
STEPS = 2
BATCH = 2
REPORT_FILE = "paper_native_dryrun.json"
JPEG_QUALITY = 92  # monodepth2's png -> jpg conversion


# ----------------------------------------------------------------------------- the native-size world
def _render_kitti_raw(data: Path, scratch: Path, seed: int) -> dict[str, int]:
    """One synthetic layout per date (each at its size), merged into ``data/kitti_raw`` with the split files."""
    from umdepth.data.images import read_rgb, write_image
    from umdepth.data.synthetic.config import SyntheticKittiRawConfig
    from umdepth.data.synthetic.scene_config import SceneConfig
    from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw

    root = data / "kitti_raw"
    root.mkdir(parents=True)
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for k, (date, (width, height)) in enumerate(KITTI_DATES.items()):
        # 2 drives of 5 frames: one trains (3 interior frames: 2 train, 1 val), one is tested (2 frames)
        cfg = SyntheticKittiRawConfig(
            dates=(date,),
            drives_per_date=2,
            frames_per_drive=5,
            width=width,
            height=height,
            test_drives=1,
            val_fraction=0.2,
            lidar="all",
            truth="test",
            truth_flow=False,
            test_frame_step=2,
        )
        src, src_splits = scratch / f"kitti_{date}", scratch / f"kitti_{date}_splits"
        write_kitti_raw(src, src_splits, cfg, SceneConfig(), seed=seed + k, workers=1, progress=False)
        for name in splits:
            splits[name] += (src_splits / f"{name}_files.txt").read_text().splitlines()
        shutil.move(str(src / date), str(root / date))
    for truth in root.glob("*/*/umdepth_truth"):
        shutil.rmtree(truth)
    for png in root.glob("*/*/image_0[23]/data/*.png"):
        write_image(png.with_suffix(".jpg"), read_rgb(png), jpeg_quality=JPEG_QUALITY)
        png.unlink()
    for name, folder in (("train", "eigen_zhou"), ("val", "eigen_zhou"), ("test", "eigen")):
        out = data / "splits" / folder / f"{name}_files.txt"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("".join(line + "\n" for line in splits[name]))
    return {name: len(lines) for name, lines in splits.items()}


def _render_odometry(data: Path, scratch: Path, seed: int) -> None:
    """Sequences 00-10, each from a layout rendered at that sequence's real size."""
    from umdepth.data.synthetic.config import SyntheticOdometryConfig
    from umdepth.data.synthetic.scene_config import SceneConfig
    from umdepth.data.synthetic.write_odometry import write_odometry

    root = data / "kitti_odometry"
    (root / "sequences").mkdir(parents=True)
    (root / "poses").mkdir()
    for (width, height), seqs in ODOMETRY_SIZES.items():
        cfg = SyntheticOdometryConfig(train_frames=3, test_frames=6, min_test_path_m=0.0, width=width, height=height)
        src = scratch / f"odometry_{width}x{height}"
        write_odometry(src, cfg, SceneConfig(), seed=seed, workers=1, progress=False)
        for seq in seqs:
            shutil.move(str(src / "sequences" / f"{seq:02d}"), str(root / "sequences" / f"{seq:02d}"))
            shutil.move(str(src / "poses" / f"{seq:02d}.txt"), str(root / "poses" / f"{seq:02d}.txt"))


def _render_cityscapes(data: Path, scratch: Path, seed: int) -> int:
    """2048x1024 snippets: 2 training items (frame stride 2 needs frames f-2 .. f+2) and one annotated test frame."""
    from umdepth.data.synthetic.config import SyntheticCityscapesConfig
    from umdepth.data.synthetic.scene_config import SceneConfig
    from umdepth.data.synthetic.write_cityscapes import write_cityscapes

    width, height = CITYSCAPES_SIZE
    cfg = SyntheticCityscapesConfig(
        train_cities=("aachen",),
        val_cities=(),
        test_cities=("berlin",),
        sequences_per_city=1,
        frames_per_sequence=6,
        annotated_frame=2,
        width=width,
        height=height,
    )
    src, src_splits = scratch / "cityscapes", scratch / "cityscapes_splits"
    write_cityscapes(src, src_splits, cfg, SceneConfig(), seed=seed, workers=1, progress=False)
    shutil.rmtree(src / "umdepth_truth")
    (src / "umdepth_layout.json").unlink()
    shutil.move(str(src), str(data / "cityscapes"))
    out = data / "splits" / "cityscapes" / "test_files.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src_splits / "test_files.txt", out)
    return len(out.read_text().splitlines())


# ----------------------------------------------------------------------------- the profile overlay
def native_bf16() -> bool:
    """Whether the CPU computes bf16 natively (AVX512-BF16 or AMX); elsewhere bf16 autocast is emulated."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


#: memory (GiB available) below which the 1024x320 runs of Table I are left out: the UM-Depth student's
#: 2x320x1024 training was killed for memory at 17.3 GB resident on a 23 GB box (its 2x192x640 run peaks at ~8 GB)
HIRES_MIN_GIB = 24.0
ABLATIONS = ("no_flow", "no_uncertainty", "uncertainty_no_refine", "no_prompt", "resnet34")


def available_gib() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return float("inf")


def dryrun_overlay(with_hires: bool = True) -> dict:
    """``paper`` with two steps of batch 2, no ImageNet weight files, the CPU flow and one seed.

    ``with_hires=False`` leaves out the 1024x320 runs (``report.extra_resolutions: []``). On a CPU without native bf16
    the base is ``paper-fp32`` (``paper`` in exact fp32): emulated bf16 autocast made the 2x192x640 teacher step ~20x
    slower than fp32 (106 s vs 5.2 s forward + backward, AVX2-only AMD EPYC, 2 threads), which would turn this dry run
    into hours.
    """
    cpus = max(1, len(os.sched_getaffinity(0)))
    train = {
        "max_steps": STEPS,
        "batch_size": BATCH,
        "checkpoint_every": STEPS,
        "log_every": 1,
        "threads": cpus,
        "num_workers": 0,
        "progress": False,
    }
    validation = {"max_items": 4, "batch_size": BATCH}
    no_weights = {"encoder": {"weights": None}}
    return {
        "extends": "paper" if native_bf16() else "paper-fp32",
        "models": {
            "teacher": no_weights,
            "pose": no_weights,
            "student": no_weights,
            "flow": {"method": "dis", "device": "cpu", "rpknet_weights": None},
        },
        "flow_cache": {"workers": 0},
        "training": {
            "teacher": {"train": {**train, "val_every": None}, "validation": validation},
            "student": {"train": {**train, "val_every": None}, "validation": validation},
            "odometry": {"train": train},
            "cityscapes": {"train": train},
        },
        "ablations": {"resnet34": {"model": {"encoder": {"weights": None}}}},
        "baselines": {"manydepth": {"model": {"encoder": {"weights": None}}}},
        "evaluation": {"batch_size": BATCH},
        "report": {"seeds": [0], **({} if with_hires else {"extra_resolutions": []})},
    }


# ----------------------------------------------------------------------------- running and measuring
def _env(root: Path) -> dict[str, str]:
    # the Makefile's OpenMP settings, so that `pytest` alone times the steps as `make test-slow` does
    env = {
        "GOMP_SPINCOUNT": "10000",
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
        "UMDEPTH_REPO_ROOT": str(root),
        "OMP_WAIT_POLICY": "PASSIVE",
    }
    env.pop("DVC_ROOT", None)
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


#: Runs argv[2:] and writes the peak RSS (KiB) of its largest descendant to argv[1]. A child forked from this
#: test process would start from the test's own high-water mark (~1.8 GB after rendering 2048x1024 frames)
#: and report it for every small stage; the children of this small launcher start from ~10 MB.
_MAXRSS = (
    "import resource, subprocess, sys; rc = subprocess.call(sys.argv[2:]); "
    "open(sys.argv[1], 'w').write(str(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)); sys.exit(rc)"
)


def _run(cmd: list[str], root: Path, *, timeout: float = 3600, log: Path | None = None) -> tuple[str, float, float]:
    """Run ``cmd`` in the copy; returns (output, wall seconds, peak RSS in MiB of its largest process)."""
    log = log or root.parent / "last_command.log"
    rss_file = log.with_suffix(".maxrss")
    t0 = time.perf_counter()
    with open(log, "w+") as fh:
        proc = subprocess.Popen(
            [str(BIN / "python"), "-c", _MAXRSS, str(rss_file), *cmd],
            cwd=root,
            env=_env(root),
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # the launcher's process group: dvc and the stage with it
            proc.wait()
        fh.seek(0)
        out = fh.read()
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, f"{' '.join(cmd)} failed (exit {proc.returncode}, log {log}):\n{out[-6000:]}"
    return out, wall, int(rss_file.read_text()) / 1024.0  # Linux: ru_maxrss in KiB


def _stage_order(root: Path) -> list[str]:
    """Every stage of the graph, each after the stages it depends on.

    `dvc repro --dry` stops at the first missing dep.
    """
    code = (
        "import networkx as nx; from dvc.repo import Repo; "
        "print('\\n'.join(s.addressing for s in reversed(list(nx.topological_sort(Repo('.').index.graph)))))"
    )
    out, _, _ = _run([str(BIN / "python"), "-c", code], root)
    return [line.strip() for line in out.splitlines() if line.strip()]


def _step_times(root: Path) -> dict[str, dict[str, float]]:
    """stage -> first / warm step seconds, from the loop's logged ``images_per_s`` (reset at every log)."""
    out: dict[str, dict[str, float]] = {}
    with sqlite3.connect(root / "mlflow.db") as db:
        rows = db.execute(
            "SELECT t.value, m.step, m.value FROM metrics m JOIN tags t ON t.run_uuid = m.run_uuid "
            "WHERE t.key = 'umdepth.stage' AND m.key = 'images_per_s' ORDER BY m.timestamp"
        ).fetchall()  # a stage re-run after a failure: its last run wins
    for stage, step, rate in rows:
        if rate > 0:
            out.setdefault(stage, {})["first_step_s" if step == 1 else "step_s"] = round(BATCH / rate, 3)
    return out


@pytest.fixture(scope="module")
def dryrun(tmp_path_factory):
    """Render the native-size world into a copy, run every stage once.

    The copy's bulky outputs are removed afterwards.
    """
    pytest.importorskip("dvc")
    base = tmp_path_factory.mktemp("paper_native")
    root, logs = base / "repo", base / "logs"
    root.mkdir()
    logs.mkdir()
    copy_repo(root)
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    available = available_gib()
    overlay = dryrun_overlay(with_hires=available >= HIRES_MIN_GIB)
    (root / "profiles" / f"{PROFILE}.yaml").write_text(yaml.safe_dump(overlay, sort_keys=False))
    _run([str(BIN / "python"), "-m", "umdepth.cli", "config", "apply-profile", PROFILE], root)

    t0 = time.perf_counter()
    scratch = base / "render"
    counts = _render_kitti_raw(root / "data", scratch, seed=0)
    _render_odometry(root / "data", scratch, seed=0)
    counts["cityscapes_test"] = _render_cityscapes(root / "data", scratch, seed=0)
    shutil.rmtree(scratch)
    render_s = time.perf_counter() - t0

    stages: dict[str, dict[str, float]] = {}
    for stage in _stage_order(root):
        _, wall, rss = _run(["dvc", "repro", "--single-item", stage], root, log=logs / f"{stage}.log")
        stages[stage] = {"wall_s": round(wall, 1), "peak_rss_mib": round(rss)}
        print(f"{stage}: {wall:.1f} s, peak RSS {rss:.0f} MiB", flush=True)
    for stage, rec in _step_times(root).items():
        stages.setdefault(stage, {}).update(rec)
    cpu = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if ln.startswith("model name")
        ),
        platform.processor(),
    )
    hires = "extra_resolutions" not in overlay["report"]
    report = {
        "cpu": cpu,
        "cpus": len(os.sched_getaffinity(0)),
        "threads": overlay["training"]["teacher"]["train"]["threads"],
        "base_profile": overlay["extends"],
        "steps": STEPS,
        "batch_size": BATCH,
        "available_gib_at_start": round(available, 1),
        "extra_resolutions": "paper's" if hires else f"none: {available:.1f} GiB available < {HIRES_MIN_GIB:g} GiB",
        "render_s": round(render_s, 1),
        "counts": counts,
        "stages": stages,
    }
    (base / REPORT_FILE).write_text(json.dumps(report, indent=2))
    print(f"{base / REPORT_FILE}:\n" + json.dumps(report, indent=2))
    yield root, report
    # ~12 GB of checkpoints, weights and DVC cache per run (pytest keeps three tmp dirs): the report and logs stay
    for bulky in (root / "artifacts", root / ".dvc" / "cache"):
        shutil.rmtree(bulky, ignore_errors=True)


# ----------------------------------------------------------------------------- checks
@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_every_stage_ran_and_a_second_repro_is_a_noop(dryrun):
    root, report = dryrun
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    assert set(lock) == {s for s, rec in report["stages"].items() if "wall_s" in rec}
    expected = {
        "prepare_kitti_raw",
        "prepare_odometry",
        "prepare_cityscapes",
        "prepare_flow@kitti",
        "prepare_flow@odometry",
        "prepare_flow@cityscapes",
        "train_teacher",
        "train_student@0",
        "train_baseline@manydepth-0",
        "train_odometry",
        "train_cityscapes",
        "train_cityscapes_baseline@manydepth",
        "evaluate@teacher",
        "evaluate_student@0",
        "evaluate@cityscapes_student",
        "evaluate@odometry",
        "report",
        *(f"train_ablation@{r}-0" for r in ABLATIONS),
    }
    if report["extra_resolutions"] == "paper's":
        expected |= {
            "train_teacher_hires@1024x320",
            "train_student_hires@1024x320-0",
            "evaluate_hires@student-1024x320-0",
        }
    assert expected <= set(lock), expected - set(lock)
    out, _, _ = _run(["dvc", "status"], root)
    assert "up to date" in out, out
    for stage, rec in report["stages"].items():
        if stage.startswith("train_"):
            assert rec.get("step_s", 0) > 0 and rec.get("first_step_s", 0) > 0, (stage, rec)


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_gt_is_exported_at_each_dates_native_size(dryrun):
    root, report = dryrun
    from umdepth.data.depth_gt import load_depth_gt

    for name, n in (("gt_depths.npz", report["counts"]["test"]), ("val_gt_depths.npz", report["counts"]["val"])):
        gt = load_depth_gt(root / "artifacts" / "prepare_kitti_raw" / name)
        assert len(gt) == n
        assert {line.split("/")[0] for line in gt.names} == set(KITTI_DATES)
        for i, line in enumerate(gt.names):
            width, height = KITTI_DATES[line.split("/")[0]]
            assert tuple(gt.shapes[i]) == (height, width), line
            assert gt.sparse(i)[0].size > 0.01 * width * height, (
                line
            )  # the scan projected into the image (~1.7 % of the pixels)
    city = load_depth_gt(root / "artifacts" / "prepare_cityscapes" / "gt_depths.npz")
    assert [tuple(s) for s in city.shapes] == [CITYSCAPES_SIZE[::-1]] * report["counts"]["cityscapes_test"]


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_evaluations_score_every_native_size_test_image(dryrun):
    """Every test image keeps GT pixels inside the Garg crop of its own size, and every metric is finite."""
    root, report = dryrun
    from umdepth.data.depth_gt import load_depth_gt
    from umdepth.evaluation.depth_protocol import crop_box, depth_eval_config

    gt = load_depth_gt(root / "artifacts" / "prepare_kitti_raw" / "gt_depths.npz")
    eigen = depth_eval_config("eigen")
    in_crop = 0
    for i in range(len(gt)):
        idx, depth, (h, w) = gt.sparse(i)
        r0, r1, c0, c1 = crop_box(h, w, eigen)
        rows, cols = np.divmod(idx, w)
        in_crop += int(
            np.sum(
                (rows >= r0)
                & (rows < r1)
                & (cols >= c0)
                & (cols < c1)
                & (depth > eigen.min_depth)
                & (depth < eigen.max_depth)
            )
        )
    kitti = ["teacher", "student@seed0", "manydepth@seed0", *(f"ablation_{r}@seed0" for r in ABLATIONS)]
    if report["extra_resolutions"] == "paper's":
        kitti += ["teacher_1024x320", "student_1024x320@seed0", "manydepth_1024x320@seed0"]
    for model in kitti:
        m = json.loads((root / "artifacts" / "evaluate" / model / "metrics.json").read_text())
        assert m["n_images"] == report["counts"]["test"] and m["n_images_without_gt"] == 0, model
        assert m["n_valid_pixels"] == in_crop, model
        assert np.isfinite([m[k] for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")]).all(), model
    for model in ("cityscapes_student", "cityscapes_teacher", "cityscapes_manydepth"):
        m = json.loads((root / "artifacts" / "evaluate" / model / "metrics.json").read_text())
        assert m["n_images"] == report["counts"]["cityscapes_test"] and np.isfinite(m["abs_rel"]), model
    for model in ("odometry", "odometry_teacher"):
        odo = json.loads((root / "artifacts" / "evaluate" / model / "odometry.json").read_text())
        assert {"09", "10"} <= set(odo) and all(np.isfinite(odo[s]["ate"]) for s in ("09", "10")), model
    assert "| UM-Depth" in (root / "reports" / "tables.md").read_text()


# ----------------------------------------------------------------------------- fast unit tests (default run)
def test_hood_layer_at_cityscapes_native_size_is_silent_and_below_the_horizon():
    """At 2048x1024 cx = 1097 is integral: the hood's ray test multiplied inf by 0 on that column (a NaN warning)."""
    import warnings

    from umdepth.data.synthetic.render import _hood_cached
    from umdepth.data.synthetic.rig import Rig

    rig = Rig.cityscapes_like(*CITYSCAPES_SIZE)
    k = rig.K
    assert float(k[0, 2]).is_integer()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hood = _hood_cached.__wrapped__((rig.width, rig.height, k[0, 0], k[1, 1], k[0, 2], k[1, 2]))
    rows = np.flatnonzero(hood.mask.any(axis=1))
    assert rows.size and rows.min() > k[1, 2] and rows.max() == rig.height - 1
    assert np.isfinite(hood.depth[hood.mask]).all() and not np.isnan(hood.rgb).any()
