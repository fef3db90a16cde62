"""Teacher, pose net and student built from their config sections: shapes for every encoder/decoder
combination and Table IV switch, the pose convention, gradients, augmentations, parameter counts."""

from __future__ import annotations

import importlib.util
import time

import pytest
import torch

from umdepth.config import Params, profile_params
from umdepth.geometry.pose import invert_pose
from umdepth.models.build import (
    PoseConfig,
    StudentConfig,
    TeacherConfig,
    build_pose,
    build_student,
    build_teacher,
    count_parameters,
    paper_pose_config,
    paper_student_config,
    paper_teacher_config,
    with_overrides,
)
from umdepth.models.depth_decoder import DepthDecoder
from umdepth.models.encoders import EncoderConfig
from umdepth.models.pbu_hrnet import PBUHRNet
from umdepth.models.pose import pose_source_from_target
from umdepth.schema import ConfigError, from_dict, to_dict

HAS_GROUPMAMBA = importlib.util.find_spec("umdepth.models.encoders.groupmamba") is not None
needs_groupmamba = pytest.mark.skipif(not HAS_GROUPMAMBA, reason="GroupMamba encoder not available yet")

EMBEDDED = (96, 320)
PAPER = (192, 640)
RESNET_SMALL = {"encoder": {"name": "resnet18", "width": 0.25}}


def _K(b: int, h: int, w: int) -> torch.Tensor:
    K = torch.eye(4).repeat(b, 1, 1)
    K[:, 0, 0], K[:, 0, 2] = 0.58 * w, 0.5 * w
    K[:, 1, 1], K[:, 1, 2] = 1.92 * h, 0.5 * h
    return K


def _pair(b: int, h: int, w: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(b, 3, h, w, generator=g)
    lookup = torch.roll(image, shifts=2, dims=3)
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 2, 3] = 0.3  # the lookup camera is behind the current one (forward driving)
    return image, lookup, T, _K(b, h, w)


def _check_student_output(out, cfg: StudentConfig, b: int, h: int, w: int) -> None:
    assert sorted(out.scales) == [0, 1, 2, 3]
    for s, p in out.scales.items():
        shape = (b, 1, h // 2**s, w // 2**s)
        assert p.depth.shape == p.disp.shape == shape, s
        assert p.feature.shape[0] == b and p.feature.shape[2:] == shape[2:]
        assert torch.isfinite(p.depth).all()
        if cfg.decoder == "plain":
            assert p.depth_pre is None and p.log_var is None
        else:
            assert p.depth_pre.shape == shape
            assert (p.log_var is not None) == cfg.pbu.uncertainty
            assert (p.depth_post is not None) == cfg.pbu.refine
    cv = out.cost_volume
    n = cfg.cost_volume.num_depth_bins
    assert cv.cost.shape == (b, n, h // 4, w // 4)
    assert cv.lowest_cost_depth.shape == cv.confidence.shape == (b, 1, h // 4, w // 4)
    assert not cv.cost.requires_grad
    if cfg.decoder == "pbu_hrnet":
        assert out.decoder.bin_centres.shape == (b, cfg.pbu.n_bins)


# ---- teacher and pose ------------------------------------------------------------------------------


def test_teacher_embedded_shapes():
    teacher = build_teacher()
    out = teacher(torch.rand(2, 3, *EMBEDDED))
    for s in range(4):
        assert out[s].depth.shape == (2, 1, EMBEDDED[0] // 2**s, EMBEDDED[1] // 2**s)
        assert ((out[s].depth >= 0.1) & (out[s].depth <= 100.0)).all()


def test_pose_net_convention_and_shapes():
    torch.manual_seed(0)
    pose = build_pose().eval()
    a, b = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    vec = pose(a, b)
    assert vec.axisangle.shape == vec.translation.shape == (2, 3)
    # 0.01 x a small conv output: near the identity at initialisation
    assert vec.axisangle.abs().max() < 0.05 and vec.translation.abs().max() < 0.05
    # source after the target: pose_net(target, source) as is
    torch.testing.assert_close(pose_source_from_target(pose, a, b, +1), pose(a, b).matrix())
    # source before the target: pose_net(source, target) inverted
    T_prev = pose_source_from_target(pose, a, b, -1)
    torch.testing.assert_close(T_prev, invert_pose(pose(b, a).matrix()))
    torch.testing.assert_close(T_prev @ pose(b, a).matrix(), torch.eye(4).expand(2, 4, 4), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="source_offset"):
        pose_source_from_target(pose, a, b, 0)
    with pytest.raises(ValueError, match="earlier/later"):
        pose(a, b[..., :64])


# ---- student: every combination at the embedded size -------------------------------------------------


def _variant_overrides(params) -> dict[str, dict]:
    """The student of every run: ``full``, each ``ablations`` row that changes the model, the ``manydepth`` baseline
    (params.yaml's sections: the one definition of a Table IV row)."""
    rows = {row: v.overrides() for row, v in params.ablations.items() if v.model}
    return {"full": {}, **rows, "manydepth": params.baselines.manydepth.overrides()}


EMBEDDED_VARIANTS = _variant_overrides(Params())
# the paper's ResNet rows load ImageNet weights from data/weights/: built here from their own init
PAPER_VARIANTS = {
    k: {kk: vv for kk, vv in v.items() if kk != "encoder.weights"}
    for k, v in _variant_overrides(profile_params("paper")).items()
}
VARIANTS = sorted(EMBEDDED_VARIANTS)
assert sorted(PAPER_VARIANTS) == VARIANTS


def _student_cfg(variant: str, base: dict) -> StudentConfig:
    cfg = from_dict(StudentConfig, base)
    return with_overrides(cfg, EMBEDDED_VARIANTS[variant])


@pytest.mark.parametrize("variant", VARIANTS)
def test_student_table_iv_variants_embedded(variant):
    needs_gm = "encoder.name" not in EMBEDDED_VARIANTS[variant]
    if needs_gm and not HAS_GROUPMAMBA:
        pytest.skip("GroupMamba encoder not available yet")
    cfg = _student_cfg(variant, {})
    student = build_student(cfg)
    image, lookup, T, K = _pair(1, *EMBEDDED)
    with torch.no_grad():
        out = student(image, lookup, T, K)
    _check_student_output(out, cfg, 1, *EMBEDDED)
    expect_decoder = DepthDecoder if cfg.decoder == "plain" else PBUHRNet
    assert isinstance(student.decoder, expect_decoder)


@pytest.mark.parametrize("decoder", ["pbu_hrnet", "plain"])
def test_student_resnet_small_both_decoders_batch2(decoder):
    cfg = from_dict(StudentConfig, {**RESNET_SMALL, "decoder": decoder})
    student = build_student(cfg)
    image, lookup, T, K = _pair(2, *EMBEDDED)
    out = student(image, lookup, T, K)
    _check_student_output(out, cfg, 2, *EMBEDDED)


@pytest.mark.parametrize("decoder", ["pbu_hrnet", "plain"])
def test_student_and_teacher_compute_only_the_asked_scales(decoder):
    """Inference asks for scale 0 alone: the same tensors as the full call's scale 0, nothing else."""
    torch.manual_seed(0)
    cfg = from_dict(StudentConfig, {**RESNET_SMALL, "decoder": decoder})
    student = build_student(cfg).eval()
    image, lookup, T, K = _pair(1, *EMBEDDED)
    with torch.no_grad():
        full = student(image, lookup, T, K)
        only0 = student(image, lookup, T, K, scales=(0,))
        some = student(image, lookup, T, K, scales=[2, 0, 2])
    assert sorted(only0.scales) == [0] and sorted(some.scales) == [0, 2]
    for field in ("depth", "disp", "depth_pre", "depth_post", "log_var", "uncertainty_mask"):
        a, b = getattr(full.scales[0], field, None), getattr(only0.scales[0], field, None)
        assert (a is None) == (b is None) and (a is None or torch.equal(a, b)), field
    assert torch.equal(some.scales[2].depth, full.scales[2].depth)
    with pytest.raises(
        ValueError, match=r"scales: expected a non-empty subset of the configured scales \[0, 1, 2, 3\], got \[4\]"
    ):
        student(image, lookup, T, K, scales=(4,))
    with pytest.raises(ValueError, match="non-empty subset"):
        student(image, lookup, T, K, scales=())
    teacher = build_teacher(from_dict(TeacherConfig, {"encoder": {"name": "resnet18", "width": 0.25}})).eval()
    with torch.no_grad():
        t_full, t0 = teacher(image), teacher(image, scales=(0,))
    assert sorted(t0.scales) == [0] and torch.equal(t0.scales[0].depth, t_full.scales[0].depth)


EMBEDDED_ENCODERS = {
    "groupmamba": {"name": "groupmamba"},
    "resnet18": {"name": "resnet18", "width": 0.25},
    "resnet34": {"name": "resnet34", "width": 0.25},
}
# paper-size (encoder, decoder) pairs that test_student_paper_size_shapes already builds
PAPER_COVERED_BY_TABLE_IV = {("groupmamba_tiny", "pbu_hrnet"), ("resnet34", "pbu_hrnet"), ("resnet18", "plain")}
PAPER_ENCODERS = {
    "groupmamba_tiny": {"name": "groupmamba_tiny"},
    "resnet18": {"name": "resnet18"},
    "resnet34": {"name": "resnet34"},
}


GRID = [("embedded", e, d) for e in EMBEDDED_ENCODERS for d in ("pbu_hrnet", "plain")] + [
    ("paper", e, d) for e in PAPER_ENCODERS for d in ("pbu_hrnet", "plain") if (e, d) not in PAPER_COVERED_BY_TABLE_IV
]


@pytest.mark.parametrize("size,encoder,decoder", GRID)
def test_student_encoder_decoder_grid(size, encoder, decoder):
    if "groupmamba" in encoder and not HAS_GROUPMAMBA:
        pytest.skip("GroupMamba encoder not available yet")
    if size == "embedded":
        cfg = from_dict(StudentConfig, {"encoder": EMBEDDED_ENCODERS[encoder], "decoder": decoder})
        hw = EMBEDDED
    else:
        cfg = with_overrides(paper_student_config(), {"decoder": decoder})
        cfg = from_dict(StudentConfig, {**to_dict(cfg), "encoder": PAPER_ENCODERS[encoder]})
        hw = PAPER
    student = build_student(cfg).eval()
    image, lookup, T, K = _pair(1, *hw)
    with torch.no_grad():
        out = student(image, lookup, T, K)
    _check_student_output(out, cfg, 1, *hw)


def test_student_gradients_reach_parameters_not_lookup():
    torch.manual_seed(0)
    cfg = from_dict(StudentConfig, RESNET_SMALL)
    student = build_student(cfg).train()
    image, lookup, T, K = _pair(2, 64, 128)
    image.requires_grad_(True)
    lookup.requires_grad_(True)
    T.requires_grad_(True)
    out = student(image, lookup, T, K)
    loss = sum(p.depth.mean() for p in out.scales.values())
    loss.backward()
    assert lookup.grad is None  # the lookup frame's features never see a gradient
    assert T.grad is None  # matching poses are used without gradient (ManyDepth)
    assert image.grad is not None and image.grad.abs().sum() > 0
    assert student.reduce[0].weight.grad.abs().sum() > 0
    stem = [p for n, p in student.encoder.named_parameters() if p.requires_grad]
    assert sum(int(p.grad is not None and p.grad.abs().sum() > 0) for p in stem) > 0.9 * len(stem)
    assert student.decoder.bin_widths.mlp[0].weight.grad.abs().sum() > 0


def test_student_augmentation_flags():
    torch.manual_seed(0)
    student = build_student(from_dict(StudentConfig, RESNET_SMALL)).eval()
    image, lookup, T, K = _pair(2, 64, 128)
    with torch.no_grad():
        out = student(
            image, lookup, T, K, static_camera=torch.tensor([True, False]), no_pose=torch.tensor([False, True])
        )
        manual = student(image, torch.stack([image[0], lookup[1]]), T, K)
    cv = out.cost_volume
    assert cv.cost[1].abs().sum() == 0 and cv.confidence[1].sum() == 0  # no pose: zero cost volume
    torch.testing.assert_close(cv.cost[0], manual.cost_volume.cost[0])  # static: lookup := current
    assert out.augmented.tolist() == [True, True]
    with pytest.raises(ValueError, match="static_camera"):
        student(image, lookup, T, K, static_camera=torch.tensor([True]))


def test_static_camera_matches_against_the_given_frame():
    """ManyDepth's static-camera items match the current image against the *un-augmented* current frame
    (``("color", 0, 0)``), not the colour-jittered input: ``static_lookup`` is that frame."""
    torch.manual_seed(0)
    student = build_student(from_dict(StudentConfig, RESNET_SMALL)).eval()
    image, lookup, T, K = _pair(2, 64, 128)
    plain = (image * 0.8 + 0.1).clamp(0, 1)  # the frame before colour jitter
    static = torch.tensor([True, False])
    with torch.no_grad():
        out = student(image, lookup, T, K, static_camera=static, static_lookup=plain)
        manual = student(image, torch.stack([plain[0], lookup[1]]), T, K)
        jittered = student(image, lookup, T, K, static_camera=static)  # without it: the input image itself
    torch.testing.assert_close(out.cost_volume.cost, manual.cost_volume.cost)
    assert not torch.equal(out.cost_volume.cost[0], jittered.cost_volume.cost[0])
    with pytest.raises(ValueError, match="static_lookup"):
        student(image, lookup, T, K, static_camera=static, static_lookup=plain[:1])


@pytest.mark.parametrize("decoder", ["plain", "pbu_hrnet"])
def test_decoder_skip_at_the_matching_level(decoder):
    """ManyDepth's wiring: the plain decoder's stride-4 skip is the encoder's pre-matching feature, the
    cost volume reaches it only through the deeper levels. PBU-HRNet reads the fused level."""
    torch.manual_seed(0)
    student = build_student(from_dict(StudentConfig, {**RESNET_SMALL, "decoder": decoder})).eval()
    image, lookup, T, K = _pair(2, 64, 128)
    seen = {}
    student.decoder.register_forward_pre_hook(lambda m, args, kwargs: seen.update(feats=args[0]), with_kwargs=True)
    level = student.matching_level
    with torch.no_grad():
        student(image, lookup, T, K)
        plain_feats = student.encoder(image)
    assert student.pre_matching_skip == (decoder == "plain")
    if decoder == "plain":
        torch.testing.assert_close(seen["feats"][level], plain_feats[level])
    else:
        assert not torch.allclose(seen["feats"][level], plain_feats[level])
    assert not torch.allclose(seen["feats"][level + 1], plain_feats[level + 1])  # the cost volume is in there


def test_student_state_dict_holds_depth_range_and_update_freeze():
    student = build_student(from_dict(StudentConfig, RESNET_SMALL))
    state = student.state_dict()
    for key in ("depth_range.min_depth", "depth_range.max_depth", "depth_range.frozen"):
        assert key in state
    student.depth_range.update(torch.full((1, 1, 8, 8), 20.0))
    assert student.depth_range.max_depth.item() == pytest.approx(0.99 * 10 + 0.01 * 22.0)
    student.depth_range.freeze()
    student.depth_range.update(torch.full((1, 1, 8, 8), 50.0))
    assert student.depth_range.max_depth.item() == pytest.approx(0.99 * 10 + 0.01 * 22.0)
    fresh = build_student(from_dict(StudentConfig, RESNET_SMALL))
    fresh.load_state_dict(student.state_dict())
    assert fresh.depth_range.is_frozen


def test_build_config_errors():
    with pytest.raises(ConfigError, match="encoder.num_input_images"):
        build_teacher(TeacherConfig(encoder=EncoderConfig(name="resnet18", num_input_images=2)))
    with pytest.raises(ConfigError, match="encoder.num_input_images"):
        build_pose(PoseConfig(encoder=EncoderConfig(name="resnet18")))
    with pytest.raises(ConfigError, match="pose.encoder.num_input_images|encoder.num_input_images"):
        from_dict(PoseConfig, {"encoder": {"name": "resnet18"}})
    with pytest.raises(ConfigError, match="decoder"):
        from_dict(StudentConfig, {"decoder": "hrnet"})
    with pytest.raises(ConfigError, match="pbu.refine"):
        with_overrides(StudentConfig(), {"pbu.uncertainty": False})
    with pytest.raises(ConfigError, match="cost_volume.matching_reduction"):
        from_dict(StudentConfig, {"cost_volume": {"matching_reduction": 2}})
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(StudentConfig, {"pbu": {"n_bin": 4}})
    with pytest.raises(ValueError, match="image/lookup"):
        student = build_student(from_dict(StudentConfig, RESNET_SMALL))
        image, lookup, T, K = _pair(1, 64, 128)
        student(image, lookup[..., :64], T, K)


# ---- paper size ---------------------------------------------------------------------------------


def _paper_student(variant: str) -> StudentConfig:
    return with_overrides(paper_student_config(), PAPER_VARIANTS[variant])


def test_paper_parameter_counts():
    counts = {
        "teacher (ResNet18 + monodepth2 decoder)": count_parameters(build_teacher(paper_teacher_config())),
        "pose (ResNet18 x2 input + pose decoder)": count_parameters(build_pose(paper_pose_config())),
    }
    variants = VARIANTS if HAS_GROUPMAMBA else ["resnet34", "manydepth"]
    for v in variants:
        student = build_student(_paper_student(v))
        counts[f"student {v}"] = count_parameters(student)
        counts[f"  of which decoder ({v})"] = count_parameters(student.decoder)
    for name, n in counts.items():
        print(f"{name:<48} {n / 1e6:8.2f} M")
    teacher = counts["teacher (ResNet18 + monodepth2 decoder)"]
    assert 14.0e6 < teacher < 15.0e6  # monodepth2 ResNet18: 11.2 M encoder + 3.2 M decoder
    assert counts["pose (ResNet18 x2 input + pose decoder)"] > 11.0e6


# Paper size, batch 1: each of these takes 1-7 s on 2 shared cores (none over the 10 s "slow" line).
@pytest.mark.parametrize("variant", VARIANTS)
def test_student_paper_size_shapes(variant):
    needs_gm = "encoder.name" not in PAPER_VARIANTS[variant]
    if needs_gm and not HAS_GROUPMAMBA:
        pytest.skip("GroupMamba encoder not available yet")
    cfg = _paper_student(variant)
    student = build_student(cfg).eval()
    image, lookup, T, K = _pair(1, *PAPER)
    t0 = time.perf_counter()
    with torch.no_grad():
        out = student(image, lookup, T, K)
    print(f"{variant}: forward {time.perf_counter() - t0:.2f} s at 1x{PAPER}")
    _check_student_output(out, cfg, 1, *PAPER)


def test_pbu_hrnet_paper_size_on_groupmamba_tiny_layout():
    cfg = paper_student_config().pbu
    channels, reductions = (64, 128, 348, 448), (4, 8, 16, 32)  # GroupMamba-Tiny levels
    dec = PBUHRNet(channels, reductions, cfg).eval()
    feats = [torch.randn(1, c, PAPER[0] // r, PAPER[1] // r) for c, r in zip(channels, reductions)]
    with torch.no_grad():
        out = dec(feats)
    for s in range(4):
        shape = (1, 1, PAPER[0] // 2**s, PAPER[1] // 2**s)
        p = out[s]
        assert p.depth.shape == p.depth_pre.shape == p.depth_post.shape == p.log_var.shape == shape
        assert p.feature.shape == (1, cfg.channels[s], *shape[2:])
    assert out.bin_centres.shape == (1, 128)


def test_teacher_and_pose_paper_size_shapes():
    teacher = build_teacher(paper_teacher_config()).eval()
    pose = build_pose(paper_pose_config()).eval()
    x = torch.rand(1, 3, *PAPER)
    with torch.no_grad():
        out = teacher(x)
        T = pose_source_from_target(pose, x, x, -1)
    for s in range(4):
        assert out[s].depth.shape == (1, 1, PAPER[0] // 2**s, PAPER[1] // 2**s)
    assert T.shape == (1, 4, 4)
