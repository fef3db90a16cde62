"""ManyDepth cost volume: recovery of a known depth, augmentations, confidence, adaptive range."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from umdepth.geometry.camera import scale_intrinsics
from umdepth.geometry.warp import warp_image
from umdepth.models.cost_volume import AdaptiveDepthRange, depth_hypotheses, matching_cost_volume

H, W = 48, 160


def _K(b: int, h: int = H, w: int = W) -> torch.Tensor:
    K = torch.eye(4).repeat(b, 1, 1)
    K[:, 0, 0], K[:, 0, 2] = 0.58 * w, 0.5 * w
    K[:, 1, 1], K[:, 1, 2] = 1.92 * h, 0.5 * h
    return K


def _pose(b: int, tx: float = 0.3, tz: float = 0.5) -> torch.Tensor:
    # the lookup frame (t - 1) is behind and left of the current one: current-camera points sit
    # further away and shifted right in the lookup camera
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 0, 3], T[:, 2, 3] = tx, tz
    return T


def _scene(b: int = 2, c: int = 8, seed: int = 0):
    """Random smooth features of the lookup frame, a banded true depth and the current-frame
    features rendered from them by the true depth and pose."""
    g = torch.Generator().manual_seed(seed)
    lookup = F.avg_pool2d(torch.randn(b, c, H, W, generator=g), 3, stride=1, padding=1)
    bins = depth_hypotheses(1.0, 10.0, 96)
    cols = torch.arange(W) // 20  # 8 vertical bands, each at one hypothesis
    true_idx = torch.tensor([5, 12, 20, 30, 8, 16, 25, 40])[cols].view(1, 1, 1, W).expand(b, 1, H, W)
    depth = bins[true_idx]
    K = _K(b)
    T = _pose(b)
    current, valid = warp_image(lookup, depth, K, torch.linalg.inv(K), T, padding_mode="zeros")
    current = current + 0.01 * torch.randn(current.shape, generator=g)
    return current, lookup, T, K, bins, true_idx, valid


def test_cost_volume_recovers_true_depth_bin():
    current, lookup, T, K, bins, true_idx, valid = _scene()
    cv = matching_cost_volume(current, lookup, T, K, bins, edge_margin=2, chunk=7)
    assert cv.cost.shape == (2, 96, H, W) and cv.confidence.shape == cv.lowest_cost_depth.shape == (2, 1, H, W)
    conf = cv.confidence.bool() & valid
    assert conf.float().mean() > 0.5
    est_idx = torch.bucketize(cv.lowest_cost_depth, bins, right=False).clamp(max=95)
    est_idx = torch.where((bins[est_idx] - cv.lowest_cost_depth).abs() < 1e-4, est_idx, est_idx - 1)
    hit = ((est_idx - true_idx).abs() <= 1)[conf].float().mean().item()
    print(f"cost volume: {hit:.1%} of confident pixels within +-1 bin of the true depth (chance {3 / 96:.1%})")
    assert hit > 0.8


def test_chunking_does_not_change_values():
    current, lookup, T, K, bins, *_ = _scene(b=1)
    a = matching_cost_volume(current, lookup, T, K, bins, chunk=96)
    b = matching_cost_volume(current, lookup, T, K, bins, chunk=5)
    torch.testing.assert_close(a.cost, b.cost)
    assert torch.equal(a.confidence, b.confidence) and torch.equal(a.lowest_cost_depth, b.lowest_cost_depth)


def _corr(a: torch.Tensor, b: torch.Tensor) -> float:
    return torch.corrcoef(torch.stack([a, b]))[0, 1].item()


@pytest.mark.parametrize("tz", [0.0, 0.5], ids=["sideways", "sideways_and_forward"])
def test_static_camera_cost_volume_is_uninformative(tz):
    """Lookup = current frame (ManyDepth's static-camera augmentation) while the pose still says the
    camera moved. Every hypothesis then compares the frame with a shifted copy of itself, so the
    argmin depends on the texture's self-similarity, not on the scene's depth: D_cv hits the true
    bin at chance rate and does not correlate with the true depth (the real lookup: ~99 % and 0.99)."""
    current, lookup, _, K, bins, true_idx, _ = _scene()
    T = _pose(2, tx=0.3, tz=tz)
    true = bins[true_idx]
    real = matching_cost_volume(current, lookup, T, K, bins) if tz else None
    static = matching_cost_volume(current, current, T, K, bins)
    conf = static.confidence.bool()
    hit = ((static.lowest_cost_depth - true).abs() < 0.1)[conf].float().mean().item()
    corr = _corr(static.lowest_cost_depth[conf], true[conf])
    print(
        f"static camera ({T[0, :3, 3].tolist()}): {hit:.1%} within a bin of the true depth (chance 3.1%), "
        f"corr {corr:+.2f}"
    )
    assert hit < 0.1
    assert abs(corr) < (0.35 if tz else 0.15)
    if real is not None:  # the same pair with the real lookup frame is informative
        c = real.confidence.bool()
        assert _corr(real.lowest_cost_depth[c], true[c]) > 0.95


def test_skip_items_get_zero_cost_and_no_confidence():
    current, lookup, T, K, bins, *_ = _scene()
    cv = matching_cost_volume(current, lookup, T, K, bins, skip=torch.tensor([True, False]))
    assert cv.cost[0].abs().sum() == 0 and cv.confidence[0].sum() == 0
    assert cv.cost[1].abs().sum() > 0 and cv.confidence[1].sum() > 0


def test_confidence_excludes_border_and_unobserved():
    current, lookup, _, K, bins, *_ = _scene(b=1)
    T = _pose(1, tx=0.5, tz=0.0)  # sideways: near hypotheses of right-border pixels leave the image
    cv = matching_cost_volume(current, lookup, T, K, bins, edge_margin=2)
    conf = cv.confidence[0, 0]
    assert conf[:2].sum() == 0 and conf[-2:].sum() == 0 and conf[:, :2].sum() == 0 and conf[:, -2:].sum() == 0
    # masked by confidence, and where every hypothesis is observed a cost is nonzero somewhere
    assert (cv.cost[0][:, conf == 0] == 0).all()
    # shifted right by fx * 0.5 / d >= 4.6 px: the right border is never fully observed
    assert conf[:, W - 6 :].sum() == 0
    assert conf[2:-2, 2 : W // 2].all()


def test_cost_volume_errors():
    current, lookup, T, K, bins, *_ = _scene(b=1)
    with pytest.raises(ValueError, match="current/lookup"):
        matching_cost_volume(current, lookup[..., :-1], T, K, bins)
    with pytest.raises(ValueError, match="T_lookup_from_current"):
        matching_cost_volume(current, lookup, T[:, :3], K, bins)
    with pytest.raises(ValueError, match="depth_bins"):
        matching_cost_volume(current, lookup, T, K, bins[:1])
    with pytest.raises(ValueError, match="skip"):
        matching_cost_volume(current, lookup, T, K, bins, skip=torch.tensor([True, False]))
    with pytest.raises(ValueError, match="min_depth/max_depth"):
        depth_hypotheses(5.0, 1.0, 8)


def test_intrinsics_scaled_to_feature_resolution_match_monodepth2():
    K_full = _K(1, 4 * H, 4 * W)
    torch.testing.assert_close(scale_intrinsics(K_full, 0.25, 0.25), _K(1))


# ---- adaptive depth range ----------------------------------------------------------------------------


def _teacher_depth():
    d = torch.full((2, 1, 4, 4), 10.0)
    d[0, 0, 0, 0], d[1, 0, 0, 0] = 1.0, 3.0
    d[0, 0, 1, 1], d[1, 0, 1, 1] = 20.0, 40.0
    return d


def test_adaptive_range_ema_step_by_hand():
    r = AdaptiveDepthRange()
    assert r.min_depth.item() == pytest.approx(0.1) and r.max_depth.item() == pytest.approx(10.0)
    r.update(_teacher_depth())
    # per-image minima 1, 3 -> mean 2 -> x0.9 = 1.8; maxima 20, 40 -> 30 -> x1.1 = 33
    assert r.min_depth.item() == pytest.approx(0.99 * 0.1 + 0.01 * 1.8)
    assert r.max_depth.item() == pytest.approx(0.99 * 10.0 + 0.01 * 33.0)
    b = AdaptiveDepthRange(reduction="batch")
    b.update(_teacher_depth())
    assert b.min_depth.item() == pytest.approx(0.99 * 0.1 + 0.01 * 0.9)
    assert b.max_depth.item() == pytest.approx(0.99 * 10.0 + 0.01 * 44.0)
    floor = AdaptiveDepthRange(floor=0.5, init_min=0.6)
    floor.update(torch.full((1, 1, 2, 2), 0.05))
    assert floor.min_depth.item() == pytest.approx(0.99 * 0.6 + 0.01 * 0.5)


def test_adaptive_range_freeze_and_state_dict():
    r = AdaptiveDepthRange()
    for _ in range(3):
        r.update(_teacher_depth())
    r.freeze()
    before = (r.min_depth.item(), r.max_depth.item())
    r.update(_teacher_depth() * 5)
    assert (r.min_depth.item(), r.max_depth.item()) == before
    state = r.state_dict()
    assert set(state) == {"min_depth", "max_depth", "frozen"}
    fresh = AdaptiveDepthRange()
    fresh.load_state_dict(state)
    assert fresh.is_frozen and fresh.min_depth.item() == before[0] and fresh.max_depth.item() == before[1]
    bins = fresh.hypotheses(96)
    assert bins[0].item() == pytest.approx(before[0]) and bins[-1].item() == pytest.approx(before[1], rel=1e-6)


def test_adaptive_range_errors():
    r = AdaptiveDepthRange()
    with pytest.raises(ValueError, match="teacher_depth"):
        r.update(torch.ones(2, 4, 4))
    with pytest.raises(ValueError, match="NaN"):
        r.update(torch.full((1, 1, 2, 2), float("nan")))
    with pytest.raises(ValueError, match="reduction"):
        AdaptiveDepthRange(reduction="median")
    with pytest.raises(ValueError, match="init_min"):
        AdaptiveDepthRange(init_min=5.0, init_max=1.0)


def test_cost_volume_on_rendered_world_pair_beats_chance():
    """The synthetic world (96x320, frame 2 against frame 1, true ego pose, RGB as the features):
    on textured static pixels the argmin lands within one bin of the true depth far more often than
    chance, despite the weak parallax of forward motion near the image centre."""
    import numpy as np

    from umdepth.data.synthetic import Rig, SceneConfig, make_drive

    drive = make_drive(SceneConfig(), Rig.kitti_like(320, 96), num_frames=3, seed=0)
    cur, prev = drive.render(2), drive.render(1)
    T = torch.from_numpy(np.linalg.inv(drive.poses[1]) @ drive.poses[2]).float()[None]  # lookup_from_current
    K = torch.eye(4)[None].clone()
    K[0, :3, :3] = torch.from_numpy(drive.rig.K).float()

    def feats(frame):
        return torch.from_numpy(frame.rgb).permute(2, 0, 1)[None].float() / 255.0

    bins = depth_hypotheses(1.0, 40.0, 96)
    cv = matching_cost_volume(feats(cur), feats(prev), T, K, bins)
    depth = torch.from_numpy(cur.depth)[None, None]
    textured = torch.from_numpy(~cur.textureless & ~cur.dynamic & ~cur.sky)[None, None]
    ok = cv.confidence.bool() & textured & (depth > 1.0) & (depth < 40.0)
    spacing = (bins[1] - bins[0]).item()
    hit = ((cv.lowest_cost_depth - depth).abs() <= spacing)[ok].float().mean().item()
    print(
        f"rendered pair: {hit:.1%} of {ok.float().mean():.0%} textured confident px within a bin (chance {3 / 96:.1%})"
    )
    assert ok.float().mean() > 0.3
    assert hit > 3 * (3 / 96)


def test_adaptive_range_calibrate_is_the_ema_fixed_point():
    d = _teacher_depth()
    r = AdaptiveDepthRange()
    r.calibrate(d)
    # per-image minima 1, 3 -> 2 x 0.9; maxima 20, 40 -> 30 x 1.1: set at once, no EMA
    assert r.min_depth.item() == pytest.approx(1.8) and r.max_depth.item() == pytest.approx(33.0)
    ema = AdaptiveDepthRange(momentum=0.5)
    for _ in range(60):
        ema.update(d)
    assert ema.min_depth.item() == pytest.approx(1.8) and ema.max_depth.item() == pytest.approx(33.0)
    r.freeze()
    r.calibrate(d * 2)  # calibrating sets the value the freeze keeps, even when frozen
    assert r.min_depth.item() == pytest.approx(3.6) and r.is_frozen
    with pytest.raises(ValueError, match="empty"):
        AdaptiveDepthRange(floor=1.0).calibrate(torch.full((1, 1, 2, 2), 0.5))
    with pytest.raises(ValueError, match=r"\(N, 1, H, W\)"):
        r.calibrate(torch.ones(2, 4, 4))


# ---- ManyDepth's border rule -------------------------------------------------------------------------


def _shifted_confidence(tx: float, ty: float, h: int = 8, w: int = 24) -> torch.Tensor:
    """Confidence of an (h, w) cost volume whose lookup projection is the current pixel + (tx, ty)
    exactly: K = I (unit focal, principal point 0), one hypothesis d = 1 (twice), pure translation."""
    K = torch.eye(4)[None]
    T = torch.eye(4)[None].clone()
    T[0, 0, 3], T[0, 1, 3] = tx, ty
    feats = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    cv = matching_cost_volume(feats, feats, T, K, torch.tensor([1.0, 1.0]), edge_margin=2)
    return cv.confidence[0, 0].bool()


@pytest.mark.parametrize("axis", ["x", "y"])
def test_lookup_border_is_manydepths_inclusive_box(axis):
    """ManyDepth keeps a lookup sample when 2 <= x <= W - 2 and 2 <= y <= H - 2 (inclusive, pixel
    coordinates at feature resolution), and current pixels in rows / columns 2 .. size - 3. Hand-computed
    with the projection equal to the pixel shifted by exactly 1 (+- 0.01) along one axis."""
    h, w = 8, 24
    size = w if axis == "x" else h
    inner = slice(2, (h if axis == "x" else w) - 2)  # the other axis: the current frame's 2-pixel border

    def line(shift: float) -> torch.Tensor:
        conf = _shifted_confidence(shift, 0.0) if axis == "x" else _shifted_confidence(0.0, shift)
        lines = conf[inner] if axis == "x" else conf[:, inner].T
        assert (lines == lines[0]).all()  # the shift is the same for every line
        return lines[0]

    eps = 0.01
    # +1: current size - 3 (the last inner one) lands on size - 2 exactly: kept
    assert line(1.0).nonzero().flatten().tolist() == list(range(2, size - 2))
    # +1 + eps: size - 3 lands past size - 2: dropped; size - 4 lands at size - 3 + eps: kept
    assert line(1.0 + eps).nonzero().flatten().tolist() == list(range(2, size - 3))
    # -1: current 2 lands on 1 (< 2): dropped; current 3 lands on 2 exactly: kept
    assert line(-1.0).nonzero().flatten().tolist() == list(range(3, size - 2))
    # -1 - eps: current 3 lands on 2 - eps: dropped
    assert line(-1.0 - eps).nonzero().flatten().tolist() == list(range(4, size - 2))
