"""Pinhole cameras (OpenCV convention): projection, back-projection, look-at.

See :mod:`pwkit.geometry` for the conventions.
"""

from __future__ import annotations

import numpy as np

from pwkit.errors import ShapeError

from ._backend import _torch, array_api, as_tensor_like, check_last
from ._transforms import transform_points


@array_api
def project_points(points_world, K, T_cam_world=None):
    """Project world points into a pinhole camera.

    Args:
        points_world: (..., N, 3) points, m, world frame (or camera frame if no extrinsic).
        K: (..., 3, 3) intrinsics.
        T_cam_world: optional (..., 4, 4) world-to-camera extrinsics.

    Returns:
        (uv, z): (..., N, 2) pixel coordinates (x right, y down; pixel centres at integers) and
        (..., N) depth along the optical axis in metres. Points behind the camera keep their
        (meaningless) uv; mask them with ``z > 0``.
    """
    check_last("points_world", points_world, 3)
    check_last("K", K, 3, 3)
    p = points_world
    if T_cam_world is not None:
        p = transform_points(T_cam_world, p)
    K = as_tensor_like(K, p)
    z = p[..., 2]
    safe = z.where(z.abs() > 1e-12, z.new_full((), 1e-12))
    uvw = p @ K.transpose(-1, -2)
    uv = uvw[..., :2] / safe[..., None]
    return uv, z


@array_api
def unproject_pixels(uv, depth, K, T_world_cam=None):
    """Back-project pixels with depth to 3D.

    Args:
        uv: (..., N, 2) pixel coordinates.
        depth: (..., N) depth along the optical axis, m.
        K: (..., 3, 3) intrinsics.
        T_world_cam: optional (..., 4, 4) camera-to-world transform (the inverse extrinsic).

    Returns:
        (..., N, 3) points, camera frame, or world frame when ``T_world_cam`` is given.
    """
    check_last("uv", uv, 2)
    check_last("K", K, 3, 3)
    torch = _torch()
    K = as_tensor_like(K, uv)
    depth = as_tensor_like(depth, uv)
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    x = (uv[..., 0] - cx) / fx * depth
    y = (uv[..., 1] - cy) / fy * depth
    p = torch.stack([x, y, depth], dim=-1)
    if T_world_cam is not None:
        p = transform_points(T_world_cam, p)
    return p


@array_api
def backproject_depth(depth, K, T_world_cam=None):
    """Back-project a whole depth image.

    Args:
        depth: (..., H, W) depth, m; 0 marks invalid pixels (their points come out at the camera
            centre, mask them with ``depth > 0``).
        K: (..., 3, 3) intrinsics.
        T_world_cam: optional (..., 4, 4) camera-to-world transform.

    Returns:
        (..., H, W, 3) points, camera frame or world frame, in the dtype of ``depth``.
    """
    if depth.dim() < 2:
        raise ShapeError(f"depth: expected shape (..., H, W), got {tuple(depth.shape)}")
    torch = _torch()
    H, W = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device),
        torch.arange(W, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    uv = torch.stack([u, v], dim=-1).reshape(H * W, 2)
    uv = uv.expand(*depth.shape[:-2], H * W, 2)
    pts = unproject_pixels(uv, depth.reshape(*depth.shape[:-2], H * W), K, T_world_cam)
    return pts.reshape(*depth.shape[:-2], H, W, 3)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation ``R_world_cam`` (3, 3) float64 of an OpenCV camera at ``eye`` looking at ``target``.

    The camera's z axis points at the target, its x axis is ``z x up`` (so image "down" is
    towards ``-up``); when the view is parallel to ``up``, ``z x [1, 0, 0]`` is used instead.
    The world-to-camera extrinsic is ``invert_transform(make_transform(R, eye))``.
    """
    eye = np.asarray(eye, float).reshape(3)
    z = np.asarray(target, float).reshape(3) - eye
    nz = np.linalg.norm(z)
    if not nz > 0:
        raise ShapeError(f"target: expected a point other than eye {eye.tolist()}, got {z + eye}")
    z /= nz
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def intrinsics_from_fov(fov_y: float, width: float, height: float) -> np.ndarray:
    """Pinhole intrinsics (3, 3) float64 of a ``width`` x ``height`` image with vertical field of
    view ``fov_y`` rad and square pixels; the principal point is the image centre ``(W/2, H/2)``
    in the continuous convention (pixel ``(0, 0)`` covers ``[0, 1)``)."""
    f = 0.5 * height / np.tan(fov_y / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


__all__ = ["backproject_depth", "intrinsics_from_fov", "look_at", "project_points", "unproject_pixels"]
