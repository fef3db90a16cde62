"""Differential tests against the official ManyDepth / Monodepth2 code (the ``peers`` extra, ``umdepth.peers``).

For each component that docs/decisions.md says follows ManyDepth or Monodepth2, the official function or
method and ours run on the same seeded inputs and must agree to the stated tolerance. Where we differ by
design the test measures the difference and bounds it. Skipped when the peers are not installed
(``make setup`` installs them).
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from umdepth.peers import install_torchvision_standin, peers_missing

if peers_missing():
    pytest.skip(f"official peers not installed ({', '.join(peers_missing())}): `make setup`", allow_module_level=True)
install_torchvision_standin()  # the official modules import torchvision at module level
pytest.importorskip("manydepth")

from umdepth.data.kitti_calib import KITTI_NORMALISED_K  # noqa: E402
from umdepth.evaluation.depth_metrics import METRIC_NAMES, compute_errors  # noqa: E402
from umdepth.geometry import backproject, disp_to_depth, pose_vec_to_mat, project, warp_image  # noqa: E402
from umdepth.losses.consistency import consistency_loss, consistency_mask  # noqa: E402
from umdepth.losses.photometric import photometric_error, photometric_loss, ssim  # noqa: E402
from umdepth.losses.smoothness import smoothness_loss  # noqa: E402
from umdepth.models.cost_volume import matching_cost_volume  # noqa: E402
from umdepth.peers import import_manydepth, monodepth2_module  # noqa: E402

MD_LAYERS = import_manydepth("layers")
MD_TRAINER = import_manydepth("trainer").Trainer
M2_LAYERS = monodepth2_module("layers")


def _images(
    g: torch.Generator, b: int = 2, h: int = 24, w: int = 40, dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth random image and a noisy copy of it, both in [0, 1]."""
    x = F.interpolate(
        torch.rand(b, 3, h // 4, w // 4, generator=g, dtype=dtype), size=(h, w), mode="bilinear", align_corners=False
    )
    y = (x + 0.05 * torch.randn(b, 3, h, w, generator=g, dtype=dtype)).clamp(0, 1)
    return x, y


def _intrinsics(b: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    K = torch.as_tensor(KITTI_NORMALISED_K, dtype=torch.float32).clone()
    K[0] *= w
    K[1] *= h
    K = K[None].repeat(b, 1, 1)
    return K, torch.linalg.inv(K)


def _pose(g: torch.Generator, b: int, rot: float = 0.02, trans: float = 0.1) -> torch.Tensor:
    aa = rot * torch.randn(b, 1, 3, generator=g)
    t = trans * torch.randn(b, 1, 3, generator=g)
    return MD_LAYERS.transformation_from_parameters(aa, t)


def _trainer(**opt: object) -> object:
    """ManyDepth's Trainer without its constructor: the attributes its loss and warp methods read."""
    defaults = dict(
        scales=[0],
        frame_ids=[0, -1, 1],
        v1_multiscale=False,
        no_ssim=False,
        disable_automasking=False,
        avg_reprojection=False,
        disable_motion_masking=False,
        no_matching_augmentation=False,
        disparity_smoothness=1e-3,
        min_depth=0.1,
        max_depth=100.0,
    )
    defaults.update(opt)
    t = MD_TRAINER.__new__(MD_TRAINER)
    t.opt = types.SimpleNamespace(**defaults)
    t.device = torch.device("cpu")
    t.num_scales = len(t.opt.scales)
    t.ssim = MD_LAYERS.SSIM()
    return t


# ----------------------------------------------------------------------------- photometric ----
@pytest.mark.parametrize("peer", [MD_LAYERS, M2_LAYERS], ids=["manydepth", "monodepth2"])
def test_ssim_equals_the_official_box_ssim(peer):
    # theirs returns (1 - SSIM) / 2 clamped; ours the SSIM map. Same operator: float64 agrees to 1e-12
    x, y = _images(torch.Generator().manual_seed(0), dtype=torch.float64)
    theirs = peer.SSIM().double()(x, y)
    ours = ((1 - ssim(x, y)) / 2).clamp(0, 1)
    assert theirs.shape == ours.shape
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-12)


def test_ssim_float32_round_off_is_no_worse_than_the_official():
    # float32: sigma = E[x^2] - E[x]^2 cancels on smooth patches, and the statistics are summed in another order
    # (one depthwise conv vs five avg_pools). Measured on this input: ours 5.0e-5, theirs 6.0e-5 max from float64;
    # ours vs theirs 7.5e-5
    x, y = _images(torch.Generator().manual_seed(0), dtype=torch.float64)
    ref = MD_LAYERS.SSIM().double()(x, y)
    theirs = MD_LAYERS.SSIM()(x.float(), y.float()).double()
    ours = ((1 - ssim(x.float(), y.float())) / 2).clamp(0, 1).double()
    assert (ours - ref).abs().max() <= 1.25 * (theirs - ref).abs().max()
    torch.testing.assert_close(ours, theirs, rtol=0, atol=2e-4)


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-12), (torch.float32, 2e-4)])
def test_photometric_error_equals_compute_reprojection_loss(dtype, atol):
    pred, target = _images(torch.Generator().manual_seed(1), dtype=dtype)
    trainer = _trainer()
    trainer.ssim = trainer.ssim.to(dtype)
    theirs = trainer.compute_reprojection_loss(pred, target)
    torch.testing.assert_close(photometric_error(pred, target), theirs, rtol=0, atol=atol)


def _warp_inputs(g: torch.Generator, b: int = 2, h: int = 32, w: int = 64) -> tuple[dict, dict]:
    inputs, outputs = {}, {}
    for f in (0, -1, 1):
        inputs[("color", f, 0)] = _images(g, b, h, w)[0]
    inputs[("K", 0)], inputs[("inv_K", 0)] = _intrinsics(b, h, w)
    outputs[("disp", 0)] = 0.02 + 0.2 * torch.rand(b, 1, h, w, generator=g)
    for f in (-1, 1):
        outputs[("cam_T_cam", 0, f)] = _pose(g, b)
    return inputs, outputs


def _warping_trainer(b: int, h: int, w: int):
    """A trainer with ManyDepth's scale-0 backprojection and projection layers (what generate_images_pred reads)."""
    trainer = _trainer(height=h, width=w)
    trainer.backproject_depth = {0: MD_LAYERS.BackprojectDepth(b, h, w)}
    trainer.project_3d = {0: MD_LAYERS.Project3D(b, h, w)}
    return trainer


def test_warp_equals_generate_images_pred():
    # ManyDepth samples with align_corners=True on its /(W-1) grid, we with align_corners=False on (2u+1)/W - 1:
    # the same pixel positions (docs/decisions.md G1), so the warped images agree to float round-off
    g = torch.Generator().manual_seed(2)
    b, h, w = 2, 32, 64
    inputs, outputs = _warp_inputs(g, b, h, w)
    trainer = _warping_trainer(b, h, w)
    trainer.generate_images_pred(inputs, outputs)
    _, depth = disp_to_depth(outputs[("disp", 0)], 0.1, 100.0)
    torch.testing.assert_close(outputs[("depth", 0, 0)], depth, rtol=0, atol=0)
    for f in (-1, 1):
        ours, valid = warp_image(
            inputs[("color", f, 0)],
            depth,
            inputs[("K", 0)],
            inputs[("inv_K", 0)],
            outputs[("cam_T_cam", 0, f)],
            padding_mode="border",
        )
        assert valid.float().mean() > 0.5  # the check covers in-image samples, not only the border padding
        torch.testing.assert_close(ours, outputs[("color", f, 0)], rtol=0, atol=1e-5)


def test_automasked_photometric_loss_equals_the_teacher_reprojection_term():
    # the single-frame (teacher) path of compute_losses: min over sources, automask with 1e-5 tie-break noise
    # (the same seed gives the same noise), mean over the kept pixels
    g = torch.Generator().manual_seed(3)
    b, h, w = 2, 32, 64
    inputs, outputs = _warp_inputs(g, b, h, w)
    trainer = _warping_trainer(b, h, w)
    trainer.generate_images_pred(inputs, outputs)
    torch.manual_seed(123)
    losses = trainer.compute_losses(inputs, outputs, is_multi=False)
    target = inputs[("color", 0, 0)]
    ours = photometric_loss(
        [outputs[("color", f, 0)] for f in (-1, 1)],
        target,
        identity_sources=[inputs[("color", f, 0)] for f in (-1, 1)],
        generator=torch.Generator().manual_seed(123),
    )
    assert 0.05 < float(ours.weight.mean()) < 0.95  # the automask keeps some pixels and drops others
    torch.testing.assert_close(ours.loss, losses["reproj_loss/0"], rtol=1e-5, atol=0)
    smooth = smoothness_loss(outputs[("disp", 0)], target)
    torch.testing.assert_close(ours.loss + 1e-3 * smooth, losses["loss"], rtol=1e-5, atol=0)


def test_student_photometric_and_consistency_terms_equal_the_multi_frame_path():
    # is_multi: the reprojection mask is ManyDepth's trusted mask (1 - M), the consistency term mean(M |D - D_hat|)
    g = torch.Generator().manual_seed(4)
    b, h, w = 2, 32, 64
    inputs, outputs = _warp_inputs(g, b, h, w)
    trainer = _warping_trainer(b, h, w)
    trainer.generate_images_pred(inputs, outputs, is_multi=True)
    trusted = (torch.rand(b, h, w, generator=g) > 0.3).float()
    augmented = torch.tensor([0.0, 1.0]).view(b, 1, 1, 1)
    teacher = 1.0 + 5.0 * torch.rand(b, 1, h, w, generator=g)
    outputs.update({"consistency_mask": trusted, "augmentation_mask": augmented, ("mono_depth", 0, 0): teacher})
    losses = trainer.compute_losses(inputs, outputs, is_multi=True)
    M = 1 - trusted.unsqueeze(1) * (1 - augmented)
    ours = photometric_loss([outputs[("color", f, 0)] for f in (-1, 1)], inputs[("color", 0, 0)], weight=1 - M)
    torch.testing.assert_close(ours.loss, losses["reproj_loss/0"], rtol=1e-5, atol=0)
    torch.testing.assert_close(
        consistency_loss(outputs[("depth", 0, 0)], teacher, M), losses["consistency_loss/0"], rtol=1e-6, atol=0
    )


# ------------------------------------------------------------------------------ smoothness ----
@pytest.mark.parametrize("peer", [MD_LAYERS, M2_LAYERS], ids=["manydepth", "monodepth2"])
def test_smoothness_equals_get_smooth_loss_of_the_mean_normalised_disparity(peer):
    g = torch.Generator().manual_seed(5)
    img, _ = _images(g, 2, 24, 40)
    disp = 0.1 + torch.rand(2, 1, 24, 40, generator=g)
    norm = disp / (disp.mean(2, True).mean(3, True) + 1e-7)  # the normalisation compute_losses applies first
    torch.testing.assert_close(smoothness_loss(disp, img), peer.get_smooth_loss(norm, img), rtol=1e-6, atol=0)


# -------------------------------------------------------------------------------- geometry ----
@pytest.mark.parametrize("peer", [MD_LAYERS, M2_LAYERS], ids=["manydepth", "monodepth2"])
def test_disp_to_depth_is_identical(peer):
    disp = torch.rand(2, 1, 8, 12, generator=torch.Generator().manual_seed(6))
    for lo, hi in ((0.1, 100.0), (0.1, 10.0)):
        for a, b in zip(disp_to_depth(disp, lo, hi), peer.disp_to_depth(disp, lo, hi)):
            torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("invert", [False, True])
@pytest.mark.parametrize("peer", [MD_LAYERS, M2_LAYERS], ids=["manydepth", "monodepth2"])
def test_pose_vec_to_mat_equals_transformation_from_parameters(peer, invert):
    # float32 only: theirs builds its matrices in float32 whatever the input. The Rodrigues operators agree
    # to round-off (theirs divides by |v| + 1e-7, ours is kornia's exact-at-0 form): measured <= 3.6e-7
    g = torch.Generator().manual_seed(7)
    aa = 0.2 * torch.randn(16, 1, 3, generator=g)
    aa[0] = 0.0  # the identity rotation
    t = torch.randn(16, 1, 3, generator=g)
    theirs = peer.transformation_from_parameters(aa, t, invert=invert)
    torch.testing.assert_close(pose_vec_to_mat(aa[:, 0], t[:, 0], invert=invert), theirs, rtol=0, atol=1e-6)


def test_backproject_project_equal_backprojectdepth_project3d():
    g = torch.Generator().manual_seed(8)
    b, h, w = 2, 24, 40
    K, inv_K = _intrinsics(b, h, w)
    depth = 1.0 + 9.0 * torch.rand(b, 1, h, w, generator=g)
    T = _pose(g, b)
    cam = MD_LAYERS.BackprojectDepth(b, h, w)(depth, inv_K)
    ours_points = backproject(depth, inv_K)
    torch.testing.assert_close(ours_points.reshape(b, 3, -1), cam[:, :3], rtol=1e-6, atol=1e-6)
    norm = MD_LAYERS.Project3D(b, h, w)(cam, K, T)  # (B, H, W, 2) in align_corners=True units
    theirs_px = (norm / 2 + 0.5) * torch.tensor([w - 1.0, h - 1.0])
    ours_px, z = project(ours_points, K, T)
    assert bool((z > 0).all())
    torch.testing.assert_close(ours_px, theirs_px, rtol=0, atol=1e-4)


# ----------------------------------------------------------------------------- cost volume ----
def _matching_setup(seed: int = 9) -> tuple:
    g = torch.Generator().manual_seed(seed)
    b, c, h, w = 2, 16, 16, 24  # features at H/4 of a 64 x 96 input
    encoder = import_manydepth("networks").ResnetEncoderMatching(
        18, False, input_height=4 * h, input_width=4 * w, adaptive_bins=True, depth_binning="linear", num_depth_bins=32
    )
    encoder.compute_depth_bins(0.5, 20.0)
    current = torch.rand(b, c, h, w, generator=g)
    lookup = torch.rand(b, c, h, w, generator=g)
    K, inv_K = _intrinsics(b, h, w)
    T = _pose(g, b, rot=0.01, trans=0.05)  # T_lookup_from_current: a part of the image leaves the lookup view
    return encoder, current, lookup, K, inv_K, T


def test_cost_volume_and_confidence_equal_resnetencodermatching():
    # ManyDepth's match_features + compute_confidence_mask on the same features, pose and bins; the border rule
    # is its inclusive 2 <= x <= w - 2 on the lookup side and rows/cols 2 .. size - 3 on the current side
    encoder, current, lookup, K, inv_K, T = _matching_setup()
    with torch.no_grad():
        cost, missing = encoder.match_features(current, lookup.unsqueeze(1), T.unsqueeze(1), K, inv_K)
        confidence = encoder.compute_confidence_mask(cost * (1 - missing))
    ours = matching_cost_volume(current, lookup, T, K, encoder.depth_bins)
    conf = ours.confidence[:, 0]
    assert 0.2 < float(confidence.mean()) < 0.9  # the pose leaves a part unobserved: the mask is not trivial
    assert int((conf != confidence).sum()) == 0
    torch.testing.assert_close(ours.cost, cost * confidence.unsqueeze(1), rtol=0, atol=1e-5)
    # D_cv at the confident pixels: theirs is the arg-min bin of the same costs
    ok = confidence.bool()
    theirs_depth = encoder.depth_bins[cost.argmin(dim=1)]
    torch.testing.assert_close(ours.lowest_cost_depth[:, 0][ok], theirs_depth[ok], rtol=0, atol=0)


def test_consistency_mask_equals_manydepth_trusted_mask_complement():
    # M = 1 - upsampled confidence * compute_matching_mask * (1 - augmentation), as process_batch and compute_losses
    # combine them; ManyDepth's ratio test is "< 1" where we mask "> 1": only exact equality differs (none here)
    g = torch.Generator().manual_seed(10)
    b, h, w = 2, 32, 48
    d_cv = 0.5 + 10 * torch.rand(b, 1, h // 4, w // 4, generator=g)
    teacher = 0.5 + 10 * torch.rand(b, 1, h, w, generator=g)
    confidence = (torch.rand(b, h // 4, w // 4, generator=g) > 0.2).float()
    augmented = torch.tensor([False, True])
    outputs = {("mono_depth", 0, 0): teacher, "lowest_cost": F.interpolate((1 / d_cv), [h, w], mode="nearest")[:, 0]}
    trusted = F.interpolate(confidence.unsqueeze(1), [h, w], mode="nearest")[:, 0] * _trainer().compute_matching_mask(
        outputs
    )
    theirs = 1 - trusted.unsqueeze(1) * (1 - augmented.float().view(b, 1, 1, 1))
    ours = consistency_mask(d_cv, teacher, augmented, confidence=confidence.unsqueeze(1))
    assert 0.1 < float(ours[0].mean()) < 0.9
    torch.testing.assert_close(ours, theirs, rtol=0, atol=0)


# ------------------------------------------------------------------------------- metrics ----
def test_eigen_errors_equal_compute_errors():
    rng = np.random.default_rng(11)
    gt = rng.uniform(1e-3, 80.0, 5000)
    pred = np.clip(gt * rng.lognormal(0.0, 0.2, gt.size), 1e-3, 80.0)
    theirs = import_manydepth("evaluate_depth").compute_errors(gt, pred)
    ours = compute_errors(gt, pred)
    np.testing.assert_allclose([ours[k] for k in METRIC_NAMES], theirs, rtol=1e-12, atol=0)
    # the torch version the trainers log with (float32)
    t_theirs = MD_LAYERS.compute_depth_errors(torch.from_numpy(gt).float(), torch.from_numpy(pred).float())
    np.testing.assert_allclose([ours[k] for k in METRIC_NAMES], [float(v) for v in t_theirs], rtol=1e-5, atol=0)


def test_eigen_errors_with_a_float32_prediction_differ_only_in_rmse_log_round_off():
    # the reference takes np.log of a float32 prediction in float32, we in float64 (docs/decisions.md, Table I)
    rng = np.random.default_rng(12)
    gt = rng.uniform(1e-3, 80.0, 5000)
    pred = np.clip(gt * rng.lognormal(0.0, 0.2, gt.size), 1e-3, 80.0).astype(np.float32)
    theirs = dict(zip(METRIC_NAMES, import_manydepth("evaluate_depth").compute_errors(gt, pred)))
    ours = compute_errors(gt, pred)
    rel = {k: abs(ours[k] - theirs[k]) / abs(theirs[k]) for k in METRIC_NAMES}
    assert rel["rmse_log"] < 1e-7  # measured 3.0e-9
    assert all(rel[k] < 1e-12 for k in METRIC_NAMES if k != "rmse_log")
