"""Rigid poses: axis-angle + translation <-> 4x4 matrices (the pose ``T_{t->s}`` of eq. (2)).

The pose network emits ``(axis-angle, translation)``; monodepth2's ``transformation_from_parameters``
semantics are kept: the matrix is ``[R | t]`` (rotate, then translate), and ``invert=True`` returns its exact
inverse ``[R^T | -R^T t]``. The rotation is kornia's ``axis_angle_to_rotation_matrix`` (Rodrigues' formula,
right-hand rule, the same operator as monodepth2's ``rot_from_axisangle``; kornia's version switches to a
Taylor series near 0, so value *and* gradient are exact at the identity where monodepth2 divides by
``|v| + 1e-7``).
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle
from torch import Tensor

__all__ = ["axis_angle_to_matrix", "pose_vec_to_mat", "mat_to_pose_vec", "invert_pose"]


def _check_vec(name: str, v: Tensor) -> None:
    if not isinstance(v, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(v).__name__}")
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (B, 3), got {tuple(v.shape)}")


def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    """Rotation matrices from axis-angle vectors (Rodrigues), safe at 0 in value and gradient.

    Args:
        aa: ``(B, 3)`` rotation vectors (unit axis times angle in radians).

    Returns:
        ``(B, 3, 3)`` rotation matrices acting on column vectors.
    """
    _check_vec("axis_angle_to_matrix: aa", aa)
    return axis_angle_to_rotation_matrix(aa)


def pose_vec_to_mat(axisangle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """4x4 rigid transforms from the pose network's 6-DoF output.

    Args:
        axisangle: ``(B, 3)`` rotation vectors.
        translation: ``(B, 3)`` translations.
        invert: return the inverse transform ``[R^T | -R^T t]`` (monodepth2 uses it for frames before the
            target so the pose network always sees frames in temporal order).

    Returns:
        ``(B, 4, 4)``: ``[[R, t], [0, 1]]`` (or its inverse).
    """
    _check_vec("pose_vec_to_mat: axisangle", axisangle)
    _check_vec("pose_vec_to_mat: translation", translation)
    if axisangle.shape[0] != translation.shape[0]:
        raise ValueError(
            f"pose_vec_to_mat: axisangle batch {axisangle.shape[0]} != translation batch {translation.shape[0]}"
        )
    R = axis_angle_to_matrix(axisangle)
    t = translation.unsqueeze(-1)
    if invert:
        R = R.transpose(1, 2)
        t = -torch.bmm(R, t)
    bottom = torch.zeros_like(R[:, :1, :]).expand(-1, 1, 3)
    top = torch.cat((R, t), dim=2)  # (B, 3, 4)
    last = torch.cat((bottom, torch.ones_like(t[:, :1])), dim=2)  # (B, 1, 4)
    return torch.cat((top, last), dim=1)


def mat_to_pose_vec(T: Tensor) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`pose_vec_to_mat` (``invert=False``): axis-angle and translation of ``[R | t]``.

    Args:
        T: ``(B, 4, 4)`` or ``(B, 3, 4)`` rigid transforms.

    Returns:
        ``(axisangle (B, 3), translation (B, 3))``; angles are in ``[0, pi]``.
    """
    if not isinstance(T, Tensor) or T.ndim != 3 or T.shape[-2:] not in ((4, 4), (3, 4)):
        shape = tuple(T.shape) if isinstance(T, Tensor) else type(T).__name__
        raise ValueError(f"mat_to_pose_vec: T: expected shape (B, 4, 4) or (B, 3, 4), got {shape}")
    return rotation_matrix_to_axis_angle(T[:, :3, :3]), T[:, :3, 3]


def invert_pose(T: Tensor) -> Tensor:
    """Exact inverse of rigid transforms without a general matrix inverse.

    Args:
        T: ``(B, 4, 4)`` rigid transforms.

    Returns:
        ``(B, 4, 4)`` inverses ``[R^T | -R^T t]``.
    """
    if not isinstance(T, Tensor) or T.ndim != 3 or T.shape[-2:] != (4, 4):
        shape = tuple(T.shape) if isinstance(T, Tensor) else type(T).__name__
        raise ValueError(f"invert_pose: T: expected shape (B, 4, 4), got {shape}")
    Rt = T[:, :3, :3].transpose(1, 2)
    t = -torch.bmm(Rt, T[:, :3, 3:4])
    out = torch.zeros_like(T)
    out[:, :3, :3] = Rt
    out[:, :3, 3:4] = t
    out[:, 3, 3] = 1.0
    return out
