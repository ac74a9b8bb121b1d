"""The Franka driver interface and the execution loop every backend shares.

Conventions: arm joints ``panda_joint1..7`` rad; gripper as the Robotiq ``finger_joint`` rad
(0 open .. 0.8 closed; backends with another gripper map it linearly); poses in the robot base
frame. A driver is a context manager: ``with SimFranka() as robot: ...`` connects on enter and
disconnects on exit. Nothing connects in a constructor.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pwkit.control._kinematics import forward_kinematics
from pwkit.control._safety import (
    FINGER_CLOSED,
    FINGER_OPEN,
    ExecutionConfig,
    JointLimits,
    Trajectory,
    check_plan_dt,
    joint_move_plan,
    prepare_ee_plan,
    prepare_joint_plan,
    recovery_trajectory,
    validate_trajectory,
)
from pwkit.errors import ConfigError, PwkitError, ShapeError


class NotConnectedError(PwkitError, ConnectionError):
    """The driver is not connected; call ``connect()`` (or use it as a context manager)."""


class ConnectionLostError(PwkitError, ConnectionError):
    """The connection to the robot broke (or the robot stopped with an error) during a call."""


class RobotBusyError(PwkitError, RuntimeError):
    """A motion is already running; wait for it or call ``stop()`` first."""


@dataclass(frozen=True)
class FrankaState:
    """A snapshot of the robot."""

    q: np.ndarray
    """(7,) arm joints, rad."""
    dq: np.ndarray
    """(7,) joint velocities, rad/s."""
    gripper: float
    """``finger_joint``, rad (0 open .. 0.8 closed)."""
    ee_pose: np.ndarray
    """(4, 4) ``T_base_ee`` of the configured end-effector frame (from ``q``)."""
    time: float
    """Seconds on the backend's clock."""

    @property
    def joint_vector(self) -> np.ndarray:
        """(8,) arm joints then ``finger_joint`` (pwkit's joint vector)."""
        return np.concatenate([self.q, [self.gripper]])


@dataclass
class ExecutionReport:
    """What an execution did."""

    n_references: int
    """References in the checked trajectory."""
    n_sent: int = 0
    """References streamed before the end (or the stop)."""
    stopped: bool = False
    """``stop()`` ended the motion early."""
    duration_s: float = 0.0
    """Wall-clock seconds of the motion."""
    stream_dt: float = 0.0
    """Stream period, s."""
    joint_error: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    """(M, 7) measured minus reference joints at each measurement during the motion, rad."""
    ee_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(n_sent,) end-effector position error at each reference, m."""
    final_joint_error: float = float("nan")
    """Max |q - last reference| after the motion settled, rad."""
    final_ee_error: float = float("nan")
    """End-effector position error after the motion, m."""
    n_clipped: int = 0
    """Plan targets moved onto the workspace box."""
    max_clip_m: float = 0.0

    @property
    def max_joint_error(self) -> float:
        """Largest tracking error over the motion, rad."""
        return float(np.abs(self.joint_error).max()) if self.joint_error.size else 0.0

    @property
    def max_ee_error(self) -> float:
        """Largest end-effector tracking error over the motion, m."""
        return float(self.ee_error.max()) if self.ee_error.size else 0.0

    def summary(self) -> dict:
        """Plain numbers, for logs and JSON."""
        return {
            "n_references": self.n_references, "n_sent": self.n_sent, "stopped": self.stopped,
            "duration_s": round(self.duration_s, 4), "stream_hz": round(1 / self.stream_dt, 2) if self.stream_dt else 0,
            "max_joint_error_rad": round(self.max_joint_error, 5),
            "mean_joint_error_rad": round(float(np.abs(self.joint_error).max(1).mean()), 5) if self.joint_error.size else 0,
            "max_ee_error_m": round(self.max_ee_error, 5),
            "final_joint_error_rad": round(self.final_joint_error, 5),
            "final_ee_error_m": round(self.final_ee_error, 5),
            "n_clipped": self.n_clipped,
        }  # fmt: skip


class ExecutionHandle:
    """A motion running in a background thread (``execute(..., wait=False)``)."""

    def __init__(self, driver: FrankaDriver, fn: Callable[[], ExecutionReport]):
        self._driver = driver
        self._report: ExecutionReport | None = None
        self._error: BaseException | None = None

        def run():
            try:
                self._report = fn()
            except BaseException as e:  # re-raised in wait()
                self._error = e

        self._thread = threading.Thread(target=run, daemon=True, name="pwkit-execute")
        self._thread.start()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def stop(self) -> None:
        """Ask the motion to stop (returns at once; ``wait()`` for the report)."""
        self._driver.stop()

    def wait(self, timeout: float | None = None) -> ExecutionReport:
        """Block until the motion ends; returns its report or raises its error."""
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise TimeoutError(f"execution still running after {timeout} s; call stop() to end it")
        if self._error is not None:
            raise self._error
        assert self._report is not None
        return self._report


def _frozen_copy(traj: Trajectory) -> Trajectory:
    """A copy of ``traj`` with read-only arrays (anything else is left for the check to refuse)."""
    if not isinstance(traj, Trajectory):
        return traj
    kw = {}
    for f in dataclasses.fields(traj):
        v = getattr(traj, f.name)
        if isinstance(v, np.ndarray):
            v = v.copy()
            v.flags.writeable = False
        kw[f.name] = v
    return Trajectory(**kw)


class FrankaDriver(abc.ABC):
    """A Franka arm (simulated or real) that executes checked plans.

    Subclasses implement the ``_``-prefixed backend hooks; everything users call lives here,
    so every backend clips, interpolates, solves IK and checks limits the same way.

    Every reference a backend streams passes :func:`pwkit.control.validate_trajectory` against
    freshly measured joints immediately before the backend's ``_stream`` runs: each subclass's
    ``_stream`` is wrapped on class creation, so no path (``execute_trajectory``, plans,
    ``move_to_joints``, the recovery, or a backend's own code) can stream an unchecked
    reference. An arm outside its position limits less ``position_margin`` accepts only the
    slow :meth:`recover_into_limits`.

    Args:
        config: workspace box, interpolation and limit settings.
        plan_dt: default seconds between plan targets (pwkit's model step, 0.1 s).
    """

    #: Joint limits of this arm (declared before connecting).
    limits: JointLimits
    #: A short backend name.
    backend: str = "abstract"

    def __init_subclass__(cls, **kw) -> None:
        super().__init_subclass__(**kw)
        raw = cls.__dict__.get("_stream")
        if raw is None or getattr(raw, "_pwkit_checked", False) or getattr(raw, "__isabstractmethod__", False):
            return

        @functools.wraps(raw)
        def _stream(self, traj: Trajectory, measured, *args, **kwargs):
            traj = _frozen_copy(traj)  # what is checked is exactly what streams, even if the caller edits traj
            self._check_before_stream(traj)
            return raw(self, traj, measured, *args, **kwargs)

        _stream._pwkit_checked = True  # type: ignore[attr-defined]
        cls._stream = _stream  # type: ignore[method-assign]

    def __init__(self, *, config: ExecutionConfig | None = None, plan_dt: float = 0.1) -> None:
        if config is not None and not isinstance(config, ExecutionConfig):
            raise ConfigError(f"config: expected a pwkit.control.ExecutionConfig, got {type(config).__name__}")
        self.config = config or ExecutionConfig()
        self.plan_dt = check_plan_dt(plan_dt)
        self._connected = False
        self._stop = threading.Event()
        self._motion_lock = threading.Lock()

    # -- lifecycle -------------------------------------------------------------------------
    def connect(self) -> FrankaDriver:
        """Connect to the robot (idempotent). Returns ``self``."""
        if not self._connected:
            self._connect()
            self._connected = True
        return self

    def disconnect(self) -> None:
        """Stop any motion and close the connection (idempotent)."""
        if self._connected:
            self.stop()
            with self._motion_lock:
                try:
                    self._disconnect()
                finally:
                    self._connected = False

    close = disconnect

    @property
    def is_connected(self) -> bool:
        return self._connected

    def __enter__(self) -> FrankaDriver:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.disconnect()

    def _require(self, call: str) -> None:
        if not self._connected:
            raise NotConnectedError(
                f"{type(self).__name__}.{call}(): not connected; call connect() first "
                f"(or use `with {type(self).__name__}(...) as robot:`)"
            )

    # -- state -----------------------------------------------------------------------------
    def state(self) -> FrankaState:
        """The current joints, velocities, gripper and end-effector pose."""
        self._require("state")
        q, dq, g, t = self._read_state()
        q = np.asarray(q, float)
        return FrankaState(q, np.asarray(dq, float), float(g), forward_kinematics(q, ee_frame=self.config.ee_frame), float(t))

    # -- motion ----------------------------------------------------------------------------
    def prepare(self, plan, *, kind: Literal["joint", "ee"], plan_dt: float | None = None,
                gripper=None) -> Trajectory:  # fmt: skip
        """Check a plan against the current state and densify it, without moving.

        Raises:
            UnsafePlanError: with the reason.
        """
        self._require("prepare")
        st = self.state()
        dt = self.plan_dt if plan_dt is None else check_plan_dt(plan_dt)
        if kind == "joint":
            if gripper is not None:
                raise ConfigError("gripper: pass the gripper as the 8th column of a joint plan")
            return prepare_joint_plan(plan, q_start=st.q, gripper_start=st.gripper, plan_dt=dt,
                                      limits=self.limits, config=self.config)  # fmt: skip
        if kind == "ee":
            return prepare_ee_plan(plan, q_start=st.q, gripper_start=st.gripper, plan_dt=dt,
                                   limits=self.limits, config=self.config, gripper=gripper)  # fmt: skip
        raise ConfigError(f"kind {kind!r} unknown; choose from ['joint', 'ee']")

    def execute_joint_plan(self, plan, *, plan_dt: float | None = None, wait: bool = True,
                           on_step: Callable[[int, np.ndarray], None] | None = None):  # fmt: skip
        """Execute a joint plan (T, 7) or (T, 8) (``finger_joint`` last), one target every
        ``plan_dt`` s. Checked fully before anything moves. Returns an
        :class:`ExecutionReport` (or an :class:`ExecutionHandle` with ``wait=False``)."""
        traj = self.prepare(plan, kind="joint", plan_dt=plan_dt)
        return self.execute_trajectory(traj, wait=wait, on_step=on_step)

    def execute_ee_plan(self, plan, *, gripper=None, plan_dt: float | None = None, wait: bool = True,
                        on_step: Callable[[int, np.ndarray], None] | None = None):  # fmt: skip
        """Execute an end-effector plan (T, 7) / (T, 4, 4) with optional gripper (T,): clipped to
        the workspace box, interpolated (5 mm / 1 degree), IK per pose, limits checked, then
        streamed. Returns an :class:`ExecutionReport` (or a handle with ``wait=False``)."""
        traj = self.prepare(plan, kind="ee", plan_dt=plan_dt, gripper=gripper)
        return self.execute_trajectory(traj, wait=wait, on_step=on_step)

    def execute(self, plan, *, kind: Literal["joint", "ee"] = "ee", **kw):
        """``execute_ee_plan`` or ``execute_joint_plan`` by ``kind``."""
        if kind == "joint":
            return self.execute_joint_plan(plan, **kw)
        if kind == "ee":
            return self.execute_ee_plan(plan, **kw)
        raise ConfigError(f"kind {kind!r} unknown; choose from ['joint', 'ee']")

    def move_to_joints(self, q, *, wait: bool = True):
        """Move to joints ``q`` (7,) or (8,) (``finger_joint`` last) along a smooth joint-space
        path within ``velocity_scale`` of the limits. Checked like any plan."""
        self._require("move_to_joints")
        q = np.asarray(q, float).reshape(-1)
        st = self.state()
        dt = 0.05
        plan = joint_move_plan(st.q, q, limits=self.limits, config=self.config, plan_dt=dt)
        if q.shape == (8,):
            g = st.gripper + (q[7] - st.gripper) * np.linspace(0, 1, len(plan) + 1)[1:]
            plan = np.concatenate([plan, g[:, None]], axis=1)
        traj = self.prepare(plan, kind="joint", plan_dt=dt)
        return self.execute_trajectory(traj, wait=wait)

    def recover_into_limits(self, speed: float = 0.1, *, inset: float = 0.01, wait: bool = True):
        """Slowly bring an arm that is outside its position limits less ``position_margin`` (but
        inside the hard limits) back inside; the only motion such an arm accepts.

        Each joint outside moves straight inward to ``inset`` rad inside the margin on a
        minimum-jerk profile with a peak of ``speed`` rad/s (at most
        :data:`~pwkit.control.RECOVERY_MAX_SPEED`, 0.25 rad/s); the other joints and the gripper
        hold still. The move is checked like every motion (the recovery rules of
        :func:`~pwkit.control.validate_trajectory`: hard limits, only inward, slowly, the end
        effector never farther out of the workspace box) and can be stopped with ``stop()``.

        Returns:
            The :class:`ExecutionReport` (a handle with ``wait=False``), or ``None`` when every
            joint is already inside (nothing moves).

        Raises:
            ConfigError: ``speed`` or ``inset`` out of range.
            UnsafePlanError: a joint is outside the hard limits (use the robot's own recovery).
        """
        self._require("recover_into_limits")
        st = self.state()
        traj = recovery_trajectory(st.q, st.gripper, limits=self.limits, config=self.config, speed=speed,
                                   inset=inset, dt=min(0.01, 1.0 / self.config.min_stream_hz))  # fmt: skip
        if traj is None:
            return None
        return self.execute_trajectory(traj, wait=wait)

    def execute_trajectory(self, traj: Trajectory, *, wait: bool = True,
                           on_step: Callable[[int, np.ndarray], None] | None = None):  # fmt: skip
        """Stream a :class:`Trajectory` (from :meth:`prepare`). It is checked again against the
        measured state (:func:`~pwkit.control.validate_trajectory`) before anything moves, so a
        stale or hand-built one that breaks a limit is refused with :class:`UnsafePlanError`."""
        self._require("execute")
        if not isinstance(traj, Trajectory):
            raise ShapeError(f"traj: expected a Trajectory from prepare(), got {type(traj).__name__}")
        if not self._motion_lock.acquire(blocking=False):
            raise RobotBusyError(f"{type(self).__name__}: a motion is already running; stop() it first")
        try:  # refuse synchronously (also with wait=False); checked again right before streaming
            self._check_before_stream(traj)
        except BaseException:
            self._motion_lock.release()
            raise
        self._stop.clear()

        def run() -> ExecutionReport:
            try:
                return self._run(traj, on_step)
            finally:
                self._motion_lock.release()

        if wait:
            return run()
        return ExecutionHandle(self, run)

    def _run(self, traj: Trajectory, on_step) -> ExecutionReport:
        rep = ExecutionReport(len(traj), stream_dt=traj.dt, n_clipped=traj.n_clipped, max_clip_m=traj.max_clip_m)
        t0 = time.perf_counter()
        errs: list[np.ndarray] = []
        ks: list[int] = []

        def measured(k: int, q_meas: np.ndarray) -> bool:
            """Backends call this after streaming reference k (increasing, possibly skipping
            some); returns False to stop."""
            errs.append(np.asarray(q_meas, float)[:7] - traj.q[k])
            ks.append(k)
            rep.n_sent = k + 1
            if on_step is not None:
                on_step(k, np.asarray(q_meas, float))
            return not self._stop.is_set()

        try:
            self._stream(traj, measured)
        finally:
            rep.duration_s = time.perf_counter() - t0
            rep.stopped = self._stop.is_set() and rep.n_sent < len(traj)
            if errs:
                e = np.stack(errs)
                rep.joint_error = e
                q_meas = traj.q[ks] + e
                rep.ee_error = np.linalg.norm(
                    forward_kinematics(q_meas, ee_frame=self.config.ee_frame)[:, :3, 3] - traj.ee[ks, :3, 3], axis=1
                )
        if self._connected:
            try:
                st = self.state()
                k = max(rep.n_sent - 1, 0)
                rep.final_joint_error = float(np.abs(st.q - traj.q[k]).max())
                rep.final_ee_error = float(np.linalg.norm(st.ee_pose[:3, 3] - traj.ee[k, :3, 3]))
            except ConnectionError:
                pass
        return rep

    def _check_before_stream(self, traj: Trajectory) -> None:
        """:func:`validate_trajectory` against freshly measured joints (every ``_stream`` call
        runs this first)."""
        q, _, _, _ = self._read_state()
        validate_trajectory(traj, q_now=np.asarray(q, float), limits=self.limits, config=self.config)

    def stop(self) -> None:
        """Stop the running motion as soon as possible (safe from any thread; a no-op when idle
        apart from asking the backend to hold still)."""
        self._stop.set()
        if self._connected:
            self._halt()

    # -- gripper ---------------------------------------------------------------------------
    def gripper_move(self, finger_joint: float, *, wait: bool = True) -> None:
        """Move the gripper to ``finger_joint`` rad (0 open .. 0.8 closed)."""
        self._require("gripper_move")
        g = float(finger_joint)
        if not FINGER_OPEN <= g <= FINGER_CLOSED:
            raise ConfigError(f"finger_joint: expected {FINGER_OPEN} .. {FINGER_CLOSED} rad, got {finger_joint!r}")
        self._gripper(g, wait)

    def gripper_open(self, *, wait: bool = True) -> None:
        """Open the gripper fully."""
        self.gripper_move(FINGER_OPEN, wait=wait)

    def gripper_close(self, *, wait: bool = True) -> None:
        """Close the gripper (it stops on contact)."""
        self.gripper_move(FINGER_CLOSED, wait=wait)

    # -- backend hooks ---------------------------------------------------------------------
    @abc.abstractmethod
    def _connect(self) -> None: ...

    @abc.abstractmethod
    def _disconnect(self) -> None: ...

    @abc.abstractmethod
    def _read_state(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(q (7,), dq (7,), finger_joint, time)."""

    @abc.abstractmethod
    def _stream(self, traj: Trajectory, measured: Callable[[int, np.ndarray], bool]) -> None:
        """Send ``traj.q[k]`` at ``traj.times[k]``; call ``measured(k, q)`` after each; stop
        (and bring the arm to rest) when it returns False."""

    @abc.abstractmethod
    def _halt(self) -> None:
        """Ask the arm to hold still now (called from any thread)."""

    @abc.abstractmethod
    def _gripper(self, finger_joint: float, wait: bool) -> None: ...

    def __repr__(self) -> str:
        return f"{type(self).__name__}(backend={self.backend!r}, connected={self._connected})"


__all__ = [
    "ConnectionLostError",
    "ExecutionHandle",
    "ExecutionReport",
    "FrankaDriver",
    "FrankaState",
    "NotConnectedError",
    "RobotBusyError",
]
