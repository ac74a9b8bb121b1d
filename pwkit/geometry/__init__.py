"""Rigid-body geometry, the one home of pwkit's rotations, transforms, cameras and voxel grids.

Conventions:
    - Quaternions are scalar-last ``[qx, qy, qz, qw]`` (as in the released PointWorld data);
      functions returning quaternions give the one with ``qw >= 0`` (except
      ``matrix_to_quat(..., method="release")``, kept bit-exact with the release's pipeline).
      MuJoCo's and viser's scalar-first ``wxyz`` is converted at their call sites.
    - Poses are ``[x, y, z, qx, qy, qz, qw]`` ("pose7") or 4x4 homogeneous matrices.
      ``T_a_b`` maps points from frame b to frame a: ``p_a = T_a_b @ p_b``.
    - DROID 6-vectors are ``[x, y, z, rx, ry, rz]`` with extrinsic "xyz" Euler angles
      (scipy's lowercase ``"xyz"``), i.e. ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``.
    - Rotation vectors ``w`` (axis * angle, rad) map to matrices by :func:`so3_exp`;
      :func:`so3_log` returns angles in [0, pi] with one near-pi rule (see its docstring);
      :func:`rotation_error` is ``so3_log(R_target @ R^T)``.
    - Cameras follow OpenCV: x right, y down, z forward; extrinsics are world-to-camera;
      pixel centres at integer coordinates.
    - Voxels are ``floor(p / grid_size)``; :func:`voxel_select` is the one "one point per voxel"
      primitive.
    - Functions take leading batch dimensions ``(..., k)`` and accept numpy arrays or torch
      tensors, returning the same kind (and dtype) they were given.

Modules: ``_rotations`` (quaternions, Euler, SO(3)), ``_transforms`` (4x4, pose7, DROID6,
applying transforms), ``_camera`` (projection, back-projection, look-at), ``_voxels``.
"""

from __future__ import annotations

from ._camera import (
    backproject_depth,
    intrinsics_from_fov,
    look_at,
    project_points,
    unproject_pixels,
)
from ._rotations import (
    NEAR_PI,
    axis_angle_to_matrix,
    euler_xyz_to_matrix,
    matrix_to_euler_xyz,
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    rotation_angle,
    rotation_error,
    rotation_z,
    so3_exp,
    so3_hat,
    so3_log,
)
from ._transforms import (
    apply_transform,
    droid6_to_matrix,
    invert_transform,
    make_transform,
    matrix_to_droid6,
    matrix_to_pose7,
    pose7_to_matrix,
    transform_normals,
    transform_points,
)
from ._voxels import FNV_OFFSET, FNV_PRIME, fnv_hash_rows, voxel_coords, voxel_first, voxel_select

__all__ = [
    "FNV_OFFSET",
    "FNV_PRIME",
    "NEAR_PI",
    "apply_transform",
    "axis_angle_to_matrix",
    "backproject_depth",
    "droid6_to_matrix",
    "euler_xyz_to_matrix",
    "fnv_hash_rows",
    "intrinsics_from_fov",
    "invert_transform",
    "look_at",
    "make_transform",
    "matrix_to_droid6",
    "matrix_to_euler_xyz",
    "matrix_to_pose7",
    "matrix_to_quat",
    "pose7_to_matrix",
    "project_points",
    "quat_conjugate",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_to_matrix",
    "rotation_angle",
    "rotation_error",
    "rotation_z",
    "so3_exp",
    "so3_hat",
    "so3_log",
    "transform_normals",
    "transform_points",
    "unproject_pixels",
    "voxel_coords",
    "voxel_first",
    "voxel_select",
]
