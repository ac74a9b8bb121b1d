"""Rotations: quaternions (xyzw), Euler angles, rotation vectors (SO(3) exp / log), angles.

See :mod:`pwkit.geometry` for the conventions. Every function takes leading batch dimensions and
numpy arrays or torch tensors, returning the same kind and dtype it was given.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from pwkit.errors import ConfigError

from ._backend import _torch, array_api, check_last, is_torch

# ---------------------------------------------------------------------------------------------
# Quaternions (xyzw)


@array_api
def quat_normalize(q):
    """Unit quaternion with ``qw >= 0``. q: (..., 4) xyzw."""
    check_last("q", q, 4)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return q * q[..., 3:4].sign().where(q[..., 3:4] != 0, q.new_ones(()))


@array_api
def quat_conjugate(q):
    """Conjugate (the inverse of a unit quaternion). q: (..., 4) xyzw."""
    check_last("q", q, 4)
    return q * q.new_tensor([-1.0, -1.0, -1.0, 1.0])


@array_api
def quat_multiply(a, b):
    """Hamilton product ``a * b`` (rotation b first, then a). a, b: (..., 4) xyzw, broadcast."""
    check_last("a", a, 4)
    check_last("b", b, 4)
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


@array_api
def quat_rotate(q, v):
    """Rotate vectors by unit quaternions. q: (..., 4) xyzw, v: (..., 3); broadcast."""
    check_last("q", q, 4)
    check_last("v", v, 3)
    torch = _torch()
    u, w = q[..., :3], q[..., 3:4]
    u, v = torch.broadcast_tensors(u, v)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


@array_api
def quat_to_matrix(q, *, normalize: bool = True):
    """Rotation matrices from quaternions. q: (..., 4) xyzw -> (..., 3, 3).

    ``normalize=False`` uses ``q`` as given (the release's data pipeline does so on its
    float32 poses; pwkit's pipeline keeps that for bit-exact parity).
    """
    check_last("q", q, 4)
    torch = _torch()
    if normalize:
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z, w = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


@array_api
def _matrix_to_quat_shepperd(R):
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


def _matrix_to_quat_release(R: np.ndarray) -> np.ndarray:
    """Shoemake's branch on the trace, as the release's data pipeline computes it (numpy, in the
    dtype of ``R``): the trace branch when ``trace > 0`` (then ``qw > 0``), otherwise the branch
    of the largest diagonal entry (first of equals), no renormalisation and no sign fix."""
    R = np.asarray(R)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4), dtype=R.dtype)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    t = m00 + m11 + m22
    b0 = t > 0.0
    b1 = ~b0 & (m00 > m11) & (m00 > m22)
    b2 = ~b0 & ~b1 & (m11 > m22)
    b3 = ~b0 & ~b1 & ~b2
    if b0.any():
        a = m[b0]
        s = 0.5 / np.sqrt(t[b0] + 1.0)
        out[b0] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) * s, (a[:, 0, 2] - a[:, 2, 0]) * s,
                            (a[:, 1, 0] - a[:, 0, 1]) * s, 0.25 / s], -1)  # fmt: skip
    if b1.any():
        a = m[b1]
        s = 2.0 * np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2])
        out[b1] = np.stack([0.25 * s, (a[:, 0, 1] + a[:, 1, 0]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s,
                            (a[:, 2, 1] - a[:, 1, 2]) / s], -1)  # fmt: skip
    if b2.any():
        a = m[b2]
        s = 2.0 * np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2])
        out[b2] = np.stack([(a[:, 0, 1] + a[:, 1, 0]) / s, 0.25 * s, (a[:, 1, 2] + a[:, 2, 1]) / s,
                            (a[:, 0, 2] - a[:, 2, 0]) / s], -1)  # fmt: skip
    if b3.any():
        a = m[b3]
        s = 2.0 * np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1])
        out[b3] = np.stack([(a[:, 0, 2] + a[:, 2, 0]) / s, (a[:, 1, 2] + a[:, 2, 1]) / s, 0.25 * s,
                            (a[:, 1, 0] - a[:, 0, 1]) / s], -1)  # fmt: skip
    return out.reshape(R.shape[:-2] + (4,))


def matrix_to_quat(R, *, method: Literal["shepperd", "release"] = "shepperd"):
    """Quaternions from rotation matrices.

    Args:
        R: (..., 3, 3) rotation matrices.
        method: ``"shepperd"`` (default): Shepperd's method, branch-free over the batch,
            renormalised, with ``qw >= 0``. ``"release"``: the release's data-pipeline variant
            (Shoemake's trace branch first, no renormalisation, no sign fix; numpy arithmetic
            in the input dtype), kept bit-exact for golden parity.

    Returns:
        (..., 4) unit quaternions, xyzw.
    """
    check_last("R", R, 3, 3)
    if method == "shepperd":
        return _matrix_to_quat_shepperd(R)
    if method == "release":
        if is_torch(R):
            torch = _torch()
            return torch.from_numpy(_matrix_to_quat_release(R.detach().cpu().numpy())).to(R.device)
        return _matrix_to_quat_release(R)
    raise ConfigError(f"method {method!r} unknown; choose from ['shepperd', 'release']")


# ---------------------------------------------------------------------------------------------
# Euler angles (extrinsic xyz, DROID)


@array_api
def euler_xyz_to_matrix(euler):
    """Rotation from extrinsic "xyz" Euler angles: ``Rz(c) @ Ry(b) @ Rx(a)``.

    This is scipy's ``Rotation.from_euler("xyz", ...)`` (lowercase: extrinsic), which DROID
    uses for ``cartesian_position`` and camera extrinsics. euler: (..., 3) rad -> (..., 3, 3).
    """
    check_last("euler", euler, 3)
    torch = _torch()
    a, b, c = euler.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    rows = [
        cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa,
        sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa,
        -sb, cb * sa, cb * ca,
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*euler.shape[:-1], 3, 3)


@array_api
def matrix_to_euler_xyz(R):
    """Extrinsic "xyz" Euler angles from rotations (inverse of :func:`euler_xyz_to_matrix`).

    R: (..., 3, 3) -> (..., 3) rad with the middle angle in [-pi/2, pi/2]. At gimbal lock
    (|R[2, 0]| = 1) the first angle is set to 0, as scipy does.
    """
    check_last("R", R, 3, 3)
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


# ---------------------------------------------------------------------------------------------
# Elementary rotations


def rotation_z(angle):
    """Rotation about +z by ``angle`` rad: (...,) -> (..., 3, 3).

    A python or numpy scalar / array gives float64 numpy (cosine and sine in float64; cast the
    result for another dtype); a tensor gives a tensor of its dtype.
    """
    if is_torch(angle):
        torch = _torch()
        c, s = angle.cos(), angle.sin()
        z, o = torch.zeros_like(c), torch.ones_like(c)
        return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*c.shape, 3, 3)
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(c.shape + (3, 3))


def axis_angle_to_matrix(axis, angle):
    """Rotation by ``angle`` rad about ``axis`` (normalised here): (..., 3), (...,) -> (..., 3, 3).

    ``so3_exp(unit(axis) * angle)``; numpy (float64 for non-float input) or torch.
    """
    check_last("axis", axis, 3)
    if is_torch(axis):
        torch = _torch()
        u = axis / axis.norm(dim=-1, keepdim=True)
        return so3_exp(u * torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)[..., None])
    axis = np.asarray(axis)
    if not np.issubdtype(axis.dtype, np.floating):
        axis = axis.astype(np.float64)
    u = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return so3_exp(u * np.asarray(angle, dtype=axis.dtype)[..., None])


# ---------------------------------------------------------------------------------------------
# SO(3): rotation vectors <-> matrices


@array_api
def so3_hat(w):
    """(..., 3) -> (..., 3, 3) skew-symmetric matrices ``[w]_x``."""
    check_last("w", w, 3)
    torch = _torch()
    z = torch.zeros_like(w[..., 0])
    return torch.stack(
        [z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z], -1
    ).reshape(*w.shape[:-1], 3, 3)


@array_api
def so3_exp(w):
    """Rotation vectors (..., 3) rad -> rotation matrices (..., 3, 3) (Rodrigues).

    Differentiable everywhere, including at ``w = 0`` (Taylor terms below 1e-6 rad).
    """
    check_last("w", w, 3)
    torch = _torch()
    theta = w.norm(dim=-1, keepdim=True)[..., None]  # (..., 1, 1)
    K = so3_hat(w)
    small = theta < 1e-6
    t = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 1.0 - theta**2 / 6.0, torch.sin(t) / t)
    b = torch.where(small, 0.5 - theta**2 / 24.0, (1.0 - torch.cos(t)) / t**2)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


#: so3_log switches to the symmetric-part axis above this angle (rad).
NEAR_PI = 3.14159 - 1e-3


@array_api
def so3_log(R):
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3), angle in [0, pi].

    The one near-pi rule of pwkit: above ``NEAR_PI`` (pi - 1e-3) the antisymmetric part of
    ``R`` no longer determines the axis well, so the axis comes from the symmetric part
    ``(R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) a a^T`` (its column of largest diagonal),
    with the sign of the antisymmetric part (``+`` at exactly pi, where both are right), and the
    angle from ``atan2(sin, cos)``, accurate to rounding near pi (``acos`` is not). Below it,
    ``theta = acos((tr R - 1) / 2)`` and ``w = theta / (2 sin theta) vee(R - R^T)`` (a Taylor
    term below 1e-5 rad).
    """
    check_last("R", R, 3, 3)
    torch = _torch()
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    v = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], -1)  # fmt: skip
    sin = torch.sin(theta)
    small = theta < 1e-5
    scale = torch.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * sin.clamp(min=1e-12)))
    w = v * scale[..., None]
    near_pi = theta > NEAR_PI
    if bool(near_pi.any()):
        theta_pi = torch.atan2(v.norm(dim=-1) / 2.0, cos)
        B = (R + R.transpose(-1, -2)) / 2 - cos[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
        col = B.diagonal(dim1=-2, dim2=-1).argmax(-1)
        axis = torch.gather(B, -1, col[..., None, None].expand(*B.shape[:-1], 1)).squeeze(-1)
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        sign = torch.sign((axis * v).sum(-1, keepdim=True))
        sign = torch.where(sign == 0, torch.ones_like(sign), sign)
        w = torch.where(near_pi[..., None], axis * sign * theta_pi[..., None], w)
    return w


@array_api
def rotation_angle(R):
    """Angle (...,) rad in [0, pi] of rotation matrices (..., 3, 3): ``acos((tr R - 1) / 2)``."""
    check_last("R", R, 3, 3)
    torch = _torch()
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    return torch.acos(((tr - 1.0) / 2.0).clamp(-1.0, 1.0))


def rotation_error(R_target, R):
    """Rotation vector (..., 3) rad, world frame, taking ``R`` to ``R_target``:
    ``so3_log(R_target @ R^T)``, so that ``so3_exp(w) @ R == R_target``. (..., 3, 3) each."""
    check_last("R_target", R_target, 3, 3)
    check_last("R", R, 3, 3)
    if is_torch(R_target) or is_torch(R):
        torch = _torch()
        Rt = torch.as_tensor(R_target)
        Rc = torch.as_tensor(R, dtype=Rt.dtype, device=Rt.device)
        return so3_log(Rt @ Rc.transpose(-1, -2))
    return so3_log(np.asarray(R_target) @ np.swapaxes(np.asarray(R), -1, -2))


__all__ = [
    "NEAR_PI",
    "axis_angle_to_matrix",
    "euler_xyz_to_matrix",
    "matrix_to_euler_xyz",
    "matrix_to_quat",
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
]
