"""Isolated triplet loss (eqs. (13)-(15)): hand-made cases, an unfold reference, gradients, variants."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
import torch.nn.functional as F

from umdepth.losses import TripletConfig, boundary_anchors, isolated_triplet_loss, multiscale_triplet_loss
from umdepth.schema import ConfigError, from_dict


def two_sided_example(static_feature=(0.0, 1.0)) -> tuple[torch.Tensor, torch.Tensor]:
    """7x7: columns 0-2 moving with feature e1, columns 3-6 static with ``static_feature``."""
    mask = torch.zeros(1, 1, 7, 7)
    mask[..., :3] = 1
    feats = torch.zeros(1, 2, 7, 7, dtype=torch.float64)
    feats[0, 0, :, :3] = 1.0
    feats[0, 0, :, 3:] = static_feature[0]
    feats[0, 1, :, 3:] = static_feature[1]
    return feats, mask


def reference_triplet(
    feats,
    mask,
    k=5,
    margin=0.65,
    distance="squared",
    negative="mean",
    count_rule="greater_than_k",
    anchor_in_positives=False,
    out_of_image="exclude",
):
    """The definition via F.unfold (materialises k^2 copies: fine for tests only)."""
    b, c, h, w = feats.shape
    r = k // 2
    unit = F.normalize(feats, dim=1)
    fu = F.unfold(unit, k, padding=r).reshape(b, c, k * k, h * w)  # zero features outside the image
    lu = F.unfold(mask.double() + 1.0, k, padding=r).reshape(b, k * k, h * w) - 1.0  # -1 outside
    centre_lab = mask.double().reshape(b, 1, h * w)
    centre_f = unit.reshape(b, c, 1, h * w)
    inside = lu >= 0
    pos = (lu == centre_lab) & inside
    if not anchor_in_positives:
        pos[:, k * k // 2] = False
    neg = lu != centre_lab
    if out_of_image == "exclude":
        neg = neg & inside
    n_pos, n_neg = pos.sum(1), neg.sum(1)
    gamma = (n_pos > k) & (n_neg > k) if count_rule == "greater_than_k" else (n_pos >= k - 1) & (n_neg >= k - 1)
    d = ((fu - centre_f) ** 2).sum(1)
    if distance == "euclidean":
        d = d.clamp(min=0).sqrt()
    d_pos = (d * pos).sum(1) / n_pos.clamp(min=1)
    if negative == "mean":
        d_neg = (d * neg).sum(1) / n_neg.clamp(min=1)
    else:
        d_neg = torch.where(neg, d, torch.full_like(d, math.inf)).min(1).values
    per = d_pos + F.relu(margin - d_neg)
    return per[gamma].mean() if gamma.any() else torch.zeros((), dtype=feats.dtype)


def test_boundary_anchors_of_the_hand_made_example():
    _, mask = two_sided_example()
    gamma, n_pos, n_neg = boundary_anchors(mask, kernel_size=5)
    # only the two columns next to the boundary have > 5 pixels on both sides in their 5x5 window
    assert gamma[0, 0].nonzero()[:, 1].unique().tolist() == [2, 3] and gamma.sum() == 14
    assert n_pos[0, 0, 3, 2] == 14 and n_neg[0, 0, 3, 2] == 10  # 15 moving minus the anchor, 10 static
    assert n_pos[0, 0, 3, 1] == 14 and n_neg[0, 0, 3, 1] == 5  # column 1: only 5 static -> not an anchor


def test_triplet_is_zero_when_positives_coincide_and_negatives_are_far():
    feats, mask = two_sided_example(static_feature=(0.0, 1.0))  # orthogonal: squared distance 2 >= 0.65
    for distance in ("squared", "euclidean"):
        for negative in ("mean", "hardest"):
            loss = isolated_triplet_loss(feats, mask, distance=distance, negative=negative)
            assert loss.item() == 0.0


def test_triplet_hand_value_when_negatives_are_close():
    feats, mask = two_sided_example(static_feature=(1.0, 0.2))
    d2 = 2 - 2 / math.sqrt(1.04)  # squared distance between e1 and normalise(1, 0.2)
    loss = isolated_triplet_loss(feats, mask)
    assert loss.item() == pytest.approx(0.65 - d2, rel=1e-9)  # D+ = 0 at every anchor, D- = d2
    euclidean = isolated_triplet_loss(feats, mask, distance="euclidean", negative="hardest")
    assert euclidean.item() == pytest.approx(0.65 - math.sqrt(d2), rel=1e-9)


def test_positive_spread_adds_to_the_loss():
    feats, mask = two_sided_example()
    feats[0, 1, 0, 0] = 0.5  # one moving pixel leaves its side's direction
    assert isolated_triplet_loss(feats, mask) > 0


@pytest.mark.parametrize("fill", [0.0, 1.0])
def test_empty_anchor_set_gives_zero_and_finite_gradients(fill):
    feats = torch.randn(2, 4, 6, 6, dtype=torch.float64, requires_grad=True)
    loss = isolated_triplet_loss(feats, torch.full((2, 1, 6, 6), fill))
    assert loss.item() == 0.0
    loss.backward()
    assert feats.grad is not None and torch.isfinite(feats.grad).all() and feats.grad.abs().sum() == 0


VARIANTS = [
    dict(zip(("distance", "negative", "count_rule", "anchor_in_positives", "out_of_image"), combo))
    for combo in itertools.product(
        ("squared", "euclidean"),
        ("mean", "hardest"),
        ("greater_than_k", "at_least_k_minus_1"),
        (False, True),
        ("exclude", "negative"),
    )
]


def random_case(seed: int, b=2, c=3, h=9, w=10):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(b, c, h, w, generator=g, dtype=torch.float64)
    mask = torch.zeros(b, 1, h, w)
    mask[0, 0, 2:7, 3:8] = 1
    if b > 1:
        mask[1, 0, :, :4] = 1
        mask[1, 0, 5, 6] = 1  # an isolated pixel
    return feats, mask


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "-".join(str(x) for x in v.values()))
def test_triplet_matches_the_unfold_reference(variant):
    feats, mask = random_case(seed=3)
    ours = isolated_triplet_loss(feats, mask, kernel_size=3, **variant)
    torch.testing.assert_close(ours, reference_triplet(feats, mask, k=3, **variant))
    ours5 = isolated_triplet_loss(feats, mask, kernel_size=5, **variant)
    torch.testing.assert_close(ours5, reference_triplet(feats, mask, k=5, **variant))


@pytest.mark.parametrize(
    "variant",
    [
        dict(),
        dict(
            distance="euclidean",
            negative="hardest",
            count_rule="at_least_k_minus_1",
            anchor_in_positives=True,
            out_of_image="negative",
        ),
    ],
    ids=["paper", "tridepth"],
)
def test_triplet_gradcheck(variant):
    feats, mask = random_case(seed=5, b=1, c=2, h=6, w=7)
    feats.requires_grad_()
    assert isolated_triplet_loss(feats, mask, kernel_size=5, margin=1.5, **variant) > 0  # anchors exist, hinge active
    # recompute=False: the same gradients as recompute=True (next test) with half the gathers
    loss = lambda f: isolated_triplet_loss(f, mask, kernel_size=5, margin=1.5, recompute=False, **variant)  # noqa: E731
    assert torch.autograd.gradcheck(loss, (feats,))


def test_recompute_changes_memory_not_values_or_gradients():
    feats, mask = random_case(seed=7)
    grads = []
    for recompute in (True, False):
        f = feats.clone().requires_grad_()
        loss = isolated_triplet_loss(f, mask, kernel_size=3, recompute=recompute)
        loss.backward()
        grads.append((loss.detach(), f.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0])
    torch.testing.assert_close(grads[0][1], grads[1][1])


def test_recompute_keeps_far_less_for_backward():
    # bytes of distinct storages autograd keeps for backward: the gathered (N, k^2, C) windows are the bulk
    # without recomputation; with it only the feature table, the anchors and (N, k^2) maps remain
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(2, 32, 24, 32, generator=g, requires_grad=True)
    mask = torch.rand(2, 1, 24, 32, generator=g) > 0.5  # noisy mask: most pixels are anchors
    kept = {}
    for recompute in (True, False):
        storages: dict[int, int] = {}

        def pack(t, storages=storages):
            storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
            return t

        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            isolated_triplet_loss(feats, mask, recompute=recompute, count_rule="at_least_k_minus_1")
        kept[recompute] = sum(storages.values())
    assert kept[True] < 0.4 * kept[False]


def test_mask_is_resized_to_the_feature_level_and_levels_combine():
    feats, mask_small = random_case(seed=9, h=8, w=10)
    mask_full = F.interpolate(mask_small, scale_factor=2, mode="nearest")
    torch.testing.assert_close(
        isolated_triplet_loss(feats, mask_full, kernel_size=3), isolated_triplet_loss(feats, mask_small, kernel_size=3)
    )
    f1 = F.interpolate(feats, scale_factor=2, mode="nearest")
    levels = {0: f1, 1: feats}
    l0 = isolated_triplet_loss(f1, mask_full, kernel_size=3)
    l1 = isolated_triplet_loss(feats, mask_full, kernel_size=3)
    torch.testing.assert_close(multiscale_triplet_loss(levels, mask_full, kernel_size=3), (l0 + l1) / 2)
    torch.testing.assert_close(
        multiscale_triplet_loss(levels, mask_full, scale_weighting="pow2", kernel_size=3), l0 + l1 / 2
    )


def test_triplet_config_presets_and_validation():
    t = TripletConfig.tridepth()
    assert (t.distance, t.negative, t.count_rule, t.anchor_in_positives, t.out_of_image, t.scale_weighting) == (
        "euclidean",
        "hardest",
        "at_least_k_minus_1",
        True,
        "negative",
        "pow2",
    )
    assert TripletConfig().margin == 0.65 and TripletConfig().kernel_size == 5
    with pytest.raises(ConfigError, match=r"loss\.triplet\.kernel_size: expected an odd int"):
        from_dict(TripletConfig, {"kernel_size": 4}, "loss.triplet")
    with pytest.raises(ConfigError, match=r"loss\.triplet\.distance"):
        from_dict(TripletConfig, {"distance": "cosine"}, "loss.triplet")


def test_triplet_bad_input():
    with pytest.raises(ValueError, match=r"features: expected shape \(B, C, h, w\)"):
        isolated_triplet_loss(torch.ones(2, 3, 4), torch.ones(2, 1, 4, 4))
    with pytest.raises(ValueError, match=r"kernel_size: expected an odd int >= 3"):
        isolated_triplet_loss(torch.ones(1, 3, 4, 4), torch.ones(1, 1, 4, 4), kernel_size=4)
    with pytest.raises(ValueError, match=r"motion_mask batch 2 != features batch 1"):
        isolated_triplet_loss(torch.ones(1, 3, 4, 4), torch.ones(2, 1, 4, 4))
    with pytest.raises(ValueError, match=r"motion_mask: expected shape \(B, 1, H, W\)"):
        isolated_triplet_loss(torch.ones(1, 3, 4, 4), torch.ones(1, 2, 4, 4))
    with pytest.raises(ValueError, match=r"scale_weighting"):
        multiscale_triplet_loss({1: torch.ones(1, 3, 4, 4)}, torch.ones(1, 1, 4, 4), scale_weighting="sum")


# ---- distance: the paper's squared distance vs TriDepth's Euclidean one, both with m0 = 0.65 ----------


def _static_at_distance(d: float) -> tuple[float, float]:
    """A unit static feature at Euclidean distance ``d`` from the moving side's e1: 2 - 2 cos = d^2."""
    cos = 1.0 - d * d / 2.0
    return (cos, math.sqrt(1.0 - cos * cos))


@pytest.mark.parametrize(
    "d, active_squared, active_euclidean",
    [
        (0.5, True, True),  # d^2 = 0.25 < 0.65 and d = 0.5 < 0.65
        (0.75, True, False),  # d^2 = 0.5625 < 0.65 <= d: only the paper's squared hinge is active
        (0.9, False, False),  # d^2 = 0.81 and d = 0.9 are both past the margin
    ],
)
def test_squared_and_euclidean_distance_give_the_hand_loss_and_hinge_activity(d, active_squared, active_euclidean):
    from umdepth.losses.triplet import triplet_hinge_stats

    feats, mask = two_sided_example(static_feature=_static_at_distance(d))
    # every anchor: all positives coincide (D+ = 0), every negative at distance d -> L = [m0 - D-]_+
    hand = {"squared": max(0.65 - d * d, 0.0), "euclidean": max(0.65 - d, 0.0)}
    active = {"squared": active_squared, "euclidean": active_euclidean}
    for distance in ("squared", "euclidean"):
        cfg = TripletConfig(distance=distance)
        loss = isolated_triplet_loss(feats, mask, **cfg.loss_kwargs())
        assert loss.item() == pytest.approx(hand[distance], abs=1e-12)
        stats = triplet_hinge_stats(feats, mask, **cfg.loss_kwargs())
        assert stats.anchors == 14  # columns 2 and 3 (test_boundary_anchors_of_the_hand_made_example)
        assert stats.active_fraction == (1.0 if active[distance] else 0.0)
        assert stats.loss.item() == pytest.approx(loss.item(), abs=1e-12)


def test_hinge_active_fraction_on_mixed_anchors_is_larger_with_the_squared_distance():
    from umdepth.losses.triplet import triplet_hinge_stats

    # two images side by side in the batch: negatives at 0.75 (active only when squared) and at 0.5 (both)
    a, mask = two_sided_example(static_feature=_static_at_distance(0.75))
    b, _ = two_sided_example(static_feature=_static_at_distance(0.5))
    feats, masks = torch.cat([a, b]), torch.cat([mask, mask])
    sq = triplet_hinge_stats(feats, masks, distance="squared")
    eu = triplet_hinge_stats(feats, masks, distance="euclidean")
    assert (sq.anchors, eu.anchors) == (28, 28)
    assert (sq.active, eu.active) == (28, 14)
    assert sq.active_fraction == 1.0 and eu.active_fraction == 0.5
    hand_sq = ((0.65 - 0.75**2) + (0.65 - 0.5**2)) / 2
    hand_eu = (0.0 + (0.65 - 0.5)) / 2
    assert sq.loss.item() == pytest.approx(hand_sq, abs=1e-12) and eu.loss.item() == pytest.approx(hand_eu, abs=1e-12)


def test_hinge_stats_of_an_empty_anchor_set():
    from umdepth.losses.triplet import triplet_hinge_stats

    stats = triplet_hinge_stats(torch.randn(1, 3, 6, 6), torch.zeros(1, 1, 6, 6))
    assert (stats.anchors, stats.active, stats.active_fraction, stats.loss.item()) == (0, 0, 0.0, 0.0)


def test_distance_default_is_the_papers_squared_and_tridepth_preset_is_euclidean():
    assert TripletConfig().distance == "squared" and TripletConfig().margin == 0.65
    assert TripletConfig.tridepth().distance == "euclidean" and TripletConfig.tridepth().margin == 0.65
    with pytest.raises(ConfigError, match=r"loss\.triplet\.distance"):
        from_dict(TripletConfig, {"distance": "plain"}, "loss.triplet")
