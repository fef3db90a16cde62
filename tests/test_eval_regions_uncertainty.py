"""Per-region depth errors and uncertainty calibration (umdepth.evaluation.regions / uncertainty)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from umdepth.evaluation.depth_protocol import EvaluationInputError, depth_eval_config
from umdepth.evaluation.regions import REGION_NAMES, RegionEvalConfig, boundary_band, region_depth_metrics
from umdepth.evaluation.uncertainty import UncertaintyEvalConfig, evaluate_uncertainty, sparsification

_NO_SCALE = depth_eval_config("dense", median_scaling=False)


# --- boundary band ---
def test_boundary_band_of_a_square_is_a_ring_on_both_sides():
    m = np.zeros((30, 30), bool)
    m[10:20, 10:20] = True
    band = boundary_band(m, 2)
    assert band.sum() == 14 * 14 - 6 * 6  # dilated 14x14 minus eroded 6x6
    assert band[10, 15] and band[8, 15] and not band[7, 15] and not band[15, 15]
    assert boundary_band(m, 0).sum() == 0 and boundary_band(np.zeros((5, 5), bool), 3).sum() == 0


def test_image_border_is_not_an_object_edge():
    m = np.zeros((20, 20), bool)
    m[:, :8] = True  # an object cut by the left image border
    band = boundary_band(m, 1)
    assert not band[:, 0].any()  # no band along the image border
    assert band[:, 7:9].all() and band.sum() == 20 * 2  # k px each side of the edge between cols 7 and 8


# --- regions ---
def _scene():
    """One 20x40 image, GT 10 m everywhere except sky (no GT); a 6x8 moving object predicted at 20 m."""
    gt = np.full((1, 20, 40), 10.0, np.float32)
    sky = np.zeros((1, 20, 40), bool)
    sky[0, :4] = True
    gt[sky] = 0.0
    dyn = np.zeros((1, 20, 40), bool)
    dyn[0, 8:14, 10:18] = True
    tex = np.zeros((1, 20, 40), bool)
    tex[0, :8, 25:35] = True  # half sky, half wall
    depth = np.full((1, 20, 40), 10.0, np.float32)
    depth[dyn] = 20.0
    return gt, 1.0 / depth, dyn, sky, tex


def test_region_errors_on_hand_made_scene():
    gt, disp, dyn, sky, tex = _scene()
    out = region_depth_metrics(gt, disp, dyn, sky, tex, _NO_SCALE, RegionEvalConfig(boundary_px=1))
    assert set(out) == set(REGION_NAMES)
    assert out["dynamic"]["abs_rel"] == pytest.approx(1.0) and out["dynamic"]["count"] == 48
    assert out["static"]["abs_rel"] == 0.0 and out["static"]["count"] == 16 * 40 - 48
    # band k=1: ring inside the object (48 - 4*6 = 24 px, error 1) and outside (8*10 - 48 = 32 px, error 0)
    assert out["boundary"]["count"] == 24 + 32
    assert out["boundary"]["abs_rel"] == pytest.approx(24 / 56)
    assert out["boundary"]["a1"] == pytest.approx(32 / 56)
    assert out["textureless"]["count"] == 4 * 10 and out["textureless"]["abs_rel"] == 0.0  # sky rows removed
    assert out["all"]["count"] == 16 * 40 and out["all"]["abs_rel"] == pytest.approx(48 / 640)


def test_region_scale_comes_from_all_valid_pixels_of_the_image():
    gt, disp, dyn, sky, tex = _scene()
    disp = disp / 3.0  # whole prediction 3x too far: the image-level median removes it ...
    out = region_depth_metrics(gt, disp, dyn, sky, tex, depth_eval_config("dense"))
    assert out["static"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert out["dynamic"]["abs_rel"] == pytest.approx(1.0, rel=1e-6)  # ... but not the object's own error


def test_empty_region_gives_nan_and_zero_count():
    gt, disp, dyn, sky, tex = _scene()
    out = region_depth_metrics(gt, disp, np.zeros_like(dyn), sky, np.zeros_like(tex), _NO_SCALE)
    for r in ("dynamic", "boundary", "textureless"):
        assert out[r]["count"] == 0 and out[r]["n_images"] == 0 and math.isnan(out[r]["abs_rel"])
    assert out["static"]["count"] == 640


def test_per_image_vs_pooled_aggregation():
    gt, disp, dyn, sky, tex = _scene()
    gt2, disp2 = np.concatenate([gt, gt]), np.concatenate([disp, np.full_like(disp, 0.1)])  # image 2 exact everywhere
    dyn2 = np.concatenate([dyn, np.zeros_like(dyn)])
    dyn2[1, 8:10, 10:12] = True  # a 4 px object in image 2, predicted exactly
    per = region_depth_metrics(gt2, disp2, dyn2, np.concatenate([sky, sky]), np.concatenate([tex, tex]), _NO_SCALE)
    pooled = region_depth_metrics(
        gt2,
        disp2,
        dyn2,
        np.concatenate([sky, sky]),
        np.concatenate([tex, tex]),
        _NO_SCALE,
        RegionEvalConfig(aggregate="pooled"),
    )
    assert per["dynamic"]["abs_rel"] == pytest.approx(0.5)  # mean of 1.0 and 0.0
    assert pooled["dynamic"]["abs_rel"] == pytest.approx(48 / 52)
    assert per["dynamic"]["count"] == pooled["dynamic"]["count"] == 52 and per["dynamic"]["n_images"] == 2


def test_comoving_region_is_scored_only_when_its_mask_is_given():
    gt, disp, dyn, sky, tex = _scene()
    com = np.zeros_like(dyn)
    com[0, 8:14, 10:12] = True  # 12 px of the object (error 1) ...
    com[0, 0:2, 0:3] = True  # ... and 6 sky pixels, which have no GT
    out = region_depth_metrics(gt, disp, dyn, sky, tex, _NO_SCALE, comoving=com)
    assert set(out) == {*REGION_NAMES, "comoving"}
    assert out["comoving"]["count"] == 12 and out["comoving"]["abs_rel"] == pytest.approx(1.0)
    assert out["dynamic"] == region_depth_metrics(gt, disp, dyn, sky, tex, _NO_SCALE)["dynamic"]
    assert "comoving" not in region_depth_metrics(gt, disp, dyn, sky, tex, _NO_SCALE)
    with pytest.raises(EvaluationInputError, match="comoving: expected a mask of shape"):
        region_depth_metrics(gt, disp, dyn, sky, tex, comoving=com[:, :5])


def test_region_input_errors():
    gt, disp, dyn, sky, tex = _scene()
    with pytest.raises(EvaluationInputError, match="dynamic: expected a mask of shape"):
        region_depth_metrics(gt, disp, dyn[:, :10], sky, tex)
    with pytest.raises(EvaluationInputError, match="sky: expected a boolean"):
        region_depth_metrics(gt, disp, dyn, sky * 2.5, tex)
    with pytest.raises(EvaluationInputError, match=r"gt: expected dense depth"):
        region_depth_metrics(gt[0], disp, dyn, sky, tex)


# --- sparsification / AUSE ---
def test_sparsification_hand_computed_two_intervals():
    gt = np.ones(4)
    pred = np.array([1.1, 1.2, 1.3, 1.4])  # abs_rel errors 0.1 .. 0.4
    unc = np.array([4.0, 3.0, 2.0, 1.0])  # confidently wrong: the smallest error looks most uncertain
    s = sparsification(gt, pred, unc, n_intervals=2)
    np.testing.assert_allclose(s["fractions"], [0, 0.5, 1])
    np.testing.assert_allclose(s["curve_abs_rel"], [0.25, 0.35, 0.0])  # removing u=4,3 keeps errors 0.3, 0.4
    np.testing.assert_allclose(s["oracle_abs_rel"], [0.25, 0.15, 0.0])
    assert s["ause_abs_rel"] == pytest.approx(0.2375 - 0.1375)  # trapezoids over x = 0, 0.5, 1
    assert s["aurg_abs_rel"] == pytest.approx(0.25 - 0.2375)
    assert s["random_rmse"] == pytest.approx(math.sqrt(np.mean([0.01, 0.04, 0.09, 0.16])))


def _literal_mono_uncertainty(gt, pred, uncert, intervals=50):
    """mono-uncertainty's compute_aucs for abs_rel and rmse, with boolean masks (the slow, literal way)."""
    out = {}
    err = {"abs_rel": np.abs(gt - pred) / gt, "rmse": (gt - pred) ** 2}
    reduce = {"abs_rel": np.mean, "rmse": lambda a: np.sqrt(np.mean(a))}
    quants = [100.0 / intervals * t for t in range(intervals)]
    x = [1.0 / intervals * t for t in range(intervals + 1)]
    for m in ("abs_rel", "rmse"):
        neg = -uncert
        curve = [reduce[m](err[m][neg >= np.percentile(neg, q)]) for q in quants] + [0]
        oneg = -err[m]
        opt = [reduce[m](err[m][oneg >= np.percentile(oneg, q)]) for q in quants] + [0]
        out[f"ause_{m}"] = np.trapezoid(curve, x=x) - np.trapezoid(opt, x=x)
        out[f"aurg_{m}"] = reduce[m](err[m]) - np.trapezoid(curve, x=x)
    return out


def test_sparsification_matches_literal_mask_implementation():
    rng = np.random.default_rng(3)
    gt = rng.uniform(1, 80, 3000)
    pred = gt * rng.lognormal(0, 0.2, gt.size)
    unc = np.abs(np.log(pred / gt)) + rng.uniform(0, 0.3, gt.size)  # informative but noisy
    ours = sparsification(gt, pred, unc)
    ref = _literal_mono_uncertainty(gt, pred, unc)
    for k, v in ref.items():
        assert ours[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
    assert ours["aurg_abs_rel"] > 0 and ours["ause_abs_rel"] > 0


def test_perfectly_calibrated_uncertainty_has_zero_ause():
    rng = np.random.default_rng(4)
    gt = rng.uniform(1, 80, 2000)
    pred = gt * rng.lognormal(0, 0.3, gt.size)
    s_abs = sparsification(gt, pred, np.abs(gt - pred) / gt)  # ranks exactly as the abs_rel oracle
    assert s_abs["ause_abs_rel"] == pytest.approx(0.0, abs=1e-15)
    s_sq = sparsification(gt, pred, (gt - pred) ** 2)  # variance = squared error: the rmse oracle
    assert s_sq["ause_rmse"] == pytest.approx(0.0, abs=1e-15)
    s_bad = sparsification(gt, pred, -np.abs(gt - pred))  # anti-calibrated: worse than random
    assert s_bad["aurg_abs_rel"] < 0 < s_bad["ause_abs_rel"]


def test_evaluate_uncertainty_averages_per_image():
    rng = np.random.default_rng(5)
    gt = rng.uniform(2, 60, (2, 30, 50)).astype(np.float32)
    depth = gt * rng.lognormal(0, 0.2, gt.shape).astype(np.float32)
    unc = np.abs(depth - gt) / gt
    unc[1] = rng.uniform(size=unc[1].shape)  # image 2: uninformative uncertainty
    out = evaluate_uncertainty(gt, 1.0 / depth, unc, _NO_SCALE)
    per = [
        sparsification(gt[i].ravel().astype(np.float64), np.clip(depth[i].ravel(), 1e-3, 80), unc[i].ravel())
        for i in range(2)
    ]
    assert out["n_images"] == 2
    assert out["ause_abs_rel"] == pytest.approx(np.mean([p["ause_abs_rel"] for p in per]), rel=1e-5)
    assert per[0]["ause_abs_rel"] < 1e-4 < 1e-2 < per[1]["ause_abs_rel"]  # image 1: calibrated up to float32 1/(1/d)
    assert len(out["curve_rmse"]) == len(out["fractions"]) == 51
    with pytest.raises(EvaluationInputError, match="aux: 1 maps but 2"):
        evaluate_uncertainty(gt, 1.0 / depth, unc[:1], _NO_SCALE)
    assert (
        len(evaluate_uncertainty(gt, 1.0 / depth, unc, _NO_SCALE, UncertaintyEvalConfig(n_intervals=10))["fractions"])
        == 11
    )


def test_sparsification_input_errors():
    with pytest.raises(EvaluationInputError, match="equal-length"):
        sparsification(np.ones(3), np.ones(3), np.ones(2))
    with pytest.raises(EvaluationInputError, match="no valid pixels"):
        sparsification(np.zeros(0), np.zeros(0), np.zeros(0))
