"""PBU-HRNet parts (bins, uncertainty, refinement, prompts) and both decoders on random features."""

from __future__ import annotations

import math

import pytest
import torch

from umdepth.models.bins import BinWidthHead, bin_centres, bin_probabilities, expected_depth, normalise_widths
from umdepth.models.depth_decoder import DepthDecoder, stage_reductions
from umdepth.models.pbu_hrnet import PBUHRNet, PBUHRNetConfig
from umdepth.models.prompt import PromptedFusion, PromptGenerator
from umdepth.models.refine import NeighbourhoodRefiner, ResidualLogitRefiner, blend_refined, uncertainty_mask
from umdepth.models.uncertainty_head import UncertaintyHead, soft_floor_log_var
from umdepth.schema import ConfigError, from_dict

RESNET = ((8, 8, 16, 32, 64), (2, 4, 8, 16, 32))
GROUPMAMBA = ((16, 32, 64, 96), (4, 8, 16, 32))


def _features(layout, b=2, H=64, W=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, c, H // r, W // r, generator=g) for c, r in zip(*layout)]


# ---- bins (eqs. 18, 19) ---------------------------------------------------------------------------


def test_bin_centres_closed_form():
    widths = torch.tensor([[0.1, 0.2, 0.3, 0.4]])
    c = bin_centres(widths, 1.0, 11.0)
    # d_min + 10 * (b_i / 2 + sum_{j<i} b_j)
    expect = torch.tensor([[1 + 10 * 0.05, 1 + 10 * (0.1 + 0.1), 1 + 10 * (0.3 + 0.15), 1 + 10 * (0.6 + 0.2)]])
    torch.testing.assert_close(c, expect)


def test_bin_centres_monotone_and_inside_range():
    g = torch.Generator().manual_seed(1)
    widths = normalise_widths(torch.randn(16, 128, generator=g) * 3)
    c = bin_centres(widths, 0.1, 100.0)
    assert (c[:, 1:] > c[:, :-1]).all()
    assert (c > 0.1).all() and (c < 100.0).all()
    # the paper's literal "2 b_i" would not be monotone for these widths: the correction matters
    before = torch.cumsum(widths, 1) - widths
    literal = 0.1 + 99.9 * (2 * widths + before)
    assert not (literal[:, 1:] > literal[:, :-1]).all() or (literal > 100).any()


def test_normalise_widths_adabins_linear():
    w = normalise_widths(torch.tensor([[-1.0, 0.0, 0.9]]))
    torch.testing.assert_close(w, torch.tensor([[0.1, 0.1, 1.0]]) / 1.2)
    assert torch.allclose(w.sum(1), torch.ones(1))


def test_expected_depth_closed_form_and_one_hot():
    centres = torch.tensor([[1.0, 2.0, 4.0]])
    probs = torch.tensor([0.5, 0.25, 0.25]).view(1, 3, 1, 1).expand(1, 3, 2, 2)
    torch.testing.assert_close(expected_depth(probs, centres), torch.full((1, 1, 2, 2), 0.5 + 0.5 + 1.0))
    one_hot = torch.zeros(1, 3, 1, 1)
    one_hot[0, 2] = 1
    assert expected_depth(one_hot, centres).item() == 4.0


def test_bins_gradcheck():
    g = torch.Generator().manual_seed(2)
    raw = torch.randn(2, 5, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r: bin_centres(normalise_widths(r), 0.5, 20.0), (raw,))
    probs = torch.softmax(torch.randn(2, 5, 3, 3, dtype=torch.float64, generator=g), 1).requires_grad_()
    centres = torch.rand(2, 5, dtype=torch.float64, generator=g).requires_grad_()
    assert expected_depth(probs, centres).dtype == torch.float64
    assert torch.autograd.gradcheck(expected_depth, (probs, centres))


def test_bin_probabilities_are_the_softmax_over_bins_in_either_layout():
    """eq. (19)'s softmax: the channels_last path (softmax over the NHWC view's last dim, no NCHW copy)
    gives the NCHW softmax, keeps the layout, and casts bf16 logits to fp32 before the temperature."""
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(2, 6, 4, 5, dtype=torch.float64, generator=g)
    expected = torch.softmax(logits / 1.7, dim=1)
    nchw = bin_probabilities(logits, 1.7)
    cl = bin_probabilities(logits.contiguous(memory_format=torch.channels_last), 1.7)
    assert nchw.dtype == cl.dtype == torch.float64
    assert nchw.is_contiguous() and cl.is_contiguous(memory_format=torch.channels_last) and not cl.is_contiguous()
    torch.testing.assert_close(nchw, expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(cl, expected, rtol=0, atol=1e-15)
    bf16 = logits.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
    p = bin_probabilities(bf16, torch.tensor(2.0))
    assert p.dtype == torch.float32
    torch.testing.assert_close(p, torch.softmax(bf16.float() / 2.0, dim=1), rtol=0, atol=1e-7)
    # fp32 NCHW input takes torch.softmax(dim=1) itself: bit-identical to the code before the layout path
    x = logits.float()
    assert torch.equal(bin_probabilities(x), torch.softmax(x, dim=1))
    with pytest.raises(ValueError, match="logits"):
        bin_probabilities(torch.ones(6, 4, 5))


def test_expected_depth_on_channels_last_probabilities_matches_and_gradchecks():
    g = torch.Generator().manual_seed(4)
    probs = torch.softmax(torch.randn(2, 5, 3, 4, dtype=torch.float64, generator=g), 1)
    centres = torch.rand(2, 5, dtype=torch.float64, generator=g) * 50
    cl = probs.contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(expected_depth(cl, centres), expected_depth(probs, centres), rtol=1e-14, atol=0)
    logits = (
        torch.randn(2, 5, 3, 4, dtype=torch.float64, generator=g)
        .contiguous(memory_format=torch.channels_last)
        .requires_grad_()
    )
    t = torch.tensor(1.3, dtype=torch.float64, requires_grad=True)
    c = centres.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda x, tt, cc: expected_depth(bin_probabilities(x, tt), cc), (logits, t, c))


def test_bins_errors():
    with pytest.raises(ValueError, match="widths"):
        bin_centres(torch.ones(4), 0.1, 10)
    with pytest.raises(ValueError, match="min_depth"):
        bin_centres(torch.ones(1, 4) / 4, 10, 1)
    with pytest.raises(ValueError, match="probs/centres"):
        expected_depth(torch.ones(1, 4, 2, 2), torch.ones(1, 3))
    with pytest.raises(ValueError, match="n_bins"):
        BinWidthHead(8, 1)


# ---- uncertainty ------------------------------------------------------------------------------------


def test_uncertainty_head_starts_at_init_var_and_floors():
    head = UncertaintyHead(8, 4, init_var=1e-2, floor=1e-6)
    s = head(torch.randn(2, 8, 5, 7))
    assert s.shape == (2, 1, 5, 7)
    torch.testing.assert_close(s.exp(), torch.full_like(s, 1e-2), rtol=1e-5, atol=0)
    low = soft_floor_log_var(torch.full((3,), -1e4), 1e-6)
    torch.testing.assert_close(low, torch.full((3,), math.log(1e-6)))
    high = soft_floor_log_var(torch.full((1,), 3.0), 1e-6)
    torch.testing.assert_close(high, torch.full((1,), 3.0))
    raw = torch.randn(4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r: soft_floor_log_var(r, 1e-3), (raw,))
    assert soft_floor_log_var(torch.zeros(2, dtype=torch.bfloat16), 1e-3).dtype == torch.float32
    with pytest.raises(ValueError, match="floor"):
        UncertaintyHead(8, 4, init_var=1e-6, floor=1e-3)


# ---- refinement (eqs. 20-22) ------------------------------------------------------------------------


def test_uncertainty_mask_top_20_percent_per_image():
    s = torch.stack([torch.arange(100.0), -torch.arange(100.0)]).view(2, 1, 10, 10)
    m = uncertainty_mask(s, 0.8)
    assert m.dtype == torch.bool and m.sum().item() == 40  # 20 of 100 per image
    assert m[0].view(-1)[80:].eq(1).all() and m[0].view(-1)[:80].eq(0).all()
    assert m[1].view(-1)[:20].eq(1).all() and m[1].view(-1)[20:].eq(0).all()
    # strict ">": a constant map marks nothing (no pixel above the 80th percentile)
    assert uncertainty_mask(torch.zeros(1, 1, 4, 4)).sum() == 0
    with pytest.raises(ValueError, match="quantile"):
        uncertainty_mask(s, 1.0)
    with pytest.raises(ValueError, match="log_var"):
        uncertainty_mask(torch.zeros(1, 2, 4, 4))


def test_blend_refined_selects_by_mask_and_gradcheck():
    pre, post = torch.full((1, 1, 2, 2), 3.0), torch.full((1, 1, 2, 2), 7.0)
    mask = torch.tensor([[[[1.0, 0.0], [0.0, 1.0]]]])
    torch.testing.assert_close(blend_refined(mask, post, pre), torch.tensor([[[[7.0, 3.0], [3.0, 7.0]]]]))
    a = torch.rand(1, 1, 3, 3, dtype=torch.float64, requires_grad=True)
    b = torch.rand(1, 1, 3, 3, dtype=torch.float64, requires_grad=True)
    m = (torch.rand(1, 1, 3, 3, dtype=torch.float64) > 0.5).double()
    assert torch.autograd.gradcheck(lambda x, y: blend_refined(m, x, y), (a, b))


def test_residual_refiner_is_identity_at_init_and_learns():
    ref = ResidualLogitRefiner(6, 4, hidden=8, dilations=(1, 2, 4))
    logits = torch.randn(2, 6, 9, 11)
    feat = torch.randn(2, 4, 9, 11)
    p = ref(logits, feat, torch.zeros(2, 1, 9, 11), torch.softmax(logits, 1))
    torch.testing.assert_close(p, torch.softmax(logits, 1))
    p.pow(2).sum().backward()
    assert ref.residual[-1].pointwise.weight.grad.abs().sum() > 0  # the zero layer still learns
    assert ref.log_temperature.grad is not None


def test_neighbourhood_refiner_borrows_from_confident_neighbours():
    probs = torch.zeros(1, 2, 3, 3)
    probs[:, 0] = 1.0
    probs[0, :, 1, 1] = torch.tensor([0.0, 1.0])  # the centre disagrees ...
    s = torch.zeros(1, 1, 3, 3)
    s[0, 0, 1, 1] = 20.0  # ... and is very uncertain
    out = NeighbourhoodRefiner(3)(None, None, s, probs)
    assert out[0, 0, 1, 1] > 0.99  # it takes its confident neighbours' distribution
    torch.testing.assert_close(out.sum(1), torch.ones(1, 3, 3))
    g = torch.Generator().manual_seed(3)
    p64 = torch.softmax(torch.randn(1, 3, 4, 5, dtype=torch.float64, generator=g), 1).requires_grad_()
    s64 = torch.randn(1, 1, 4, 5, dtype=torch.float64, generator=g)
    assert torch.autograd.gradcheck(lambda p: NeighbourhoodRefiner(3)(None, None, s64, p), (p64,))
    with pytest.raises(ValueError, match="kernel"):
        NeighbourhoodRefiner(4)


# ---- prompt ------------------------------------------------------------------------------------------


def test_prompt_shapes_and_gradient_to_bank():
    gen = PromptGenerator(8, 4, prompt_len=3, prompt_size=(2, 5))
    p = gen(torch.randn(2, 8, 7, 13))
    assert p.shape == (2, 4, 7, 13)
    fusion = PromptedFusion(8, prompt=True, prompt_channels=4, prompt_len=3, prompt_size=(2, 5))
    y = fusion(torch.randn(2, 8, 7, 13))
    assert y.shape == (2, 8, 7, 13)
    y.sum().backward()
    assert fusion.generator.bank.grad.abs().sum() > 0
    assert PromptedFusion(8, prompt=False).fuse.conv.conv.in_channels == 8


# ---- decoders ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("layout", [RESNET, GROUPMAMBA], ids=["resnet", "groupmamba"])
@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"prompt": False},
        {"refine": False},
        {"uncertainty": False, "refine": False},
        {"refine_mode": "neighbourhood"},
    ],
    ids=["full", "no_prompt", "no_refine", "no_uncertainty", "neighbourhood"],
)
def test_pbu_hrnet_shapes_and_fields(layout, overrides):
    cfg = from_dict(PBUHRNetConfig, {"n_bins": 8, **overrides})
    dec = PBUHRNet(*layout, cfg)
    out = dec(_features(layout))
    assert out.bin_centres.shape == (2, 8)
    for s in (0, 1, 2, 3):
        p = out[s]
        h, w = 64 // 2**s, 128 // 2**s
        assert p.depth.shape == p.disp.shape == p.depth_pre.shape == (2, 1, h, w)
        assert p.feature.shape == (2, cfg.channels[s], h, w)
        torch.testing.assert_close(p.disp, 1.0 / p.depth)
        assert (p.depth > cfg.min_depth).all() and (p.depth < cfg.max_depth).all()
        assert (p.log_var is not None) == cfg.uncertainty
        assert (p.depth_post is not None) == (p.uncertainty_mask is not None) == cfg.refine
        if not cfg.refine:
            assert torch.equal(p.depth, p.depth_pre)


def test_pbu_hrnet_channels_last_gives_the_nchw_depths(monkeypatch):
    """channels_last is a layout switch: every depth map of the decoder equals the NCHW one to fp32 rounding
    (and the channels_last decoder does take the NHWC softmax / reduction path)."""
    import umdepth.models.bins as bins

    taken = []
    layout_test = bins._bins_last
    monkeypatch.setattr(bins, "_bins_last", lambda x: taken.append(layout_test(x)) or taken[-1])
    torch.manual_seed(0)
    dec = PBUHRNet(*GROUPMAMBA, PBUHRNetConfig(n_bins=8))
    for heads in dec.heads.values():  # make the refiner's residual and temperature matter
        torch.nn.init.normal_(heads.refiner.residual[-1].pointwise.weight, std=0.5)
        heads.refiner.log_temperature.data.fill_(0.3)
    feats = _features(GROUPMAMBA)
    ref = dec(feats)
    assert taken and not any(taken)
    taken.clear()
    out = dec.to(memory_format=torch.channels_last)([f.contiguous(memory_format=torch.channels_last) for f in feats])
    assert taken and all(taken)
    for s in ref.scales:
        for name in ("depth_pre", "depth_post"):
            torch.testing.assert_close(getattr(out[s], name), getattr(ref[s], name), rtol=1e-5, atol=1e-5)


def test_pbu_depth_equals_pre_where_mask_is_zero():
    torch.manual_seed(0)
    dec = PBUHRNet(*GROUPMAMBA, PBUHRNetConfig(n_bins=8))
    for heads in dec.heads.values():  # make variance and refinement non-trivial
        torch.nn.init.normal_(heads.uncertainty.out.conv.weight, std=0.5)
        torch.nn.init.normal_(heads.refiner.residual[-1].pointwise.weight, std=0.5)
    out = dec(_features(GROUPMAMBA))
    for s in (0, 1, 2, 3):
        p = out[s]
        m = p.uncertainty_mask.bool()
        frac = m.float().mean().item()
        assert 0.15 < frac <= 0.2 + 2.0 / m[0].numel()  # ties / interpolation: at most one pixel over
        assert torch.equal(p.depth[~m], p.depth_pre[~m])
        assert torch.equal(p.depth[m], p.depth_post[m])
        assert (p.depth_post != p.depth_pre)[m].any()


def test_pbu_gradients_reach_every_head():
    torch.manual_seed(0)
    dec = PBUHRNet(*RESNET, PBUHRNetConfig(n_bins=8))
    for heads in dec.heads.values():
        torch.nn.init.normal_(heads.uncertainty.out.conv.weight, std=0.5)
    out = dec(_features(RESNET))
    loss = sum(out[s].depth.mean() + out[s].log_var.mean() for s in out.scales)
    loss.backward()
    assert dec.bin_widths.mlp[0].weight.grad.abs().sum() > 0
    for s, heads in dec.heads.items():
        assert heads.logits.mlp[0].weight.grad.abs().sum() > 0, s
        assert heads.refiner.log_temperature.grad is not None, s
    assert all(f.generator.bank.grad is not None for f in dec.fusions.values())


def test_pbu_config_errors():
    with pytest.raises(ConfigError, match="refine"):
        from_dict(PBUHRNetConfig, {"uncertainty": False})
    with pytest.raises(ConfigError, match="channels"):
        from_dict(PBUHRNetConfig, {"channels": [8, 8]})
    with pytest.raises(ConfigError, match="max_depth"):
        from_dict(PBUHRNetConfig, {"min_depth": 10.0, "max_depth": 5.0})
    with pytest.raises(ConfigError, match="refine_mode"):
        from_dict(PBUHRNetConfig, {"refine_mode": "attention"})
    with pytest.raises(ValueError, match="features"):
        PBUHRNet(*RESNET)(_features(GROUPMAMBA))


@pytest.mark.parametrize("layout", [RESNET, GROUPMAMBA], ids=["resnet", "groupmamba"])
def test_plain_decoder_shapes_and_range(layout):
    dec = DepthDecoder(*layout, channels=(4, 8, 8, 16, 16))
    out = dec(_features(layout))
    assert sorted(out.scales) == [0, 1, 2, 3] and out.bin_centres is None
    for s, p in out.scales.items():
        assert p.depth.shape == p.disp.shape == (2, 1, 64 // 2**s, 128 // 2**s)
        assert (p.disp > 0).all() and (p.disp < 1).all()
        torch.testing.assert_close(p.depth, 1.0 / (0.01 + (10.0 - 0.01) * p.disp))


def test_plain_decoder_errors():
    with pytest.raises(ValueError, match="reductions"):
        stage_reductions([2, 4, 16])
    with pytest.raises(ValueError, match="channels"):
        DepthDecoder(*RESNET, channels=(4, 8))
    with pytest.raises(ValueError, match="scales"):
        DepthDecoder(*RESNET, scales=(5,))
    with pytest.raises(ValueError, match=r"features\[1\]"):
        DepthDecoder(*RESNET)([torch.zeros(1, 8, 32, 64), torch.zeros(1, 9, 16, 32), *_features(RESNET, b=1)[2:]])


def test_pbu_bins_follow_the_given_range_with_bin_range_cost_volume():
    torch.manual_seed(0)
    dec = PBUHRNet(*RESNET, PBUHRNetConfig(n_bins=8, bin_range="cost_volume"))
    assert dec.uses_depth_range
    out = dec(_features(RESNET), depth_range=(0.2, 0.6))
    c = out.bin_centres
    assert (c > 0.2).all() and (c < 0.6).all() and (c[:, 1:] > c[:, :-1]).all()
    for s in out.scales:
        assert (out[s].depth > 0.2).all() and (out[s].depth < 0.6).all()
    with pytest.raises(ValueError, match="depth_range"):
        dec(_features(RESNET))
    fixed = PBUHRNet(*RESNET, PBUHRNetConfig(n_bins=8))
    assert not fixed.uses_depth_range
    assert (fixed(_features(RESNET), depth_range=(0.2, 0.6)).bin_centres > 0.6).any()  # ignored when fixed


@pytest.mark.parametrize("detach", [True, False])
def test_uncertainty_head_trains_shared_features_only_when_not_detached(detach):
    torch.manual_seed(0)
    dec = PBUHRNet(*RESNET, PBUHRNetConfig(n_bins=8, uncertainty_detach=detach))
    for heads in dec.heads.values():  # the zero-initialised output conv would hide the path at init
        torch.nn.init.normal_(heads.uncertainty.out.conv.weight, std=0.5)
    out = dec(_features(RESNET))
    loss = sum(out[s].log_var.mean() for s in out.scales)
    trunk = [p for n, p in dec.named_parameters() if n.startswith("proj.")]
    head = [p for n, p in dec.named_parameters() if ".uncertainty." in n]
    g_trunk = torch.autograd.grad(loss, trunk, retain_graph=True, allow_unused=True)
    g_head = torch.autograd.grad(loss, head, allow_unused=True)
    assert all(g is not None and g.abs().sum() > 0 for g in g_head)
    reaches_trunk = any(g is not None and g.abs().sum() > 0 for g in g_trunk)
    assert reaches_trunk is (not detach)


def test_dilated_separable_conv_weight_grad_is_right_under_bf16_channels_last():
    """torch 2.13 CPU computes a dilated depthwise conv's weight gradient wrongly for channels_last
    inputs under bf16 autocast; SeparableConv runs it contiguous (the refiner's convs are dilated)."""
    from umdepth.models.refine import SeparableConv

    torch.manual_seed(0)
    ref = SeparableConv(32, 8, dilation=2)
    x, g = torch.randn(4, 32, 32, 96), torch.randn(4, 8, 32, 96)
    grads = {}
    for name, cl in (("fp32", False), ("bf16+cl", True)):
        m = SeparableConv(32, 8, dilation=2)
        m.load_state_dict(ref.state_dict())
        xi = x.contiguous(memory_format=torch.channels_last) if cl else x
        if cl:
            m = m.to(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cl):
            y = m(xi)
        (y.float() * g).sum().backward()
        grads[name] = m.depthwise.weight.grad
    err = (grads["bf16+cl"] - grads["fp32"]).abs().max() / grads["fp32"].abs().max()
    assert torch.isfinite(grads["bf16+cl"]).all() and err < 0.05


@pytest.mark.parametrize("dilation", [1, 2, 4])
@pytest.mark.parametrize("size", [(8, 12), (7, 12)])  # (7, 12): not a multiple of 2/4, the dilated-conv fallback
def test_dilated_depthwise_conv3x3_equals_the_dilated_conv(dilation, size):
    """The sub-grid form of the dilated depthwise conv gives the dilated conv's values and gradients."""
    import torch.nn.functional as F

    from umdepth.models.refine import dilated_depthwise_conv3x3

    torch.manual_seed(0)
    x = torch.randn(2, 3, *size, dtype=torch.float64, requires_grad=True)
    w = torch.randn(3, 1, 3, 3, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, dtype=torch.float64, requires_grad=True)
    g = torch.randn(2, 3, *size, dtype=torch.float64)
    ours = dilated_depthwise_conv3x3(x, w, b, dilation)
    ref = F.conv2d(x, w, b, padding=dilation, dilation=dilation, groups=3)
    assert ours.shape == ref.shape == x.shape
    grads_ours = torch.autograd.grad((ours * g).sum(), (x, w, b))
    grads_ref = torch.autograd.grad((ref * g).sum(), (x, w, b))
    torch.testing.assert_close(ours, ref)
    for a, r in zip(grads_ours, grads_ref):
        torch.testing.assert_close(a, r)
    assert torch.autograd.gradcheck(lambda x, w, b: dilated_depthwise_conv3x3(x, w, b, dilation), (x, w, b))


# ---- the paper profile's bins on a self-supervised depth scale -----------------------------------------


def _paper_profile_student(seed: int = 0):
    """The paper profile's student (its pbu section as is) on a tiny ResNet encoder."""
    from pathlib import Path

    from umdepth.config import profile_params
    from umdepth.models.build import build_student, with_overrides

    paper = profile_params("paper", Path(__file__).resolve().parents[1] / "params.yaml").models.student
    tiny = {
        "name": "resnet18",
        "width": 0.0625,
        "weights": None,
        "stem_channels": None,
        "dims": None,
        "depths": None,
        "mlp_ratios": None,
    }
    cfg = with_overrides(paper, {"encoder": tiny})
    assert cfg.pbu == paper.pbu and cfg.pbu.n_bins == 128
    torch.manual_seed(seed)
    return build_student(cfg)


def _self_supervised_scene(h: int, w: int):
    """A teacher depth spanning [0.1, 0.6] (the embedded teacher spans 0.11-0.61: the pose net's scale,
    not metres), an image pair and KITTI-like intrinsics."""
    teacher = torch.linspace(0.6, 0.1, h).view(1, 1, h, 1).expand(1, 1, h, w).contiguous()
    g = torch.Generator().manual_seed(0)
    image = torch.rand(1, 3, h, w, generator=g)
    K = torch.eye(4)[None].clone()
    K[0, 0, 0], K[0, 0, 2], K[0, 1, 1], K[0, 1, 2] = 0.58 * w, 0.5 * w, 1.92 * h, 0.5 * h
    T = torch.eye(4)[None].clone()
    T[0, 2, 3] = 0.05
    return teacher, image, image.flip(-1), T, K


def _largest_bin_share(depth: torch.Tensor, centres: torch.Tensor) -> float:
    """Largest fraction of the pixels of one image whose depth falls in one bin (nearest centre)."""
    idx = (depth.flatten(1).unsqueeze(-1) - centres.unsqueeze(1)).abs().argmin(-1)
    return max(torch.bincount(row, minlength=centres.shape[1]).max().item() / row.numel() for row in idx)


def test_paper_profile_bins_cover_a_self_supervised_teachers_depths():
    """The bins of the paper profile's student, its range calibrated on the teacher as training does
    (calibrate_depth_range), spread the teacher's depths over many bins: the bins a student must use
    to reproduce the teacher. Measured: 1.6 % of the pixels in the fullest bin; over fixed [0.1, 100]
    bins every depth of [0.1, 0.6] lay in bin 0 (100 %)."""
    student = _paper_profile_student()
    teacher, image, lookup, T, K = _self_supervised_scene(64, 128)
    student.depth_range.calibrate(teacher)
    with torch.no_grad():
        out = student(image, lookup, T, K, scales=(0,))
    share = _largest_bin_share(teacher, out.decoder.bin_centres)
    print(
        f"paper profile bins {out.decoder.bin_centres[0, 0]:.3f}..{out.decoder.bin_centres[0, -1]:.3f}: "
        f"{share:.1%} of the teacher's pixels in the fullest bin"
    )
    assert share <= 0.5


@pytest.mark.slow
def test_paper_profile_student_distilled_from_a_self_supervised_teacher_does_not_collapse():
    """Thirty Adam steps of |log D - log D_teacher| on the teacher of the test above: the student's
    depth spreads over the bins. Measured (64x128): 17.6 % in the fullest bin over the matching range,
    log-L1 0.08; over fixed [0.1, 100] bins every pixel had one constant depth (100 %), log-L1 0.41."""
    student = _paper_profile_student()
    teacher, image, lookup, T, K = _self_supervised_scene(64, 128)
    student.depth_range.calibrate(teacher)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    for _ in range(30):
        depth = student(image, lookup, T, K, scales=(0,)).decoder[0].depth
        loss = (depth.log() - teacher.log()).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = student(image, lookup, T, K, scales=(0,))
    share = _largest_bin_share(out.decoder[0].depth, out.decoder.bin_centres)
    print(f"distilled: {share:.1%} of the student's pixels in the fullest bin, log-L1 {loss.item():.3f}")
    assert share <= 0.5
