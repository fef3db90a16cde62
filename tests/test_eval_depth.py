"""Depth metrics and protocols (umdepth.evaluation.depth_metrics / depth_protocol / cli depth)."""

from __future__ import annotations

import argparse
import json
import math

import cv2
import numpy as np
import pytest

from umdepth.data.depth_gt import load_depth_gt, save_depth_gt
from umdepth.evaluation.cli import register, save_predictions
from umdepth.evaluation.depth_metrics import METRIC_NAMES, compute_errors, error_row, errors_to_dict
from umdepth.evaluation.depth_protocol import (
    DepthEvalConfig,
    EvaluationInputError,
    crop_box,
    depth_config_from_dict,
    depth_eval_config,
    evaluate_depth,
    merge_results,
)
from umdepth.schema import ConfigError, from_dict


# --- a literal, dense transcription of the reference protocol (monodepth2 / ManyDepth evaluate_depth) ---
def _reference_errors(gt, pred):
    thresh = np.maximum((gt / pred), (pred / gt))
    return np.array(
        [
            np.mean(np.abs(gt - pred) / gt),
            np.mean(((gt - pred) ** 2) / gt),
            np.sqrt(((gt - pred) ** 2).mean()),
            np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean()),
            (thresh < 1.25).mean(),
            (thresh < 1.25**2).mean(),
            (thresh < 1.25**3).mean(),
        ]
    )


def _reference_protocol(gt_maps, pred_disps, split, median_scaling=True, scale_factor=1.0):
    errors, ratios = [], []
    for i in range(pred_disps.shape[0]):
        gt_depth = gt_maps[i].astype(np.float64)
        gt_height, gt_width = gt_depth.shape
        if split == "cityscapes":
            gt_height = int(round(gt_height * 0.75))
            gt_depth = gt_depth[:gt_height]
        pred_disp = cv2.resize(pred_disps[i], (gt_width, gt_height))
        pred_depth = 1 / pred_disp
        if split == "cityscapes":  # indices scaled from 1024x2048 (identity there)
            h_full = gt_maps[i].shape[0]
            r0 = int(round(256 * h_full / 1024))
            c0, c1 = int(round(192 * gt_width / 2048)), int(round(1856 * gt_width / 2048))
            gt_depth = gt_depth[r0:, c0:c1]
            pred_depth = pred_depth[r0:, c0:c1]
        if split == "eigen":
            mask = np.logical_and(gt_depth > 1e-3, gt_depth < 80)
            crop = np.array(
                [0.40810811 * gt_height, 0.99189189 * gt_height, 0.03594771 * gt_width, 0.96405229 * gt_width]
            ).astype(np.int32)
            crop_mask = np.zeros(mask.shape)
            crop_mask[crop[0] : crop[1], crop[2] : crop[3]] = 1
            mask = np.logical_and(mask, crop_mask)
        elif split == "cityscapes":
            mask = np.logical_and(gt_depth > 1e-3, gt_depth < 80)
        else:
            mask = gt_depth > 0
        pred_depth = pred_depth[mask]
        gt_depth = gt_depth[mask]
        pred_depth *= scale_factor
        if median_scaling:
            ratio = np.median(gt_depth) / np.median(pred_depth)
            ratios.append(ratio)
            pred_depth *= ratio
        pred_depth[pred_depth < 1e-3] = 1e-3
        pred_depth[pred_depth > 80] = 80
        errors.append(_reference_errors(gt_depth, pred_depth))
    return np.array(errors), np.array(ratios)


def _assert_matches_reference(ours, ref):
    """Equal to float64 round-off, except rmse_log: the reference logs its float32 prediction in float32."""
    cols = [0, 1, 2, 4, 5, 6]
    np.testing.assert_allclose(ours[:, cols], ref[:, cols], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(ours[:, 3], ref[:, 3], rtol=1e-7)


def _sparse_maps(rng, n, h, w, frac=0.05, hi=90.0):
    maps = []
    for _ in range(n):
        m = np.where(rng.random((h, w)) < frac, rng.uniform(0.5, hi, (h, w)), 0.0).astype(np.float32)
        maps.append(m)
    return maps


# --- compute_errors ---
def test_prediction_equal_to_gt_gives_zero_errors_and_unit_deltas():
    g = np.array([0.5, 3.0, 7.25, 80.0])
    e = compute_errors(g, g.copy())
    assert all(e[k] == 0.0 for k in ("abs_rel", "sq_rel", "rmse", "rmse_log"))
    assert all(e[k] == 1.0 for k in ("a1", "a2", "a3"))


def test_hand_computed_metrics_on_tiny_array():
    gt = np.array([1.0, 2.0, 4.0, 10.0])
    pred = np.array([2.0, 2.0, 3.0, 11.0])  # ratios max(g/p, p/g) = 2, 1, 4/3, 1.1
    e = compute_errors(gt, pred)
    assert e["abs_rel"] == pytest.approx((1 / 1 + 0 + 1 / 4 + 1 / 10) / 4)
    assert e["sq_rel"] == pytest.approx((1 / 1 + 0 + 1 / 4 + 1 / 10) / 4)
    assert e["rmse"] == pytest.approx(math.sqrt((1 + 0 + 1 + 1) / 4))
    assert e["rmse_log"] == pytest.approx(
        math.sqrt((math.log(2) ** 2 + 0 + math.log(4 / 3) ** 2 + math.log(1.1) ** 2) / 4)
    )
    assert (e["a1"], e["a2"], e["a3"]) == (0.5, 0.75, 0.75)  # 4/3 < 1.5625; 2 > 1.953125


def test_compute_errors_rejects_mismatched_or_2d_input_and_empty_is_nan():
    with pytest.raises(ValueError, match="differ|4 values but pred has 3"):
        compute_errors(np.ones(4), np.ones(3))
    with pytest.raises(ValueError, match="1-D"):
        compute_errors(np.ones((2, 2)), np.ones((2, 2)))
    assert all(math.isnan(v) for v in compute_errors(np.zeros(0), np.zeros(0)).values())


def test_error_row_matches_named_errors_and_reference():
    rng = np.random.default_rng(1)
    g = rng.uniform(1, 50, 200)
    p = (g * rng.uniform(0.7, 1.4, g.size)).astype(np.float32)
    row = error_row(g, p)
    assert list(errors_to_dict(row).values()) == list(compute_errors(g, p).values())
    np.testing.assert_allclose(row, _reference_errors(g, p.astype(np.float64)), rtol=1e-12)
    assert np.isnan(error_row(np.zeros(0), np.zeros(0))).all()


# --- crops ---
def test_garg_crop_indices_at_kitti_size():
    assert crop_box(375, 1242, depth_eval_config("eigen")) == (153, 371, 44, 1197)
    assert crop_box(375, 1242, depth_eval_config("eigen_benchmark")) == (0, 375, 0, 1242)


def test_cityscapes_crop_indices_and_proportional_scaling():
    cfg = depth_eval_config("cityscapes")
    assert crop_box(1024, 2048, cfg) == (256, 768, 192, 1856)  # ManyDepth: gt[:768][256:, 192:1856]
    assert crop_box(512, 1024, cfg) == (128, 384, 96, 928)
    assert crop_box(256, 512, cfg) == (64, 192, 48, 464)


# --- protocol ---
def test_prediction_equal_to_gt_through_protocol_gives_zero_errors():
    rng = np.random.default_rng(2)
    # GT of powers of two: 1/x is exact in float32, so the protocol must give exactly 0 and 1.
    maps = [
        np.where(rng.random((60, 200)) < 0.3, 2.0 ** rng.integers(-2, 6, (60, 200)), 0).astype(np.float32)
        for _ in range(3)
    ]
    disp = np.stack([np.where(m > 0, 1.0 / np.where(m > 0, m, 1), 1.0) for m in maps]).astype(np.float32)
    for median_scaling in (False, True):
        res = evaluate_depth(maps, disp, depth_eval_config("eigen", median_scaling=median_scaling))
        assert all(res.metrics[k] == 0.0 for k in ("abs_rel", "sq_rel", "rmse", "rmse_log"))
        assert all(res.metrics[k] == 1.0 for k in ("a1", "a2", "a3"))
    generic = _sparse_maps(rng, 2, 60, 200, frac=0.3, hi=70)
    gdisp = np.stack([np.where(m > 0, 1.0 / np.where(m > 0, m, 1), 1.0) for m in generic]).astype(np.float32)
    res = evaluate_depth(generic, gdisp, depth_eval_config("eigen", median_scaling=False))
    assert res.metrics["abs_rel"] < 1e-6 and res.metrics["a1"] == 1.0  # float32 rounding of 1/(1/x) only


def test_constant_scale_factor_is_removed_exactly_by_median_scaling():
    rng = np.random.default_rng(3)
    # Powers of two: 1/x, x*k and the medians are exact in float32, so "exactly" means exactly.
    gt = (2.0 ** rng.integers(0, 6, (2, 40, 64))).astype(np.float32)
    disp = (1.0 / (gt * 4.0)).astype(np.float32)
    res = evaluate_depth(gt, disp, depth_eval_config("dense"))
    assert res.metrics["abs_rel"] == 0.0 and res.metrics["rmse"] == 0.0 and res.metrics["a1"] == 1.0
    np.testing.assert_array_equal(res.ratios, [0.25, 0.25])  # median(gt) / median(pred)
    assert res.ratio_median == 0.25 and res.ratio_std == 0.0
    # generic values: removed up to float32 rounding; without median scaling the error is the factor
    g2 = rng.uniform(2, 60, (2, 40, 64)).astype(np.float32)
    r2 = evaluate_depth(g2, (1.0 / (g2 * 3.3)).astype(np.float32), depth_eval_config("dense"))
    assert r2.metrics["abs_rel"] < 1e-6
    r3 = evaluate_depth(g2, (1.0 / (g2 * 0.5)).astype(np.float32), depth_eval_config("dense", median_scaling=False))
    assert r3.metrics["abs_rel"] == pytest.approx(0.5, rel=1e-6)


@pytest.mark.parametrize("protocol", ["eigen", "eigen_benchmark", "cityscapes"])
def test_protocol_matches_literal_dense_reference(protocol, tmp_path):
    rng = np.random.default_rng(4)
    h, w = (375, 1242) if protocol != "cityscapes" else (256, 512)
    maps = _sparse_maps(rng, 3, h, w, frac=0.05)
    maps[1] = maps[1][:, :1240]  # KITTI sizes differ per date
    disp = rng.uniform(0.01, 0.6, (3, 48, 160)).astype(np.float32)
    ref_err, ref_ratio = _reference_protocol(maps, disp, protocol)
    for gt in (maps, None):
        if gt is None:  # the sparse artifact on disk
            save_depth_gt(tmp_path / "gt.npz", maps, [f"img {i} l" for i in range(3)])
            gt = load_depth_gt(tmp_path / "gt.npz")
        res = evaluate_depth(gt, disp, depth_eval_config(protocol))
        _assert_matches_reference(res.per_image, ref_err)
        np.testing.assert_allclose(res.ratios, ref_ratio, rtol=1e-12)
        np.testing.assert_allclose([res.metrics[k] for k in METRIC_NAMES], ref_err.mean(0), rtol=1e-7)
        assert res.ratio_median == pytest.approx(np.median(ref_ratio), rel=1e-12)
        assert res.ratio_std == pytest.approx(np.std(ref_ratio / np.median(ref_ratio)), rel=1e-9)


def test_stereo_fixed_scale_factor_matches_reference():
    rng = np.random.default_rng(5)
    maps = _sparse_maps(rng, 2, 375, 1242)
    disp = rng.uniform(0.02, 0.3, (2, 48, 160)).astype(np.float32)
    ref_err, _ = _reference_protocol(maps, disp, "eigen", median_scaling=False, scale_factor=5.4)
    res = evaluate_depth(maps, disp, depth_eval_config("eigen", median_scaling=False, pred_depth_scale_factor=5.4))
    _assert_matches_reference(res.per_image, ref_err)
    assert np.isnan(res.ratios).all()


def test_depth_predictions_are_resized_as_disparity():
    rng = np.random.default_rng(6)
    maps = _sparse_maps(rng, 2, 375, 1242)
    disp = rng.uniform(0.02, 0.3, (2, 48, 160)).astype(np.float32)
    a = evaluate_depth(maps, disp)
    b = evaluate_depth(maps, (1.0 / disp).astype(np.float32), depth_eval_config("eigen", pred_kind="depth"))
    np.testing.assert_allclose(a.per_image, b.per_image, rtol=1e-5)


def test_network_layout_and_merge_equal_one_call():
    rng = np.random.default_rng(7)
    maps = _sparse_maps(rng, 4, 90, 300, frac=0.2)
    disp = rng.uniform(0.02, 0.3, (4, 1, 24, 80)).astype(np.float32)  # (N, 1, h, w) as the network gives
    whole = evaluate_depth(maps, disp)
    parts = merge_results([evaluate_depth(maps[:1], disp[:1]), evaluate_depth(maps[1:], disp[1:])])
    np.testing.assert_allclose(parts.per_image, whole.per_image, rtol=1e-12)
    assert parts.metrics == pytest.approx(whole.metrics, rel=1e-12)
    assert parts.ratio_median == whole.ratio_median


def test_image_without_valid_gt_is_nan_and_skipped_in_the_mean():
    rng = np.random.default_rng(8)
    maps = _sparse_maps(rng, 2, 90, 300, frac=0.2)
    maps.append(np.zeros((90, 300), np.float32))
    disp = rng.uniform(0.02, 0.3, (3, 24, 80)).astype(np.float32)
    res = evaluate_depth(maps, disp)
    assert np.isnan(res.per_image[2]).all() and res.n_valid[2] == 0
    np.testing.assert_allclose([res.metrics[k] for k in METRIC_NAMES], res.per_image[:2].mean(0))
    assert res.to_dict()["n_images_without_gt"] == 1


def test_bad_inputs_fail_clearly():
    maps = [np.ones((10, 20), np.float32)] * 2
    with pytest.raises(EvaluationInputError, match="3 predictions but 2 ground-truth"):
        evaluate_depth(maps, np.ones((3, 5, 5), np.float32))
    with pytest.raises(EvaluationInputError, match=r"\(N, h, w\)"):
        evaluate_depth(maps, np.ones((2, 5), np.float32))
    with pytest.raises(EvaluationInputError, match="non-positive"):
        evaluate_depth(maps, np.zeros((2, 5, 5), np.float32), depth_eval_config("dense"))
    with pytest.raises(EvaluationInputError, match=r"gt\[0\]"):
        evaluate_depth([np.ones(5)], np.ones((1, 5, 5), np.float32))


def test_config_presets_and_params_wiring():
    assert depth_eval_config("eigen") == DepthEvalConfig()
    with pytest.raises(ConfigError, match="protocol"):
        depth_eval_config("nyu")
    with pytest.raises(ConfigError, match="unknown"):
        depth_eval_config("eigen", garg=True)
    with pytest.raises(ConfigError, match="min_depth"):
        depth_eval_config("eigen", min_depth=90.0)
    with pytest.raises(ConfigError, match="pred_depth_scale_factor: expected float > 0.0"):
        depth_eval_config("eigen", pred_depth_scale_factor=-5.4)
    city = depth_config_from_dict({"protocol": "cityscapes", "median_scaling": False}, "evaluation.depth")
    assert city.crop == "cityscapes" and city.gt_keep_top == 0.75 and not city.median_scaling
    with pytest.raises(ConfigError, match="evaluation.depth.protocol"):
        depth_config_from_dict({"protocol": "kitti"}, "evaluation.depth")
    with pytest.raises(ConfigError, match="evaluation.depth.max_depth"):
        depth_config_from_dict({"max_depth": "far"}, "evaluation.depth")
    cfg = from_dict(DepthEvalConfig, {"crop": "none", "median_scaling": False}, "evaluation.depth")
    assert cfg.crop == "none" and not cfg.median_scaling
    with pytest.raises(ConfigError, match="evaluation.depth.crop"):
        from_dict(DepthEvalConfig, {"crop": "eigen"}, "evaluation.depth")


# --- CLI ---
def _parser():
    p = argparse.ArgumentParser(prog="umdepth")
    register(p.add_subparsers(dest="command", required=True))
    return p


def test_cli_depth_writes_metrics_json_and_prints_one_line(tmp_path, capsys):
    rng = np.random.default_rng(9)
    maps = _sparse_maps(rng, 3, 375, 1242)
    names = [f"2011_09_26/drive {i} l" for i in range(3)]
    save_depth_gt(tmp_path / "gt.npz", maps, names)
    disp = rng.uniform(0.02, 0.3, (3, 48, 160)).astype(np.float32)
    save_predictions(tmp_path / "pred.npz", disp, names=names)
    out = tmp_path / "m" / "metrics.json"
    args = _parser().parse_args(
        [
            "evaluate",
            "depth",
            "--gt",
            str(tmp_path / "gt.npz"),
            "--pred",
            str(tmp_path / "pred.npz"),
            "--json",
            "--out",
            str(out),
            "--per-image",
            str(tmp_path / "per.csv"),
        ]
    )
    assert args.func(args) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == 1
    m = json.loads(out.read_text())
    assert json.loads(printed[0]) == m
    ref = evaluate_depth(maps, disp)
    assert m["abs_rel"] == pytest.approx(ref.metrics["abs_rel"]) and m["protocol"] == "eigen" and m["n_images"] == 3
    assert (tmp_path / "per.csv").read_text().count("\n") == 4
    # .npy predictions, no median scaling
    np.save(tmp_path / "pred.npy", disp)
    args = _parser().parse_args(
        [
            "evaluate",
            "depth",
            "--gt",
            str(tmp_path / "gt.npz"),
            "--pred",
            str(tmp_path / "pred.npy"),
            "--no-median-scaling",
            "--scale-factor",
            "5.4",
            "--json",
        ]
    )
    assert args.func(args) == 0
    m2 = json.loads(capsys.readouterr().out)
    assert m2["median_scaling"] is False and m2["ratio_median"] is None  # NaN -> null


def test_cli_depth_count_and_name_mismatch_fail_clearly(tmp_path, capsys):
    rng = np.random.default_rng(10)
    maps = _sparse_maps(rng, 2, 60, 100)
    save_depth_gt(tmp_path / "gt.npz", maps, ["a l", "b l"])
    np.save(tmp_path / "p3.npy", np.ones((3, 8, 8), np.float32))
    args = _parser().parse_args(
        ["evaluate", "depth", "--gt", str(tmp_path / "gt.npz"), "--pred", str(tmp_path / "p3.npy")]
    )
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "p3.npy holds 3 predictions" in err and "gt.npz holds 2" in err
    save_predictions(tmp_path / "pn.npz", np.ones((2, 8, 8), np.float32), names=["a l", "c l"])
    args = _parser().parse_args(
        ["evaluate", "depth", "--gt", str(tmp_path / "gt.npz"), "--pred", str(tmp_path / "pn.npz")]
    )
    assert args.func(args) == 2
    assert "index 1" in capsys.readouterr().err
    np.savez(tmp_path / "bad.npz", foo=np.ones(3))
    args = _parser().parse_args(
        ["evaluate", "depth", "--gt", str(tmp_path / "gt.npz"), "--pred", str(tmp_path / "bad.npz")]
    )
    assert args.func(args) == 2
    assert "'disp'" in capsys.readouterr().err


# --- predictions of another shape than the truth ---
def test_other_aspect_ratio_is_refused_unless_a_resize_is_asked_for():
    rng = np.random.default_rng(11)
    maps = _sparse_maps(rng, 2, 375, 1242)
    evaluate_depth(
        maps, rng.uniform(0.02, 0.3, (2, 192, 640)).astype(np.float32), allow_resize=False
    )  # 0.6 % off: KITTI's own spread
    evaluate_depth(
        _sparse_maps(rng, 2, 376, 1241), rng.uniform(0.02, 0.3, (2, 192, 640)).astype(np.float32), allow_resize=False
    )  # 2011_10_03: 0.99 %
    wide = rng.uniform(0.02, 0.3, (2, 192, 512)).astype(np.float32)
    with pytest.raises(
        EvaluationInputError,
        match=(
            r"preds\.npz: prediction 0 has \(h, w\) = \(192, 512\) \(array \(2, 192, 512\)\) "
            r"but its ground truth has \(H, W\) = \(375, 1242\); .*aspect ratios .* differ by 19\.5 % .*allow_resize"
        ),
    ):
        evaluate_depth(maps, wide, allow_resize=False, name="preds.npz")
    assert math.isfinite(evaluate_depth(maps, wide, allow_resize=True).metrics["abs_rel"])
    # Cityscapes: the truth is the evaluated top 3/4 of the GT (1024x2048 -> 768x2048, as the network's 2.67:1 input)
    city = _sparse_maps(rng, 1, 256, 512)
    evaluate_depth(
        city,
        rng.uniform(0.02, 0.3, (1, 48, 128)).astype(np.float32),
        depth_eval_config("cityscapes"),
        allow_resize=False,
    )


def test_a_transposed_prediction_is_refused_even_with_resize():
    rng = np.random.default_rng(12)
    maps = _sparse_maps(rng, 2, 375, 1242)
    transposed = rng.uniform(0.02, 0.3, (2, 640, 192)).astype(np.float32)  # (N, W, H)
    for allow in (False, True):
        with pytest.raises(
            EvaluationInputError,
            match=(
                r"prediction 0 has \(h, w\) = \(640, 192\) .* ground truth has \(H, W\) = \(375, 1242\); "
                r".*transposed"
            ),
        ):
            evaluate_depth(maps, transposed, allow_resize=allow)


def test_cli_depth_refuses_other_aspect_and_transposed_predictions(tmp_path, capsys):
    rng = np.random.default_rng(13)
    maps = _sparse_maps(rng, 2, 375, 1242)
    save_depth_gt(tmp_path / "gt.npz", maps, ["a l", "b l"])
    base = ["evaluate", "depth", "--gt", str(tmp_path / "gt.npz"), "--json"]
    np.save(tmp_path / "transposed.npy", rng.uniform(0.02, 0.3, (2, 160, 48)).astype(np.float32))
    args = _parser().parse_args([*base, "--pred", str(tmp_path / "transposed.npy")])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "transposed.npy" in err and "(2, 160, 48)" in err and "(375, 1242)" in err
    np.save(tmp_path / "square.npy", rng.uniform(0.02, 0.3, (2, 64, 64)).astype(np.float32))
    args = _parser().parse_args([*base, "--pred", str(tmp_path / "square.npy")])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert (
        "square.npy: prediction 0 has (h, w) = (64, 64) (array (2, 64, 64))" in err
        and "(H, W) = (375, 1242)" in err
        and "--allow-resize" in err
    )
    args = _parser().parse_args([*base, "--pred", str(tmp_path / "square.npy"), "--allow-resize"])
    assert args.func(args) == 0
    assert json.loads(capsys.readouterr().out)["n_images"] == 2
