"""Pure geometry for self-supervised depth: camera model, poses, view synthesis, rigid flow, disparity.

Equations (paper numbering, see docs): eq. (3) view synthesis (:func:`warp_image`), eq. (11) rigid flow
(:func:`rigid_flow`). Conventions are documented in :mod:`umdepth.geometry.camera`.
"""

from umdepth.geometry.camera import (
    ALIGN_CORNERS,
    as_3x3,
    backproject,
    pixel_grid,
    pixels_to_grid_sample,
    project,
    scale_intrinsics,
)
from umdepth.geometry.depth import depth_to_disp, disp_to_depth
from umdepth.geometry.flow import rigid_flow
from umdepth.geometry.pose import axis_angle_to_matrix, invert_pose, mat_to_pose_vec, pose_vec_to_mat
from umdepth.geometry.warp import inside_image, sample_at_pixels, warp_image

__all__ = [
    "ALIGN_CORNERS",
    "as_3x3",
    "backproject",
    "pixel_grid",
    "pixels_to_grid_sample",
    "project",
    "scale_intrinsics",
    "disp_to_depth",
    "depth_to_disp",
    "rigid_flow",
    "axis_angle_to_matrix",
    "invert_pose",
    "mat_to_pose_vec",
    "pose_vec_to_mat",
    "inside_image",
    "sample_at_pixels",
    "warp_image",
]
