"""Rigid-body geometry: poses, quaternions, Euler angles, camera projection.

Conventions:
    - Quaternions are scalar-last ``[qx, qy, qz, qw]`` (as in the released PointWorld data);
      functions returning quaternions give the one with ``qw >= 0``.
    - Poses are ``[x, y, z, qx, qy, qz, qw]`` ("pose7") or 4x4 homogeneous matrices.
      ``T_a_b`` maps points from frame b to frame a: ``p_a = T_a_b @ p_b``.
    - DROID 6-vectors are ``[x, y, z, rx, ry, rz]`` with extrinsic "xyz" Euler angles
      (scipy's lowercase ``"xyz"``), i.e. ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``.
    - Cameras follow OpenCV: x right, y down, z forward; extrinsics are world-to-camera.
    - Every function takes leading batch dimensions ``(..., k)`` and accepts numpy arrays or
      torch tensors, returning the same kind (and dtype) it was given.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import numpy as np

from pwkit.errors import ShapeError

if TYPE_CHECKING:
    import torch

__all__ = [
    "apply_transform",
    "backproject_depth",
    "droid6_to_matrix",
    "euler_xyz_to_matrix",
    "invert_transform",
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
    "so3_exp",
    "so3_hat",
    "so3_log",
    "transform_normals",
    "transform_points",
    "unproject_pixels",
]


def _torch():
    import torch

    return torch


def _check_last(name: str, x: Any, *dims: int) -> None:
    shape = tuple(x.shape)
    if len(shape) < len(dims) or shape[len(shape) - len(dims) :] != dims:
        want = ", ".join(str(d) for d in dims)
        raise ShapeError(f"{name}: expected shape (..., {want}), got {shape}")


def _array_api(fn):
    """Run ``fn`` on torch tensors; numpy inputs are converted in and back out.

    Keeps one implementation for both array kinds. numpy arrays are wrapped without copying
    (float64 stays float64), so results agree bit for bit between the two.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        torch = _torch()
        is_numpy = any(isinstance(a, np.ndarray) for a in args) and not any(
            isinstance(a, torch.Tensor) for a in args
        )
        if not is_numpy:
            return fn(*args, **kwargs)
        targs = [
            torch.from_numpy(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) else a
            for a in args
        ]
        out = fn(*targs, **kwargs)
        if isinstance(out, tuple):
            return tuple(o.numpy() if isinstance(o, torch.Tensor) else o for o in out)
        return out.numpy() if isinstance(out, torch.Tensor) else out

    return wrapper


def _as_tensor_like(x, ref):
    torch = _torch()
    if isinstance(x, torch.Tensor):
        return x.to(device=ref.device, dtype=ref.dtype)
    return torch.as_tensor(np.asarray(x), device=ref.device, dtype=ref.dtype)


# ---------------------------------------------------------------------------------------------
# Quaternions (xyzw)


@_array_api
def quat_normalize(q):
    """Unit quaternion with ``qw >= 0``. q: (..., 4) xyzw."""
    _check_last("q", q, 4)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return q * q[..., 3:4].sign().where(q[..., 3:4] != 0, q.new_ones(()))


@_array_api
def quat_conjugate(q):
    """Conjugate (the inverse of a unit quaternion). q: (..., 4) xyzw."""
    _check_last("q", q, 4)
    return q * q.new_tensor([-1.0, -1.0, -1.0, 1.0])


@_array_api
def quat_multiply(a, b):
    """Hamilton product ``a * b`` (rotation b first, then a). a, b: (..., 4) xyzw, broadcast."""
    _check_last("a", a, 4)
    _check_last("b", b, 4)
    torch = _torch()
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


@_array_api
def quat_rotate(q, v):
    """Rotate vectors by unit quaternions. q: (..., 4) xyzw, v: (..., 3); broadcast."""
    _check_last("q", q, 4)
    _check_last("v", v, 3)
    torch = _torch()
    u, w = q[..., :3], q[..., 3:4]
    u, v = torch.broadcast_tensors(u, v)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


@_array_api
def quat_to_matrix(q):
    """Rotation matrices from quaternions. q: (..., 4) xyzw (normalised here) -> (..., 3, 3)."""
    _check_last("q", q, 4)
    torch = _torch()
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z, w = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


@_array_api
def matrix_to_quat(R):
    """Quaternions from rotation matrices (Shepperd's method, branch-free over the batch).

    Args:
        R: (..., 3, 3) rotation matrices.

    Returns:
        (..., 4) unit quaternions, xyzw, with ``qw >= 0``.
    """
    _check_last("R", R, 3, 3)
    torch = _torch()
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidate solutions, each well conditioned when its diagonal term is largest.
    cands = torch.stack(
        [
            torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                         m[..., 1, 0] - m[..., 0, 1], 1 + m00 + m11 + m22], -1),
            torch.stack([1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0],
                         m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] - m[..., 1, 2]], -1),
            torch.stack([m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22,
                         m[..., 1, 2] + m[..., 2, 1], m[..., 0, 2] - m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                         1 - m00 - m11 + m22, m[..., 1, 0] - m[..., 0, 1]], -1),
        ],
        dim=-2,
    )  # fmt: skip
    score = torch.stack([m00 + m11 + m22, m00, m11, m22], dim=-1)
    best = score.argmax(dim=-1, keepdim=True)
    q = torch.gather(cands, -2, best[..., None].expand(*best.shape, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[..., 3:4] < 0, -q, q)


# ---------------------------------------------------------------------------------------------
# Poses


@_array_api
def pose7_to_matrix(pose):
    """4x4 transforms from pose7. pose: (..., 7) ``[x, y, z, qx, qy, qz, qw]`` -> (..., 4, 4)."""
    _check_last("pose", pose, 7)
    torch = _torch()
    T = torch.zeros(*pose.shape[:-1], 4, 4, dtype=pose.dtype, device=pose.device)
    T[..., :3, :3] = quat_to_matrix(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1
    return T


@_array_api
def matrix_to_pose7(T):
    """pose7 from 4x4 transforms. T: (..., 4, 4) -> (..., 7), quaternion with ``qw >= 0``."""
    _check_last("T", T, 4, 4)
    torch = _torch()
    return torch.cat([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], dim=-1)


@_array_api
def euler_xyz_to_matrix(euler):
    """Rotation from extrinsic "xyz" Euler angles: ``Rz(c) @ Ry(b) @ Rx(a)``.

    This is scipy's ``Rotation.from_euler("xyz", ...)`` (lowercase: extrinsic), which DROID
    uses for ``cartesian_position`` and camera extrinsics. euler: (..., 3) rad -> (..., 3, 3).
    """
    _check_last("euler", euler, 3)
    torch = _torch()
    a, b, c = euler.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    rows = [
        cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa,
        sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa,
        -sb, cb * sa, cb * ca,
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*euler.shape[:-1], 3, 3)


@_array_api
def matrix_to_euler_xyz(R):
    """Extrinsic "xyz" Euler angles from rotations (inverse of :func:`euler_xyz_to_matrix`).

    R: (..., 3, 3) -> (..., 3) rad with the middle angle in [-pi/2, pi/2]. At gimbal lock
    (|R[2, 0]| = 1) the first angle is set to 0, as scipy does.
    """
    _check_last("R", R, 3, 3)
    torch = _torch()
    sb = (-R[..., 2, 0]).clamp(-1.0, 1.0)
    b = torch.asin(sb)
    cb = torch.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2)
    lock = cb < 1e-7
    a = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    c = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    # Gimbal lock: only a -/+ c is defined; put it all into c.
    c_lock = torch.atan2(-R[..., 0, 1], R[..., 1, 1])
    a = torch.where(lock, torch.zeros_like(a), a)
    c = torch.where(lock, c_lock, c)
    return torch.stack([a, b, c], dim=-1)


@_array_api
def droid6_to_matrix(x):
    """4x4 transforms from DROID 6-vectors ``[x, y, z, rx, ry, rz]`` (extrinsic xyz Euler).

    x: (..., 6) -> (..., 4, 4).
    """
    _check_last("x", x, 6)
    torch = _torch()
    T = torch.zeros(*x.shape[:-1], 4, 4, dtype=x.dtype, device=x.device)
    T[..., :3, :3] = euler_xyz_to_matrix(x[..., 3:])
    T[..., :3, 3] = x[..., :3]
    T[..., 3, 3] = 1
    return T


@_array_api
def matrix_to_droid6(T):
    """DROID 6-vectors from 4x4 transforms. T: (..., 4, 4) -> (..., 6)."""
    _check_last("T", T, 4, 4)
    torch = _torch()
    return torch.cat([T[..., :3, 3], matrix_to_euler_xyz(T[..., :3, :3])], dim=-1)


@_array_api
def invert_transform(T):
    """Inverse of rigid 4x4 transforms, using ``R^T``. T: (..., 4, 4) -> (..., 4, 4)."""
    _check_last("T", T, 4, 4)
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = T.clone()
    Rt = R.transpose(-1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    return out


# ---------------------------------------------------------------------------------------------
# Transforming points and normals


@_array_api
def transform_points(T, points):
    """Apply rigid transforms to points.

    Args:
        T: (..., 4, 4) transforms ``T_a_b``; leading dims broadcast against ``points``'s.
        points: (..., N, 3) points in frame b.

    Returns:
        (..., N, 3) points in frame a.
    """
    _check_last("T", T, 4, 4)
    _check_last("points", points, 3)
    T = _as_tensor_like(T, points)
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


@_array_api
def transform_normals(T, normals):
    """Rotate normals (or any direction vectors) by rigid transforms; translation is ignored.

    T: (..., 4, 4) or (..., 3, 3); normals: (..., N, 3) -> (..., N, 3).
    """
    _check_last("normals", normals, 3)
    if tuple(T.shape[-2:]) not in ((4, 4), (3, 3)):
        raise ShapeError(f"T: expected shape (..., 4, 4) or (..., 3, 3), got {tuple(T.shape)}")
    T = _as_tensor_like(T, normals)
    return normals @ T[..., :3, :3].transpose(-1, -2)


apply_transform = transform_points  # short alias used in notebooks


# ---------------------------------------------------------------------------------------------
# Pinhole cameras (OpenCV convention)


@_array_api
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
    _check_last("points_world", points_world, 3)
    _check_last("K", K, 3, 3)
    p = points_world
    if T_cam_world is not None:
        p = transform_points(T_cam_world, p)
    K = _as_tensor_like(K, p)
    z = p[..., 2]
    safe = z.where(z.abs() > 1e-12, z.new_full((), 1e-12))
    uvw = p @ K.transpose(-1, -2)
    uv = uvw[..., :2] / safe[..., None]
    return uv, z


@_array_api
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
    _check_last("uv", uv, 2)
    _check_last("K", K, 3, 3)
    torch = _torch()
    K = _as_tensor_like(K, uv)
    depth = _as_tensor_like(depth, uv)
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    x = (uv[..., 0] - cx) / fx * depth
    y = (uv[..., 1] - cy) / fy * depth
    p = torch.stack([x, y, depth], dim=-1)
    if T_world_cam is not None:
        p = transform_points(T_world_cam, p)
    return p


@_array_api
def backproject_depth(depth, K, T_world_cam=None):
    """Back-project a whole depth image.

    Args:
        depth: (..., H, W) depth, m; 0 marks invalid pixels (their points come out at the camera
            centre, mask them with ``depth > 0``).
        K: (..., 3, 3) intrinsics.
        T_world_cam: optional (..., 4, 4) camera-to-world transform.

    Returns:
        (..., H, W, 3) points, camera frame or world frame.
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


# ---------------------------------------------------------------------------------------------
# SO(3) in torch: rotation vectors <-> matrices, batched over leading dims (planning, IK)


def so3_hat(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) skew-symmetric matrices (torch)."""
    import torch

    z = torch.zeros_like(w[..., 0])
    return torch.stack(
        [z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z], -1
    ).reshape(*w.shape[:-1], 3, 3)


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (..., 3) rad -> rotation matrices (..., 3, 3) (Rodrigues; torch)."""
    import torch

    theta = w.norm(dim=-1, keepdim=True)[..., None]  # (..., 1, 1)
    K = so3_hat(w)
    small = theta < 1e-6
    t = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 1.0 - theta**2 / 6.0, torch.sin(t) / t)
    b = torch.where(small, 0.5 - theta**2 / 24.0, (1.0 - torch.cos(t)) / t**2)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3), angle in [0, pi] (torch)."""
    import torch

    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    v = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], -1)  # fmt: skip
    sin = torch.sin(theta)
    small = theta < 1e-5
    scale = torch.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * sin.clamp(min=1e-12)))
    w = v * scale[..., None]
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
    near_pi = theta > 3.14159 - 1e-3
    if bool(near_pi.any()):
        B = (R + R.transpose(-1, -2)) / 2 - cos[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
        col = B.diagonal(dim1=-2, dim2=-1).argmax(-1)
        axis = torch.gather(B, -1, col[..., None, None].expand(*B.shape[:-1], 1)).squeeze(-1)
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        sign = torch.sign((axis * v).sum(-1, keepdim=True))
        sign = torch.where(sign == 0, torch.ones_like(sign), sign)
        w = torch.where(near_pi[..., None], axis * sign * theta[..., None], w)
    return w


def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    """Angle (...,) rad of rotation matrices (..., 3, 3) (torch)."""
    import torch

    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    return torch.acos(((tr - 1.0) / 2.0).clamp(-1.0, 1.0))
