"""Geometry: rotations, projection, back-projection, SITE translation, sampling, symmetries.

Every function is batched over leading dimensions, differentiable where it makes sense, and
documents shapes and units (metres, radians, pixels).
"""

from .camera import backproject, crop_intrinsics, perspective_divide, project, transform
from .rotations import (
    allocentric_to_egocentric,
    axis_angle_to_matrix,
    egocentric_to_allocentric,
    matrix_to_quaternion,
    matrix_to_rot6d,
    quaternion_to_matrix,
    rot6d_to_matrix,
    view_rotation,
)
from .roi import crop_rois, roi_box, roi_cell_to_image, roi_intrinsics
from .sampling import farthest_point_sampling
from .site import site_decode, site_encode
from .symmetry import closest_symmetric_pose, symmetry_transforms

__all__ = [
    "allocentric_to_egocentric",
    "closest_symmetric_pose",
    "axis_angle_to_matrix",
    "backproject",
    "crop_intrinsics",
    "crop_rois",
    "egocentric_to_allocentric",
    "farthest_point_sampling",
    "matrix_to_quaternion",
    "matrix_to_rot6d",
    "perspective_divide",
    "project",
    "quaternion_to_matrix",
    "roi_box",
    "roi_cell_to_image",
    "roi_intrinsics",
    "rot6d_to_matrix",
    "site_decode",
    "site_encode",
    "symmetry_transforms",
    "transform",
    "view_rotation",
]
