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

from pwkit.control._kinematics import EEFrame, forward_kinematics, solve_ik
from pwkit.errors import ConfigError, PwkitError, ShapeError
from pwkit.geometry import pose7_to_matrix as _geometry_pose7_to_matrix
from pwkit.geometry import rotation_error
from pwkit.robot import FINGER_CLOSED, FINGER_OPEN  # the gripper range every backend accepts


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
        if not (_is_numeric_seq(self.lower) and _is_numeric_seq(self.upper)):
            raise ConfigError(f"WorkspaceBox: expected 3 numbers each, got {self.lower!r}, {self.upper!r}")
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ConfigError(f"WorkspaceBox: expected 3 values each, got {self.lower!r}, {self.upper!r}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ConfigError(f"WorkspaceBox: expected finite values, got {self.lower!r}, {self.upper!r}")
        if np.any(np.abs(np.concatenate([lo, hi])) > 2.0):
            raise ConfigError(f"WorkspaceBox: expected values within 2 m of the robot base, got {self.lower!r}, {self.upper!r}")
        if np.any(lo >= hi):
            raise ConfigError(f"WorkspaceBox: lower {self.lower!r} must be below upper {self.upper!r}")

    def contains(self, p, *, tol: float = 1e-9) -> np.ndarray:
        """(...,) bool: points ``p`` (..., 3) inside (within ``tol``)."""
        p = np.asarray(p, float)
        return np.all((p >= np.asarray(self.lower) - tol) & (p <= np.asarray(self.upper) + tol), axis=-1)

    def clip(self, p) -> np.ndarray:
        """Points (..., 3) moved to the nearest point of the box."""
        return np.clip(np.asarray(p, float), self.lower, self.upper)


#: Franka's datasheet joint acceleration limits (rad/s^2), the same for Panda / FER and FR3.
FRANKA_ACCELERATION = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)


@dataclass(frozen=True)
class JointLimits:
    """Arm joint position, velocity and acceleration limits (7 values each)."""

    name: str
    lower: tuple[float, ...]
    """rad"""
    upper: tuple[float, ...]
    """rad"""
    velocity: tuple[float, ...]
    """rad/s"""
    acceleration: tuple[float, ...] = FRANKA_ACCELERATION
    """rad/s^2"""

    def __post_init__(self) -> None:
        for f in ("lower", "upper", "velocity", "acceleration"):
            v = np.asarray(getattr(self, f), dtype=float) if _is_numeric_seq(getattr(self, f)) else None
            if v is None or v.shape != (7,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"JointLimits.{f}: expected 7 finite numbers, got {getattr(self, f)!r}")
        if np.any(np.asarray(self.lower) >= np.asarray(self.upper)):
            raise ConfigError(f"JointLimits: lower {self.lower!r} must be below upper {self.upper!r}")
        for f in ("velocity", "acceleration"):
            if np.any(np.asarray(getattr(self, f)) <= 0):
                raise ConfigError(f"JointLimits.{f}: expected 7 values > 0, got {getattr(self, f)!r}")


def _is_numeric_seq(v) -> bool:
    try:
        a = np.asarray(v)
    except Exception:
        return False
    return a.dtype.kind in "iuf"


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


#: Accepted range of every numeric :class:`ExecutionConfig` field: ``(low, high, low_inclusive)``
#: (``high`` is always inclusive). Values outside, NaN, inf, bools and non-numbers are refused.
CONFIG_RANGES: dict[str, tuple[float, float, bool]] = {
    "clip_tolerance": (0.0, 0.1, True),
    "max_step_m": (0.0, 0.02, False),
    "max_step_rad": (0.0, 0.1, False),
    "min_stream_hz": (10.0, 1000.0, True),
    "velocity_scale": (0.0, 1.0, False),
    "acceleration_scale": (0.0, 1.0, False),
    "position_margin": (0.005, 0.3, True),
    "start_tolerance_rad": (0.0, 0.05, False),
    "ik_tolerance_m": (0.0, 0.02, False),
    "ik_tolerance_rad": (0.0, 0.1, False),
}
_UNITS = {"clip_tolerance": "m", "max_step_m": "m", "max_step_rad": "rad", "min_stream_hz": "Hz",
          "position_margin": "rad", "start_tolerance_rad": "rad", "ik_tolerance_m": "m",
          "ik_tolerance_rad": "rad"}  # fmt: skip

#: Accelerations are measured over windows of this length (s): the reference is sampled every
#: 0.1 s (pwkit's plan step), starting and ending at rest, and the change of velocity between
#: consecutive windows is compared with the acceleration limits.
ACCEL_WINDOW_S = 0.1
#: The fastest joint speed (rad/s) :meth:`FrankaDriver.recover_into_limits` accepts.
RECOVERY_MAX_SPEED = 0.25


def check_number(name: str, value, low: float, high: float, *, low_inclusive: bool = True,
                 unit: str = "") -> float:  # fmt: skip
    """``value`` as a float, or :class:`ConfigError` naming ``name`` and the accepted range
    (NaN, inf, bools and non-numbers are refused)."""
    rng = f"{low:g} {'<=' if low_inclusive else '<'} {name} <= {high:g}{(' ' + unit) if unit else ''}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name}: expected a number with {rng}, got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v >= low if low_inclusive else v > low) and v <= high
    if not ok:
        raise ConfigError(f"{name}: expected a finite number with {rng}, got {value!r}")
    return v


@dataclass(frozen=True)
class ExecutionConfig:
    """How plans are checked and turned into a streamed reference.

    Every numeric field is checked on construction against :data:`CONFIG_RANGES` (finite, in
    range); a bad value raises :class:`~pwkit.errors.ConfigError` naming the field and its range.
    """

    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    """Box the end effector must stay in."""
    clip_tolerance: float = 0.02
    """End-effector targets at most this far outside the box (m) are moved onto it (and the
    report counts them); farther ones refuse the plan. 0 .. 0.1 m."""
    max_step_m: float = 0.005
    """Largest end-effector translation between two streamed references, m (0 .. 0.02)."""
    max_step_rad: float = math.radians(1.0)
    """Largest end-effector rotation, and largest joint motion, between two references, rad
    (0 .. 0.1)."""
    min_stream_hz: float = 20.0
    """Streamed references come at least this often (10 .. 1000 Hz)."""
    velocity_scale: float = 0.5
    """Fraction of each joint's velocity limit a plan may use (0 .. 1)."""
    acceleration_scale: float = 1.0
    """Fraction of each joint's acceleration limit a plan may use (0 .. 1), measured over
    :data:`ACCEL_WINDOW_S` windows from rest to rest."""
    position_margin: float = 0.02
    """Joint references must stay this far (rad) inside the position limits (0.005 .. 0.3). An
    arm already outside is brought back only by :meth:`FrankaDriver.recover_into_limits`."""
    start_tolerance_rad: float = 0.01
    """A trajectory's start may differ from the measured joints by at most this much (rad) when
    it is streamed (0 .. 0.05); otherwise it is stale and refused."""
    ik_tolerance_m: float = 0.002
    """An end-effector target whose IK leaves more position error (m) than this is unreachable
    (0 .. 0.02)."""
    ik_tolerance_rad: float = math.radians(2.0)
    """... or more rotation error (rad) than this (0 .. 0.1)."""
    ee_frame: EEFrame = "tcp"
    """Frame of end-effector plans: ``"tcp"`` (pinch point) or ``"link8"`` (flange)."""

    def __post_init__(self) -> None:
        if not isinstance(self.workspace, WorkspaceBox):
            raise ConfigError(f"ExecutionConfig.workspace: expected a WorkspaceBox, got {type(self.workspace).__name__}")
        for f, (lo, hi, inc) in CONFIG_RANGES.items():
            v = check_number(f"ExecutionConfig.{f}", getattr(self, f), lo, hi, low_inclusive=inc, unit=_UNITS.get(f, ""))
            object.__setattr__(self, f, v)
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
    q_start: np.ndarray | None = None
    """(7,) the arm joints the trajectory was prepared from (its start), rad. When streamed,
    they must match the measured joints within ``start_tolerance_rad``; ``None`` (a hand-built
    trajectory) means "the measured joints" and the first reference is checked against them."""
    recovery: bool = False
    """A slow recovery move from :func:`recovery_trajectory`: checked by the recovery rules
    (hard limits, only the joints outside the margin move, only inward, slowly) instead of the
    position margin."""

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
    if not np.all(np.isfinite(g)):
        raise ShapeError("gripper: contains NaN or inf")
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


def plan_speed_limits(limits: JointLimits, config: ExecutionConfig | None = None, *,
                      headroom: float = 0.9) -> tuple[float, ...]:
    """Arm joint speeds (rad/s) a planner should stay under so that the executor accepts its
    plan: ``headroom`` x ``velocity_scale`` x the velocity limits (for
    :attr:`pwkit.plan.MPPIConfig.max_joint_speed`)."""
    cfg = config or ExecutionConfig()
    if not 0 < headroom <= 1:
        raise ConfigError(f"headroom: expected in (0, 1], got {headroom!r}")
    return tuple(float(v) * cfg.velocity_scale * headroom for v in limits.velocity)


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


def check_plan_dt(plan_dt, name: str = "plan_dt") -> float:
    """``plan_dt`` as a float, or :class:`ConfigError` (finite, 0 < plan_dt <= 10 s)."""
    return check_number(name, plan_dt, 0.0, 10.0, low_inclusive=False, unit="s")


def _box_distance(p: np.ndarray, box: WorkspaceBox) -> np.ndarray:
    """(...,) distance (m) of points (..., 3) outside the box (0 inside)."""
    return np.linalg.norm(p - box.clip(p), axis=-1)


def _joint_text(j: int) -> str:
    return f"panda_joint{j + 1}"


def check_start_inside(q, limits: JointLimits, config: ExecutionConfig) -> None:
    """Raise :class:`UnsafePlanError` if the arm joints ``q`` (7,) are outside the position limits
    less ``position_margin``: no plan may start there. Inside the hard limits the message names
    the way back, :meth:`FrankaDriver.recover_into_limits`."""
    q = np.asarray(q, float).reshape(-1)[:7]
    hard_lo, hard_hi = np.asarray(limits.lower), np.asarray(limits.upper)
    lo, hi = hard_lo + config.position_margin, hard_hi - config.position_margin
    out = (q < lo) | (q > hi)
    if not out.any():
        return
    j = int(np.argmax(out))
    if q[j] < hard_lo[j] or q[j] > hard_hi[j]:
        raise UnsafePlanError(
            f"the arm is outside the {limits.name} hard limits: {_joint_text(j)} = {q[j]:.4f} rad, limits "
            f"[{hard_lo[j]:.4f}, {hard_hi[j]:.4f}]; pwkit will not move it: use the robot's own error "
            "recovery (Franka Desk, guiding mode) to bring it back"
        )
    raise UnsafePlanError(
        f"the arm is outside its position limits less the {config.position_margin} rad margin: "
        f"{_joint_text(j)} = {q[j]:.4f} rad, allowed [{lo[j]:.4f}, {hi[j]:.4f}]; no plan starts there: bring "
        "it back slowly with driver.recover_into_limits() first"
    )


def _check_acceleration(start: np.ndarray, q: np.ndarray, dt: float, limits: JointLimits,
                        cfg: ExecutionConfig, where) -> None:  # fmt: skip
    """Accelerations over :data:`ACCEL_WINDOW_S` windows of the reference (K, 7) streamed every
    ``dt`` s from ``start``, at rest before the first and after the last reference."""
    t = dt * np.arange(len(q) + 1)
    W = ACCEL_WINDOW_S
    ts = np.append(np.arange(0.0, t[-1] - 1e-9, W), t[-1])
    qq = np.concatenate([start[None], q])
    p = np.stack([np.interp(ts, t, qq[:, j]) for j in range(7)], axis=1)
    v = np.diff(p, axis=0) / np.diff(ts)[:, None]
    v = np.concatenate([np.zeros((1, 7)), v, np.zeros((1, 7))])
    a = np.abs(np.diff(v, axis=0)) / W
    amax = np.asarray(limits.acceleration) * cfg.acceleration_scale
    bad = a > amax + 1e-9
    if bad.any():
        i, j = map(int, np.argwhere(bad)[0])
        t_i = float(ts[min(i, len(ts) - 1)])
        k = min(int(round(t_i / dt)), len(q)) - 1
        raise UnsafePlanError(
            f"{where(max(k, 0))} (t = {t_i:.2f} s): {_joint_text(j)} would accelerate at {a[i, j]:.2f} rad/s^2 "
            f"(over {W} s), above {amax[j]:.2f} rad/s^2 ({cfg.acceleration_scale:g} of the {limits.name} limit "
            f"{limits.acceleration[j]}); start, change and end the motion more gently (a larger plan_dt, "
            "or move_to_joints() first)"
        )


def _array(traj: Trajectory, name: str, shape: tuple[int, ...]) -> np.ndarray:
    v = getattr(traj, name)
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"trajectory.{name}: expected numbers of shape {shape}, got {type(v).__name__}") from e
    if a.shape != shape:
        raise ShapeError(f"trajectory.{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        k = int(np.argwhere(~np.isfinite(a.reshape(len(a), -1)))[0][0]) if a.ndim else 0
        raise UnsafePlanError(f"trajectory.{name}: contains NaN or inf (reference {k})")
    return a


def validate_trajectory(traj: Trajectory, *, q_now, limits: JointLimits, config: ExecutionConfig) -> None:
    """The checks every streamed reference passes, right before it is streamed.

    Shapes and finite values; a uniform stream period of at most ``1 / min_stream_hz``; the
    gripper range; the start (``traj.q_start``, or the measured joints for a hand-built
    trajectory) within ``start_tolerance_rad`` of the measured joints ``q_now`` (else the
    trajectory is stale); joint positions inside the limits less ``position_margin``; joint
    velocities (at the stream period, from the start) and reference velocities ``dq`` within
    ``velocity_scale`` of the limits; accelerations within ``acceleration_scale`` of the limits
    (over :data:`ACCEL_WINDOW_S` windows, from rest to rest); the end effector (forward
    kinematics of every reference) inside the workspace box. A recovery trajectory
    (``traj.recovery``) is checked by the recovery rules instead of the margin: see
    :func:`recovery_trajectory`.

    Raises:
        ShapeError: not a :class:`Trajectory`, or arrays of the wrong shape.
        UnsafePlanError: with the reference, joint, value and limit.
    """
    cfg = config
    if not isinstance(traj, Trajectory):
        raise ShapeError(f"traj: expected a Trajectory from prepare(), got {type(traj).__name__}")
    qn = np.asarray(q_now, dtype=np.float64).reshape(-1)
    if qn.shape not in ((7,), (8,)) or not np.all(np.isfinite(qn)):
        raise UnsafePlanError(f"measured joints: expected 7 finite values, got {q_now!r}; check the robot's state")
    qn = qn[:7]
    q0 = np.asarray(traj.q)
    K = int(q0.shape[0]) if q0.ndim >= 1 else 0
    if K == 0:
        raise ShapeError("trajectory: expected at least one reference, got none")
    times = _array(traj, "times", (K,))
    q = _array(traj, "q", (K, 7))
    dq = _array(traj, "dq", (K, 7))
    g = _array(traj, "gripper", (K,))
    _array(traj, "ee", (K, 4, 4))
    idx = _array(traj, "plan_index", (K,)).astype(np.int64)

    def where(k: int) -> str:
        return f"reference {k} (plan step {int(idx[k])})"

    dt = float(times[0])
    dt_max = 1.0 / cfg.min_stream_hz
    if not 1e-3 - 1e-12 <= dt <= dt_max + 1e-9:
        raise UnsafePlanError(
            f"trajectory.times: stream period {dt!r} s outside [0.001, {dt_max:g}] s (1 kHz .. min_stream_hz)"
        )
    if not np.allclose(times, dt * np.arange(1, K + 1), rtol=0.0, atol=1e-6):
        k = int(np.argmax(~np.isclose(times, dt * np.arange(1, K + 1), rtol=0.0, atol=1e-6)))
        raise UnsafePlanError(f"trajectory.times: expected one reference every {dt:g} s, but times[{k}] = {times[k]!r}")
    bad = (g < FINGER_OPEN - 1e-9) | (g > FINGER_CLOSED + 1e-9)
    if bad.any():
        k = int(np.argmax(bad))
        raise UnsafePlanError(f"{where(k)}: finger_joint {float(g[k])!r} outside [{FINGER_OPEN}, {FINGER_CLOSED}] rad")

    if not traj.recovery:
        check_start_inside(qn, limits, cfg)
    if traj.q_start is None:
        if traj.recovery:
            raise ShapeError("trajectory.q_start: a recovery trajectory must carry its start (from recovery_trajectory())")
        start = qn
    else:
        start = _array(traj, "q_start", (7,))
    off = np.abs(start - qn)
    if off.max() > cfg.start_tolerance_rad:
        j = int(np.argmax(off))
        raise UnsafePlanError(
            f"stale trajectory: it starts {off[j]:.4f} rad away from the arm's measured state "
            f"({_joint_text(j)}: trajectory {start[j]:.4f} rad, arm {qn[j]:.4f} rad; start_tolerance_rad "
            f"{cfg.start_tolerance_rad}); prepare() it again from the current state"
        )

    hard_lo, hard_hi = np.asarray(limits.lower), np.asarray(limits.upper)
    lo, hi = hard_lo + cfg.position_margin, hard_hi - cfg.position_margin
    vlim = np.asarray(limits.velocity) * cfg.velocity_scale
    v = np.abs(np.diff(np.concatenate([start[None], q]), axis=0)) / dt
    if traj.recovery:
        vlim = np.minimum(vlim, RECOVERY_MAX_SPEED)
        bad = (q < hard_lo) | (q > hard_hi)
        if bad.any():
            k, j = map(int, np.argwhere(bad)[0])
            raise UnsafePlanError(
                f"recovery {where(k)}: {_joint_text(j)} = {q[k, j]:.4f} rad is outside the {limits.name} hard "
                f"limits [{hard_lo[j]:.4f}, {hard_hi[j]:.4f}]"
            )
        d_start = np.maximum(np.maximum(lo - start, start - hi), 0.0)
        inside = d_start <= 0.0
        moved = inside[None, :] & (np.abs(q - start) > 1e-9)
        if moved.any():
            k, j = map(int, np.argwhere(moved)[0])
            raise UnsafePlanError(
                f"recovery {where(k)}: {_joint_text(j)} is inside its limits and would move; a recovery "
                "moves only the joints outside the margin"
            )
        d = np.maximum(np.maximum(lo - q, q - hi), 0.0)
        grows = np.diff(np.concatenate([d_start[None], d]), axis=0) > 1e-9
        if grows.any():
            k, j = map(int, np.argwhere(grows)[0])
            raise UnsafePlanError(
                f"recovery {where(k)}: {_joint_text(j)} would move farther outside its limits "
                f"({q[k, j]:.4f} rad); a recovery moves only inward"
            )
        if d[-1].max() > 1e-9:
            j = int(np.argmax(d[-1]))
            raise UnsafePlanError(
                f"recovery: it ends with {_joint_text(j)} = {q[-1, j]:.4f} rad, still outside "
                f"[{lo[j]:.4f}, {hi[j]:.4f}]"
            )
    else:
        bad = (q < lo) | (q > hi)
        if bad.any():
            k, j = map(int, np.argwhere(bad)[0])
            raise UnsafePlanError(
                f"{where(k)}: {_joint_text(j)} = {q[k, j]:.4f} rad is outside the {limits.name} limits "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] (datasheet limits less a {cfg.position_margin} rad margin)"
            )
    what = "recovery speed limit" if traj.recovery else "velocity limit"
    bad = v > vlim + 1e-9
    if bad.any():
        k, j = map(int, np.argwhere(bad)[0])
        raise UnsafePlanError(
            f"{where(k)}: {_joint_text(j)} would move at {v[k, j]:.3f} rad/s, above {vlim[j]:.3f} rad/s "
            f"(the {what}: {cfg.velocity_scale:g} of the {limits.name} limit {limits.velocity[j]}"
            f"{f', at most {RECOVERY_MAX_SPEED} rad/s' if traj.recovery else ''}); slow the plan down "
            "(larger plan_dt) or move there first with move_to_joints()"
        )
    bad = np.abs(dq) > vlim + 1e-6
    if bad.any():
        k, j = map(int, np.argwhere(bad)[0])
        raise UnsafePlanError(
            f"{where(k)}: reference velocity dq of {_joint_text(j)} = {dq[k, j]:.3f} rad/s, above {vlim[j]:.3f} rad/s"
        )
    _check_acceleration(start, q, dt, limits, cfg, where)

    p = forward_kinematics(q, ee_frame=cfg.ee_frame)[:, :3, 3]
    dist = _box_distance(p, cfg.workspace)
    allowed = cfg.ik_tolerance_m + 1e-6
    if traj.recovery:  # never farther out of the box than where the arm is
        allowed += float(_box_distance(forward_kinematics(start, ee_frame=cfg.ee_frame)[:3, 3], cfg.workspace))
    if np.any(dist > allowed):
        k = int(np.argmax(dist > allowed))
        raise UnsafePlanError(
            f"{where(k)}: the end effector would reach {np.round(p[k], 4).tolist()} m, {dist[k]:.4f} m outside the "
            f"workspace box {list(cfg.workspace.lower)} .. {list(cfg.workspace.upper)}"
        )


def recovery_trajectory(q_now, gripper: float, *, limits: JointLimits, config: ExecutionConfig,
                        speed: float = 0.1, inset: float = 0.01, dt: float = 0.01) -> Trajectory | None:  # fmt: skip
    """A slow move that brings joints outside the position limits less ``position_margin``
    (but inside the hard limits) back to ``inset`` rad inside the margin.

    Only those joints move, each straight inward on a minimum-jerk profile whose peak speed is
    ``speed`` rad/s (at most :data:`RECOVERY_MAX_SPEED` and ``velocity_scale`` of the limit);
    every other joint and the gripper hold still. The result is checked by
    :func:`validate_trajectory`'s recovery rules: hard limits, only inward, only the joints
    outside, slowly, ending inside the margin, the end effector never farther out of the box.

    Returns:
        The :class:`Trajectory` (``recovery=True``), or ``None`` when every joint is inside.

    Raises:
        ConfigError: ``speed``, ``inset`` or ``dt`` out of range.
        UnsafePlanError: a joint is outside the hard limits (pwkit does not move such an arm).
    """
    speed = check_number("speed", speed, 0.0, RECOVERY_MAX_SPEED, low_inclusive=False, unit="rad/s")
    inset = check_number("inset", inset, 0.0, 0.1, unit="rad")
    dt = check_number("dt", dt, 1e-3, 1.0 / config.min_stream_hz, unit="s")
    q = np.asarray(q_now, dtype=np.float64).reshape(-1)
    if q.shape not in ((7,), (8,)) or not np.all(np.isfinite(q)):
        raise UnsafePlanError(f"measured joints: expected 7 finite values, got {q_now!r}")
    q = q[:7]
    hard_lo, hard_hi = np.asarray(limits.lower), np.asarray(limits.upper)
    out_hard = (q < hard_lo) | (q > hard_hi)
    if out_hard.any():
        j = int(np.argmax(out_hard))
        raise UnsafePlanError(
            f"recover_into_limits: {_joint_text(j)} = {q[j]:.4f} rad is outside the {limits.name} hard limits "
            f"[{hard_lo[j]:.4f}, {hard_hi[j]:.4f}]; pwkit will not move it: use the robot's own error recovery "
            "(Franka Desk, guiding mode)"
        )
    lo, hi = hard_lo + config.position_margin, hard_hi - config.position_margin
    goal = q.copy()
    goal[q < lo] = (lo + inset)[q < lo]
    goal[q > hi] = (hi - inset)[q > hi]
    if np.array_equal(goal, q):
        return None
    vmax = np.minimum(np.asarray(limits.velocity) * config.velocity_scale, speed)
    duration = max(0.5, float(np.max(1.875 * np.abs(goal - q) / vmax)) * 1.01)
    K = int(math.ceil(duration / dt))
    s = np.arange(1, K + 1) / K
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    qs = q + h[:, None] * (goal - q)
    g = np.full(K, float(np.clip(gripper, FINGER_OPEN, FINGER_CLOSED)))
    traj = _finish(qs, g, forward_kinematics(qs, ee_frame=config.ee_frame), np.zeros(K, np.int64), dt, q)
    traj.recovery = True
    validate_trajectory(traj, q_now=q, limits=limits, config=config)
    return traj


# ---------------------------------------------------------------------------------------------
# plan -> trajectory


def _as_start(q_start, limits: JointLimits, cfg: ExecutionConfig) -> np.ndarray:
    q = np.asarray(q_start, dtype=np.float64).reshape(-1)
    if q.shape not in ((7,), (8,)) or not np.all(np.isfinite(q)):
        raise ShapeError(f"q_start: expected 7 (or 8) finite joint values, got {q_start!r}")
    check_start_inside(q[:7], limits, cfg)
    return q[:7].copy()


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
    plan_dt = check_plan_dt(plan_dt)
    cfg = config
    q_start = _as_start(q_start, limits, cfg)
    q_plan, g_plan = _as_joint_plan(plan)
    g_plan = _as_gripper(g_plan, len(q_plan), gripper_start)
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
    traj = _finish(q, g, ee, idx, dt, q_start)
    validate_trajectory(traj, q_now=q_start, limits=limits, config=cfg)
    return traj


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
    plan_dt = check_plan_dt(plan_dt)
    cfg = config
    q_start = _as_start(q_start, limits, cfg)
    targets = _as_ee_plan(plan).copy()
    g_plan = _as_gripper(gripper, len(targets), gripper_start)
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
    validate_trajectory(traj, q_now=q_start, limits=limits, config=cfg)
    return traj


def joint_move_plan(q_start, q_goal, *, limits: JointLimits, config: ExecutionConfig,
                    plan_dt: float = 0.05, min_duration: float = 0.5) -> np.ndarray:  # fmt: skip
    """A smooth (minimum-jerk) joint plan (T, 7) from ``q_start`` to ``q_goal`` whose peak speed
    stays within ``velocity_scale`` of the limits (with 20 % headroom)."""
    q0 = np.asarray(q_start, float)[:7]
    q1 = np.asarray(q_goal, float).reshape(-1)
    if q1.shape not in ((7,), (8,)):
        raise ShapeError(f"q: expected shape (7,) or (8,) joints, got {np.shape(q_goal)}")
    if not np.all(np.isfinite(q1)):
        raise ShapeError(f"q: expected finite joint values, got {q_goal!r}")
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
    return Trajectory(times, q, dq, g, ee, idx, q_start=np.asarray(q_start, float)[:7].copy())


__all__ = [
    "plan_speed_limits",
    "ACCEL_WINDOW_S",
    "CONFIG_RANGES",
    "FINGER_CLOSED",
    "FINGER_OPEN",
    "FRANKA_ACCELERATION",
    "FR3_LIMITS",
    "PANDA_LIMITS",
    "ExecutionConfig",
    "JointLimits",
    "Trajectory",
    "UnsafePlanError",
    "WorkspaceBox",
    "RECOVERY_MAX_SPEED",
    "check_joint_trajectory",
    "check_number",
    "check_plan_dt",
    "check_start_inside",
    "joint_move_plan",
    "pose7_to_matrix",
    "prepare_ee_plan",
    "prepare_joint_plan",
    "recovery_trajectory",
    "validate_trajectory",
]
