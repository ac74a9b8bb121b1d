"""Franka arm kinematics in numpy: forward kinematics, geometric Jacobian, damped-least-squares IK.

Conventions: joints ``panda_joint1..7`` in rad; poses ``T_base_<frame>`` (4, 4) in the robot
base frame, metres. The tool centre point (TCP) is the pinch point between the Robotiq 2F-85
fingers, ``T_link8_tcp`` below (the same point as ``pwkit.sim``'s ``pinch`` site). Panda, FER and
FR3 share these kinematic parameters (modified DH); they differ in joint limits only
(:mod:`pwkit.control._limits`).

This small IK serves execution (one pose after another, each warm-started from the previous
solution). ``pwkit.plan`` owns batched IK for planning.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

# Modified DH parameters (a_{i-1}, d_i, alpha_{i-1}) of joints 1..7 and the flange (link8).
_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0])
_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107])
_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0])

#: Pinch point of the Robotiq 2F-85 in ``panda_link8``: 0.145 m along z, turned pi about z
#: (the gripper is mounted at yaw -pi/2 and its pinch site at a further -pi/2).
T_LINK8_TCP = np.array(
    [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.145], [0.0, 0.0, 0.0, 1.0]]
)

EEFrame = Literal["tcp", "link8"]


def _dh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _frames(q: np.ndarray) -> list[np.ndarray]:
    """T_base_link{i} for i = 1..8 (joint frames, then the flange)."""
    T = np.eye(4)
    out = []
    for i in range(8):
        T = T @ _dh(_A[i], _D[i], _ALPHA[i], q[i] if i < 7 else 0.0)
        out.append(T)
    return out


def _tool(frame: EEFrame) -> np.ndarray:
    if frame == "tcp":
        return T_LINK8_TCP
    if frame == "link8":
        return np.eye(4)
    raise ValueError(f"ee_frame {frame!r} unknown; choose from ['tcp', 'link8']")


def forward_kinematics(q, *, ee_frame: EEFrame = "tcp") -> np.ndarray:
    """End-effector pose(s) for arm joints.

    Args:
        q: (..., 7) float, rad (extra trailing entries such as ``finger_joint`` are ignored if
            the last axis is 8).
        ee_frame: ``"tcp"`` (pinch point) or ``"link8"`` (the flange, DROID's cartesian frame).

    Returns:
        (..., 4, 4) float64 ``T_base_ee``.
    """
    q = np.asarray(q, dtype=np.float64)
    lead = q.shape[:-1]
    flat = q.reshape(-1, q.shape[-1])[:, :7]
    tool = _tool(ee_frame)
    out = np.stack([_frames(qi)[-1] @ tool for qi in flat]) if flat.shape[0] else np.zeros((0, 4, 4))
    return out.reshape(*lead, 4, 4)


def jacobian(q, *, ee_frame: EEFrame = "tcp") -> tuple[np.ndarray, np.ndarray]:
    """Geometric Jacobian (6, 7) (linear rows first, base frame) and the pose (4, 4) at ``q`` (7,)."""
    q = np.asarray(q, dtype=np.float64)[:7]
    Ts = _frames(q)
    T_ee = Ts[-1] @ _tool(ee_frame)
    p = T_ee[:3, 3]
    J = np.zeros((6, 7))
    for i in range(7):
        z, o = Ts[i][:3, 2], Ts[i][:3, 3]
        J[:3, i] = np.cross(z, p - o)
        J[3:, i] = z
    return J, T_ee


def rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) taking ``R`` to ``R_target`` in the base frame (rad)."""
    R_err = R_target @ R.T
    cos = np.clip((np.trace(R_err) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0], R_err[1, 0] - R_err[0, 1]])
    s = np.sin(angle)
    if s < 1e-7:
        if angle < 1e-6:
            return 0.5 * v
        # angle close to pi: axis from the symmetric part
        M = (R_err + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(M), 0.0, None))
        k = int(np.argmax(axis))
        axis = M[k] / max(axis[k], 1e-12)
        return angle * axis / np.linalg.norm(axis)
    return angle * v / (2.0 * s)


@dataclass(frozen=True)
class IKResult:
    """One IK solve: joints (7,) rad, the remaining position error (m) and rotation error (rad)."""

    q: np.ndarray
    position_error: float
    rotation_error: float


def solve_ik(
    T_target: np.ndarray,
    q_init: np.ndarray,
    *,
    lower: np.ndarray,
    upper: np.ndarray,
    ee_frame: EEFrame = "tcp",
    iters: int = 50,
    damping: float = 1e-4,
    tol_position: float = 1e-4,
    tol_rotation: float = 1e-3,
    max_step: float = 0.2,
) -> IKResult:
    """Damped-least-squares IK from ``q_init`` (7,) to ``T_target`` (4, 4), joints clipped to
    ``[lower, upper]`` (7,) at every iteration. Returns an :class:`IKResult`; the caller decides
    whether the remaining error is acceptable."""
    q = np.array(q_init, dtype=np.float64)[:7]
    R_t, p_t = T_target[:3, :3], T_target[:3, 3]
    ep = er = np.inf
    for _ in range(iters):
        J, T = jacobian(q, ee_frame=ee_frame)
        e = np.concatenate([p_t - T[:3, 3], rotation_error(R_t, T[:3, :3])])
        ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        if ep < tol_position and er < tol_rotation:
            break
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
        n = np.abs(dq).max()
        if n > max_step:
            dq *= max_step / n
        q = np.clip(q + dq, lower, upper)
    else:
        J, T = jacobian(q, ee_frame=ee_frame)
        ep = float(np.linalg.norm(p_t - T[:3, 3]))
        er = float(np.linalg.norm(rotation_error(R_t, T[:3, :3])))
    return IKResult(q, ep, er)


__all__ = ["T_LINK8_TCP", "IKResult", "forward_kinematics", "jacobian", "rotation_error", "solve_ik"]
