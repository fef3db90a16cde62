"""Uncertainty loss (eq. (16)) in log-variance form and the 80th-percentile mask (eq. (20))."""

from __future__ import annotations

import math

import pytest
import torch

from umdepth.losses import soft_log_variance, uncertainty_loss, uncertainty_mask


def test_uncertainty_loss_is_minimised_at_log_r_squared():
    r = torch.tensor([0.05, 0.2, 1.3], dtype=torch.float64).reshape(1, 1, 1, 3)
    s_star = (r**2).log()
    s = s_star.clone().requires_grad_()
    loss = uncertainty_loss(r, s)
    (grad,) = torch.autograd.grad(loss, s)
    assert grad.abs().max() < 1e-6  # stationary point
    for delta in (-0.3, -0.01, 0.01, 0.3):
        assert uncertainty_loss(r, s_star + delta) > loss  # and a minimum
    # closed form at the optimum: mean(1 + log r^2)
    assert loss.item() == pytest.approx((1 + s_star).mean().item(), rel=1e-6)


def test_uncertainty_loss_value_and_detached_residual():
    r = torch.tensor([[[[0.5, 1.0]]]], requires_grad=True)
    s = torch.tensor([[[[0.0, math.log(2.0)]]]], requires_grad=True)
    loss = uncertainty_loss(r, s)
    assert loss.item() == pytest.approx(((0.25 + 0.0) + (1.0 / 2.0 + math.log(2.0))) / 2, rel=1e-6)
    loss.backward()
    assert r.grad is None  # the residual is detached: eq. (16) trains only the variance
    assert s.grad is not None


def test_uncertainty_loss_is_float32_under_bf16_and_weighted_mean():
    r = torch.rand(2, 1, 4, 4).bfloat16()
    s = torch.zeros(2, 1, 4, 4, dtype=torch.bfloat16)
    assert uncertainty_loss(r, s).dtype == torch.float32
    w = torch.zeros(2, 1, 4, 4)
    w[0] = 1
    torch.testing.assert_close(uncertainty_loss(r, s, w), (r[0].float() ** 2).mean())


def test_uncertainty_loss_gradcheck():
    r = torch.rand(1, 1, 3, 4, dtype=torch.float64)
    raw = torch.randn(1, 1, 3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: uncertainty_loss(r, soft_log_variance(x)), (raw,))


def test_soft_log_variance_floor():
    raw = torch.tensor([-100.0, math.log(1e-6), 0.0, 5.0], dtype=torch.float64)
    s = soft_log_variance(raw, floor=1e-6)
    assert s[0].item() == pytest.approx(math.log(1e-6), rel=1e-9)  # never below the floor
    assert s[1].item() == pytest.approx(math.log(2e-6), rel=1e-9)
    assert s[3].item() == pytest.approx(5.0, abs=1e-6)  # transparent for large variances
    # bounded below even when the residual vanishes
    assert uncertainty_loss(torch.zeros(1, 1, 1, 1), soft_log_variance(torch.full((1, 1, 1, 1), -1e4))) > -14
    with pytest.raises(ValueError, match="floor must be > 0"):
        soft_log_variance(raw, floor=0.0)


def test_uncertainty_mask_is_the_per_image_top_20_percent():
    var = torch.stack([torch.arange(100.0), torch.arange(100.0) * 10 + 5]).reshape(2, 1, 10, 10)
    m = uncertainty_mask(var)
    assert m.shape == (2, 1, 10, 10) and m.dtype == torch.bool
    assert m[0].sum() == 20 and m[1].sum() == 20  # quantile per image: the second image's scale is irrelevant
    assert m[0].flatten()[80:].all() and not m[0].flatten()[:80].any()
    # threshold equals torch.quantile's (linear interpolation)
    q = torch.quantile(var.flatten(1), 0.8, dim=1)
    torch.testing.assert_close(m, var > q.reshape(2, 1, 1, 1))
    torch.testing.assert_close(uncertainty_mask(var.log1p()), m)  # log-variance gives the same mask


def test_uncertainty_bad_input():
    with pytest.raises(ValueError, match=r"uncertainty_loss: residual \(1, 1, 2, 2\) and log_variance"):
        uncertainty_loss(torch.ones(1, 1, 2, 2), torch.ones(1, 1, 2, 3))
    with pytest.raises(ValueError, match=r"uncertainty_mask: variance: expected shape"):
        uncertainty_mask(torch.ones(1, 2, 2))
    with pytest.raises(ValueError, match=r"quantile must be in \(0, 1\)"):
        uncertainty_mask(torch.ones(1, 1, 2, 2), quantile=1.0)
