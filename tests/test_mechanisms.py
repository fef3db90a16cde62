"""Upper bounds of the motion mask (eqs. (10)-(12)): hand counts, the synthetic world's frames, errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from umdepth.config.scene import SceneConfig
from umdepth.config.synthetic import SyntheticConfig, SyntheticKittiRawConfig
from umdepth.evaluation.mechanisms import (
    FLOW_SOURCES,
    MotionFrame,
    format_table,
    layout_frames,
    motion_mechanisms,
    moving_fraction,
)
from umdepth.evaluation.world_frames import world_frames

#: a small world whose test drive has a same-speed car close ahead (the ego lane, 8-10 m)
NEAR = SceneConfig(same_speed_gap=(8.0, 10.0))
TINY = SyntheticKittiRawConfig(
    dates=("2011_09_26",),
    drives_per_date=2,
    frames_per_drive=6,
    width=384,
    height=128,
    test_drives=1,
    stereo=False,
    lidar="none",
)


def _frame(scale: int) -> MotionFrame:
    """An 8x12 (x ``scale``) frame of a plane 10 m away: block A moves (dynamic, 6 px at 8x12), block B has a flow
    error (static, 4 px), region C is dynamic with the rigid flow (2 px). With ``scale`` 2 the camera also moves
    back 0.5 m (a rigid flow that contracts, affine in the pixel, so resizing it is exact up to the half-pixel
    shift of the grids, 0.012 px)."""
    h, w = 8 * scale, 12 * scale
    K = np.array([[10.0 * scale, 0.0, 6.0 * scale], [0.0, 10.0 * scale, 4.0 * scale], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    if scale > 1:
        T[2, 3] = 0.5
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = 10.0
    flow = np.stack([(u - K[0, 2]) * (z / (z + T[2, 3]) - 1.0), (v - K[1, 2]) * (z / (z + T[2, 3]) - 1.0)], -1)
    dynamic = np.zeros((h, w), bool)
    s = scale
    a = (slice(2 * s, 4 * s), slice(2 * s, 5 * s))
    b = (slice(5 * s, 7 * s), slice(8 * s, 10 * s))
    c = (slice(0, s), slice(0, 2 * s))
    flow[a] += (3.0 * s, 4.0 * s)  # 5 px at 8x12
    flow[b] += (-3.0 * s, 4.0 * s)
    dynamic[a] = dynamic[c] = True
    rgb = np.zeros((h, w, 3), np.uint8)
    return MotionFrame(
        name="constructed",
        rgb_t=rgb,
        rgb_s=rgb,
        flow=flow.astype(np.float32),
        depth=np.full((h, w), z, np.float32),
        dynamic=dynamic,
        K=K,
        T_source_from_target=T,
    )


@pytest.mark.parametrize("scale", [1, 2])
def test_counts_on_a_constructed_frame_match_the_hand_counts(scale):
    result = motion_mechanisms([_frame(scale)] * 2, 8, 12, flow_sources=("oracle",))
    assert [(r["flow"], r["depth_pose"], r["rule"]) for r in result["rows"]] == [
        ("oracle", "truth", "paper"),
        ("oracle", "truth", "relative"),
    ]
    for row in result["rows"]:
        # both rules mark A and B (residual 5 px, far above the rest): TP = 6, FP = 4, FN = 2 per frame
        assert (row["tp"], row["fp"], row["fn"], row["pixels"], row["n_images"]) == (12, 8, 4, 192, 2)
        assert row["precision"] == pytest.approx(0.6) and row["recall"] == pytest.approx(0.75)
        assert row["iou"] == pytest.approx(0.5)
        assert row["truth_fraction"] == pytest.approx(8 / 96) and row["pred_fraction"] == pytest.approx(10 / 96)
    assert result["moving_fraction"] == pytest.approx(8 / 96)
    assert result["flow_error"]["oracle"] == {"epe_static": 0.0, "epe_moving": 0.0}
    # a floor above the blocks' 5 px residual leaves nothing marked
    floored = motion_mechanisms([_frame(scale)], 8, 12, flow_sources=("oracle",), min_threshold=5.5)
    assert all(r["tp"] == r["fp"] == 0 and r["fn"] == 8 for r in floored["rows"])


def test_oracle_flow_with_the_relative_rule_finds_the_moving_vehicles():
    frames = world_frames(SyntheticConfig(seed=0, scene=NEAR, kitti_raw=TINY))
    assert len(frames) == TINY.frames_per_drive - 2 and frames[0].rgb_t.shape == (128, 384, 3)
    assert moving_fraction(frames) > 0.03
    result = motion_mechanisms(frames, 64, 192)
    rows = {(r["flow"], r["rule"]): r for r in result["rows"]}
    assert sorted(rows) == sorted((s, r) for s in FLOW_SOURCES for r in ("paper", "relative"))
    oracle = rows[("oracle", "relative")]
    assert oracle["iou"] > 0.85 and oracle["precision"] > 0.95  # measured 0.92 / 0.98
    assert oracle["iou"] > rows[("oracle", "paper")]["iou"]  # measured 0.82: the mean marks flow round-off too
    for row in rows.values():
        assert 0.0 <= row["iou"] <= 1.0 and row["truth_fraction"] == pytest.approx(oracle["truth_fraction"])
    assert result["flow_error"]["oracle"]["epe_static"] == 0.0
    assert 0.0 < result["flow_error"]["dis_native"]["epe_static"] < 3.0
    table = format_table(result)
    assert len(table.splitlines()) == 2 + 6 + 1 and "dis_native  truth      relative" in table


def test_layout_frames_read_what_the_renderer_gives(tmp_path):
    from umdepth.data.splits import read_split
    from umdepth.data.synthetic.truth import TruthError
    from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw

    raw = SyntheticKittiRawConfig(
        dates=("2011_09_26",), drives_per_date=2, frames_per_drive=4, width=128, height=64, test_drives=1,
        stereo=False, lidar="none",
    )  # fmt: skip
    write_kitti_raw(tmp_path / "kitti", tmp_path / "splits", raw, NEAR, seed=3, workers=0, progress=False)
    lines = read_split(tmp_path / "splits" / "test_files.txt")
    disk = layout_frames(tmp_path / "kitti", lines)
    memory = world_frames(SyntheticConfig(seed=3, scene=NEAR, kitti_raw=raw))
    assert (
        [f.name for f in disk]
        == [f.name for f in memory]
        == [
            "2011_09_26/2011_09_26_drive_0002_sync 0000000001 l",
            "2011_09_26/2011_09_26_drive_0002_sync 0000000002 l",
        ]
    )
    for a, b in zip(disk, memory):
        for key in ("rgb_t", "rgb_s", "flow", "depth", "dynamic"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
        np.testing.assert_allclose(a.K, b.K, atol=1e-9)
        # the OXTS packets round the poses (< 1 cm over a drive): the frame-to-frame pose agrees to 1e-6
        np.testing.assert_allclose(a.T_source_from_target, b.T_source_from_target, atol=1e-6)
    assert abs(a.T_source_from_target[2, 3]) > 0.3  # the camera moves forward between frames
    no_flow = dataclasses.replace(raw, truth_flow=False)
    write_kitti_raw(tmp_path / "noflow", tmp_path / "s2", no_flow, NEAR, seed=3, workers=0, progress=False)
    with pytest.raises(TruthError, match=r"0000000001.npz: the sidecar holds no flow"):
        layout_frames(tmp_path / "noflow", lines)


def test_bad_inputs_are_errors():
    frame = _frame(1)
    with pytest.raises(ValueError, match=r"frames: expected at least one frame"):
        motion_mechanisms([], 8, 12)
    with pytest.raises(ValueError, match=r"flow_sources: expected a subset of .*'oracle'.*got \['raft'\]"):
        motion_mechanisms([frame], 8, 12, flow_sources=("oracle", "raft"))
    with pytest.raises(ValueError, match=r"rules: expected a subset of \['paper', 'relative'\], got \['median'\]"):
        motion_mechanisms([frame], 8, 12, flow_sources=("oracle",), rules=("median",))
    with pytest.raises(ValueError, match="moving_fraction: no frames"):
        moving_fraction([])


def test_the_evaluation_reads_the_runs_threshold_rule():
    from umdepth.config import Params
    from umdepth.stages.evaluate import _run_flow_settings

    meta = {"config": {"objective": {"terms": ["photometric", "triplet"]}, "student_step": {}}}
    assert _run_flow_settings(meta, Params())[3:] == (None, "paper", 2.0)  # a run stored before the rule
    meta["config"]["student_step"] = {
        "motion_threshold": "relative",
        "motion_min_threshold": 0.5,
        "motion_relative_stds": 1.0,
    }
    assert _run_flow_settings(meta, Params())[3:] == (0.5, "relative", 1.0)
    meta["config"]["objective"]["terms"] = ["photometric"]
    assert _run_flow_settings(meta, Params()) is None  # no triplet term: no motion mask


def test_the_student_step_builds_its_labels_with_the_configured_rule(monkeypatch, tmp_path):
    import torch

    import umdepth.training.student_step as student_step
    from tests.test_student_step import RAW, CountingDIS, H, W, _one_batch, tiny_system, train_items
    from umdepth.config.training import StudentStepConfig
    from umdepth.data.kitti_raw import KittiRawDataset
    from umdepth.data.splits import read_split
    from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw
    from umdepth.training.flow_cache import compute_flow_cache
    from umdepth.training.loop import StepContext

    write_kitti_raw(tmp_path / "kitti", tmp_path / "splits", RAW, SceneConfig(), seed=3, workers=0, progress=False)
    lines = read_split(tmp_path / "splits" / "train_files.txt")
    flow_ds = KittiRawDataset(tmp_path / "kitti", lines, H, W, frame_ids=(0, -1, 1), load_truth=False)
    compute_flow_cache(flow_ds, CountingDIS(), tmp_path / "flow", progress=False)
    seen = []
    real = student_step.rigid_motion

    def recording(*a, **k):
        out = real(*a, **k)
        seen.append((k["rule"], k["min_threshold"], k["relative_stds"], int(out.mask.sum())))
        return out

    monkeypatch.setattr(student_step, "rigid_motion", recording)
    batch = _one_batch(train_items((tmp_path, None, lines), is_train=False))
    ctx = StepContext(0, 0, 10, False, torch.device("cpu"))
    for rule, k in (("paper", 2.0), ("relative", 2.0), ("relative", 0.0)):
        cfg = StudentStepConfig(motion_threshold=rule, motion_min_threshold=0.0, motion_relative_stds=k)
        total, _ = student_step.make_student_step(tiny_system(), step_cfg=cfg)(batch, ctx)
        assert torch.isfinite(total)
    assert [s[:3] for s in seen] == [("paper", 0.0, 2.0), ("relative", 0.0, 2.0), ("relative", 0.0, 0.0)]
    assert seen[0][3] > seen[1][3]  # the mean marks more pixels than mean + 2 std of the relative residual
    assert seen[2][3] > seen[1][3]  # and k = 0 (the relative residual's mean) more than k = 2


def test_same_speed_gap_places_the_ego_lane_vehicle_and_is_validated():
    from umdepth.data.synthetic import Rig, make_drive
    from umdepth.data.synthetic.traffic import MODE_FOLLOW
    from umdepth.schema import ConfigError, from_dict, to_dict

    for gap in ((8.0, 9.0), (30.0, 31.0)):
        drive = make_drive(SceneConfig(same_speed_gap=gap), Rig.kitti_like(96, 32), 3, seed=5)
        t = drive.world.traffic
        follow = (t.mode == MODE_FOLLOW) & (np.abs(t.lane_d) < 0.5)
        assert follow.sum() == 1 and gap[0] <= t.s_ref[follow][0] <= gap[1]
        # it moves at the ego's speed: its pose relative to the camera is the same in every frame
        moving = drive.vehicle_poses(0)[2]
        rel = [np.linalg.inv(drive.poses[i]) @ drive.vehicle_poses(i)[1][follow][0] for i in range(3)]
        assert moving[follow].all() and np.allclose(rel[0][:3, 3], rel[2][:3, 3], atol=0.05)
    with pytest.raises(ConfigError, match=r"same_speed_gap: expected \(min, max\) with min <= max"):
        from_dict(SceneConfig, {**to_dict(SceneConfig()), "same_speed_gap": [16.0, 8.0]})
    with pytest.raises(ConfigError, match="same_speed_gap"):
        from_dict(SceneConfig, {**to_dict(SceneConfig()), "same_speed_gap": [5.0, 8.0]})  # would touch the ego


def test_world_frames_of_the_training_drives_leave_the_test_drive_out():
    syn = SyntheticConfig(seed=0, scene=NEAR, kitti_raw=TINY)
    train = world_frames(syn, split="train", max_frames=2)
    assert [f.name for f in train] == [
        "2011_09_26/2011_09_26_drive_0001_sync 0000000001 l",
        "2011_09_26/2011_09_26_drive_0001_sync 0000000002 l",
    ]
    assert all("drive_0002" in f.name for f in world_frames(syn, max_frames=1))  # the test drive
    np.testing.assert_array_equal(train[1].rgb_s, train[0].rgb_t)  # frame t-1 of line 2 is line 1's frame
    with pytest.raises(ValueError, match=r"world_frames: split: expected 'test' or 'train', got 'val'"):
        world_frames(syn, split="val")


# ---- the evaluation's mechanism metrics ------------------------------------------------------------------------


class _Items:
    """A stand-in test split: network-size tensors (as the loaders give them), raw frames and sidecar paths."""

    def __init__(self, root, lines, h, w):
        import torch

        self.root, self.lines, self.h, self.w = root, lines, h, w
        K = torch.eye(4)
        K[0, 0], K[1, 1], K[0, 2], K[1, 2] = 10.0, 10.0, w / 2, h / 2
        self.K = K
        g = torch.Generator().manual_seed(0)
        self.colors = [torch.rand(2, 3, h, w, generator=g) for _ in lines]

    def __len__(self):
        return len(self.lines)

    def __getitem__(self, i):
        import torch

        return {
            ("color", 0, 0): self.colors[i][0],
            ("color", -1, 0): self.colors[i][1],
            ("K", 0): self.K,
            ("inv_K", 0): torch.linalg.inv(self.K),
            ("valid", -1): torch.tensor(True),
        }

    def load_frames(self, i):
        rgb = [(c.permute(1, 2, 0).numpy() * 255).astype(np.uint8) for c in self.colors[i]]
        return {0: rgb[0], -1: rgb[1]}, {}


def test_predict_split_returns_d_pre_equal_to_the_output_outside_m_u():
    """Eq. (22): D = M_u D_post + (1 - M_u) D_pre, so 1 / D_pre is the output's disparity outside M_u exactly; with a
    refiner that is not the identity (its zero-initialised last conv set to random weights, and so the
    uncertainty head's) it differs inside."""
    import torch

    from tests.test_student_step import tiny_system
    from umdepth.stages.evaluate import predict_split

    system = tiny_system().eval()
    heads = system.student.decoder.heads["0"]
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():  # both start constant: sigma^2 flat (M_u empty) and D_post = D_pre
        for conv in (heads.refiner.residual[-1].pointwise, heads.uncertainty.out.conv):
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g))
    ds = _Items(None, [None, None, None], 64, 64)
    pred = predict_split(system, ds, "student", batch_size=2, device=torch.device("cpu"))
    assert pred.disp.shape == pred.disp_pre.shape == pred.refine_mask.shape == pred.variance.shape == (3, 64, 64)
    m = pred.refine_mask
    assert 0.15 < m.mean() < 0.25  # the top 20 % of sigma^2 (eq. (20))
    assert np.array_equal(pred.disp[~m], pred.disp_pre[~m])
    assert not np.allclose(pred.disp[m], pred.disp_pre[m])


def _sidecar(path, h, w, flow=None):
    from types import SimpleNamespace

    from umdepth.data.synthetic.truth import save_frame_truth

    frame = SimpleNamespace(
        depth=np.full((h, w), 10.0, np.float32),
        sky=np.zeros((h, w), bool),
        dynamic=np.zeros((h, w), bool),
        textureless=np.zeros((h, w), bool),
        instance=np.zeros((h, w), np.int32),
    )
    save_frame_truth(path, frame, flow, None if flow is None else np.ones((h, w), bool))


def test_the_evaluation_scores_m_flow_with_the_runs_flow_and_the_oracle_flow(monkeypatch, tmp_path):
    """A static camera before a plane (rigid flow 0, tests.test_report_figures' stand-in system); the true flow
    moves a 4 x 6 patch of the 16 x 24 render by 10 px (5 px at the network's 8 x 12), the run's provider sees
    no motion. Under the paper rule (tau = the mean residual) the oracle flow finds exactly the patch, the run's
    flow nothing; a sidecar without flow leaves the oracle out and says why."""
    import torch

    import umdepth.models.flow as flow_module
    import umdepth.stages.evaluate as evaluate
    from tests.test_report_figures import _System
    from umdepth.config import Params
    from umdepth.data.splits import SplitLine
    from umdepth.data.synthetic.truth import kitti_truth_path

    h, w, H, W = 8, 12, 16, 24
    lines = [SplitLine("2011_09_26/drive_0001_sync", f, "l") for f in (1, 2)]
    true_flow = np.zeros((H, W, 2), np.float32)
    true_flow[4:8, 6:12, 0] = 10.0
    for ln in lines:
        _sidecar(kitti_truth_path(tmp_path, ln.folder, ln.frame), H, W, true_flow)
    dynamic = np.zeros((2, H, W), bool)
    dynamic[:, 4:8, 6:18] = True  # the patch and, right of it, 4 x 6 moving pixels the flow misses
    monkeypatch.setattr(evaluate, "kitti_split_dataset", lambda *a, **k: _Items(tmp_path, lines, h, w))
    monkeypatch.setattr(flow_module, "build_flow_provider", lambda cfg: lambda a, b: np.zeros((*a.shape[:2], 2)))
    meta = {"config": {"objective": {"terms": ["triplet"]}, "student_step": {"motion_threshold": "paper"}}}
    src = type("Src", (), {"artifact": "student@seed0", "dataset": "kitti"})()
    args = (Params(), src, _System(h, w), meta, 2, h, w, torch.device("cpu"))
    arrays, agreement, sources = evaluate._motion_arrays(*args, dynamic)
    assert sources["run"] is agreement and agreement["tp"] == 0 and agreement["fn"] == 2 * 12
    oracle = sources["oracle"]
    assert (oracle["tp"], oracle["fp"], oracle["fn"]) == (2 * 6, 0, 2 * 6)
    assert (oracle["precision"], oracle["recall"], oracle["iou"]) == (1.0, 0.5, 0.5)
    assert oracle["rule"] == "paper" and oracle["flow_provider"] == "truth"
    # no calibration or OXTS in this stand-in layout: the true-geometry bound is left out, naming the file
    assert sorted(sources["skipped"]) == ["truth_oracle", "truth_run"] and "truth_run" not in sources
    assert "calib_cam_to_cam.txt" in sources["skipped"]["truth_oracle"]
    assert arrays["motion_mask"].shape == arrays["truth_dynamic"].shape == (2, h, w)
    _sidecar(kitti_truth_path(tmp_path, lines[1].folder, lines[1].frame), H, W)  # no flow to frame -1
    _, _, sources = evaluate._motion_arrays(*args, dynamic)
    assert "oracle" not in sources and "no flow to the previous frame" in sources["skipped"]["oracle"]
    assert evaluate._motion_arrays(*args, None)[2] == {}  # no truth: nothing to score against
    stored, _, _ = evaluate._motion_arrays(*args, dynamic, keep=1)  # scored on 2 items, maps of the first kept
    assert stored["motion_mask"].shape == stored["truth_dynamic"].shape == (1, h, w)


def test_the_true_geometry_bound_of_the_run_flow_and_the_oracle_flow(tmp_path):
    """On a written layout (calibration, OXTS, sidecars) the evaluation's bound is motion_mechanisms' rows for the
    run's DIS resolution and the oracle under the run's rule; another provider leaves the run flow out."""
    from types import SimpleNamespace

    from umdepth.data.splits import read_split
    from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw
    from umdepth.models.flow.base import FlowConfig
    from umdepth.stages.evaluate import _truth_frames, _truth_geometry_bound
    from umdepth.training.flow_cache import resize_flow

    write_kitti_raw(tmp_path / "kitti", tmp_path / "splits", TINY, NEAR, seed=0, workers=0, progress=False)
    ds = SimpleNamespace(lines=read_split(tmp_path / "splits" / "test_files.txt"), root=tmp_path / "kitti")
    n = len(ds.lines)
    frames, why = _truth_frames(ds, n)
    assert why == "" and len(frames) == n
    bound, skipped = _truth_geometry_bound(frames, why, 64, 192, FlowConfig(), "native", -1, None, "relative", 1.0)
    assert skipped == {} and sorted(bound) == ["truth_oracle", "truth_run"]
    direct = motion_mechanisms(frames, 64, 192, flow_sources=("dis_native", "oracle"), rules=("relative",),
                               relative_stds=1.0)  # fmt: skip
    by_flow = {r["flow"]: r for r in direct["rows"]}
    for name, flow in (("truth_run", "dis_native"), ("truth_oracle", "oracle")):
        assert bound[name]["iou"] == by_flow[flow]["iou"] and bound[name]["tp"] == by_flow[flow]["tp"]
        assert bound[name]["depth_pose"] == "truth" and bound[name]["n_images"] == n
    assert bound["truth_oracle"]["iou"] > 0.5 and bound["truth_oracle"]["flow_epe_static"] == 0.0
    assert bound["truth_oracle"]["iou"] > bound["truth_run"]["iou"]
    # the run's flow as the evaluation computed it is used as it is, not computed again
    given = np.stack([resize_flow(f.flow, 64, 192) for f in frames])  # the true flow as the run's
    reused, _ = _truth_geometry_bound(frames, why, 64, 192, FlowConfig(), "native", -1, None, "relative", 1.0, given)
    assert reused["truth_run"]["iou"] == reused["truth_oracle"]["iou"] and reused["truth_run"]["flow_epe_static"] == 0
    with pytest.raises(ValueError, match=r"flows\['dis_native'\]: expected shape"):
        motion_mechanisms(frames, 64, 192, flow_sources=("dis_native",), flows={"dis_native": given[:, :8]})
    oracle_cfg = FlowConfig(method="oracle")
    other, skipped = _truth_geometry_bound(frames, why, 64, 192, oracle_cfg, "native", -1, None, "relative", 1.0)
    assert sorted(other) == ["truth_oracle"] and "DIS flow only" in skipped["truth_run"]
    assert _truth_geometry_bound(frames, why, 64, 192, FlowConfig(), "native", 1, None, "paper", 2.0)[0] == {}
    missing, why = _truth_frames(SimpleNamespace(lines=ds.lines, root=tmp_path / "nowhere"), n)
    assert missing is None and "could not be read" in why and "nowhere" in why
    assert _truth_geometry_bound(missing, why, 64, 192, FlowConfig(), "native", -1, None, "paper", 2.0)[1] == {
        "truth_run": why,
        "truth_oracle": why,
    }


def test_comoving_mask_marks_the_moving_pixels_whose_flow_is_the_flow_at_infinity():
    """Camera turning about its y axis and driving forward: a static plane has parallax, a moving block whose true
    flow equals K R K^-1 p - p is co-moving, a moving block with other flow is not, static pixels never are."""
    from umdepth.evaluation.mechanisms import comoving_mask, infinite_depth_flow

    h, w = 16, 24
    K = np.array([[20.0, 0.0, 12.0], [0.0, 20.0, 8.0], [0.0, 0.0, 1.0]])
    a = np.deg2rad(2.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]]
    T[2, 3] = -1.0
    inf_flow = infinite_depth_flow(K, T, h, w)
    # closed form at the principal point: u' = cx + fx tan(a), v' = cy
    assert inf_flow[8, 12, 0] == pytest.approx(20.0 * np.tan(a), abs=1e-4) and inf_flow[8, 12, 1] == pytest.approx(0)
    pure_rotation = T.copy()
    pure_rotation[:3, 3] = 0.0
    np.testing.assert_allclose(infinite_depth_flow(K, pure_rotation, h, w), inf_flow, atol=1e-6)
    flow = inf_flow + 3.0  # the static plane: parallax on top of the rotation
    dynamic = np.zeros((h, w), bool)
    dynamic[2:6, 2:8] = dynamic[10:14, 14:20] = True
    flow[2:6, 2:8] = inf_flow[2:6, 2:8] + 0.5  # keeps its distance (within 1 px)
    frame = MotionFrame("t", np.zeros((h, w, 3), np.uint8), np.zeros((h, w, 3), np.uint8), flow.astype(np.float32),
                        np.full((h, w), 10.0, np.float32), dynamic, K, T)  # fmt: skip
    m = comoving_mask(frame)
    expected = np.zeros((h, w), bool)
    expected[2:6, 2:8] = True
    np.testing.assert_array_equal(m, expected)
    assert not comoving_mask(frame, max_px=0.5).any()  # the block's gap is 0.707 px


def test_the_oracle_flow_is_skipped_with_a_reason_for_cityscapes_split_lines(tmp_path):
    from types import SimpleNamespace

    from umdepth.data.splits import CityscapesSplitLine
    from umdepth.stages.evaluate import _oracle_flow

    line = CityscapesSplitLine(*(["berlin"] + [0] * (len(CityscapesSplitLine._fields) - 1)))
    flow, why = _oracle_flow(SimpleNamespace(lines=[line], root=tmp_path), 0, -1, 32, 64)
    assert flow is None and "KITTI-raw split lines" in why
