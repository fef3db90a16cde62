"""The full UM-Depth student step on a tiny synthetic world: loss goes down, every term is logged and
finite, an ablation never computes its removed term, the freeze stops teacher/pose (and the depth
range) while the student trains, the flow comes from the cache, teacher init from the teacher run,
training-time validation = the evaluation protocol, and the Cityscapes wiring (lookup = frame - 2)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

import umdepth.losses.objective as objective_module
import umdepth.training.student_step as student_step
from umdepth.config import load_params
from umdepth.config.sections import VariantConfig
from umdepth.data.augment import AugmentConfig
from umdepth.data.cityscapes import CityscapesDataset
from umdepth.data.kitti_raw import KittiRawDataset
from umdepth.data.splits import read_split
from umdepth.data.synthetic.config import SyntheticCityscapesConfig, SyntheticKittiRawConfig
from umdepth.data.synthetic.scene_config import SceneConfig
from umdepth.data.synthetic.write_cityscapes import write_cityscapes
from umdepth.data.synthetic.write_kitti_raw import write_kitti_raw
from umdepth.evaluation import depth_eval_config, evaluate_depth
from umdepth.inference.predict import DepthPredictor
from umdepth.losses import ObjectiveConfig, ObjectiveInputs, build_objective
from umdepth.models.build import (
    CostVolumeConfig,
    PoseConfig,
    StudentConfig,
    TeacherConfig,
    build_pose,
    build_teacher,
    with_overrides,
)
from umdepth.models.encoders import EncoderConfig
from umdepth.models.flow import FlowProvider
from umdepth.models.pbu_hrnet import PBUHRNetConfig
from umdepth.models.pose import pose_source_from_target
from umdepth.schema import ConfigError, from_dict
from umdepth.training import TrainConfig, seed_everything, train
from umdepth.training.checkpoint import CheckpointError, save_weights
from umdepth.training.flow_cache import FlowCache, compute_flow_cache
from umdepth.training.loop import StepContext, StepEnd
from umdepth.training.student_step import (
    MatchingAugmentationConfig,
    StudentItems,
    StudentStepConfig,
    make_student_step,
)
from umdepth.training.student_system import build_student_system, init_from_teacher_run
from umdepth.training.teacher_step import TeacherSystem
from umdepth.training.validation import ValidationConfig, make_depth_validator, student_disparity

#: the Table IV rows and the baseline as params.yaml defines them (its ``ablations`` / ``baselines``)
PARAMS = load_params(Path(__file__).resolve().parents[1] / "params.yaml")


def run_variant(run: str) -> VariantConfig:
    """``full`` (the UM-Depth student), an ``ablations`` row, or ``manydepth`` (the baseline)."""
    if run == "full":
        return VariantConfig()
    return PARAMS.baselines.manydepth if run == "manydepth" else PARAMS.ablations[run]


def run_objective(run: str) -> ObjectiveConfig:
    return run_variant(run).objective_config(ObjectiveConfig())


H, W = 64, 64  # the smallest size whose stride-32 level (2 x 2) the reflection padding accepts
RAW = SyntheticKittiRawConfig(dates=("2011_09_26",), drives_per_date=2, frames_per_drive=5, width=128, height=64,
                              test_drives=1, val_fraction=0.0, stereo=False, lidar="none", truth="test",
                              truth_flow=False)  # fmt: skip
CITY = SyntheticCityscapesConfig(train_cities=("aachen",), val_cities=("frankfurt",), test_cities=("berlin",),
                                 sequences_per_city=1, frames_per_sequence=5, annotated_frame=2, width=128,
                                 height=64)  # fmt: skip
NO_MATCHING = MatchingAugmentationConfig(static_camera_prob=0.0, zero_cost_volume_prob=0.0)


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


def tiny_configs(decoder: str = "pbu_hrnet") -> tuple[TeacherConfig, PoseConfig, StudentConfig]:
    teacher = TeacherConfig(encoder=EncoderConfig(name="resnet18", width=0.0625), decoder_channels=(4, 4, 8, 8, 16))
    pose = PoseConfig(encoder=EncoderConfig(name="resnet18", width=0.0625, num_input_images=2), hidden_channels=8)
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
        plain_channels=(4, 4, 8, 8, 16),
        cost_volume=CostVolumeConfig(num_depth_bins=8),
    )
    if decoder == "plain":
        student = with_overrides(student, {**run_variant("manydepth").overrides(), "encoder.width": 0.0625})
    return teacher, pose, student


def tiny_system(decoder: str = "pbu_hrnet"):
    seed_everything(0)
    return build_student_system(*tiny_configs(decoder))


class CountingDIS(FlowProvider):
    """DIS-like stand-in that counts its calls (and returns a smooth, image-dependent flow)."""

    name = "counting"

    def __init__(self) -> None:
        self.calls = 0

    def compute(self, img_t, img_ref, frames):
        self.calls += 1
        h, w = img_t.shape[:2]
        shift = float(np.mean(img_t.astype(np.float32) - img_ref.astype(np.float32))) / 8.0
        return np.stack([np.full((h, w), 1.0 + shift), np.linspace(-1.0, 1.0, w)[None].repeat(h, 0)], axis=-1)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("student_world")
    write_kitti_raw(base / "kitti", base / "splits", RAW, SceneConfig(), seed=3, workers=0, progress=False)
    provider = CountingDIS()
    train_lines = read_split(base / "splits" / "train_files.txt")
    flow_ds = KittiRawDataset(base / "kitti", train_lines, H, W, frame_ids=(0, -1, 1), load_truth=False)
    compute_flow_cache(flow_ds, provider, base / "flow", progress=False)
    return base, provider, train_lines


def train_items(
    world, *, is_train: bool, matching: MatchingAugmentationConfig = MatchingAugmentationConfig(), lines=None
) -> StudentItems:
    base, _, train_lines = world
    ds = KittiRawDataset(
        base / "kitti", lines or train_lines, H, W, frame_ids=(0, -1, 1), is_train=is_train, seed=0, load_truth=False
    )
    return StudentItems(ds, FlowCache(base / "flow", height=H, width=W), seed=0, matching=matching)


def run_cfg(**kw) -> TrainConfig:
    values = dict(
        epochs=1, batch_size=2, lr=1e-3, threads=1, device="cpu", progress=False, log_every=1, checkpoint_every=1000
    )
    values.update(kw)
    return TrainConfig(**values)


def test_fixed_batch_loss_goes_down_and_every_term_is_logged(world, tmp_path):
    system = tiny_system()
    items = train_items(world, is_train=False, matching=NO_MATCHING, lines=world[2][:2])  # one fixed batch of 2
    ends: list[StepEnd] = []
    train(
        system,
        make_student_step(system),
        items,
        run_cfg(steps_per_epoch=12, freeze_at=None),
        tmp_path,
        stage="train_student",
        callbacks=[ends.append],
    )
    expected = (
        set(run_variant("full").terms)
        | {"teacher/photometric", "teacher/smoothness"}
        | set(objective_module.UNCERTAINTY_STATISTICS)
    )
    assert all(set(e.terms) == expected for e in ends)
    assert all(np.isfinite(v) for e in ends for v in e.terms.values())
    assert ends[-1].loss < 0.8 * ends[0].loss
    assert ends[-1].terms["consistency"] < ends[0].terms["consistency"]
    assert ends[-1].terms["teacher/photometric"] < ends[0].terms["teacher/photometric"]


def test_bf16_channels_last_training_stays_finite_and_learns(world, tmp_path):
    """The paper profile's switches (bf16 autocast + channels_last) through the real loop: every term finite,
    the weights finite and the loss down (the refiner's dilated convs had a broken bf16 weight gradient
    in torch 2.13's dilated kernel: NaN from step 2; they now run as sub-grid convs)."""
    system = tiny_system()
    items = train_items(world, is_train=False, matching=NO_MATCHING, lines=world[2][:2])
    ends: list[StepEnd] = []
    cfg = run_cfg(steps_per_epoch=8, freeze_at=None, precision="bf16", channels_last=True)
    train(system, make_student_step(system), items, cfg, tmp_path, stage="train_student", callbacks=[ends.append])
    assert len(ends) == 8 and all(np.isfinite(v) for e in ends for v in e.terms.values())
    assert all(torch.isfinite(q).all() for q in system.parameters())
    assert ends[-1].loss < ends[0].loss


def test_freeze_stops_teacher_pose_and_range_and_flow_is_read_from_the_cache(world, tmp_path):
    system = tiny_system()
    items = train_items(world, is_train=True)
    calls_before = world[1].calls
    snapshot: dict[str, dict[str, torch.Tensor]] = {}
    ends: list[StepEnd] = []

    def at_freeze(end: StepEnd) -> None:
        ends.append(end)
        if end.step == 4:  # 4 steps done; freeze_at 0.5 of 8 freezes from the 5th step on
            snapshot.update(
                {
                    n: {k: v.clone() for k, v in getattr(system, n).state_dict().items()}
                    for n in ("teacher", "pose", "student")
                }
            )
            snapshot["range"] = {
                "min": system.student.depth_range.min_depth.clone(),
                "max": system.student.depth_range.max_depth.clone(),
            }

    train(
        system,
        make_student_step(system),
        items,
        run_cfg(steps_per_epoch=8, freeze_at=0.5),
        tmp_path,
        stage="train_student",
        callbacks=[at_freeze],
    )
    for name in ("teacher", "pose"):
        now = getattr(system, name).state_dict()
        assert all(torch.equal(now[k], v) for k, v in snapshot[name].items()), name  # weights and BN statistics
    assert any(not torch.equal(system.student.state_dict()[k], v) for k, v in snapshot["student"].items())
    assert (
        system.teacher_frozen and not system.teacher.training and not system.pose.training and system.student.training
    )
    assert torch.equal(system.student.depth_range.min_depth, snapshot["range"]["min"])
    assert torch.equal(system.student.depth_range.max_depth, snapshot["range"]["max"])
    assert all("teacher/photometric" in e.terms for e in ends[:4]) and all(
        "teacher/photometric" not in e.terms for e in ends[4:]
    )
    # the flow was read from the cache for every item, never recomputed
    assert items.cache.reads == 8 * 2 and world[1].calls == calls_before


def _one_batch(items: StudentItems, n: int = 2) -> dict:
    return default_collate([items[i] for i in range(n)])


def _grads(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: p.grad.clone() for n, p in module.named_parameters() if p.grad is not None}


def test_student_loss_never_trains_the_pose_net(world):
    """ManyDepth detaches the poses of the multi-frame loss: before the freeze, the pose net (and the
    teacher) get exactly the gradient of the teacher's own objective, nothing from the student's."""
    system = tiny_system()
    batch = _one_batch(train_items(world, is_train=False, matching=NO_MATCHING))
    teacher_cfg = ObjectiveConfig.teacher(automask_noise=0.0)  # no RNG draw: the reference is bit-comparable
    total, terms = make_student_step(system, teacher_objective_cfg=teacher_cfg)(
        batch, StepContext(0, 0, 10, False, torch.device("cpu"))
    )
    assert "teacher/photometric" in terms
    total.backward()
    got_pose, got_teacher = _grads(system.pose), _grads(system.teacher)
    assert got_pose and any(g.abs().sum() > 0 for g in got_pose.values())
    system.zero_grad(set_to_none=True)

    # reference: the teacher objective alone, on the same forward passes
    aug = {f: batch[("color_aug", f, 0)] for f in (0, -1, 1)}
    teacher_out = system.teacher(aug[0])
    poses = {f: pose_source_from_target(system.pose, aug[0], aug[f], f) for f in (-1, 1)}
    ref, _ = build_objective(teacher_cfg)(ObjectiveInputs(
        target=batch[("color", 0, 0)], sources={f: batch[("color", f, 0)] for f in (-1, 1)}, poses=poses,
        K=batch[("K", 0)], inv_K=batch[("inv_K", 0)],
        depth={s: teacher_out[s].depth for s in teacher_cfg.scales},
        disp={s: teacher_out[s].disp for s in teacher_cfg.scales},
    ))  # fmt: skip
    ref.backward()
    want_pose, want_teacher = _grads(system.pose), _grads(system.teacher)
    assert got_pose.keys() == want_pose.keys() and got_teacher.keys() == want_teacher.keys()
    for name in want_pose:
        torch.testing.assert_close(got_pose[name], want_pose[name], rtol=1e-5, atol=1e-8, msg=f"pose {name}")
    for name in want_teacher:
        torch.testing.assert_close(got_teacher[name], want_teacher[name], rtol=1e-5, atol=1e-8, msg=f"teacher {name}")


def test_step_distils_the_pixels_the_cost_volume_did_not_observe(world, monkeypatch):
    """M of eq. (7) gets the cost volume's confidence (ManyDepth): the border the matching cannot see
    is distilled from the teacher, not trusted with the arg-min over no observed hypothesis."""
    system = tiny_system()
    seen = {}
    real_mask = objective_module.consistency_mask

    def recording_mask(*a, **k):
        seen["confidence"] = k.get("confidence")
        seen["mask"] = real_mask(*a, **k)
        return seen["mask"]

    monkeypatch.setattr(objective_module, "consistency_mask", recording_mask)
    batch = _one_batch(train_items(world, is_train=False, matching=NO_MATCHING))
    make_student_step(system, run_objective("no_flow"))(batch, StepContext(0, 0, 10, True, torch.device("cpu")))
    conf = seen["confidence"]
    assert conf is not None and conf.shape == (2, 1, H // 4, W // 4)
    assert not conf[..., :2, :].any() and not conf[..., :, :2].any()  # the 2-px border at H/4 is never observed
    assert seen["mask"][..., : 2 * 4, :].all() and seen["mask"][..., :, : 2 * 4].all()  # ... so M = 1 there


def test_static_camera_items_match_against_the_unaugmented_current_frame(world, monkeypatch):
    """ManyDepth overwrites a static-camera item's lookup with ``("color", 0, 0)`` (no colour jitter), while
    the current frame enters the student colour-jittered."""
    system = tiny_system()
    seen = {}
    real_forward = system.student.forward

    def recording_forward(*a, **k):
        seen.update(args=a, kwargs=k)
        return real_forward(*a, **k)

    monkeypatch.setattr(system.student, "forward", recording_forward)
    base, _, lines = world
    jitter = AugmentConfig(colour_prob=1.0, flip_prob=0.0)
    ds = KittiRawDataset(
        base / "kitti", lines, H, W, frame_ids=(0, -1, 1), is_train=True, augment=jitter, seed=0, load_truth=False
    )
    batch = _one_batch(
        StudentItems(ds, None, matching=MatchingAugmentationConfig(static_camera_prob=1.0, zero_cost_volume_prob=0.0))
    )
    assert not torch.equal(batch[("color", 0, 0)], batch[("color_aug", 0, 0)])  # the items are colour-jittered
    make_student_step(system, run_objective("no_flow"))(batch, StepContext(0, 0, 10, True, torch.device("cpu")))
    assert seen["kwargs"]["static_camera"].all()
    assert torch.equal(seen["args"][0], batch[("color_aug", 0, 0)]) and torch.equal(
        seen["kwargs"]["static_lookup"], batch[("color", 0, 0)]
    )


def test_ablation_without_triplet_never_computes_it_or_the_motion_mask(world, monkeypatch):
    system = tiny_system()
    calls = {"triplet": 0, "motion": 0}
    real_triplet, real_motion = objective_module.multiscale_triplet_loss, student_step.rigid_motion

    def counting_triplet(*a, **k):
        calls["triplet"] += 1
        return real_triplet(*a, **k)

    def counting_motion(*a, **k):
        calls["motion"] += 1
        return real_motion(*a, **k)

    monkeypatch.setattr(objective_module, "multiscale_triplet_loss", counting_triplet)
    monkeypatch.setattr(student_step, "rigid_motion", counting_motion)
    ctx = StepContext(0, 0, 10, False, torch.device("cpu"))
    base, _, lines = world
    no_flow = StudentItems(KittiRawDataset(base / "kitti", lines, H, W, load_truth=False), None, matching=NO_MATCHING)
    total, terms = make_student_step(system, run_objective("no_flow"))(_one_batch(no_flow), ctx)
    assert set(terms) == set(run_variant("no_flow").terms) | {"teacher/photometric", "teacher/smoothness"} | set(
        objective_module.UNCERTAINTY_STATISTICS
    )
    assert calls == {"triplet": 0, "motion": 0} and torch.isfinite(total)
    with pytest.raises(KeyError, match="cached optical flow"):  # the full objective needs the flow keys
        make_student_step(system)(_one_batch(no_flow), ctx)
    make_student_step(system)(_one_batch(train_items(world, is_train=False)), ctx)
    assert calls == {"triplet": 1, "motion": 1}  # the counters do see the full objective's calls


def test_manydepth_baseline_step_and_model_objective_mismatch(world):
    system = tiny_system("plain")
    ctx = StepContext(0, 0, 10, True, torch.device("cpu"))  # after the freeze: no teacher terms
    total, terms = make_student_step(system, run_objective("manydepth"))(
        _one_batch(train_items(world, is_train=False)), ctx
    )
    assert set(terms) == {"photometric", "smoothness", "consistency"} and torch.isfinite(total) and total.requires_grad
    with pytest.raises(ConfigError, match="uncertainty head"):
        make_student_step(system, run_objective("full"))
    with pytest.raises(ConfigError, match="terms"):
        from_dict(VariantConfig, {"terms": ["everything"]})
    with pytest.raises(ConfigError, match="flow_source"):
        make_student_step(system, run_objective("manydepth"), step_cfg=StudentStepConfig(source_ids=(1,)))


@pytest.mark.parametrize("run", ["full", "manydepth"])
def test_consistency_target_per_scale_follows_the_run(world, monkeypatch, run):
    """The ManyDepth-like baseline compares the student's scale-s depth with the teacher's scale-s depth
    (ManyDepth); the UM-Depth student with the one full-resolution teacher map (the paper's eq. (8))."""
    system = tiny_system("plain" if run == "manydepth" else "pbu_hrnet")
    objective_cfg = run_objective(run)
    assert objective_cfg.consistency_teacher == ("same_scale" if run == "manydepth" else "scale0")
    seen: list[torch.Tensor] = []
    real_loss = objective_module.consistency_loss
    monkeypatch.setattr(objective_module, "consistency_loss", lambda d, t, m: seen.append(t) or real_loss(d, t, m))
    objective_cfg = dataclasses.replace(objective_cfg, terms=("photometric", "consistency"))
    batch = _one_batch(train_items(world, is_train=False, matching=NO_MATCHING))
    make_student_step(system, objective_cfg)(batch, StepContext(0, 0, 10, True, torch.device("cpu")))
    with torch.no_grad():
        teacher = system.teacher(batch[("color_aug", 0, 0)])
    assert len(seen) == 4
    for s, t in enumerate(seen):
        want = teacher[s if run == "manydepth" else 0].depth
        want = (
            1.0 / torch.nn.functional.interpolate(1.0 / want, size=(H, W), mode="bilinear")
            if want.shape[-2:] != (H, W)
            else want
        )
        torch.testing.assert_close(t, want, msg=f"scale {s}")


def test_pipeline_baseline_objective_is_manydepths():
    from umdepth.stages.sections import BaselinesSection, default_ablations

    assert BaselinesSection().manydepth.objective_config(ObjectiveConfig()).consistency_teacher == "same_scale"
    assert all(
        v.objective_config(ObjectiveConfig()).consistency_teacher == "scale0" for v in default_ablations().values()
    )
    variant = BaselinesSection().manydepth
    with pytest.raises(ConfigError, match="consistency_teacher"):
        dataclasses.replace(variant, objective={"consistency_teacher": "per_pixel"}).objective_config(ObjectiveConfig())
    with pytest.raises(ConfigError, match="objective.terms"):
        dataclasses.replace(variant, objective={"terms": ["photometric"]}).objective_config(ObjectiveConfig())


def test_matching_flags_are_a_function_of_the_item_seed_with_paper_rates():
    cfg = MatchingAugmentationConfig()
    draws = [student_step.matching_flags(7, e, i, cfg) for e in range(4) for i in range(1000)]
    assert draws == [student_step.matching_flags(7, e, i, cfg) for e in range(4) for i in range(1000)]
    static = np.mean([s for s, _ in draws])
    zero = np.mean([z for _, z in draws])
    assert abs(static - 0.25) < 0.03 and abs(zero - 0.25) < 0.03 and not any(s and z for s, z in draws)
    assert draws[:1000] != draws[1000:2000]  # another epoch, other flags
    with pytest.raises(ConfigError, match="sum to <= 1"):
        MatchingAugmentationConfig(0.6, 0.6).validate()


def test_teacher_and_pose_initialise_from_the_teacher_run(tmp_path):
    t_cfg, p_cfg, _ = tiny_configs()
    seed_everything(1)
    teacher_run = TeacherSystem(build_teacher(t_cfg), build_pose(p_cfg))
    save_weights(tmp_path / "model.pt", teacher_run.state_dict(), {"stage": "train_teacher"})
    system = tiny_system()
    meta = init_from_teacher_run(system, tmp_path / "model.pt")
    assert meta["stage"] == "train_teacher"
    assert all(
        torch.equal(a, b) for a, b in zip(system.teacher.state_dict().values(), teacher_run.depth.state_dict().values())
    )
    assert all(
        torch.equal(a, b) for a, b in zip(system.pose.state_dict().values(), teacher_run.pose.state_dict().values())
    )
    with pytest.raises(FileNotFoundError, match="train_teacher"):
        init_from_teacher_run(system, tmp_path / "missing.pt")
    wider = TeacherSystem(
        build_teacher(dataclasses.replace(t_cfg, decoder_channels=(8, 8, 8, 8, 16))), build_pose(p_cfg)
    )
    save_weights(tmp_path / "wider.pt", wider.state_dict(), {})
    with pytest.raises(CheckpointError, match="teacher weights do not fit"):
        init_from_teacher_run(system, tmp_path / "wider.pt")


def test_validation_is_the_evaluation_protocol(world):
    base, _, _ = world
    system = tiny_system().eval()
    val = KittiRawDataset(
        base / "kitti", read_split(base / "splits" / "test_files.txt"), H, W, frame_ids=(0, -1), load_truth=True
    )
    cfg = ValidationConfig(protocol="dense", gt_key="truth_depth", batch_size=2)
    metrics = make_depth_validator(val, cfg)(system, 0)
    with torch.no_grad():
        batch = default_collate([{k: v for k, v in val[i].items() if k != "name"} for i in range(len(val))])
        disp = student_disparity(system, batch).numpy()[:, 0]
    expected = evaluate_depth(
        [val[i]["truth_depth"][0].numpy() for i in range(len(val))], disp, depth_eval_config("dense")
    )
    assert metrics["n_images"] == len(val) and np.isfinite(metrics["abs_rel"])
    for k, v in expected.metrics.items():
        assert metrics[k] == pytest.approx(v, rel=1e-6)
    with pytest.raises(KeyError, match="no GT key 'depth_gt'"):
        make_depth_validator(val, ValidationConfig(protocol="dense"))(system, 0)


def test_cityscapes_wiring_lookup_is_frame_minus_two(tmp_path):
    write_cityscapes(tmp_path / "cs", tmp_path / "cs_splits", CITY, SceneConfig(), seed=3, workers=0, progress=False)
    ds = CityscapesDataset(tmp_path / "cs", "train", H, W, frame_ids=(0, -1, 1), frame_stride=2, is_train=True, seed=0)
    assert ds.frame_path(0, -1).name.split("_")[2] == f"{int(ds.frame_path(0, 0).name.split('_')[2]) - 2:06d}"
    provider = CountingDIS()
    compute_flow_cache(
        CityscapesDataset(tmp_path / "cs", "train", H, W, frame_ids=(0, -1, 1), frame_stride=2),
        provider,
        tmp_path / "flow",
        progress=False,
    )
    assert provider.calls == len(ds)


def test_the_cityscapes_stage_trains_from_its_prepared_folders_and_writes_a_predictable_model(tmp_path, monkeypatch):
    """train_cityscapes through the stage's own path (prepare, flow cache, student run), in a fresh
    repository folder: its model.pt carries the model description `umdepth predict` rebuilds the student from."""
    from umdepth.commands.prepare_cmd import run_prepare
    from umdepth.config import profile_params, render_params_yaml
    from umdepth.stages.flow import run_prepare_flow
    from umdepth.stages.train import run_train_cityscapes

    (tmp_path / ".dvc").mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("UMDEPTH_REPO_ROOT", str(tmp_path))
    overrides = [
        "tracking.enabled=false",
        "training.cityscapes.init_from_teacher=false",
        "training.cityscapes.init_student_from_kitti=false",
        "training.cityscapes.train.max_steps=2",
    ]
    params = profile_params("smoke", Path(__file__).resolve().parents[1] / "params.yaml", overrides)
    (tmp_path / "params.yaml").write_text(render_params_yaml(params))
    run_prepare("cityscapes", progress=False)
    run_prepare_flow(params, "cityscapes")
    result = run_train_cityscapes(params)
    assert result.steps == 2 and np.isfinite(result.train_terms["loss/triplet"])
    predictor = DepthPredictor.from_checkpoint(result.weights)
    cfg = params.training.cityscapes
    frame = np.zeros((cfg.height, cfg.width, 3), np.uint8)
    assert predictor.network == "student" and predictor(frame, frame).depth.shape == frame.shape[:2]


def test_depth_range_calibrates_to_the_teacher_before_a_step_zero_freeze(world):
    """A student that starts from a trained teacher matches over the teacher's scale, not ManyDepth's
    (0.1, 10) start, even when the teacher (and with it the range) is frozen from the first step."""
    from umdepth.training.student_system import calibrate_depth_range

    system = tiny_system()
    items = train_items(world, is_train=True)
    system.train()
    rng = torch.get_rng_state()
    lo, hi = calibrate_depth_range(system, items, max_items=6, batch_size=4)
    assert torch.equal(torch.get_rng_state(), rng)  # training draws stay the same
    assert all(m.training for m in system.teacher.modules())  # modes restored
    n = len(items)
    idx = sorted({round(i * (n - 1) / 5) for i in range(6)})
    system.teacher.eval()
    with torch.no_grad():
        d = torch.cat([system.teacher(torch.stack([items[i][("color", 0, 0)] for i in idx]))[0].depth])
    per_image = d.flatten(1)
    assert lo == pytest.approx(max(0.1, 0.9 * per_image.min(1).values.mean().item()), rel=1e-5)
    assert hi == pytest.approx(1.1 * per_image.max(1).values.mean().item(), rel=1e-5)
    assert (lo, hi) != pytest.approx((0.1, 10.0))
    system.freeze_teacher()  # what the loop does at a step-0 freeze: the calibrated range is kept
    assert system.student.depth_range.max_depth.item() == pytest.approx(hi)
    with pytest.raises(ValueError, match="empty"):
        calibrate_depth_range(system, [])


def test_student_bins_span_its_matching_range_with_bin_range_cost_volume():
    t, p, s = tiny_configs()
    s = with_overrides(s, {"pbu.bin_range": "cost_volume"})
    seed_everything(0)
    system = build_student_system(t, p, s)
    system.student.depth_range.calibrate(torch.tensor([0.3, 0.9]).view(2, 1, 1, 1).expand(2, 1, 2, 2).contiguous())
    lo, hi = system.student.depth_range.min_depth.item(), system.student.depth_range.max_depth.item()
    x = torch.rand(2, 3, H, W)
    K = torch.eye(4).repeat(2, 1, 1)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = W * 0.6, H * 1.9, W / 2, H / 2
    out = system.student(x, x.flip(-1), torch.eye(4).repeat(2, 1, 1), K)
    c = out.decoder.bin_centres
    assert (c > lo).all() and (c < hi).all()


def test_student_initialises_from_another_student_run_with_the_range_unfrozen(tmp_path):
    from umdepth.training.student_system import init_student_from_run

    src = tiny_system()
    src.student.depth_range.calibrate(torch.full((1, 1, 2, 2), 0.5))
    src.freeze_teacher()
    for p in src.student.parameters():
        p.data.add_(0.01)  # differ from a fresh init
    save_weights(tmp_path / "model.pt", src.state_dict(), {"stage": "train_student@0"})
    dst = tiny_system()
    meta = init_student_from_run(dst, tmp_path / "model.pt")
    assert meta["stage"] == "train_student@0"
    assert all(
        torch.equal(a, b)
        for (k, a), b in zip(dst.student.state_dict().items(), src.student.state_dict().values())
        if "frozen" not in k
    )
    assert not dst.student.depth_range.is_frozen  # the new run calibrates it from its own teacher
    with pytest.raises(FileNotFoundError, match="train_student"):
        init_student_from_run(dst, tmp_path / "missing.pt")
    plain = tiny_system("plain")
    save_weights(tmp_path / "plain.pt", plain.state_dict(), {})
    with pytest.raises(CheckpointError, match="student weights do not fit"):
        init_student_from_run(dst, tmp_path / "plain.pt")
