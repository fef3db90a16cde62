"""Uncertainty loss (eq. (16)) in log-variance form and the 80th-percentile mask (eq. (20))."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
import torch.nn.functional as F

from umdepth.geometry import pose_vec_to_mat
from umdepth.losses import (
    ObjectiveConfig,
    ObjectiveInputs,
    build_objective,
    soft_log_variance,
    uncertainty_loss,
    uncertainty_mask,
)
from umdepth.models.pbu_hrnet import PBUHRNet, PBUHRNetConfig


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


def test_uncertainty_loss_value_and_residual_gradient():
    r = torch.tensor([[[[0.5, 1.0]]]], requires_grad=True)
    s = torch.tensor([[[[0.0, math.log(2.0)]]]], requires_grad=True)
    loss = uncertainty_loss(r, s)
    assert loss.item() == pytest.approx(((0.25 + 0.0) + (1.0 / 2.0 + math.log(2.0))) / 2, rel=1e-6)
    loss.backward()
    # eq. (16) as written: d/dr (r^2 / sigma^2) / N = 2 r / (sigma^2 N): an uncertain pixel pulls less
    torch.testing.assert_close(r.grad, torch.tensor([[[[2 * 0.5 / 1.0 / 2, 2 * 1.0 / 2.0 / 2]]]]))
    torch.testing.assert_close(s.grad, torch.tensor([[[[(1 - 0.25) / 2, (1 - 1.0 / 2.0) / 2]]]]))


def test_uncertainty_loss_detached_residual_trains_only_the_variance():
    r = torch.tensor([[[[0.5, 1.0]]]], requires_grad=True)
    s = torch.tensor([[[[0.0, math.log(2.0)]]]], requires_grad=True)
    loss = uncertainty_loss(r, s, residual_gradient=False)
    torch.testing.assert_close(loss, uncertainty_loss(r, s))  # same value
    loss.backward()
    assert r.grad is None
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
    with pytest.raises(ValueError, match=r"uncertainty_mask: log_var: expected shape"):
        uncertainty_mask(torch.ones(1, 2, 2))
    with pytest.raises(ValueError, match=r"quantile must be in \(0, 1\)"):
        uncertainty_mask(torch.ones(1, 1, 2, 2), quantile=1.0)


# ---- eq. (16) inside the objective, on a real PBU-HRNet decoder -------------------------------------

ENC = ((8, 8, 16, 32, 64), (2, 4, 8, 16, 32))  # ResNet-like strides 2..32
B, IMG_H, IMG_W = 1, 64, 96  # the stride-32 level must be 2 x 2 or more (reflection padding)


def _tiny_pbu(head_detached: bool | None, *, refine: bool = True) -> PBUHRNet:
    """None: the config's default for the head's detachment."""
    detach = {} if head_detached is None else {"uncertainty_detach": head_detached}
    cfg = PBUHRNetConfig(
        channels=(4, 4, 8, 8, 8, 8),
        n_bins=8,
        bin_width_hidden=8,
        bin_logit_hidden=8,
        prompt_size=(2, 4),
        refine_hidden=4,
        min_depth=1.0,
        max_depth=10.0,
        refine=refine,
        **detach,
    )
    torch.manual_seed(0)
    return PBUHRNet(*ENC, cfg)


def _scene(seed: int = 0) -> tuple[list[torch.Tensor], ObjectiveInputs]:
    """Fixed encoder features and a textured target whose sources are shifted copies (depth matters)."""
    g = torch.Generator().manual_seed(seed)
    feats = [torch.randn(B, c, IMG_H // r, IMG_W // r, generator=g) for c, r in zip(*ENC)]
    noise = torch.rand(B, 3, IMG_H // 4, IMG_W // 4, generator=g)
    target = F.interpolate(noise, size=(IMG_H, IMG_W), mode="bilinear", align_corners=False)
    K = torch.eye(4).expand(B, 4, 4).clone()
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 0.58 * IMG_W, 1.92 * IMG_H, 0.5 * IMG_W, 0.5 * IMG_H
    poses = {f: pose_vec_to_mat(torch.zeros(B, 3), torch.tensor([[0.05 * f, 0.0, 0.0]]).expand(B, 3)) for f in (-1, 1)}
    sources = {f: torch.roll(target, shifts=2 * f, dims=-1) for f in (-1, 1)}
    inputs = ObjectiveInputs(target=target, sources=sources, poses=poses, K=K, inv_K=torch.linalg.inv(K))
    return feats, inputs


def _with_outputs(inputs: ObjectiveInputs, out) -> ObjectiveInputs:
    scales = tuple(out.scales)
    return dataclasses.replace(
        inputs, depth={s: out[s].depth for s in scales}, log_variance={s: out[s].log_var for s in scales}
    )


def _depth_params(dec: PBUHRNet) -> dict[str, torch.nn.Parameter]:
    """Every parameter that produces depth: trunk, bin widths, bin logits, refiner (not the variance head)."""
    return {n: p for n, p in dec.named_parameters() if ".uncertainty." not in n}


@pytest.mark.parametrize("mode", ["default", "paper", "detached"])
def test_uncertainty_term_moves_depth_only_in_the_paper_form(mode):
    """Residual with gradient (the default and the paper form, whether or not the head reads the feature
    through a stop-gradient): L_u's gradient
    reaches the layers that produce depth. Detached form (both switches): the variance head only."""
    dec = _tiny_pbu(head_detached=None if mode == "default" else mode == "detached")
    feats, inputs = _scene()
    residual = {} if mode == "default" else {"uncertainty_residual": "gradient" if mode == "paper" else "detached"}
    objective = build_objective(ObjectiveConfig(terms=("uncertainty",), photometric_mask="none", **residual))
    total, _ = objective(_with_outputs(inputs, dec(feats)))
    params = _depth_params(dec)
    grads = dict(zip(params, torch.autograd.grad(total, list(params.values()), allow_unused=True, retain_graph=True)))
    moved = {n for n, g in grads.items() if g is not None and g.abs().sum() > 0}
    # the variance head trains in both forms (at init only its last conv: that conv's weights start at zero)
    head = [heads.uncertainty.out.conv.bias for heads in dec.heads.values()]
    assert all(g.abs().sum() > 0 for g in torch.autograd.grad(total, head))
    if mode != "detached":
        for part in ("heads.0.logits.", "heads.3.logits.", "bin_widths.", "proj."):
            assert any(n.startswith(part) for n in moved), part
    else:
        assert moved == set()


def test_objective_logs_log_variance_statistics_outside_the_total():
    dec = _tiny_pbu(head_detached=False)
    feats, inputs = _scene()
    out = dec(feats)
    with torch.no_grad():  # a spatially varying variance
        lv = {s: out[s].log_var + torch.linspace(-1.0, 1.0, out[s].log_var.shape[-1]) for s in out.scales}
    x = dataclasses.replace(_with_outputs(inputs, out), log_variance=lv)
    cfg = ObjectiveConfig(terms=("photometric", "uncertainty"), photometric_mask="none")
    total, terms = build_objective(cfg)(x)
    stats = {k: v for k, v in terms.items() if k.startswith("uncertainty/")}
    assert set(stats) == {
        "uncertainty/log_var_mean",
        "uncertainty/log_var_std",
        "uncertainty/log_var_min",
        "uncertainty/log_var_max",
    }
    assert all(not v.requires_grad and v.ndim == 0 for v in stats.values())
    torch.testing.assert_close(total, terms["photometric"] + terms["uncertainty"])  # statistics never enter the loss
    full = torch.cat(
        [F.interpolate(v, size=(IMG_H, IMG_W), mode="bilinear", align_corners=False).flatten() for v in lv.values()]
    )
    torch.testing.assert_close(stats["uncertainty/log_var_mean"], full.mean())
    torch.testing.assert_close(stats["uncertainty/log_var_std"], full.std(correction=0))
    torch.testing.assert_close(stats["uncertainty/log_var_min"], full.min())
    torch.testing.assert_close(stats["uncertainty/log_var_max"], full.max())


def _train(mode: str, terms: tuple[str, ...], steps: int) -> tuple[list[dict[str, float]], torch.Tensor]:
    dec = _tiny_pbu(head_detached=mode == "detached", refine=False)
    feats, inputs = _scene()
    objective = build_objective(
        ObjectiveConfig(
            terms=terms, photometric_mask="none", uncertainty_residual="gradient" if mode == "paper" else "detached"
        )
    )
    opt = torch.optim.Adam(dec.parameters(), lr=1e-3)
    logged = []
    for _ in range(steps):
        total, values = objective(_with_outputs(inputs, dec(feats)))
        opt.zero_grad()
        total.backward()
        opt.step()
        logged.append({k: float(v.detach()) for k, v in values.items()} | {"total": float(total.detach())})
    with torch.no_grad():
        return logged, dec(feats)[0].depth


def test_paper_form_training_stays_finite_with_sigma2_off_its_floor():
    """20 Adam steps of photometric + smoothness + L_u with gradient through the residual and the shared
    feature: every value finite, log sigma^2 well above its soft floor (log 1e-6) and below 0, not one
    value everywhere, and L_u down."""
    log, _ = _train("paper", ("photometric", "smoothness", "uncertainty"), 20)
    assert all(math.isfinite(v) for rec in log for v in rec.values())
    floor = math.log(PBUHRNetConfig().uncertainty_floor)
    assert all(rec["uncertainty/log_var_min"] > floor + 3.0 and rec["uncertainty/log_var_max"] < 0.0 for rec in log)
    assert log[-1]["uncertainty/log_var_std"] > 0.05
    assert log[-1]["uncertainty"] < log[0]["uncertainty"]


def test_only_the_paper_form_separates_the_table_iv_no_refine_rows():
    """'w/ Uncertainty (no refine)' against 'w/o' (the same decoder with and without L_u): with both parts
    detached L_u trains the variance head alone, so the depth is bit-identical; the paper form moves it."""
    with_u, without_u = ("photometric", "smoothness", "uncertainty"), ("photometric", "smoothness")
    _, detached = _train("detached", with_u, 4)
    _, detached_plain = _train("detached", without_u, 4)
    assert torch.equal(detached, detached_plain)
    _, paper = _train("paper", with_u, 4)
    _, paper_plain = _train("paper", without_u, 4)
    torch.testing.assert_close(paper_plain, detached_plain)  # without L_u the two forms are one training
    # small after 4 Adam steps (both terms lower the residual; Adam's step ignores the scale) but real
    assert (paper - paper_plain).abs().max() > 1e-5


def test_uncertainty_term_depth_gradient_is_the_derivative_of_its_value():
    """With the residual carrying gradient, L_u's depth gradient is its true derivative (float64 gradcheck)."""
    _, inputs = _scene()
    x64 = dataclasses.replace(
        inputs,
        target=inputs.target.double(),
        sources={f: v.double() for f, v in inputs.sources.items()},
        poses={f: v.double() for f, v in inputs.poses.items()},
        K=inputs.K.double(),
        inv_K=inputs.inv_K.double(),
    )
    g = torch.Generator().manual_seed(1)
    depth = (2.0 + torch.rand(B, 1, IMG_H // 8, IMG_W // 8, generator=g, dtype=torch.float64)).requires_grad_()
    log_var = (
        math.log(1e-2) + 0.5 * torch.randn(B, 1, IMG_H // 8, IMG_W // 8, generator=g, dtype=torch.float64)
    ).requires_grad_()
    unc = build_objective(ObjectiveConfig(terms=("uncertainty",), scales=(3,), photometric_mask="none"))
    assert torch.autograd.gradcheck(
        lambda d, s: unc(dataclasses.replace(x64, depth={3: d}, log_variance={3: s}))[0],
        (depth, log_var),
        fast_mode=True,
    )
