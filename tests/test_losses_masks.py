"""Smoothness (eq. (6)), consistency mask and loss (eqs. (7)-(9)), motion mask (eq. (12))."""

from __future__ import annotations

import math

import pytest
import torch

from umdepth.losses import consistency_loss, consistency_mask, flow_difference, motion_mask, smoothness_loss
from umdepth.losses.motion import motion_score, motion_threshold


# ---------------------------------------------------------------- smoothness (eq. 6)
def test_smoothness_is_zero_on_constant_disparity():
    img = torch.rand(2, 3, 6, 8)
    assert smoothness_loss(torch.full((2, 1, 6, 8), 0.3), img) == 0


def test_smoothness_hand_value_with_an_image_edge():
    # disparity ramp 1, 2, 3 (mean 2 -> steps of 0.5 after normalising); the image jumps by 1 between
    # columns 0 and 1 in every channel, so that step is weighted exp(-1) and the other exp(0)
    disp = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]], dtype=torch.float64).reshape(1, 1, 2, 3)
    img = torch.tensor([[0.0, 1.0, 1.0], [0.0, 1.0, 1.0]], dtype=torch.float64).expand(1, 3, 2, 3)
    expected = (0.5 * math.exp(-1) + 0.5) / 2  # x term: mean of two steps; y term: 0
    assert smoothness_loss(disp, img).item() == pytest.approx(expected, rel=1e-6)
    # without normalisation the steps are 1
    assert smoothness_loss(disp, img, normalise=False).item() == pytest.approx(2 * expected, rel=1e-6)
    # scale invariance of the normalised form
    assert smoothness_loss(disp * 7, img).item() == pytest.approx(expected, rel=1e-6)


def test_smoothness_gradcheck_and_shape_errors():
    disp = (torch.rand(1, 1, 5, 6, dtype=torch.float64) + 0.5).requires_grad_()
    img = torch.rand(1, 3, 5, 6, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda d: smoothness_loss(d, img), (disp,))
    with pytest.raises(ValueError, match=r"smoothness_loss: disp: expected shape \(B, 1, H, W\)"):
        smoothness_loss(torch.ones(1, 2, 5, 6), img)
    with pytest.raises(ValueError, match=r"smoothness_loss: image: expected shape \(B, C, 5, 6\)"):
        smoothness_loss(torch.ones(1, 1, 5, 6), torch.ones(1, 3, 4, 6))


# ---------------------------------------------------------------- consistency (eqs. 7-9)
def test_consistency_mask_on_hand_made_ratios():
    teacher = torch.full((1, 1, 1, 5), 10.0)
    d_cv = torch.tensor([19.0, 21.0, 10.0 / 1.9, 10.0 / 2.1, 10.0]).reshape(1, 1, 1, 5)
    m = consistency_mask(d_cv, teacher)
    # ratio 1.9 either way is trusted (relative difference 0.9); 2.1 either way is not (1.1 > 1)
    assert m.tolist() == [[[[0.0, 1.0, 0.0, 1.0, 0.0]]]]
    assert m.dtype == teacher.dtype


def test_consistency_mask_counts_augmented_items_and_upsamples_nearest():
    teacher = torch.full((2, 1, 4, 4), 5.0)
    d_cv = torch.full((2, 1, 2, 2), 5.0)
    d_cv[0, 0, 0, 1] = 50.0  # one coarse cell untrusted -> a 2x2 block at full resolution
    m = consistency_mask(d_cv, teacher, augmented=torch.tensor([False, True]))
    assert m.shape == (2, 1, 4, 4)
    assert m[0].sum() == 4 and m[0, 0, :2, 2:].all()
    assert m[1].all()  # augmented item: cost volume meaningless everywhere


def test_consistency_mask_distils_pixels_the_cost_volume_did_not_fully_observe():
    """ManyDepth: M = 1 - confidence * matching * (1 - augmentation). A pixel not observed under every
    hypothesis is distilled (M = 1) even where its D_cv happens to agree with the teacher."""
    teacher = torch.full((2, 1, 4, 4), 5.0)
    d_cv = torch.full((2, 1, 2, 2), 5.0)  # consistent everywhere
    confidence = torch.ones(2, 1, 2, 2)
    confidence[0, 0, 1, 0] = 0.0  # one coarse cell unobserved -> its 2x2 block at full resolution
    m = consistency_mask(d_cv, teacher, confidence=confidence)
    assert m[0].sum() == 4 and m[0, 0, 2:, :2].all() and m[1].sum() == 0
    # bool confidence, and a pixel both unconfident and inconsistent is counted once
    d_cv[0, 0, 1, 0] = 50.0
    torch.testing.assert_close(consistency_mask(d_cv, teacher, confidence=confidence > 0.5), m)
    torch.testing.assert_close(
        consistency_mask(d_cv, teacher, confidence=torch.zeros(2, 1, 2, 2)), torch.ones(2, 1, 4, 4)
    )
    with pytest.raises(ValueError, match=r"consistency_mask: confidence: expected shape \(2, 1, h, w\)"):
        consistency_mask(d_cv, teacher, confidence=torch.ones(1, 1, 2, 2))


def test_consistency_loss_value_and_teacher_gets_no_gradient():
    depth = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]], dtype=torch.float64, requires_grad=True)
    teacher = torch.tensor([[[[2.0, 2.0], [2.0, 2.0]]]], dtype=torch.float64, requires_grad=True)
    mask = torch.tensor([[[[1.0, 1.0], [0.0, 1.0]]]], dtype=torch.float64)
    loss = consistency_loss(depth, teacher, mask)
    assert loss.item() == pytest.approx((1 + 0 + 2) / 4)
    loss.backward()
    assert teacher.grad is None
    torch.testing.assert_close(depth.grad, torch.tensor([[[[-0.25, 0.0], [0.0, 0.25]]]], dtype=torch.float64))
    d = (torch.rand(1, 1, 3, 4, dtype=torch.float64) + 1).requires_grad_()
    t = torch.rand(1, 1, 3, 4, dtype=torch.float64) + 3  # |d - t| stays away from the kink at 0
    assert torch.autograd.gradcheck(lambda x: consistency_loss(x, t, torch.ones_like(t)), (d,))


def test_consistency_bad_input():
    with pytest.raises(ValueError, match=r"consistency_mask: teacher_depth: expected shape \(B, 1, H, W\)"):
        consistency_mask(torch.ones(1, 1, 2, 2), torch.ones(1, 2, 2))
    with pytest.raises(ValueError, match=r"consistency_mask: augmented: expected shape \(1,\)"):
        consistency_mask(torch.ones(1, 1, 2, 2), torch.ones(1, 1, 2, 2), augmented=torch.ones(2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"consistency_loss: depth .* must have one shape"):
        consistency_loss(torch.ones(1, 1, 2, 2), torch.ones(1, 1, 2, 3), torch.ones(1, 1, 2, 2))


# ---------------------------------------------------------------- motion mask (eq. 12)
def test_motion_mask_marks_the_moving_blob():
    rigid = torch.zeros(1, 2, 8, 8)
    flow = rigid.clone()
    flow[0, 0, 2:4, 2:4] = 3.0
    flow[0, 1, 2:4, 2:4] = 4.0  # end-point difference 5 px on 4 pixels; mean 20 / 64
    diff = flow_difference(flow, rigid)
    assert diff[0, 0, 2, 2] == 5.0 and diff.sum() == 20.0
    m = motion_mask(flow, rigid)
    assert m.dtype == torch.bool and m.sum() == 4 and m[0, 0, 2:4, 2:4].all()


def test_motion_mask_static_scene_needs_the_floor():
    g = torch.Generator().manual_seed(0)
    rigid = torch.zeros(2, 2, 16, 16)
    flow = 0.1 * torch.randn(2, 2, 16, 16, generator=g)  # flow-teacher noise on a static scene
    frac = motion_mask(flow, rigid).float().mean().item()
    assert 0.3 < frac < 0.7  # the paper's mean threshold marks a large part of a static scene as moving
    assert not motion_mask(flow, rigid, min_threshold=1.0).any()


def test_motion_mask_excludes_invalid_pixels():
    rigid = torch.zeros(1, 2, 4, 4)
    flow = torch.zeros(1, 2, 4, 4)
    flow[0, 0, 0, 0] = 100.0  # an out-of-view pixel with garbage flow
    flow[0, 0, 3, 3] = 2.0
    valid = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    valid[0, 0, 0, 0] = False
    m = motion_mask(flow, rigid, valid=valid)
    assert m.sum() == 1 and m[0, 0, 3, 3]  # tau = 2 / 15 from valid pixels only


def test_motion_mask_bad_input():
    with pytest.raises(ValueError, match=r"flow_difference: flow: expected shape \(B, 2, H, W\)"):
        motion_mask(torch.zeros(1, 3, 4, 4), torch.zeros(1, 2, 4, 4))
    with pytest.raises(ValueError, match=r"min_threshold must be >= 0"):
        motion_mask(torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4), min_threshold=-1.0)
    with pytest.raises(ValueError, match=r"motion_mask: valid: expected shape"):
        motion_mask(torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4), valid=torch.ones(1, 1, 4, 3, dtype=torch.bool))


def test_rigid_motion_is_motion_mask_on_the_teachers_rigid_flow():
    """rigid_motion (training step and evaluation) = rigid flow of eq. (11) + motion_mask of eq. (12),
    with the pixels whose rigid flow leaves the image and the items without a source frame excluded."""
    from umdepth.geometry.flow import rigid_flow
    from umdepth.losses import rigid_motion

    torch.manual_seed(0)
    b, h, w = 2, 12, 16
    K = torch.eye(4).repeat(b, 1, 1)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 10.0, 10.0, w / 2, h / 2
    depth = 2.0 + torch.rand(b, 1, h, w)
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 0, 3] = 0.3  # sideways: the rigid flow leaves the image on one side
    rigid = rigid_flow(depth, K, torch.inverse(K), T)
    flow = rigid.clone()
    flow[:, :, 4:8, 6:10] += 5.0  # a moving block
    m = rigid_motion(flow, depth, K, torch.inverse(K), T, item_valid=torch.tensor([True, False]))
    assert not m.valid.all() and not m.valid[1].any()
    torch.testing.assert_close(m.mask[:1], motion_mask(flow[:1], rigid[:1], valid=m.valid[:1]))
    assert m.mask[0, 0, 4:8, 6:10][m.valid[0, 0, 4:8, 6:10]].all() and not m.mask[1].any()
    torch.testing.assert_close(m.residual, flow_difference(flow, rigid))
    assert m.tau.shape == (b,) and m.tau[1] == 0.0  # no valid pixel: the mean over nothing is 0
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert rigid_motion(flow, depth, K, torch.inverse(K), T).residual.dtype == torch.float32
    with pytest.raises(ValueError, match="network's grid"):
        rigid_motion(flow[..., :8], depth, K, torch.inverse(K), T)


# ---------------------------------------------------------------- threshold rules of eq. (12)
def _row(values, channel=0):
    """(1, 2, 1, W) flow with ``values`` in one channel and 0 in the other."""
    f = torch.zeros(1, 2, 1, len(values), dtype=torch.float64)
    f[0, channel, 0] = torch.tensor(values, dtype=torch.float64)
    return f


def test_paper_rule_is_the_per_image_mean_with_a_strict_inequality_and_the_floor():
    rigid = torch.zeros(1, 2, 1, 4, dtype=torch.float64)
    flow = _row([0.0, 1.0, 2.0, 5.0])  # residuals 0, 1, 2, 5: mean 2
    assert motion_mask(flow, rigid, rule="paper")[0, 0, 0].tolist() == [False, False, False, True]
    assert motion_threshold(flow_difference(flow, rigid)).item() == 2.0
    # the floor acts on the residual: tau = max(2, 1.5) marks the same pixel, a floor of 5 px marks none
    assert motion_mask(flow, rigid, min_threshold=1.5)[0, 0, 0].tolist() == [False, False, False, True]
    assert not motion_mask(flow, rigid, min_threshold=5.0).any()


def test_relative_rule_hand_values():
    # rigid flow |F_hat| = 9 on pixel 8, 0 elsewhere; residuals 5 on pixel 8 and 1 on pixel 9
    rigid = _row([0.0] * 8 + [9.0, 0.0])
    flow = rigid + _row([0.0] * 8 + [5.0, 1.0], channel=1)
    residual = flow_difference(flow, rigid)
    r = motion_score(residual, rigid, "relative")
    assert r[0, 0, 0].tolist() == [0.0] * 8 + [0.5, 1.0]  # 5 / (9 + 1), 1 / (0 + 1)
    # mean 0.15; population variance (8 * 0.15^2 + 0.35^2 + 0.85^2) / 10 = 0.1025
    tau = 0.15 + 2.0 * math.sqrt(0.1025)
    assert motion_threshold(r, rule="relative").item() == pytest.approx(tau, rel=1e-12)
    assert motion_mask(flow, rigid, rule="relative")[0, 0, 0].tolist() == [False] * 9 + [True]
    # the paper's rule marks both (residual mean 0.6): the large flow's error counts as motion there
    assert motion_mask(flow, rigid, rule="paper")[0, 0, 0].tolist() == [False] * 8 + [True, True]
    # the floor (pixels, on the residual) removes the 1-px pixel from the relative mask
    assert not motion_mask(flow, rigid, rule="relative", min_threshold=1.0).any()


def test_relative_rule_two_std_margin_keeps_a_wide_outlier_set_unmarked():
    rigid = torch.zeros(1, 2, 1, 10, dtype=torch.float64)
    one = _row([0.0] * 9 + [4.0])  # p = 0.1: tau = 0.4 + 2 * 4 * 0.3 = 2.8 < 4
    three = _row([0.0] * 7 + [4.0] * 3)  # p = 0.3: tau = 1.2 + 2 * 4 * sqrt(0.21) = 4.87 > 4
    assert motion_threshold(flow_difference(one, rigid), rule="relative").item() == pytest.approx(2.8)
    assert motion_mask(one, rigid, rule="relative").sum() == 1
    assert not motion_mask(three, rigid, rule="relative").any()
    assert motion_mask(three, rigid, rule="relative", relative_stds=1.0).sum() == 3  # tau = 1.2 + 1.83
    # a constant score has std 0 and nothing above its mean
    assert not motion_mask(_row([2.0] * 10), rigid, rule="relative").any()


def test_relative_rule_statistics_use_the_valid_pixels_only():
    rigid = torch.zeros(1, 2, 1, 11, dtype=torch.float64)
    flow = _row([0.0] * 9 + [4.0, math.inf])  # an out-of-view pixel with a non-finite flow
    valid = torch.ones(1, 1, 1, 11, dtype=torch.bool)
    valid[..., 10] = False
    m = motion_mask(flow, rigid, rule="relative", valid=valid)
    assert m[0, 0, 0].tolist() == [False] * 9 + [True, False]
    assert motion_threshold(flow_difference(flow, rigid), valid, rule="relative").item() == pytest.approx(2.8)
    empty = torch.zeros_like(valid)
    assert not motion_mask(flow, rigid, rule="relative", valid=empty).any()


def test_unknown_threshold_rule_is_an_error():
    flow, rigid = torch.zeros(1, 2, 2, 2), torch.zeros(1, 2, 2, 2)
    with pytest.raises(ValueError, match=r"motion_mask: rule: expected one of paper, relative, got 'median'"):
        motion_mask(flow, rigid, rule="median")
    with pytest.raises(ValueError, match=r"motion_threshold: rule: expected one of paper, relative"):
        motion_threshold(torch.zeros(1, 1, 2, 2), rule="Paper")
    with pytest.raises(ValueError, match=r"motion_score: rule: expected"):
        motion_score(torch.zeros(1, 1, 2, 2), rigid, "mean")
    with pytest.raises(ValueError, match=r"relative_stds must be >= 0"):
        motion_mask(flow, rigid, rule="relative", relative_stds=-1.0)
    from umdepth.config.training import StudentStepConfig
    from umdepth.schema import ConfigError, from_dict

    assert from_dict(StudentStepConfig, {"motion_threshold": "relative"}).motion_threshold == "relative"
    with pytest.raises(ConfigError, match="motion_threshold"):
        from_dict(StudentStepConfig, {"motion_threshold": "median"})


def test_rigid_motion_relative_rule_matches_motion_mask():
    from umdepth.geometry.flow import rigid_flow
    from umdepth.losses import rigid_motion

    torch.manual_seed(1)
    b, h, w = 2, 12, 16
    K = torch.eye(4).repeat(b, 1, 1)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 10.0, 10.0, w / 2, h / 2
    depth = 2.0 + torch.rand(b, 1, h, w)
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 2, 3] = 0.4  # the points recede in the source view: the rigid flow contracts, every pixel stays in view
    rigid = rigid_flow(depth, K, torch.inverse(K), T)
    flow = rigid + 0.05 * torch.randn(b, 2, h, w)
    flow[:, :, 4:7, 6:9] += 3.0
    m = rigid_motion(flow, depth, K, torch.inverse(K), T, rule="relative")
    assert m.valid.all()
    torch.testing.assert_close(m.mask, motion_mask(flow, rigid, rule="relative", valid=m.valid))
    assert m.mask[:, 0, 4:7, 6:9].all() and m.mask.sum() == 2 * 9
    score = m.residual / (torch.hypot(rigid[:, :1], rigid[:, 1:]) + 1.0)
    torch.testing.assert_close(m.score, score)
    torch.testing.assert_close(
        m.tau, (score.double().mean((1, 2, 3)) + 2 * score.double().std((1, 2, 3), unbiased=False)).float()
    )
    paper = rigid_motion(flow, depth, K, torch.inverse(K), T, min_threshold=10.0)
    assert not paper.mask.any() and (paper.tau == 10.0).all()  # the floor is the reported tau
