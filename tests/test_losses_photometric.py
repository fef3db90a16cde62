"""Photometric error (eq. (4)), minimum over sources (eq. (5)) and automasking."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from umdepth.losses import (
    automask,
    masked_mean,
    min_over_sources,
    photometric_error,
    photometric_loss,
    ssim,
    ssim_stats,
)
from umdepth.losses.photometric import identity_errors


def smooth_texture(
    b: int = 1, c: int = 3, h: int = 24, w: int = 32, seed: int = 0, dtype=torch.float32
) -> torch.Tensor:
    """A blurred-noise image in [0, 1]: structure at several scales, like a photograph patch."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, c, h // 4, w // 4, generator=g, dtype=dtype)
    x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)
    return (0.8 * x + 0.2 * torch.rand(b, c, h, w, generator=g, dtype=dtype)).clamp(0, 1)


def reference_box_ssim(x: torch.Tensor, y: torch.Tensor, c1: float = 0.01**2, c2: float = 0.03**2) -> torch.Tensor:
    """Pixel-by-pixel SSIM over reflect-padded 3x3 windows (population statistics), written as the definition."""
    xp = F.pad(x, (1, 1, 1, 1), mode="reflect")
    yp = F.pad(y, (1, 1, 1, 1), mode="reflect")
    out = torch.empty_like(x)
    for i in range(x.shape[2]):
        for j in range(x.shape[3]):
            wx = xp[:, :, i : i + 3, j : j + 3].flatten(2)
            wy = yp[:, :, i : i + 3, j : j + 3].flatten(2)
            mx, my = wx.mean(-1), wy.mean(-1)
            vx = ((wx - mx[..., None]) ** 2).mean(-1)
            vy = ((wy - my[..., None]) ** 2).mean(-1)
            cov = ((wx - mx[..., None]) * (wy - my[..., None])).mean(-1)
            out[:, :, i, j] = ((2 * mx * my + c1) * (2 * cov + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    return out


def test_ssim_of_an_image_with_itself_is_one_and_pe_is_zero():
    img = smooth_texture()
    for window in ("box3", "gaussian11"):
        torch.testing.assert_close(ssim(img, img, window=window), torch.ones_like(img))
        assert photometric_error(img, img, ssim_window=window).abs().max() < 1e-6


def test_box_ssim_matches_the_definition():
    x = smooth_texture(h=6, w=7, seed=1, dtype=torch.float64)
    y = smooth_texture(h=6, w=7, seed=2, dtype=torch.float64)
    torch.testing.assert_close(ssim(x, y), reference_box_ssim(x, y))


def test_ssim_statistics_stay_float32_under_bf16():
    x, y = smooth_texture(seed=10).bfloat16(), smooth_texture(seed=11).bfloat16()
    ref = ssim(x.float(), y.float())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under_autocast = ssim(x, y)
    assert under_autocast.dtype == torch.float32
    torch.testing.assert_close(under_autocast, ref)


def test_pe_of_a_constant_offset_matches_hand_computation():
    # flat images: sigma terms vanish, SSIM = (2 a b + c1) / (a^2 + b^2 + c1), L1 = |a - b|
    a, b, c1 = 0.4, 0.5, 0.01**2
    pred = torch.full((1, 3, 5, 5), a, dtype=torch.float64)
    tgt = torch.full((1, 3, 5, 5), b, dtype=torch.float64)
    s = (2 * a * b + c1) / (a * a + b * b + c1)
    expected = 0.85 / 2 * (1 - s) + 0.15 * 0.1
    pe = photometric_error(pred, tgt)
    assert pe.shape == (1, 1, 5, 5)
    torch.testing.assert_close(pe, torch.full_like(pe, expected))
    torch.testing.assert_close(photometric_error(pred, tgt, alpha=0.0), torch.full_like(pe, 0.1))


def test_kornia_gaussian_ssim_is_a_different_operator():
    # a warp error: the target shifted by one pixel plus noise
    x = smooth_texture(h=48, w=64, seed=3)
    y = torch.roll(x, 1, dims=3) + 0.02 * torch.randn(x.shape, generator=torch.Generator().manual_seed(4))
    box = (1 - ssim(x, y)) / 2
    gauss = (1 - ssim(x, y, window="gaussian11")) / 2
    assert (gauss - box).abs().mean() / box.mean() > 0.1  # measured ~0.3-0.38: not the same operator


def test_shared_target_statistics_give_the_same_ssim():
    x, y = smooth_texture(seed=12), smooth_texture(seed=13)
    torch.testing.assert_close(ssim(x, y, y_stats=ssim_stats(y)), ssim(x, y))
    with pytest.raises(ValueError, match=r"ssim: y_stats: expected statistics of shape"):
        ssim(x, y, y_stats=ssim_stats(y[..., :4]))


def test_photometric_error_gradcheck():
    pred = smooth_texture(h=6, w=7, seed=5, dtype=torch.float64).requires_grad_()
    tgt = smooth_texture(h=6, w=7, seed=6, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda p: photometric_error(p, tgt), (pred,))
    stats = ssim_stats(tgt)
    assert torch.autograd.gradcheck(lambda p: photometric_error(p, tgt, target_stats=stats), (pred,))


def test_min_over_sources_takes_the_per_pixel_minimum():
    a = torch.tensor([[[[1.0, 5.0]]]])
    b = torch.tensor([[[[3.0, 2.0]]]])
    torch.testing.assert_close(min_over_sources([a, b]), torch.tensor([[[[1.0, 2.0]]]]))
    torch.testing.assert_close(min_over_sources(torch.cat([a, b], 1)), torch.tensor([[[[1.0, 2.0]]]]))
    with pytest.raises(ValueError, match="min_over_sources: expected at least one source"):
        min_over_sources([])


def test_automask_drops_pixels_the_unwarped_source_explains_better():
    rep = torch.tensor([[[[0.1, 0.5, 0.3]]]])
    ident = torch.tensor([[[[0.4, 0.2, 0.3]]]])
    residual, mask = automask(rep, ident, noise_std=0.0)
    assert mask.tolist() == [[[[True, False, False]]]]  # the tie counts as static (masked)
    torch.testing.assert_close(residual, torch.tensor([[[[0.1, 0.2, 0.3]]]]))


def test_automask_noise_is_reproducible_with_a_generator():
    rep = torch.full((1, 1, 8, 8), 0.3)
    ident = torch.full((1, 1, 8, 8), 0.3)
    _, m1 = automask(rep, ident, generator=torch.Generator().manual_seed(7))
    _, m2 = automask(rep, ident, generator=torch.Generator().manual_seed(7))
    assert torch.equal(m1, m2) and 0 < m1.sum() < 64  # the noise breaks ties both ways


def test_photometric_loss_weights_and_automask():
    tgt = smooth_texture(seed=8)
    other = smooth_texture(seed=9)
    # a static source equal to the target: the identity error is 0 everywhere, so every pixel is masked
    res = photometric_loss([other], tgt, identity_sources=[tgt], noise_std=0.0)
    assert res.weight.sum() == 0 and res.loss == 0
    # without automasking the loss is the mean of the minimum error; a zero weight map gives 0, not NaN
    plain = photometric_loss([other, tgt * 0.5], tgt)
    torch.testing.assert_close(plain.loss, masked_mean(plain.residual), rtol=1e-6, atol=0)
    torch.testing.assert_close(plain.loss, plain.residual.mean(), rtol=1e-5, atol=0)
    zero = photometric_loss([other], tgt, weight=torch.zeros(1, 1, 24, 32))
    assert zero.loss == 0 and torch.isfinite(zero.loss)
    half = torch.zeros(1, 1, 24, 32)
    half[..., :16] = 1
    weighted = photometric_loss([other], tgt, weight=half)
    torch.testing.assert_close(weighted.loss, weighted.residual[..., :16].mean(), rtol=1e-5, atol=0)


def test_precomputed_identity_errors_give_the_same_loss_and_noise():
    tgt, a, b = smooth_texture(seed=10), smooth_texture(seed=11), smooth_texture(seed=12)
    warped = [0.7 * a + 0.3 * tgt, 0.6 * b + 0.4 * tgt]
    ident = identity_errors([a, b], tgt)
    assert all(torch.equal(e, photometric_error(s, tgt)) and not e.requires_grad for e, s in zip(ident, (a, b)))
    here = photometric_loss(warped, tgt, identity_sources=[a, b], generator=torch.Generator().manual_seed(5))
    given = photometric_loss(
        warped, tgt, identity_sources=[a, b], identity=ident, generator=torch.Generator().manual_seed(5)
    )
    assert (
        torch.equal(here.loss, given.loss)
        and torch.equal(here.weight, given.weight)
        and torch.equal(here.residual, given.residual)
    )
    with pytest.raises(ValueError, match=r"identity: expected one error per identity source \(2\), got 1"):
        photometric_loss(warped, tgt, identity_sources=[a, b], identity=ident[:1])


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: ssim(torch.ones(1, 3, 4, 4), torch.ones(1, 3, 4, 5)),
            r"ssim: expected two \(B, C, H, W\) tensors of one shape",
        ),
        (lambda: ssim(torch.ones(1, 3, 4, 4), torch.ones(1, 3, 4, 4), window="box5"), r"ssim: window"),
        (
            lambda: photometric_error(torch.ones(1, 3, 4, 4), torch.ones(1, 3, 4, 4), alpha=1.5),
            r"alpha must be in \[0, 1\]",
        ),
        (lambda: photometric_loss([], torch.ones(1, 3, 4, 4)), r"photometric_loss: warped: expected at least one"),
        (lambda: automask(torch.ones(1, 1, 4, 4), torch.ones(1, 1, 4, 5)), r"automask: identity errors"),
    ],
)
def test_photometric_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_box3_is_the_reflection_padded_3x3_mean_and_returns_a_contiguous_tensor():
    """_box3 runs its conv channels_last on CPU (speed) but hands back an ordinary contiguous tensor."""
    import torch.nn.functional as F

    from umdepth.losses.photometric import _box3

    t = torch.rand(2, 5, 7, 9, dtype=torch.float64)
    ref = F.avg_pool2d(F.pad(t, (1, 1, 1, 1), mode="reflect"), 3, stride=1)
    out = _box3(t)
    assert out.is_contiguous() and out.shape == t.shape
    torch.testing.assert_close(out, ref)
