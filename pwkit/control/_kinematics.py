"""Execution-side views of the arm's kinematics: numpy in, numpy out, one pose at a time.

Nothing here is defined anew: forward kinematics, the tool frame and IK are
``pwkit.robot``'s (:func:`pwkit.robot.tool_pose`, :data:`pwkit.robot.DROID_T_LINK8_TCP`,
:class:`pwkit.robot.IKSolver`), so a pose means the same thing to the planner, the executor and
the simulator. Panda, FER and FR3 share these kinematics; they differ in joint limits only
(:mod:`pwkit.control._safety`), which is why :func:`solve_ik` takes the limits.

Conventions: joints ``panda_joint1..7`` in rad; poses ``T_base_<frame>`` (4, 4) in the robot base
frame, metres; ``ee_frame`` is ``"tcp"`` (the DROID tool frame) or ``"link8"`` (the flange).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pwkit.geometry import rotation_error  # re-exported: rotation vector taking R to R_target

EEFrame = Literal["tcp", "link8"]


def _check_frame(frame: str) -> None:
    if frame not in ("tcp", "link8"):
        raise ValueError(f"ee_frame {frame!r} unknown; choose from ['tcp', 'link8']")


def forward_kinematics(q, *, ee_frame: EEFrame = "tcp") -> np.ndarray:
    """End-effector pose(s) (..., 4, 4) float64 for arm joints (..., 7) rad (an 8th entry,
    ``finger_joint``, is ignored)."""
    from pwkit.robot import franka_robotiq_2f85, tool_pose

    _check_frame(ee_frame)
    q = np.asarray(q, dtype=np.float64)[..., :7]
    if ee_frame == "tcp":
        return tool_pose(q)
    q8 = np.concatenate([q, np.zeros((*q.shape[:-1], 1))], -1)
    return franka_robotiq_2f85().link_pose(q8, "panda_link8")


@dataclass(frozen=True)
class IKResult:
    """One IK solve: joints (7,) rad, the remaining position error (m) and rotation error (rad)."""

    q: np.ndarray
    position_error: float
    rotation_error: float


@functools.cache
def _solver(ee_frame: str, damping: float, max_step: float):
    from pwkit.robot import IKSolver

    # Execution weighs rotation like position (1 m per rad) and takes small steps: each pose is
    # warm-started from the previous one, a few millimetres away.
    return IKSolver(T_link_ee=None if ee_frame == "tcp" else np.eye(4), damping=damping,
                    rot_weight=1.0, max_step=max_step, limit_margin=0.0)  # fmt: skip


def solve_ik(
    T_target: np.ndarray,
    q_init: np.ndarray,
    *,
    lower: np.ndarray,
    upper: np.ndarray,
    ee_frame: EEFrame = "tcp",
    iters: int = 50,
    damping: float = 1e-2,
    tol_position: float = 1e-4,
    tol_rotation: float = 1e-3,
    max_step: float = 0.2,
) -> IKResult:
    """IK from ``q_init`` (7,) to ``T_target`` (4, 4), joints kept inside ``[lower, upper]`` (7,),
    by :class:`pwkit.robot.IKSolver`. Returns an :class:`IKResult`; the caller decides whether the
    remaining error is acceptable."""
    _check_frame(ee_frame)
    q0 = np.zeros(8)
    q0[:7] = np.asarray(q_init, dtype=np.float64)[:7]
    r = _solver(ee_frame, float(damping), float(max_step)).solve(
        np.asarray(T_target, dtype=np.float64), q0, iters=iters, pos_tol=tol_position, rot_tol=tol_rotation,
        lower=lower, upper=upper,
    )  # fmt: skip
    return IKResult(r.q.numpy()[:7].copy(), float(r.pos_err), float(r.rot_err))


__all__ = ["IKResult", "forward_kinematics", "rotation_error", "solve_ik"]
