"""Execution safety: workspace box, joint limits, interpolation and the plan-to-trajectory step
that every backend shares.

Conventions: a *plan* is what a planner returns, one target every ``plan_dt`` seconds (pwkit's
0.1 s model step by default): joint plans ``(T, 7)`` / ``(T, 8)`` (arm joints rad, optionally
``finger_joint`` rad last), end-effector plans ``(T, 7)`` poses ``[x, y, z, qx, qy, qz, qw]`` or
``(T, 4, 4)`` in the robot base frame with an optional gripper ``(T,)`` (``finger_joint`` rad).
The plan starts at the robot's current state: target 0 is reached ``plan_dt`` after the start.
A :class:`Trajectory` is the dense, time-stamped joint reference a backend streams: steps of at
most ``max_step_m`` (5 mm) and ``max_step_rad`` (1 degree) of the end effector and of every
joint, and at least ``min_stream_hz`` (20 Hz). Nothing is silently dropped: a plan that
violates a limit raises :class:`UnsafePlanError` naming the step, the joint or axis and the
limit; end-effector targets are moved into the workspace box only within ``clip_tolerance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pwkit.control._kinematics import EEFrame, forward_kinematics, rotation_error, solve_ik
from pwkit.errors import ConfigError, PwkitError, ShapeError
from pwkit.geometry import pose7_to_matrix as _geometry_pose7_to_matrix

FINGER_OPEN = 0.0
#: ``finger_joint`` of the closed Robotiq 2F-85 (rad), as in ``pwkit.robot`` and ``pwkit.sim``.
FINGER_CLOSED = 0.8


class UnsafePlanError(PwkitError, ValueError):
    """A plan was refused before anything moved; the message says which step and which limit."""


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned box (robot base frame, m) that the end effector must stay in."""

    lower: tuple[float, float, float] = (0.15, -0.6, 0.005)
    """Minimum x, y, z, m (default: in front of the robot, just above the table top z = 0)."""
    upper: tuple[float, float, float] = (0.85, 0.6, 0.8)
    """Maximum x, y, z, m."""

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ConfigError(f"WorkspaceBox: expected 3 values each, got {self.lower!r}, {self.upper!r}")
        if np.any(lo >= hi):
            raise ConfigError(f"WorkspaceBox: lower {self.lower!r} must be below upper {self.upper!r}")

    def contains(self, p, *, tol: float = 1e-9) -> np.ndarray:
        """(...,) bool: points ``p`` (..., 3) inside (within ``tol``)."""
        p = np.asarray(p, float)
        return np.all((p >= np.asarray(self.lower) - tol) & (p <= np.asarray(self.upper) + tol), axis=-1)

    def clip(self, p) -> np.ndarray:
        """Points (..., 3) moved to the nearest point of the box."""
        return np.clip(np.asarray(p, float), self.lower, self.upper)


@dataclass(frozen=True)
class JointLimits:
    """Arm joint position and velocity limits (7 values each)."""

    name: str
    lower: tuple[float, ...]
    """rad"""
    upper: tuple[float, ...]
    """rad"""
    velocity: tuple[float, ...]
    """rad/s"""

    def __post_init__(self) -> None:
        for f in ("lower", "upper", "velocity"):
            if len(getattr(self, f)) != 7:
                raise ConfigError(f"JointLimits.{f}: expected 7 values, got {getattr(self, f)!r}")


#: Franka Panda / FER (Franka's datasheet; ``pwkit.robot``'s URDF agrees).
PANDA_LIMITS = JointLimits(
    "panda",
    lower=(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973),
    upper=(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973),
    velocity=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
)
#: Franka Research 3 (Franka's datasheet; tighter positions, faster wrist).
FR3_LIMITS = JointLimits(
    "fr3",
    lower=(-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159),
    upper=(2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159),
    velocity=(2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
)


@dataclass(frozen=True)
class ExecutionConfig:
    """How plans are checked and turned into a streamed reference."""

    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    """Box the end effector must stay in."""
    clip_tolerance: float = 0.02
    """End-effector targets at most this far outside the box (m) are moved onto it (and the
    report counts them); farther ones refuse the plan."""
    max_step_m: float = 0.005
    """Largest end-effector translation between two streamed references, m."""
    max_step_rad: float = math.radians(1.0)
    """Largest end-effector rotation, and largest joint motion, between two references, rad."""
    min_stream_hz: float = 20.0
    """Streamed references come at least this often."""
    velocity_scale: float = 0.5
    """Fraction of each joint's velocity limit a plan may use."""
    position_margin: float = 0.02
    """Joint targets must stay this far (rad) inside the position limits."""
    ik_tolerance_m: float = 0.002
    """An end-effector target whose IK leaves more position error (m) than this is unreachable."""
    ik_tolerance_rad: float = math.radians(2.0)
    """... or more rotation error (rad) than this."""
    ee_frame: EEFrame = "tcp"
    """Frame of end-effector plans: ``"tcp"`` (pinch point) or ``"link8"`` (flange)."""

    def __post_init__(self) -> None:
        for f in ("max_step_m", "max_step_rad", "min_stream_hz", "velocity_scale"):
            v = getattr(self, f)
            if not v > 0:
                raise ConfigError(f"ExecutionConfig.{f}: expected > 0, got {v!r}")
        if self.velocity_scale > 1:
            raise ConfigError(f"ExecutionConfig.velocity_scale: expected <= 1, got {self.velocity_scale!r}")
        if self.ee_frame not in ("tcp", "link8"):
            raise ConfigError(f"ExecutionConfig.ee_frame {self.ee_frame!r} unknown; choose from ['tcp', 'link8']")


@dataclass
class Trajectory:
    """A checked, dense joint reference ready to stream."""

    times: np.ndarray
    """(K,) s from the start; ``times[0]`` is one stream period after the start."""
    q: np.ndarray
    """(K, 7) arm joint references, rad."""
    dq: np.ndarray
    """(K, 7) reference velocities, rad/s."""
    gripper: np.ndarray
    """(K,) ``finger_joint`` references, rad."""
    ee: np.ndarray
    """(K, 4, 4) end-effector references ``T_base_ee``."""
    plan_index: np.ndarray
    """(K,) int: the plan step each reference belongs to."""
    n_clipped: int = 0
    """Plan targets moved onto the workspace box."""
    max_clip_m: float = 0.0
    """Largest such move, m."""

    @property
    def dt(self) -> float:
        """Stream period, s."""
        return float(self.times[0]) if len(self.times) else 0.0

    def __len__(self) -> int:
        return int(self.q.shape[0])


# ---------------------------------------------------------------------------------------------
# plan parsing


def pose7_to_matrix(p) -> np.ndarray:
    """``[x, y, z, qx, qy, qz, qw]`` (..., 7) -> (..., 4, 4) float64; lists accepted.

    A thin wrapper over :func:`pwkit.geometry.pose7_to_matrix` for plan inputs.
    """
    return _geometry_pose7_to_matrix(np.asarray(p, float))


def _as_ee_plan(plan) -> np.ndarray:
    a = np.asarray(plan, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 7:
        if np.any(np.abs(np.linalg.norm(a[:, 3:], axis=1) - 1) > 1e-3):
            raise ShapeError("ee plan: quaternions [qx, qy, qz, qw] must have unit norm")
        a = pose7_to_matrix(a)
    if a.ndim != 3 or a.shape[1:] != (4, 4) or a.shape[0] == 0:
        raise ShapeError(f"ee plan: expected shape (T, 7) poses [x, y, z, qx, qy, qz, qw] or (T, 4, 4), got {np.shape(plan)}")
    if not np.all(np.isfinite(a)):
        raise ShapeError("ee plan: contains NaN or inf")
    return a


def _as_joint_plan(plan) -> tuple[np.ndarray, np.ndarray | None]:
    a = np.asarray(plan, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (7, 8) or a.shape[0] == 0:
        raise ShapeError(f"joint plan: expected shape (T, 7) or (T, 8) (7 arm joints, then finger_joint), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError("joint plan: contains NaN or inf")
    return a[:, :7], (a[:, 7] if a.shape[1] == 8 else None)


def _as_gripper(gripper, T: int, current: float) -> np.ndarray:
    if gripper is None:
        return np.full(T, current)
    g = np.asarray(gripper, dtype=np.float64).reshape(-1)
    if g.shape != (T,):
        raise ShapeError(f"gripper: expected shape ({T},) (finger_joint rad per plan step), got {np.shape(gripper)}")
    if np.any(g < FINGER_OPEN - 1e-9) or np.any(g > FINGER_CLOSED + 1e-9):
        k = int(np.argmax((g < FINGER_OPEN) | (g > FINGER_CLOSED)))
        raise UnsafePlanError(f"gripper step {k}: finger_joint {g[k]!r} outside [{FINGER_OPEN}, {FINGER_CLOSED}] rad")
    return g


def _slerp_R(R0: np.ndarray, R1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotations (S, 3, 3) along the geodesic from R0 to R1 at fractions s (S,)."""
    w = rotation_error(R1, R0)  # R1 = exp(w) R0
    out = []
    for si in s:
        v = w * si
        a = np.linalg.norm(v)
        if a < 1e-12:
            E = np.eye(3)
        else:
            k = v / a
            K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            E = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
        out.append(E @ R0)
    return np.stack(out)


def _substeps(cfg: ExecutionConfig, plan_dt: float, dist: float, ang: float) -> int:
    n = max(
        math.ceil(dist / cfg.max_step_m - 1e-9),
        math.ceil(ang / cfg.max_step_rad - 1e-9),
        math.ceil(plan_dt * cfg.min_stream_hz - 1e-9),
        1,
    )
    return int(n)


# ---------------------------------------------------------------------------------------------
# checks


def check_joint_trajectory(q: np.ndarray, dt: float, limits: JointLimits, cfg: ExecutionConfig,
                           *, q_start: np.ndarray, plan_index: np.ndarray | None = None) -> None:  # fmt: skip
    """Raise :class:`UnsafePlanError` if joint references (K, 7) leave the position limits
    (less ``position_margin``) or move faster than ``velocity_scale`` of the velocity limits."""
    lo = np.asarray(limits.lower) + cfg.position_margin
    hi = np.asarray(limits.upper) - cfg.position_margin
    step = (lambda k: int(plan_index[k])) if plan_index is not None else (lambda k: int(k))
    bad = (q < lo) | (q > hi)
    if bad.any():
        k, j = map(int, np.argwhere(bad)[0])
        raise UnsafePlanError(
            f"plan step {step(k)}: panda_joint{j + 1} = {q[k, j]:.4f} rad is outside the {limits.name} "
            f"limits [{lo[j]:.4f}, {hi[j]:.4f}] (datasheet limits less a {cfg.position_margin} rad margin)"
        )
    v = np.abs(np.diff(np.concatenate([q_start[None, :7], q]), axis=0)) / dt
    vmax = np.asarray(limits.velocity) * cfg.velocity_scale
    bad = v > vmax + 1e-9
    if bad.any():
        k, j = map(int, np.argwhere(bad)[0])
        raise UnsafePlanError(
            f"plan step {step(k)}: panda_joint{j + 1} would move at {v[k, j]:.3f} rad/s, above "
            f"{vmax[j]:.3f} rad/s ({cfg.velocity_scale:g} of the {limits.name} limit {limits.velocity[j]}); "
            "slow the plan down (larger plan_dt) or move there first with move_to_joints()"
        )


def _check_workspace(ee: np.ndarray, cfg: ExecutionConfig, plan_index: np.ndarray) -> None:
    inside = cfg.workspace.contains(ee[:, :3, 3], tol=1e-6)
    if not inside.all():
        k = int(np.argmin(inside))
        p = ee[k, :3, 3]
        raise UnsafePlanError(
            f"plan step {int(plan_index[k])}: the end effector would reach {np.round(p, 4).tolist()} m, "
            f"outside the workspace box {list(cfg.workspace.lower)} .. {list(cfg.workspace.upper)}"
        )


# ---------------------------------------------------------------------------------------------
# plan -> trajectory


def prepare_joint_plan(plan, *, q_start, gripper_start: float, plan_dt: float,
                       limits: JointLimits, config: ExecutionConfig) -> Trajectory:  # fmt: skip
    """Check a joint plan and densify it (joint-linear between targets).

    Args:
        plan: (T, 7) or (T, 8) joint targets, rad, one every ``plan_dt`` s.
        q_start: (7,) current arm joints, rad.
        gripper_start: current ``finger_joint``, rad.
        plan_dt: s between plan targets.
        limits: the robot's joint limits.
        config: execution settings.

    Raises:
        UnsafePlanError: a joint limit, velocity limit or the workspace box would be violated.
    """
    if not plan_dt > 0:
        raise ConfigError(f"plan_dt: expected > 0 s, got {plan_dt!r}")
    cfg = config
    q_plan, g_plan = _as_joint_plan(plan)
    g_plan = _as_gripper(g_plan, len(q_plan), gripper_start)
    q_start = np.asarray(q_start, float)[:7]
    # targets themselves first (clear messages), then the dense path
    check_joint_trajectory(q_plan, plan_dt, limits, cfg, q_start=q_start)
    knots = np.concatenate([q_start[None], q_plan])
    ee_knots = forward_kinematics(knots, ee_frame=cfg.ee_frame)
    n = 1
    for i in range(len(q_plan)):
        d = float(np.linalg.norm(ee_knots[i + 1, :3, 3] - ee_knots[i, :3, 3]))
        a = float(np.linalg.norm(rotation_error(ee_knots[i + 1, :3, :3], ee_knots[i, :3, :3])))
        aj = float(np.abs(knots[i + 1] - knots[i]).max())
        n = max(n, _substeps(cfg, plan_dt, d, max(a, aj)))
    g_knots = np.concatenate([[gripper_start], g_plan])
    ee0 = ee_knots[0]
    for _ in range(4):  # joint-linear paths are curved in Cartesian space: refine until they fit
        s = np.arange(1, n + 1) / n
        q = np.concatenate([knots[i] + s[:, None] * (knots[i + 1] - knots[i]) for i in range(len(q_plan))])
        ee = forward_kinematics(q, ee_frame=cfg.ee_frame)
        e = np.concatenate([ee0[None], ee])
        d = np.linalg.norm(np.diff(e[:, :3, 3], axis=0), axis=1).max()
        a = max(float(np.linalg.norm(rotation_error(e[i + 1, :3, :3], e[i, :3, :3]))) for i in range(len(ee)))
        ratio = max(d / cfg.max_step_m, a / cfg.max_step_rad)
        if ratio <= 1.0 + 1e-6:
            break
        n = int(math.ceil(n * ratio * 1.05))
    n = len(s)  # the subdivision q was built with
    g = np.concatenate([g_knots[i] + s * (g_knots[i + 1] - g_knots[i]) for i in range(len(q_plan))])
    idx = np.repeat(np.arange(len(q_plan)), n)
    _check_workspace(ee, cfg, idx)
    dt = plan_dt / n
    check_joint_trajectory(q, dt, limits, cfg, q_start=q_start, plan_index=idx)
    return _finish(q, g, ee, idx, dt, q_start)


def prepare_ee_plan(plan, *, q_start, gripper_start: float, plan_dt: float, limits: JointLimits,
                    config: ExecutionConfig, gripper=None) -> Trajectory:  # fmt: skip
    """Check an end-effector plan: clip each target into the workspace box (within
    ``clip_tolerance``), interpolate poses in steps of at most 5 mm / 1 degree, solve IK for every
    interpolated pose (warm-started), then check joint limits and velocities.

    Args:
        plan: (T, 7) poses ``[x, y, z, qx, qy, qz, qw]`` or (T, 4, 4), base frame, of
            ``config.ee_frame``, one every ``plan_dt`` s.
        q_start: (7,) current arm joints, rad (the interpolation starts at their pose).
        gripper_start: current ``finger_joint``, rad.
        plan_dt: s between plan targets.
        limits: the robot's joint limits.
        config: execution settings.
        gripper: (T,) ``finger_joint`` targets, rad (default: keep the current opening).

    Raises:
        UnsafePlanError: a target lies outside the workspace by more than the tolerance, is
            unreachable, or the joint motion breaks a limit.
    """
    if not plan_dt > 0:
        raise ConfigError(f"plan_dt: expected > 0 s, got {plan_dt!r}")
    cfg = config
    targets = _as_ee_plan(plan).copy()
    g_plan = _as_gripper(gripper, len(targets), gripper_start)
    q_start = np.asarray(q_start, float)[:7]
    p = targets[:, :3, 3]
    pc = cfg.workspace.clip(p)
    dist = np.linalg.norm(pc - p, axis=1)
    if np.any(dist > cfg.clip_tolerance):
        k = int(np.argmax(dist > cfg.clip_tolerance))
        raise UnsafePlanError(
            f"plan step {k}: target {np.round(p[k], 4).tolist()} m lies {dist[k]:.3f} m outside the "
            f"workspace box {list(cfg.workspace.lower)} .. {list(cfg.workspace.upper)} "
            f"(clip tolerance {cfg.clip_tolerance} m)"
        )
    targets[:, :3, 3] = pc
    T0 = forward_kinematics(q_start, ee_frame=cfg.ee_frame)
    knots = np.concatenate([T0[None], targets])
    n = 1
    for i in range(len(targets)):
        d = float(np.linalg.norm(knots[i + 1, :3, 3] - knots[i, :3, 3]))
        a = float(np.linalg.norm(rotation_error(knots[i + 1, :3, :3], knots[i, :3, :3])))
        n = max(n, _substeps(cfg, plan_dt, d, a))
    s = np.arange(1, n + 1) / n
    ee = []
    for i in range(len(targets)):
        R = _slerp_R(knots[i, :3, :3], knots[i + 1, :3, :3], s)
        P = knots[i, :3, 3] + s[:, None] * (knots[i + 1, :3, 3] - knots[i, :3, 3])
        T = np.zeros((n, 4, 4))
        T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, P, 1
        ee.append(T)
    ee = np.concatenate(ee)
    idx = np.repeat(np.arange(len(targets)), n)
    lo = np.asarray(limits.lower) + cfg.position_margin
    hi = np.asarray(limits.upper) - cfg.position_margin
    q = np.zeros((len(ee), 7))
    qc = np.clip(q_start, lo, hi)
    for k, T in enumerate(ee):
        r = solve_ik(T, qc, lower=lo, upper=hi, ee_frame=cfg.ee_frame)
        if r.position_error > cfg.ik_tolerance_m or r.rotation_error > cfg.ik_tolerance_rad:
            raise UnsafePlanError(
                f"plan step {int(idx[k])}: pose at {np.round(T[:3, 3], 4).tolist()} m is not reachable "
                f"within the {limits.name} joint limits (IK leaves {r.position_error * 1000:.1f} mm, "
                f"{math.degrees(r.rotation_error):.1f} deg)"
            )
        q[k] = qc = r.q
    g_knots = np.concatenate([[gripper_start], g_plan])
    g = np.concatenate([g_knots[i] + s * (g_knots[i + 1] - g_knots[i]) for i in range(len(targets))])
    dt = plan_dt / n
    check_joint_trajectory(q, dt, limits, cfg, q_start=q_start, plan_index=idx)
    traj = _finish(q, g, forward_kinematics(q, ee_frame=cfg.ee_frame), idx, dt, q_start)
    traj.n_clipped = int(np.sum(dist > 1e-12))
    traj.max_clip_m = float(dist.max())
    return traj


def joint_move_plan(q_start, q_goal, *, limits: JointLimits, config: ExecutionConfig,
                    plan_dt: float = 0.05, min_duration: float = 0.5) -> np.ndarray:  # fmt: skip
    """A smooth (minimum-jerk) joint plan (T, 7) from ``q_start`` to ``q_goal`` whose peak speed
    stays within ``velocity_scale`` of the limits (with 20 % headroom)."""
    q0 = np.asarray(q_start, float)[:7]
    q1 = np.asarray(q_goal, float).reshape(-1)
    if q1.shape not in ((7,), (8,)):
        raise ShapeError(f"q: expected shape (7,) or (8,) joints, got {np.shape(q_goal)}")
    q1 = q1[:7]
    vmax = np.asarray(limits.velocity) * config.velocity_scale * 0.8
    duration = max(min_duration, float(np.max(1.875 * np.abs(q1 - q0) / vmax)))
    T = max(int(math.ceil(duration / plan_dt)), 1)
    s = np.arange(1, T + 1) / T
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    return q0 + h[:, None] * (q1 - q0)


def _finish(q, g, ee, idx, dt, q_start) -> Trajectory:
    K = len(q)
    times = dt * np.arange(1, K + 1)
    dq = np.gradient(np.concatenate([q_start[None], q]), dt, axis=0)[1:]
    dq[-1] = 0.0
    return Trajectory(times, q, dq, g, ee, idx)


__all__ = [
    "FINGER_CLOSED",
    "FINGER_OPEN",
    "FR3_LIMITS",
    "PANDA_LIMITS",
    "ExecutionConfig",
    "JointLimits",
    "Trajectory",
    "UnsafePlanError",
    "WorkspaceBox",
    "check_joint_trajectory",
    "joint_move_plan",
    "pose7_to_matrix",
    "prepare_ee_plan",
    "prepare_joint_plan",
]
