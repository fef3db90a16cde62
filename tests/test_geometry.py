"""Closed-form and gradient tests for umdepth.geometry (eqs. (3), (11))."""

from __future__ import annotations

import math

import pytest
import torch
from kornia.geometry.camera import project_points
from kornia.geometry.depth import depth_to_3d_v2

from umdepth.geometry import (
    ALIGN_CORNERS,
    axis_angle_to_matrix,
    backproject,
    depth_to_disp,
    disp_to_depth,
    inside_image,
    invert_pose,
    mat_to_pose_vec,
    pixel_grid,
    pixels_to_grid_sample,
    pose_vec_to_mat,
    project,
    rigid_flow,
    sample_at_pixels,
    scale_intrinsics,
    warp_image,
)


def intrinsics(batch: int, fx: float = 50.0, fy: float = 40.0, cx: float = 3.5, cy: float = 2.5, dtype=torch.float64):
    """(B, 4, 4) monodepth2-style K and its inverse."""
    K = torch.eye(4, dtype=dtype)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = fx, fy, cx, cy
    K = K.expand(batch, 4, 4).clone()
    return K, torch.linalg.inv(K)


def translation(batch: int, t, dtype=torch.float64) -> torch.Tensor:
    T = torch.eye(4, dtype=dtype).expand(batch, 4, 4).clone()
    T[:, :3, 3] = torch.tensor(t, dtype=dtype)
    return T


# ---------------------------------------------------------------- camera
def test_pixel_grid_holds_column_then_row():
    g = pixel_grid(2, 3)
    assert g.shape == (1, 2, 2, 3)
    assert torch.equal(g[0, 0], torch.tensor([[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]))
    assert torch.equal(g[0, 1], torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))


def test_project_of_backproject_is_the_pixel_grid():
    K, inv_K = intrinsics(2)
    depth = torch.rand(2, 1, 5, 8, dtype=torch.float64) * 10 + 0.5
    pix, z = project(backproject(depth, inv_K), K)
    assert pix.shape == (2, 5, 8, 2) and z.shape == (2, 1, 5, 8)
    grid = pixel_grid(5, 8, dtype=torch.float64).permute(0, 2, 3, 1).expand(2, 5, 8, 2)
    torch.testing.assert_close(pix, grid)
    torch.testing.assert_close(z, depth)


def test_geometry_keeps_float32_under_bf16_autocast():
    # a bf16 baddbmm would put pixels ~2 px off at x = 640: backproject/project switch autocast off inside
    K, inv_K = intrinsics(1, fx=370.0, fy=370.0, cx=319.5, cy=95.5, dtype=torch.float32)
    depth = torch.rand(1, 1, 192, 640) * 50 + 1
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pix, z = project(backproject(depth, inv_K), K, torch.eye(4)[None])
    assert pix.dtype == torch.float32
    grid = pixel_grid(192, 640).permute(0, 2, 3, 1)
    assert (pix - grid).abs().max() < 1e-3
    # a bf16 image is sampled with a float32 grid: the identity warp stays exact at the far right column
    img = torch.rand(1, 1, 192, 640).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = sample_at_pixels(img, pix)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, img.float(), atol=1e-3, rtol=0)


def test_backproject_matches_kornia_and_accepts_3x3():
    K, inv_K = intrinsics(3)
    depth = torch.rand(3, 1, 4, 6, dtype=torch.float64) + 1
    ours = backproject(depth, inv_K)
    theirs = depth_to_3d_v2(depth[:, 0], K[:, :3, :3]).permute(0, 3, 1, 2)
    torch.testing.assert_close(ours, theirs)
    torch.testing.assert_close(backproject(depth, inv_K[:, :3, :3]), ours)
    torch.testing.assert_close(backproject(depth, inv_K[:1]), ours)  # batch-1 intrinsics broadcast


def test_project_matches_kornia_in_front_of_the_camera():
    K, _ = intrinsics(2)
    pts = torch.randn(2, 3, 4, 5, dtype=torch.float64)
    pts[:, 2] = pts[:, 2].abs() + 1.0
    pix, _ = project(pts, K)
    theirs = project_points(pts.permute(0, 2, 3, 1), K[:, None, None, :3, :3])
    torch.testing.assert_close(pix, theirs)


def test_project_behind_camera_lands_outside_and_is_invalid():
    K, _ = intrinsics(1)
    pts = torch.tensor([1.0, 1.0, -2.0], dtype=torch.float64).reshape(1, 3, 1, 1)
    pix, z = project(pts, K)
    assert pix.abs().min() > 1e6
    assert not inside_image(pix, z, 6, 8).any()


@pytest.mark.parametrize("axis", [0, 1], ids=["x", "y"])
def test_inside_image_box_symmetric_by_default_and_far_margin_widens_the_far_side(axis):
    """Default: ``margin <= x <= W - 1 - margin`` (what warp_image and the motion losses use);
    ``far_margin=1`` with ``margin=2`` is ManyDepth's cost-volume box ``2 <= x <= W - 2`` (same for y)."""
    h, w = 6, 8
    far = (w, h)[axis] - 2  # ManyDepth's last kept coordinate
    coord = torch.tensor([1.99, 2.0, far - 1.0, far - 0.99, far, far + 0.01], dtype=torch.float64)
    pix = torch.full((1, 1, coord.numel(), 2), 2.5, dtype=torch.float64)
    pix[..., axis] = coord
    z = torch.ones(1, 1, 1, coord.numel(), dtype=torch.float64)
    assert inside_image(pix, z, h, w, margin=2).flatten().tolist() == [False, True, True, False, False, False]
    assert inside_image(pix, z, h, w, margin=2, far_margin=1).flatten().tolist() == [
        False,
        True,
        True,
        True,
        True,
        False,
    ]


def test_grid_sample_convention_reads_pixel_centres_exactly():
    img = torch.arange(12, dtype=torch.float64).reshape(1, 1, 3, 4)
    pix = pixel_grid(3, 4, dtype=torch.float64).permute(0, 2, 3, 1)
    grid = pixels_to_grid_sample(pix, 3, 4)
    assert grid.min() > -1 and grid.max() < 1  # centres lie strictly inside the image extent
    out = torch.nn.functional.grid_sample(img, grid, align_corners=ALIGN_CORNERS)
    torch.testing.assert_close(out, img)
    # half a pixel to the right is the mean of two neighbours
    half = sample_at_pixels(img, pix + torch.tensor([0.5, 0.0], dtype=torch.float64))
    torch.testing.assert_close(half[0, 0, 1, :3], torch.tensor([4.5, 5.5, 6.5], dtype=torch.float64))


def test_scale_intrinsics_plain_and_exact_centres():
    K, _ = intrinsics(1, fx=100, fy=80, cx=63.5, cy=31.5)
    half = scale_intrinsics(K, 0.5, 0.5)
    assert half[0, 0, 0] == 50 and half[0, 1, 1] == 40 and half[0, 0, 2] == 31.75 and half[0, 1, 2] == 15.75
    exact = scale_intrinsics(K, 0.5, 0.5, exact_centres=True)
    # a 128x64 image with its principal point at the centre keeps it at the centre of the 64x32 image
    assert exact[0, 0, 2] == 31.5 and exact[0, 1, 2] == 15.5
    assert torch.equal(K[0, 0, 0], torch.tensor(100.0, dtype=torch.float64))  # input untouched


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: backproject(torch.ones(1, 2, 3, 3), torch.eye(3)[None]),
            r"backproject: depth: expected shape \(B, 1, H, W\)",
        ),
        (lambda: backproject(torch.ones(2, 1, 3, 3), torch.eye(2)[None]), r"backproject: inv_K: expected shape"),
        (lambda: backproject(torch.ones(2, 1, 3, 3), torch.eye(3).expand(3, 3, 3)), r"inv_K: batch 3"),
        (lambda: project(torch.ones(1, 3, 2, 2), torch.eye(3)[None], torch.eye(3)[None]), r"project: T: expected"),
        (lambda: pixels_to_grid_sample(torch.ones(1, 2, 2, 3), 2, 2), r"pix: expected shape \(B, H, W, 2\)"),
        (lambda: scale_intrinsics(torch.eye(4)[None], 0.0, 1.0), r"sx and sy must be > 0"),
        (lambda: pixel_grid(0, 3), r"height and width must be >= 1"),
        (
            lambda: sample_at_pixels(torch.ones(1, 1, 2, 2), torch.zeros(1, 2, 2, 2), padding_mode="edge"),
            r"padding_mode",
        ),
    ],
)
def test_bad_geometry_input_names_the_argument(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


# ---------------------------------------------------------------- pose
def test_pose_vector_round_trip_and_inverse():
    torch.manual_seed(0)
    aa = torch.randn(4, 3, dtype=torch.float64) * 0.7
    t = torch.randn(4, 3, dtype=torch.float64)
    T = pose_vec_to_mat(aa, t)
    assert T.shape == (4, 4, 4)
    torch.testing.assert_close(T[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(4, 4))
    aa2, t2 = mat_to_pose_vec(T)
    torch.testing.assert_close(aa2, aa)
    torch.testing.assert_close(t2, t)
    eye = torch.eye(4, dtype=torch.float64).expand(4, 4, 4)
    torch.testing.assert_close(T @ pose_vec_to_mat(aa, t, invert=True), eye)
    torch.testing.assert_close(invert_pose(T), pose_vec_to_mat(aa, t, invert=True))


def test_pose_is_rotation_then_translation_right_handed():
    T = pose_vec_to_mat(torch.tensor([[0.0, 0.0, math.pi / 2]]), torch.tensor([[1.0, 2.0, 3.0]]))
    p = T @ torch.tensor([1.0, 0.0, 0.0, 1.0])  # x-hat turns into y-hat, then moves by t
    torch.testing.assert_close(p[0], torch.tensor([1.0, 3.0, 3.0, 1.0]), atol=1e-6, rtol=0)


def test_axis_angle_is_safe_at_zero():
    aa = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    R = axis_angle_to_matrix(aa)
    torch.testing.assert_close(R, torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    (R * torch.randn(2, 3, 3, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(aa.grad).all()
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (torch.zeros(1, 3, dtype=torch.float64, requires_grad=True),))


def test_pose_error_paths():
    with pytest.raises(ValueError, match=r"pose_vec_to_mat: axisangle: expected shape \(B, 3\)"):
        pose_vec_to_mat(torch.zeros(2, 1, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"axisangle batch 2 != translation batch 3"):
        pose_vec_to_mat(torch.zeros(2, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"mat_to_pose_vec: T: expected"):
        mat_to_pose_vec(torch.zeros(2, 3, 3))


# ---------------------------------------------------------------- warp and flow (eqs. 3, 11)
def test_identity_pose_reproduces_the_source_and_has_zero_flow():
    K, inv_K = intrinsics(2)
    depth = torch.rand(2, 1, 6, 8, dtype=torch.float64) * 5 + 1
    src = torch.rand(2, 3, 6, 8, dtype=torch.float64)
    eye = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    warped, valid = warp_image(src, depth, K, inv_K, eye)
    torch.testing.assert_close(warped, src)
    assert valid.dtype == torch.bool and valid.all()
    torch.testing.assert_close(rigid_flow(depth, K, inv_K, eye), torch.zeros(2, 2, 6, 8, dtype=torch.float64))


def test_forward_translation_flow_matches_hand_computation():
    # camera moves 1 m forward: a point at z = 10 in the target frame is at z = 9 in the source frame, so pixel u
    # goes to cx + (u - cx) * 10 / 9 -> flow (u - cx) / 9 (and (v - cy) / 9 vertically)
    K, inv_K = intrinsics(1, fx=50, fy=40, cx=3.5, cy=2.5)
    depth = torch.full((1, 1, 6, 8), 10.0, dtype=torch.float64)
    flow = rigid_flow(depth, K, inv_K, translation(1, [0.0, 0.0, -1.0]))
    for v, u in [(0, 0), (2, 7), (5, 3), (4, 4)]:
        assert flow[0, 0, v, u].item() == pytest.approx((u - 3.5) / 9.0, abs=1e-12)
        assert flow[0, 1, v, u].item() == pytest.approx((v - 2.5) / 9.0, abs=1e-12)


def test_sideways_translation_shifts_the_image_and_flags_pixels_that_leave():
    # t_x = -0.1 m at z = 10 with fx = 50 moves every point 0.5 px to the left in the source image
    K, inv_K = intrinsics(1, fx=50)
    depth = torch.full((1, 1, 3, 4), 10.0, dtype=torch.float64)
    src = torch.arange(12, dtype=torch.float64).reshape(1, 1, 3, 4)
    warped, valid = warp_image(src, depth, K, inv_K, translation(1, [-0.1, 0.0, 0.0]))
    torch.testing.assert_close(warped[0, 0, :, 1:], src[0, 0, :, 1:] - 0.5)
    torch.testing.assert_close(warped[0, 0, :, 0], src[0, 0, :, 0])  # border padding
    assert valid[0, 0, :, 1:].all() and not valid[0, 0, :, 0].any()
    _, inner = warp_image(src, depth, K, inv_K, translation(1, [-0.1, 0.0, 0.0]), margin=1.0)
    # with a 1-px margin only x in [1, 2], y = 1 count: target pixel (u=2, v=1) samples x = 1.5
    assert inner.sum() == 1 and inner[0, 0, 1, 2]


def test_warp_at_the_true_depth_reconstructs_the_target():
    # a fronto-parallel plane at z = 10 seen by a source camera 1 m to the right (T_src_from_tgt moves points by
    # +1 m in x): with fx = 20 the source shows the target content 2 px further right
    K, inv_K = intrinsics(1, fx=20.0, fy=20.0, cx=7.5, cy=3.5)
    target = torch.rand(1, 3, 8, 16, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    source = torch.roll(target, shifts=2, dims=3)
    T = translation(1, [1.0, 0.0, 0.0])
    right, valid = warp_image(source, torch.full((1, 1, 8, 16), 10.0, dtype=torch.float64), K, inv_K, T)
    torch.testing.assert_close(right[..., :14], target[..., :14])
    assert valid[..., :14].all() and not valid[..., 14:].any()
    wrong, _ = warp_image(source, torch.full((1, 1, 8, 16), 20.0, dtype=torch.float64), K, inv_K, T)
    assert (wrong[..., :14] - target[..., :14]).abs().mean() > 0.1


def test_warp_gradcheck_depth_pose_and_image():
    torch.manual_seed(1)
    K, inv_K = intrinsics(1, fx=6.0, fy=6.0, cx=2.5, cy=2.0)
    depth = (torch.rand(1, 1, 5, 6, dtype=torch.float64) * 2 + 3).requires_grad_()
    src = torch.rand(1, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    aa = torch.tensor([[0.01, -0.02, 0.015]], dtype=torch.float64, requires_grad=True)
    # sample positions stay off integer pixels (bilinear's kinks) for this seed and pose: checked below
    t = torch.tensor([[0.13, -0.07, 0.05]], dtype=torch.float64, requires_grad=True)

    def fn(d, s, a, tr):
        return warp_image(s, d, K, inv_K, pose_vec_to_mat(a, tr))[0]

    pix, _ = project(backproject(depth, inv_K), K, pose_vec_to_mat(aa, t))
    frac = pix - pix.round()
    assert frac.abs().min() > 1e-4
    assert torch.autograd.gradcheck(fn, (depth, src, aa, t))
    assert torch.autograd.gradcheck(lambda d, a, tr: rigid_flow(d, K, inv_K, pose_vec_to_mat(a, tr)), (depth, aa, t))


def test_warp_rejects_mismatched_batches():
    K, inv_K = intrinsics(2)
    with pytest.raises(ValueError, match=r"warp_image: src: expected shape \(B, C, H, W\) with B = depth batch 2"):
        warp_image(torch.rand(3, 3, 4, 4), torch.ones(2, 1, 4, 4), K, inv_K, torch.eye(4).expand(2, 4, 4))


# ---------------------------------------------------------------- disparity
def test_disp_to_depth_range_and_inverse():
    disp = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)
    scaled, depth = disp_to_depth(disp)
    torch.testing.assert_close(scaled, 0.01 + 9.99 * disp)
    torch.testing.assert_close(depth, 1 / (0.01 + 9.99 * disp))
    assert depth[0] == pytest.approx(100.0) and depth[2] == pytest.approx(0.1)
    torch.testing.assert_close(depth_to_disp(depth), disp)
    with pytest.raises(ValueError, match=r"disp_to_depth: expected 0 < min_depth < max_depth"):
        disp_to_depth(disp, min_depth=1.0, max_depth=0.5)
