"""Rigid transforms: 4x4 matrices, pose7, DROID 6-vectors, applying transforms to points.

See :mod:`pwkit.geometry` for the conventions.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from pwkit.errors import ShapeError

from ._backend import _torch, array_api, as_tensor_like, check_last, is_torch
from ._rotations import euler_xyz_to_matrix, matrix_to_euler_xyz, matrix_to_quat, quat_to_matrix


def make_transform(R, t):
    """4x4 transforms from rotations (..., 3, 3) and translations (..., 3) (broadcast).

    numpy input gives the common float dtype of the two (float64 for integers); torch gives R's.
    """
    check_last("R", R, 3, 3)
    check_last("t", t, 3)
    if is_torch(R) or is_torch(t):
        torch = _torch()
        R = torch.as_tensor(R)
        t = torch.as_tensor(t, dtype=R.dtype, device=R.device)
        lead = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
        T = torch.zeros(*lead, 4, 4, dtype=R.dtype, device=R.device)
    else:
        R = np.asarray(R)
        t = np.asarray(t)
        dtype = np.result_type(R.dtype, t.dtype)
        if not np.issubdtype(dtype, np.floating):
            dtype = np.float64
        T = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4), dtype=dtype)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


@array_api
def pose7_to_matrix(pose, *, normalize: bool = True):
    """4x4 transforms from pose7. pose: (..., 7) ``[x, y, z, qx, qy, qz, qw]`` -> (..., 4, 4).

    ``normalize=False`` uses the quaternion as given (see :func:`quat_to_matrix`).
    """
    check_last("pose", pose, 7)
    torch = _torch()
    T = torch.zeros(*pose.shape[:-1], 4, 4, dtype=pose.dtype, device=pose.device)
    T[..., :3, :3] = quat_to_matrix(pose[..., 3:], normalize=normalize)
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1
    return T


def matrix_to_pose7(T, *, method: Literal["shepperd", "release"] = "shepperd"):
    """pose7 from 4x4 transforms. T: (..., 4, 4) -> (..., 7); the quaternion from
    :func:`matrix_to_quat` (``qw >= 0`` with the default method)."""
    check_last("T", T, 4, 4)
    q = matrix_to_quat(T[..., :3, :3], method=method)
    if is_torch(T):
        return _torch().cat([T[..., :3, 3], q], dim=-1)
    return np.concatenate([np.asarray(T)[..., :3, 3], q], axis=-1)


@array_api
def droid6_to_matrix(x):
    """4x4 transforms from DROID 6-vectors ``[x, y, z, rx, ry, rz]`` (extrinsic xyz Euler).

    x: (..., 6) -> (..., 4, 4).
    """
    check_last("x", x, 6)
    torch = _torch()
    T = torch.zeros(*x.shape[:-1], 4, 4, dtype=x.dtype, device=x.device)
    T[..., :3, :3] = euler_xyz_to_matrix(x[..., 3:])
    T[..., :3, 3] = x[..., :3]
    T[..., 3, 3] = 1
    return T


@array_api
def matrix_to_droid6(T):
    """DROID 6-vectors from 4x4 transforms. T: (..., 4, 4) -> (..., 6)."""
    check_last("T", T, 4, 4)
    torch = _torch()
    return torch.cat([T[..., :3, 3], matrix_to_euler_xyz(T[..., :3, :3])], dim=-1)


@array_api
def invert_transform(T):
    """Inverse of rigid 4x4 transforms, using ``R^T``. T: (..., 4, 4) -> (..., 4, 4)."""
    check_last("T", T, 4, 4)
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = T.clone()
    Rt = R.transpose(-1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    return out


@array_api
def transform_points(T, points):
    """Apply rigid transforms to points.

    Args:
        T: (..., 4, 4) transforms ``T_a_b``; leading dims broadcast against ``points``'s.
        points: (..., N, 3) points in frame b.

    Returns:
        (..., N, 3) points in frame a.
    """
    check_last("T", T, 4, 4)
    check_last("points", points, 3)
    T = as_tensor_like(T, points)
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


@array_api
def transform_normals(T, normals):
    """Rotate normals (or any direction vectors) by rigid transforms; translation is ignored.

    T: (..., 4, 4) or (..., 3, 3); normals: (..., N, 3) -> (..., N, 3).
    """
    check_last("normals", normals, 3)
    if tuple(T.shape[-2:]) not in ((4, 4), (3, 3)):
        raise ShapeError(f"T: expected shape (..., 4, 4) or (..., 3, 3), got {tuple(T.shape)}")
    T = as_tensor_like(T, normals)
    return normals @ T[..., :3, :3].transpose(-1, -2)


apply_transform = transform_points  # short alias used in notebooks

__all__ = [
    "apply_transform",
    "droid6_to_matrix",
    "invert_transform",
    "make_transform",
    "matrix_to_droid6",
    "matrix_to_pose7",
    "pose7_to_matrix",
    "transform_normals",
    "transform_points",
]
