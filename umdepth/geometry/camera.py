"""Pinhole camera: pixel grids, back-projection and projection (the inner parts of eqs. (3) and (11)).

Conventions (used by every geometry and loss function in umdepth):

- Pixel centres are at integer coordinates: pixel ``(u, v)`` (``u`` the column ``0..W-1``, ``v`` the row
  ``0..H-1``) is the point ``(u, v)`` in the image plane, as in monodepth2 and kornia's ``PinholeCamera``.
- Camera frame: x right, y down, z forward. ``K`` and ``inv_K`` are ``(B, 4, 4)`` as monodepth2 builds them;
  ``(B, 3, 3)`` is accepted too (only the top-left 3x3 block of a 4x4 is read).
- A pose ``T`` passed to :func:`project` maps homogeneous points from the frame the points are in (the
  *source* of ``T``) to the camera we project into (its *target*), i.e. ``T_target_from_source``.
- Sampling: pixel coordinates are converted for ``F.grid_sample(..., align_corners=False)`` by
  :func:`pixels_to_grid_sample`, i.e. ``x_norm = (2u + 1) / W - 1``: the image spans ``[-0.5, W - 0.5]``
  and pixel centre ``u`` is read exactly. ``align_corners=False`` is PyTorch's default, so a caller that
  forgets the argument still samples the right place, and it also works for ``W == 1`` (the
  ``align_corners=True`` mapping ``2u / (W - 1) - 1`` divides by zero there). Use :data:`ALIGN_CORNERS`
  when calling ``grid_sample`` on grids from this module.

Why not kornia here: ``kornia.geometry.depth.depth_to_3d_v2`` / ``unproject_meshgrid`` compute the same
points from ``K`` (not ``inv_K``), channels-last ``(B, H, W, 3)`` and from ``(B, H, W)`` depth; the training
code holds monodepth2-style ``inv_K`` ``(B, 4, 4)`` and channels-first maps, so one batched matmul with
``inv_K`` is the same arithmetic without the inversion and two permutes (``tests/test_geometry.py`` checks
equality with kornia). ``kornia.geometry.camera.project_points`` divides by ``z`` only where
``|z| > eps`` (else by 1), which sends points behind or at the camera to plausible in-image pixels; here
``z`` is clamped to ``eps`` so those points land far outside the image and are flagged invalid.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "ALIGN_CORNERS",
    "pixel_grid",
    "backproject",
    "project",
    "pixels_to_grid_sample",
    "scale_intrinsics",
    "as_3x3",
]

#: ``align_corners`` to pass to ``F.grid_sample`` with grids from :func:`pixels_to_grid_sample`.
ALIGN_CORNERS: bool = False


def _check_map(name: str, x: Tensor, channels: int) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 4 or x.shape[1] != channels:
        raise ValueError(f"{name}: expected shape (B, {channels}, H, W), got {tuple(x.shape)}")


def as_3x3(M: Tensor, batch: int, name: str = "K") -> Tensor:
    """The ``(B, 3, 3)`` block of intrinsics given as ``(B, 3, 3)`` or ``(B, 4, 4)`` (batch 1 broadcasts).

    Args:
        M: ``(B, 3, 3)`` or ``(B, 4, 4)`` matrix (``(3, 3)``/``(4, 4)`` unbatched is accepted too).
        batch: the batch size ``B`` the result must have.
        name: argument name used in error messages.

    Returns:
        ``(B, 3, 3)`` view or expansion of ``M``.
    """
    if not isinstance(M, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(M).__name__}")
    if M.ndim == 2:
        M = M.unsqueeze(0)
    if M.ndim != 3 or M.shape[-2:] not in ((3, 3), (4, 4)):
        raise ValueError(f"{name}: expected shape (B, 3, 3) or (B, 4, 4), got {tuple(M.shape)}")
    if M.shape[0] not in (1, batch):
        raise ValueError(f"{name}: batch {M.shape[0]} does not match the maps' batch {batch}")
    return M[:, :3, :3].expand(batch, 3, 3)


def pixel_grid(
    height: int, width: int, *, device: torch.device | str | None = None, dtype: torch.dtype | None = None
) -> Tensor:
    """Pixel-centre coordinates of an ``height x width`` image.

    Args:
        height: ``H``.
        width: ``W``.
        device: device of the result.
        dtype: floating dtype of the result (default: torch's default dtype).

    Returns:
        ``(1, 2, H, W)``: channel 0 holds ``x = u`` (column), channel 1 ``y = v`` (row), integers ``0..W-1``
        and ``0..H-1``.
    """
    if height < 1 or width < 1:
        raise ValueError(f"pixel_grid: height and width must be >= 1, got {height}x{width}")
    dtype = dtype or torch.get_default_dtype()
    ys = torch.arange(height, device=device, dtype=dtype)
    xs = torch.arange(width, device=device, dtype=dtype)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack((grid_x, grid_y), dim=0).unsqueeze(0)


def _geometry_dtype(x: Tensor) -> torch.dtype:
    # pixel coordinates need float32 at least: bf16 keeps 8 bits of mantissa, i.e. +-2 px at x = 640
    return torch.promote_types(x.dtype, torch.float32)


def backproject(depth: Tensor, inv_K: Tensor) -> Tensor:
    r"""Lift every pixel to its 3-D camera-frame point, ``D K^{-1} p`` of eqs. (3) and (11).

    .. math:: X(u, v) = D(u, v) \, K^{-1} (u, v, 1)^\top

    Args:
        depth: ``(B, 1, H, W)`` depth along the optical axis (z).
        inv_K: ``(B, 3, 3)`` or ``(B, 4, 4)`` inverse intrinsics (batch 1 broadcasts).

    Returns:
        ``(B, 3, H, W)`` points in the camera frame (x right, y down, z forward), in at least float32: autocast
        is disabled inside, since a bf16 ``baddbmm`` would put pixels ~2 px off at 640 px width.
    """
    _check_map("backproject: depth", depth, 1)
    b, _, h, w = depth.shape
    dtype = _geometry_dtype(depth)
    with torch.autocast(device_type=depth.device.type, enabled=False):
        inv = as_3x3(inv_K, b, "backproject: inv_K").to(dtype)
        grid = pixel_grid(h, w, device=depth.device, dtype=dtype).reshape(1, 2, h * w)
        # rays = inv_K[:, :, :2] @ (u, v) + inv_K[:, :, 2] (the homogeneous 1), without building a ones row
        rays = torch.baddbmm(inv[:, :, 2:3], inv[:, :, :2], grid.expand(b, 2, h * w))  # (B, 3, HW)
        return (rays * depth.reshape(b, 1, h * w).to(dtype)).reshape(b, 3, h, w)


def project(points: Tensor, K: Tensor, T: Tensor | None = None, eps: float = 1e-7) -> tuple[Tensor, Tensor]:
    r"""Project camera-frame points (optionally moved by ``T`` first) to pixel coordinates: ``K T X``.

    .. math:: (x, y) = \pi(K (R X + t)), \qquad \pi(a, b, c) = (a / c, b / c)

    Args:
        points: ``(B, 3, H, W)`` points in the source camera frame.
        K: ``(B, 3, 3)`` or ``(B, 4, 4)`` intrinsics of the camera projected into (batch 1 broadcasts).
        T: ``(B, 4, 4)`` or ``(B, 3, 4)`` ``T_target_from_source`` applied before ``K``; ``None`` = identity.
        eps: ``z`` is clamped to ``eps`` before dividing, so points at or behind the camera map far outside
            the image (and get no gradient through ``z``); use the returned ``z`` to flag them.

    Returns:
        ``pix``: ``(B, H, W, 2)`` pixel coordinates ``(x, y)`` in the target image, channels last as
        ``grid_sample`` wants them; ``z``: ``(B, 1, H, W)`` depth of the points in the target frame. Both in at
        least float32 (autocast is disabled inside, see :func:`backproject`).
    """
    _check_map("project: points", points, 3)
    b, _, h, w = points.shape
    if T is not None:
        if not isinstance(T, Tensor) or T.ndim != 3 or T.shape[-2:] not in ((4, 4), (3, 4)):
            shape = tuple(T.shape) if isinstance(T, Tensor) else type(T).__name__
            raise ValueError(f"project: T: expected shape (B, 4, 4) or (B, 3, 4), got {shape}")
        if T.shape[0] not in (1, b):
            raise ValueError(f"project: T: batch {T.shape[0]} does not match the points' batch {b}")
    dtype = _geometry_dtype(points)
    with torch.autocast(device_type=points.device.type, enabled=False):
        Km = as_3x3(K, b, "project: K").to(dtype)
        flat = points.reshape(b, 3, h * w).to(dtype)
        if T is None:
            cam = torch.bmm(Km, flat)
        else:
            # P = K [R | t] as one (B, 3, 4) matrix: one baddbmm over the points instead of two products
            P = torch.matmul(Km, T[:, :3, :].to(dtype)).expand(b, 3, 4)
            cam = torch.baddbmm(P[:, :, 3:4], P[:, :, :3], flat)
        z = cam[:, 2:3]
        pix = cam[:, :2] / z.clamp(min=eps)
    return pix.reshape(b, 2, h, w).permute(0, 2, 3, 1), z.reshape(b, 1, h, w)


def pixels_to_grid_sample(pix: Tensor, height: int, width: int) -> Tensor:
    """Convert pixel coordinates to ``F.grid_sample`` coordinates for ``align_corners=False``.

    ``x_norm = (2 x + 1) / W - 1`` (same for ``y`` with ``H``), so pixel centre ``u`` of a ``W``-wide image
    samples exactly that pixel; see :data:`ALIGN_CORNERS` and the module docstring.

    Args:
        pix: ``(B, h, w, 2)`` pixel coordinates ``(x, y)`` in the image to be sampled.
        height: ``H`` of the image to be sampled.
        width: ``W`` of the image to be sampled.

    Returns:
        ``(B, h, w, 2)`` normalised coordinates, ``[-1, 1]`` spanning the image extent.
    """
    if not isinstance(pix, Tensor) or pix.ndim != 4 or pix.shape[-1] != 2:
        shape = tuple(pix.shape) if isinstance(pix, Tensor) else type(pix).__name__
        raise ValueError(f"pixels_to_grid_sample: pix: expected shape (B, H, W, 2), got {shape}")
    size = pix.new_tensor([width, height])
    return (2.0 * pix + 1.0) / size - 1.0


def scale_intrinsics(K: Tensor, sx: float, sy: float, *, exact_centres: bool = False) -> Tensor:
    """Intrinsics of the image resized by ``sx`` horizontally and ``sy`` vertically.

    Default (monodepth2 semantics, what the reference trainings use): rows 0 and 1 of ``K`` are multiplied by
    ``sx`` and ``sy``. With integer pixel centres the exact relation for an ``align_corners=False`` resize
    is ``c' = (c + 0.5) s - 0.5``; ``exact_centres=True`` applies it (the difference is below a pixel and
    matters only at coarse scales; see docs/decisions.md, losses section).

    Args:
        K: ``(B, 3, 3)`` or ``(B, 4, 4)`` intrinsics (``(3, 3)``/``(4, 4)`` unbatched accepted).
        sx: horizontal scale factor (new width / old width).
        sy: vertical scale factor.
        exact_centres: use the half-pixel-exact principal point.

    Returns:
        A new tensor of the same shape as ``K``.
    """
    if not isinstance(K, Tensor) or K.shape[-2:] not in ((3, 3), (4, 4)):
        shape = tuple(K.shape) if isinstance(K, Tensor) else type(K).__name__
        raise ValueError(f"scale_intrinsics: K: expected shape (..., 3, 3) or (..., 4, 4), got {shape}")
    if sx <= 0 or sy <= 0:
        raise ValueError(f"scale_intrinsics: sx and sy must be > 0, got {sx}, {sy}")
    out = K.clone()
    out[..., 0, :3] = K[..., 0, :3] * sx
    out[..., 1, :3] = K[..., 1, :3] * sy
    if exact_centres:
        out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
        out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out
