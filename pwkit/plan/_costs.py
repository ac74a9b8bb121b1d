"""Planning costs: task (goal points), control regularisation and an end-effector proximity term.

Conventions: flows (B, 1 + H, N, 3) predicted scene points, m; end-effector poses (B, 1 + H, 4, 4)
with step 0 the current pose; IK residuals (B, H). Every cost returns (B,) float tensors; lower
is better. The planner's total is ``sum(weight * term)`` with :class:`CostWeights`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from pwkit.errors import ConfigError, ShapeError
from pwkit.geometry import rotation_angle


@dataclass(frozen=True)
class PointGoal:
    """A group of scene points and where each should end up.

    Attributes:
        indices: (n,) int indices into the scene point set.
        goals: (n, 3) goal position of each point, m, world frame.
        weight: this group's weight in the task cost.
    """

    indices: np.ndarray
    goals: np.ndarray
    weight: float = 1.0

    def __post_init__(self) -> None:
        idx = np.asarray(self.indices)
        g = np.asarray(self.goals, dtype=np.float64)
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise ShapeError(f"PointGoal.indices: expected a non-empty (n,) int array, got {idx.dtype} {idx.shape}")
        if g.shape != (idx.size, 3):
            raise ShapeError(f"PointGoal.goals: expected shape ({idx.size}, 3), got {g.shape}")
        if not self.weight >= 0:
            raise ConfigError(f"PointGoal.weight: expected >= 0, got {self.weight!r}")

    @classmethod
    def translate(cls, points, indices, offset, *, weight: float = 1.0) -> PointGoal:
        """Goal: the selected ``points`` (N, 3) moved rigidly by ``offset`` (3,)."""
        pts = np.asarray(points, dtype=np.float64)
        idx = np.asarray(indices)
        off = np.asarray(offset, dtype=np.float64)
        if off.shape != (3,):
            raise ShapeError(f"offset: expected shape (3,), got {off.shape}")
        return cls(idx, pts[idx] + off, weight)


@dataclass(frozen=True)
class CostWeights:
    """Weights of the cost terms (see the functions of the same names)."""

    task: float = 1.0
    """Goal-point mean squared distance, summed over steps (m^2)."""
    path: float = 0.02
    """SE(3) path length of the end-effector targets (m, plus ``rot_weight`` m per rad)."""
    ik: float = 1.0
    """IK residual summed over steps (m, plus ``rot_weight`` m per rad)."""
    proximity: float = 0.05
    """Mean over steps of the end-effector distance to the nearest goal point (m)."""
    floor: float = 10.0
    """Depth of end-effector targets below ``floor_z``, summed over steps (m)."""
    floor_z: float = 0.015
    """Lowest allowed end-effector height, m."""
    rot_weight: float = 0.1
    """Metres per radian in the path and IK terms."""
    speed: float = 1.0
    """Arm joint speed above the executor's limit, summed over steps and joints (rad/s); only
    when the planner is given the limit (:attr:`pwkit.plan.MPPIConfig.max_joint_speed`)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "floor_z" and not getattr(self, f.name) >= 0:
                raise ConfigError(f"CostWeights.{f.name}: expected >= 0, got {getattr(self, f.name)!r}")


def _check_flows(flows: torch.Tensor) -> None:
    if flows.ndim != 4 or flows.shape[-1] != 3:
        raise ShapeError(f"flows: expected shape (B, 1 + H, N, 3), got {tuple(flows.shape)}")


def task_cost(flows: torch.Tensor, goals: list[PointGoal] | tuple[PointGoal, ...]) -> torch.Tensor:
    """Per group: mean over its points of the squared distance to their goals, summed over steps
    1..H, weighted and summed over groups. (B,) m^2."""
    _check_flows(flows)
    total = flows.new_zeros(flows.shape[0])
    n = flows.shape[2]
    for k, g in enumerate(goals):
        idx = torch.as_tensor(np.asarray(g.indices), dtype=torch.long)
        if int(idx.max()) >= n or int(idx.min()) < -n:
            raise ShapeError(f"goals[{k}].indices: out of range for {n} scene points")
        tgt = torch.as_tensor(np.asarray(g.goals), dtype=flows.dtype)
        d2 = ((flows[:, 1:, idx] - tgt) ** 2).sum(-1)  # (B, H, n)
        total = total + g.weight * d2.mean(-1).sum(-1)
    return total


def path_length(T: torch.Tensor, *, rot_weight: float = 0.1) -> torch.Tensor:
    """SE(3) path length of poses (B, 1 + H, 4, 4): sum of step translations (m) plus
    ``rot_weight`` times step rotation angles (rad). (B,)."""
    if T.ndim != 4 or tuple(T.shape[-2:]) != (4, 4):
        raise ShapeError(f"T: expected shape (B, 1 + H, 4, 4), got {tuple(T.shape)}")
    dp = (T[:, 1:, :3, 3] - T[:, :-1, :3, 3]).norm(dim=-1)
    dR = T[:, :-1, :3, :3].transpose(-1, -2) @ T[:, 1:, :3, :3]
    return (dp + rot_weight * rotation_angle(dR)).sum(-1)


def ik_residual(pos_err: torch.Tensor, rot_err: torch.Tensor, *, rot_weight: float = 0.1) -> torch.Tensor:
    """IK residuals (B, H) m and rad -> (B,) summed over steps."""
    return (pos_err + rot_weight * rot_err).sum(-1)


def proximity(ee_pos: torch.Tensor, flows: torch.Tensor, goals) -> torch.Tensor:
    """Mean over steps 1..H of the distance from the end effector (B, 1 + H, 3) to the nearest
    point of any goal group (at its predicted position). (B,) m."""
    _check_flows(flows)
    idx = torch.as_tensor(np.concatenate([np.asarray(g.indices) for g in goals]), dtype=torch.long)
    pts = flows[:, 1:, idx]  # (B, H, n, 3)
    d = (pts - ee_pos[:, 1:, None].to(pts.dtype)).norm(dim=-1).min(-1).values
    return d.mean(-1)


def floor_penalty(ee_pos: torch.Tensor, *, floor_z: float) -> torch.Tensor:
    """Sum over steps of how far end-effector positions (B, 1 + H, 3) dip below ``floor_z``."""
    return torch.relu(floor_z - ee_pos[:, 1:, 2]).sum(-1)


def joint_speed_excess(joints: torch.Tensor, max_speed, dt: float) -> torch.Tensor:
    """Joint trajectories (B, 1 + H, J) -> (B,) sum over steps and the first ``len(max_speed)``
    joints of how far ``|dq| / dt`` exceeds ``max_speed`` (rad/s)."""
    if joints.ndim != 3:
        raise ShapeError(f"joints: expected shape (B, 1 + H, J), got {tuple(joints.shape)}")
    vmax = torch.as_tensor(max_speed, dtype=joints.dtype)
    n = vmax.shape[0]
    speed = (joints[:, 1:, :n] - joints[:, :-1, :n]).abs() / dt
    return torch.relu(speed - vmax).sum((-1, -2))


def total_cost(flows, T_ee, pos_err, rot_err, goals, weights: CostWeights, *, joints=None, max_joint_speed=None,
               dt: float = 0.1) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # fmt: skip
    """Weighted sum of every term, and the unweighted terms by name (``speed`` only when
    ``joints`` (B, 1 + H, J) and ``max_joint_speed`` are given, with ``dt`` s per step)."""
    ee = T_ee[..., :3, 3]
    terms = {
        "task": task_cost(flows, goals),
        "path": path_length(T_ee, rot_weight=weights.rot_weight),
        "ik": ik_residual(pos_err, rot_err, rot_weight=weights.rot_weight),
        "proximity": proximity(ee, flows, goals),
        "floor": floor_penalty(ee, floor_z=weights.floor_z),
    }
    if joints is not None and max_joint_speed is not None:
        terms["speed"] = joint_speed_excess(joints, max_joint_speed, dt)
    total = sum(getattr(weights, k) * v.to(flows.dtype) for k, v in terms.items())
    return total, terms


__all__ = ["CostWeights", "PointGoal", "floor_penalty", "ik_residual", "joint_speed_excess", "path_length",
           "proximity", "task_cost", "total_cost"]
