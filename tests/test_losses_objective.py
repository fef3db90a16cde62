"""The total objective (eq. (17)): named terms chosen at build time, aggregation, errors, gradients."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import umdepth.losses.objective as objective_module
from umdepth.geometry import pose_vec_to_mat
from umdepth.losses import TERM_NAMES, ObjectiveConfig, ObjectiveInputs, build_objective
from umdepth.schema import ConfigError, from_dict, to_dict


def make_inputs(b=2, h=16, w=24, dtype=torch.float32, seed=0, scales=(0, 1, 2, 3)) -> ObjectiveInputs:
    g = torch.Generator().manual_seed(seed)
    K = torch.eye(4, dtype=dtype).expand(b, 4, 4).clone()
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 0.58 * w, 1.92 * h, 0.5 * w - 0.5, 0.5 * h - 0.5
    target = torch.rand(b, 3, h, w, generator=g, dtype=dtype)
    sources = {f: torch.rand(b, 3, h, w, generator=g, dtype=dtype) for f in (-1, 1)}
    poses = {
        f: pose_vec_to_mat(
            0.01 * torch.randn(b, 3, generator=g, dtype=dtype), 0.1 * torch.randn(b, 3, generator=g, dtype=dtype)
        )
        for f in (-1, 1)
    }
    depth = {s: (torch.rand(b, 1, h >> s, w >> s, generator=g, dtype=dtype) * 5 + 1).requires_grad_() for s in scales}
    motion = torch.zeros(b, 1, h, w, dtype=torch.bool)
    motion[:, :, 4:12, 6:14] = True
    return ObjectiveInputs(
        target=target,
        sources=sources,
        poses=poses,
        K=K,
        inv_K=torch.linalg.inv(K),
        depth=depth,
        teacher_depth=torch.rand(b, 1, h, w, generator=g, dtype=dtype) * 5 + 1,
        cost_volume_depth=torch.rand(b, 1, h // 4, w // 4, generator=g, dtype=dtype) * 5 + 1,
        augmented=torch.tensor([False, True][:b]),
        motion_mask=motion,
        triplet_features={
            s: torch.randn(b, 8, h >> s, w >> s, generator=g, dtype=dtype).requires_grad_() for s in (1, 2)
        },
        log_variance={s: torch.zeros(b, 1, h >> s, w >> s, dtype=dtype).requires_grad_() for s in scales},
    )


def test_default_objective_has_every_term_and_sums_weighted_values():
    cfg = ObjectiveConfig()
    x = make_inputs()
    total, values = build_objective(cfg)(x)
    terms = {k: v for k, v in values.items() if "/" not in k}  # "<term>/<statistic>" entries are not summed
    assert tuple(terms) == TERM_NAMES
    expected = sum(getattr(cfg.weights, k) * v for k, v in terms.items())
    torch.testing.assert_close(total, expected)
    assert all(torch.isfinite(v) and v.ndim == 0 for v in terms.values())
    total.backward()
    for s, d in x.depth.items():
        assert d.grad is not None and torch.isfinite(d.grad).all() and d.grad.abs().sum() > 0, s
    assert x.triplet_features[1].grad.abs().sum() > 0
    assert x.log_variance[0].grad.abs().sum() > 0


def test_teacher_objective_needs_no_student_inputs():
    x = make_inputs()
    x = dataclasses.replace(
        x, teacher_depth=None, cost_volume_depth=None, motion_mask=None, triplet_features=None, log_variance=None
    )
    total, terms = build_objective(ObjectiveConfig.teacher())(x, generator=torch.Generator().manual_seed(0))
    assert set(terms) == {"photometric", "smoothness"}
    torch.testing.assert_close(total, terms["photometric"] + 1e-3 * terms["smoothness"])


def test_a_removed_term_is_never_computed(monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("computed")

    monkeypatch.setattr(objective_module, "multiscale_triplet_loss", boom)
    x = make_inputs()
    no_triplet = ObjectiveConfig(terms=("photometric", "smoothness", "consistency", "uncertainty"))
    _, terms = build_objective(no_triplet)(x)
    assert "triplet" not in terms
    with pytest.raises(AssertionError, match="computed"):  # the patch is live: the full objective hits it
        build_objective(ObjectiveConfig())(x)
    # without photometric/uncertainty/consistency not a single view is synthesised
    monkeypatch.setattr(objective_module, "warp_image", boom)
    _, terms = build_objective(ObjectiveConfig(terms=("smoothness",)))(x)
    assert set(terms) == {"smoothness"}


def test_all_augmented_items_leave_only_the_consistency_signal():
    x = make_inputs()
    x = dataclasses.replace(x, augmented=torch.tensor([True, True]))
    _, terms = build_objective(ObjectiveConfig(terms=("photometric", "consistency")))(x)
    assert terms["photometric"] == 0  # M = 1 everywhere: (1 - M) L_ph has nothing left, and no NaN
    full = {
        s: 1.0 / torch.nn.functional.interpolate(1.0 / d, size=(16, 24), mode="bilinear") for s, d in x.depth.items()
    }
    expected = torch.stack([(full[s] - x.teacher_depth).abs().mean() for s in range(4)]).mean()
    torch.testing.assert_close(terms["consistency"], expected)


def test_unconfident_cost_volume_pixels_are_distilled_not_photometric():
    """ObjectiveInputs.cost_volume_confidence reaches M: pixels the cost volume did not fully observe
    leave the photometric term and enter the consistency term."""
    x = make_inputs()
    x = dataclasses.replace(
        x,
        teacher_depth=torch.full((2, 1, 16, 24), 3.0),
        cost_volume_depth=torch.full((2, 1, 4, 6), 3.0),
        augmented=torch.tensor([False, False]),
    )  # D_cv agrees with the teacher: M = 0 from eq. (7)
    objective = build_objective(ObjectiveConfig(terms=("photometric", "consistency")))
    _, trusted = objective(x)
    assert trusted["consistency"] == 0 and trusted["photometric"] > 0
    _, unconfident = objective(dataclasses.replace(x, cost_volume_confidence=torch.zeros(2, 1, 4, 6)))
    assert unconfident["photometric"] == 0 and unconfident["consistency"] > 0
    half = torch.ones(2, 1, 4, 6)
    half[:, :, :, :3] = 0.0  # the left half unobserved
    _, mixed = objective(dataclasses.replace(x, cost_volume_confidence=half))
    full = {
        s: 1.0 / torch.nn.functional.interpolate(1.0 / d, size=(16, 24), mode="bilinear") for s, d in x.depth.items()
    }
    expected = torch.stack([((full[s] - 3.0).abs() * (torch.arange(24) < 12)).mean() for s in range(4)]).mean()
    torch.testing.assert_close(mixed["consistency"], expected)


def test_consistency_teacher_full_resolution_or_same_scale():
    """Eq. (8) at scale s: ``scale0`` compares with the full-resolution teacher at every scale (the paper's
    one D_hat), ``same_scale`` with the teacher's scale-s depth upsampled like the student's (ManyDepth)."""
    x = make_inputs()
    g = torch.Generator().manual_seed(1)
    teacher = {s: torch.rand(2, 1, 16 >> s, 24 >> s, generator=g) * 5 + 1 for s in range(4)}
    x = dataclasses.replace(x, teacher_depth=teacher, consistency_mask=torch.ones(2, 1, 16, 24))

    def up(d):
        return 1.0 / torch.nn.functional.interpolate(1.0 / d, size=(16, 24), mode="bilinear")

    student = {s: up(d) for s, d in x.depth.items()}
    _, scale0 = build_objective(ObjectiveConfig(terms=("consistency",)))(x)
    torch.testing.assert_close(
        scale0["consistency"], torch.stack([(student[s] - teacher[0]).abs().mean() for s in range(4)]).mean()
    )
    _, same = build_objective(ObjectiveConfig(terms=("consistency",), consistency_teacher="same_scale"))(x)
    torch.testing.assert_close(
        same["consistency"], torch.stack([(student[s] - up(teacher[s])).abs().mean() for s in range(4)]).mean()
    )
    with pytest.raises(
        ValueError, match="consistency_teacher 'same_scale' needs ObjectiveInputs.teacher_depth as scale -> depth"
    ):
        build_objective(ObjectiveConfig(terms=("consistency",), consistency_teacher="same_scale"))(
            dataclasses.replace(x, teacher_depth=teacher[0])
        )


def test_static_scene_has_zero_photometric_error():
    x = make_inputs()
    eye = torch.eye(4).expand(2, 4, 4)
    x = dataclasses.replace(
        x, sources={-1: x.target, 1: x.target}, poses={-1: eye, 1: eye}, consistency_mask=torch.zeros(2, 1, 16, 24)
    )
    _, terms = build_objective(ObjectiveConfig(terms=("photometric",)))(x)
    assert terms["photometric"] < 1e-6


def test_smoothness_scale_decay_and_precomputed_colour():
    x = make_inputs()
    cfg = ObjectiveConfig(terms=("smoothness",))
    _, decayed = build_objective(cfg)(x)
    _, flat = build_objective(dataclasses.replace(cfg, smoothness_scale_decay=False))(x)
    assert decayed["smoothness"] < flat["smoothness"]
    from umdepth.losses import smoothness_loss

    per_scale = [
        smoothness_loss(
            1.0 / x.depth[s], torch.nn.functional.interpolate(x.target, size=x.depth[s].shape[-2:], mode="area")
        )
        for s in range(4)
    ]
    torch.testing.assert_close(
        decayed["smoothness"], torch.stack([loss / 2**s for s, loss in enumerate(per_scale)]).mean()
    )


def test_missing_input_names_the_field():
    x = dataclasses.replace(make_inputs(), teacher_depth=None, consistency_mask=None)
    with pytest.raises(ValueError, match=r"term 'consistency' needs ObjectiveInputs.teacher_depth"):
        build_objective(ObjectiveConfig(terms=("consistency",)))(x)
    with pytest.raises(ValueError, match=r"term 'triplet' needs ObjectiveInputs.motion_mask"):
        build_objective(ObjectiveConfig(terms=("triplet",)))(dataclasses.replace(make_inputs(), motion_mask=None))
    with pytest.raises(ValueError, match=r"needs ObjectiveInputs.depth\[3\]"):
        build_objective(ObjectiveConfig(terms=("smoothness",)))(make_inputs(scales=(0, 1, 2)))


def test_config_round_trip_and_ablation_override_errors():
    cfg = ObjectiveConfig()
    assert from_dict(ObjectiveConfig, to_dict(cfg)) == cfg
    ablation = from_dict(ObjectiveConfig, {"terms": ["photometric", "smoothness", "consistency", "uncertainty"]})
    assert "triplet" not in build_objective(ablation)(make_inputs())[1]
    with pytest.raises(ConfigError, match=r"loss\.terms: duplicated names"):
        from_dict(ObjectiveConfig, {"terms": ["photometric", "photometric"]}, "loss")
    with pytest.raises(ConfigError, match=r"loss\.weights\.triplet: expected float >= 0.0"):
        from_dict(ObjectiveConfig, {"weights": {"triplet": -1.0}}, "loss")
    with pytest.raises(ConfigError, match=r"terms: expected at least one term"):
        build_objective(ObjectiveConfig(terms=()))


def test_objective_gradcheck_float64():
    x = make_inputs(b=1, h=6, w=8, dtype=torch.float64, scales=(0, 1))
    depth_terms = build_objective(ObjectiveConfig(terms=("photometric", "smoothness", "consistency"), scales=(0, 1)))
    # fast_mode: a random-projection check (one directional derivative) keeps this under a second
    assert torch.autograd.gradcheck(
        lambda a, b: depth_terms(dataclasses.replace(x, depth={0: a, 1: b}))[0],
        (x.depth[0], x.depth[1]),
        fast_mode=True,
    )
    # the uncertainty term w.r.t. the log-variance (its depth gradient: tests/test_losses_uncertainty.py)
    fixed = {s: d.detach() for s, d in x.depth.items()}
    unc = build_objective(ObjectiveConfig(terms=("uncertainty",), scales=(0, 1)))
    assert torch.autograd.gradcheck(
        lambda s: unc(dataclasses.replace(x, depth=fixed, log_variance={0: s}))[0], (x.log_variance[0],), fast_mode=True
    )
