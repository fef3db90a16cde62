"""The prepare stages end to end on a tiny synthetic world, and their error paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from umdepth.config import Params
from umdepth.data.depth_gt import load_depth_gt
from umdepth.data.prepare import PrepareError, prepare_cityscapes, prepare_kitti_raw, prepare_odometry, read_manifest
from umdepth.schema import from_dict

REPO = Path(__file__).resolve().parents[1]

TINY = {
    "data": {
        "synthetic": {
            "workers": 1,
            "kitti_raw": {
                "dates": ["2011_09_26"],
                "drives_per_date": 2,
                "frames_per_drive": 5,
                "test_drives": 1,
                "width": 128,
                "height": 48,
            },
            "odometry": {"train_frames": 4, "test_frames": 30, "min_test_path_m": 0.0, "width": 128, "height": 48},
            "cityscapes": {
                "train_cities": ["aachen"],
                "val_cities": [],
                "test_cities": ["berlin"],
                "sequences_per_city": 1,
                "frames_per_sequence": 21,
                "annotated_frame": 19,
                "width": 128,
                "height": 64,
                "truth": "annotated",
            },
        }
    },
    "tracking": {"enabled": False},
}


@pytest.fixture(scope="module")
def tiny() -> Params:
    return from_dict(Params, TINY)


@pytest.fixture(scope="module")
def kitti_out(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("prep") / "prepare_kitti_raw"
    return out, prepare_kitti_raw(tiny.data, out, progress=False)


def test_kitti_raw_prepare_writes_manifest_splits_and_gt(kitti_out):
    out, manifest = kitti_out
    assert manifest["source"] == "synthetic" and manifest["render"]["frames_rendered"] == 10
    m = read_manifest(out)
    assert Path(m["dataset_root"]).is_dir() and Path(m["dataset_root"]).is_absolute()
    assert m["counts"]["test"] == 3  # 5 frames of the test drive, first and last lack neighbours
    gt = load_depth_gt(out / "gt_depths.npz")
    assert len(gt) == 3 and gt[0].shape == (48, 128)
    assert (gt[0] > 0).mean() > 0.01  # the LiDAR hits a few percent of the pixels, as KITTI
    with np.load(out / "truth.npz") as truth:
        assert truth["depth"].shape == (3, 48, 128)
        # the sidecar dense depth and the velodyne GT agree where both exist (velodyne-x vs camera-z
        # differ by the sensor offset: a few percent at these ranges)
        dense, sparse = truth["depth"][0], gt[0]
        both = (dense > 0) & (sparse > 0)
        rel = np.abs(sparse[both] - dense[both]) / dense[both]
        assert np.median(rel) < 0.1


def test_second_prepare_is_a_no_op(kitti_out, tiny):
    out, _ = kitti_out
    before = {p: p.stat().st_mtime_ns for p in (out / "dataset").rglob("*.png")}
    again = prepare_kitti_raw(tiny.data, out, progress=False)
    assert again["render"]["frames_rendered"] == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "dataset").rglob("*.png")} == before


def test_the_manifest_holds_the_data_not_the_run_so_the_same_data_hashes_the_same(kitti_out, tiny):
    from umdepth.data.manifest import MANIFEST, RUN_FIELDS

    out, first = kitti_out  # this run rendered every frame; the next renders none
    written = (out / MANIFEST).read_bytes()
    again = prepare_kitti_raw(tiny.data, out, progress=False)
    assert (out / MANIFEST).read_bytes() == written
    assert first["render"]["frames_rendered"] == 10 and again["render"]["frames_rendered"] == 0
    on_disk = read_manifest(out)
    for section, key in RUN_FIELDS:
        assert key not in (on_disk if section is None else on_disk.get(section, {}))
    assert on_disk["render"] == {"frames_total": 10} and "seconds" in again and "seconds" in again["gt"]


def test_other_config_is_refused_and_nothing_deleted(kitti_out, tiny):
    out, _ = kitti_out
    files = sorted(p for p in out.rglob("*") if p.is_file())
    other = from_dict(Params, {**TINY, "data": {"synthetic": {**TINY["data"]["synthetic"], "seed": 99}}})
    with pytest.raises(Exception, match="config"):
        prepare_kitti_raw(other.data, out, progress=False)
    assert sorted(p for p in out.rglob("*") if p.is_file()) == files


def test_real_source_errors_name_the_path(tmp_path, kitti_out):
    out, _ = kitti_out
    missing = {
        "data": {
            "kitti_raw": {
                "source": "real",
                "root": str(tmp_path / "nope"),
                "train_split": "a",
                "val_split": "b",
                "test_split": "c",
            }
        }
    }
    with pytest.raises(PrepareError, match=r"data.kitti_raw.root: KITTI raw root .*nope not found"):
        prepare_kitti_raw(from_dict(Params, missing).data, tmp_path / "o1", progress=False)
    # a real-layout root (our synthetic one) whose split names a frame that does not exist
    root = read_manifest(out)["dataset_root"]
    split = tmp_path / "test_files.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0001_sync 0000000099 l\n")
    real = {
        "data": {
            "kitti_raw": {
                "source": "real",
                "root": root,
                "train_split": str(split),
                "val_split": str(split),
                "test_split": str(split),
            }
        }
    }
    with pytest.raises(PrepareError, match=r"test_files.txt: line .*0000000099.png, which does not exist"):
        prepare_kitti_raw(from_dict(Params, real).data, tmp_path / "o2", progress=False)
    assert not (tmp_path / "o2").exists()


def test_real_source_reads_a_kitti_layout(tmp_path, kitti_out):
    """The real-data path on a KITTI-layout root: splits copied, GT exported from its velodyne files."""
    out, _ = kitti_out
    root = read_manifest(out)["dataset_root"]
    real = {
        "data": {
            "kitti_raw": {
                "source": "real",
                "root": root,
                "train_split": str(out / "splits/train_files.txt"),
                "val_split": str(out / "splits/val_files.txt"),
                "test_split": str(out / "splits/test_files.txt"),
            }
        }
    }
    m = prepare_kitti_raw(from_dict(Params, real).data, tmp_path / "real", progress=False)
    assert m["source"] == "real" and "truth" not in m
    a, b = load_depth_gt(tmp_path / "real/gt_depths.npz"), load_depth_gt(out / "gt_depths.npz")
    assert a.names == b.names and all(np.array_equal(x, y) for x, y in zip(a, b))


def test_odometry_and_cityscapes_prepare(tiny, tmp_path):
    m = prepare_odometry(tiny.data, tmp_path / "odo", progress=False)
    assert set(m["gt_poses"]) == {"09", "10"} and m["test_frames"]["09"] == 30
    from umdepth.data.kitti_poses import read_kitti_poses

    poses = read_kitti_poses(tmp_path / "odo" / m["gt_poses"]["09"])
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    c = prepare_cityscapes(tiny.data, tmp_path / "cs", progress=False)
    assert c["counts"]["test"] == 1
    assert load_depth_gt(tmp_path / "cs/gt_depths.npz")[0].shape == (64, 128)


def test_read_manifest_errors(tmp_path):
    with pytest.raises(PrepareError, match="manifest.json: not found"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(PrepareError, match="not valid JSON"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"dataset": "x"}))
    with pytest.raises(PrepareError, match="missing key 'source'"):
        read_manifest(tmp_path)
