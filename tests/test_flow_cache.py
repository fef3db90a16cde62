"""The on-disk flow cache: closed-form flip and resize, one atomic file per pair, computed once and
resumed, refusal of other settings, missing neighbours, and what the student's items read from it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from umdepth.data.kitti_raw import KittiRawDataset
from umdepth.data.splits import SplitLine, read_split
from umdepth.data.synthetic.config import SyntheticKittiRawConfig
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw
from umdepth.models.flow import DISFlow, FlowProvider
from umdepth.schema import ConfigError
from umdepth.training.flow_cache import (
    MANIFEST,
    FlowCache,
    FlowCacheConfig,
    FlowCacheError,
    compute_flow_cache,
    flip_flow,
    flow_file_name,
    resize_flow,
)
from umdepth.training.student_step import StudentItems

RAW = SyntheticKittiRawConfig(dates=("2011_09_26",), drives_per_date=2, frames_per_drive=4, width=128, height=64,
                              test_drives=1, val_fraction=0.0, stereo=False, lidar="none", truth="test",
                              truth_flow=False)  # fmt: skip

#: the flow of the training-size frames (the tests' expected sizes; the embedded default is "native")
TRAIN_SIZE = FlowCacheConfig(resolution="train")


class Recording(FlowProvider):
    """Constant flow (1.5, -0.5) px; records the image sizes and frames it was called with."""

    name = "recording"

    def __init__(self) -> None:
        self.calls: list[tuple[tuple[int, int], object]] = []

    def compute(self, img_t, img_ref, frames):
        self.calls.append((img_t.shape[:2], frames))
        h, w = img_t.shape[:2]
        return np.stack([np.full((h, w), 1.5), np.full((h, w), -0.5)], axis=-1)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("flow_world")
    write_kitti_raw(base / "kitti", base / "splits", RAW, SceneConfig(), seed=2, workers=0, progress=False)
    return base


def _dataset(world, lines=None, **kw) -> KittiRawDataset:
    return KittiRawDataset(
        world / "kitti", lines or read_split(world / "splits" / "train_files.txt"), 32, 64, load_truth=False, **kw
    )


def test_flip_flow_matches_the_flow_of_the_mirrored_pair():
    rng = np.random.default_rng(0)
    import cv2

    tex = cv2.GaussianBlur((rng.random((64, 160, 3)) * 255).astype(np.uint8), (5, 5), 1.5)
    img_t, img_ref = tex[:, 20:148], tex[:, 23:151]  # I_t(p) = I_ref(p + (-3, 0))
    dis = DISFlow("medium")
    flow = dis(img_t, img_ref)
    mirrored = dis(np.ascontiguousarray(img_t[:, ::-1]), np.ascontiguousarray(img_ref[:, ::-1]))
    inner = (slice(8, -8), slice(8, -8))
    assert np.median(flow[inner][..., 0]) == pytest.approx(-3.0, abs=0.1)
    assert np.median(mirrored[inner][..., 0]) == pytest.approx(3.0, abs=0.1)
    assert np.abs(flip_flow(flow)[inner] - mirrored[inner]).mean() < 0.1
    f = rng.normal(size=(4, 6, 2)).astype(np.float32)
    assert np.array_equal(flip_flow(flip_flow(f)), f)
    assert flip_flow(f)[1, 0, 0] == -f[1, 5, 0] and flip_flow(f)[1, 0, 1] == f[1, 5, 1]


def test_resize_flow_scales_the_vectors():
    flow = np.stack([np.full((8, 16), 3.0), np.full((8, 16), -2.0)], axis=-1).astype(np.float32)
    big = resize_flow(flow, 16, 48)
    assert big.shape == (16, 48, 2) and np.allclose(big[..., 0], 9.0) and np.allclose(big[..., 1], -4.0)


def test_file_names_are_safe_and_distinct():
    name = "2011_09_26/2011_09_26_drive_0001_sync 0000000002 l"
    assert flow_file_name(name, -1) == "2011_09_26_2011_09_26_drive_0001_sync_0000000002_l.f-1.npy"
    assert flow_file_name(name, -1) != flow_file_name(name, 1)
    with pytest.raises(FlowCacheError, match="non-empty item name"):
        flow_file_name("", -1)


def test_computed_once_read_back_and_resumed(world, tmp_path):
    ds = _dataset(world)
    provider = Recording()
    summary = compute_flow_cache(ds, provider, tmp_path, config=TRAIN_SIZE, progress=False)
    assert summary.computed == summary.pairs == len(ds) == len(provider.calls) and summary.invalid == 0
    assert {size for size, _ in provider.calls} == {(32, 64)}  # the training size ("train" resolution)
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["complete"] and manifest["provider"] == "recording" and manifest["dtype"] == "float16"
    files = sorted(tmp_path.glob("*.npy"))
    assert len(files) == len(ds) and np.load(files[0]).dtype == np.float16
    cache = FlowCache(tmp_path, height=32, width=64)
    flow = cache.load(ds[0]["name"], -1)
    assert flow.dtype == np.float32 and np.allclose(flow[..., 0], 1.5) and np.allclose(flow[..., 1], -0.5)
    # a second run finds every pair: no provider call
    again = compute_flow_cache(ds, provider, tmp_path, config=TRAIN_SIZE, progress=False)
    assert again.computed == 0 and len(provider.calls) == len(ds)
    # a killed run (manifest incomplete, one file lost) resumes with exactly the missing pair
    files[0].unlink()
    manifest["complete"] = False
    (tmp_path / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(FlowCacheError, match="incomplete"):
        FlowCache(tmp_path)
    assert compute_flow_cache(ds, provider, tmp_path, config=TRAIN_SIZE, progress=False).computed == 1
    with pytest.raises(FlowCacheError, match="no cached flow"):
        FlowCache(tmp_path).load("2011_09_26/not_a_drive 1 l", -1)
    with pytest.raises(FlowCacheError, match="32x64"):
        FlowCache(tmp_path, height=64, width=128)


def test_other_settings_are_refused_and_native_resolution_resizes(world, tmp_path):
    ds = _dataset(world)
    compute_flow_cache(ds, Recording(), tmp_path / "a", config=TRAIN_SIZE, progress=False)
    with pytest.raises(FlowCacheError, match="other settings"):
        other = FlowCacheConfig(resolution="train", dtype="float32")
        compute_flow_cache(ds, Recording(), tmp_path / "a", config=other, progress=False)
    provider = Recording()
    compute_flow_cache(ds, provider, tmp_path / "b", config=FlowCacheConfig(resolution="native", dtype="float32"),
                       progress=False, frames_of=lambda i, f: (ds.lines[i].frame, ds.lines[i].frame + f))  # fmt: skip
    assert provider.calls[0] == ((64, 128), (ds.lines[0].frame, ds.lines[0].frame - 1))  # native size, frames handed on
    flow = FlowCache(tmp_path / "b").load(ds[0]["name"], -1)
    assert np.allclose(flow[..., 0], 0.75) and np.allclose(flow[..., 1], -0.25)  # halved with the image
    with pytest.raises(FlowCacheError, match="lack the source id"):
        compute_flow_cache(_dataset(world, frame_ids=(0, 1)), Recording(), tmp_path / "c", progress=False)
    with pytest.raises(ConfigError, match="source_ids"):
        FlowCacheConfig(source_ids=(0,)).validate()


def test_missing_neighbour_has_no_file_and_student_items_mirror_the_flow(world, tmp_path):
    folder = read_split(world / "splits" / "train_files.txt")[0].folder
    lines = [SplitLine(folder, 0, "l"), SplitLine(folder, 1, "l")]  # frame 0 has no frame -1
    ds = _dataset(world, lines, missing_neighbour="blank")
    summary = compute_flow_cache(ds, Recording(), tmp_path, config=TRAIN_SIZE, progress=False)
    assert summary.pairs == 1 and summary.invalid == 1 and len(list(tmp_path.glob("*.npy"))) == 1
    cache = FlowCache(tmp_path)
    assert cache.load(ds[0]["name"], -1) is None
    plain = StudentItems(ds, cache, seed=0)
    assert not bool(plain[0][("flow_valid", 0, -1)]) and torch.count_nonzero(plain[0][("flow", 0, -1)]) == 0
    assert bool(plain[1][("flow_valid", 0, -1)]) and plain[1][("flow", 0, -1)].shape == (2, 32, 64)
    from umdepth.data.augment import AugmentConfig

    flipped = StudentItems(
        _dataset(
            world,
            lines,
            is_train=True,
            seed=0,
            augment=AugmentConfig(flip_prob=1.0, colour_prob=0.0),
            missing_neighbour="blank",
        ),
        cache,
        seed=0,
    )
    item = flipped[1]
    assert bool(item["do_flip"])
    assert torch.allclose(item[("flow", 0, -1)][0], torch.full((32, 64), -1.5)) and torch.allclose(
        item[("flow", 0, -1)][1], torch.full((32, 64), -0.5)
    )
    with pytest.raises(ConfigError, match="32x64"):
        StudentItems(KittiRawDataset(world / "kitti", lines, 64, 64, load_truth=False), cache)
