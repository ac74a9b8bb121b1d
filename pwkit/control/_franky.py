"""`FrankyFranka`: the driver on franky-control (libfranka 0.21, FR3 protocol).

Conventions: as :mod:`pwkit.control._driver`. Execution streams the dense joint reference into
franky's joint-impedance tracking controller (client-side joint impedance at 1 kHz with a
reference updated at the stream rate, at least 20 Hz, with velocity feed-forward), the
Deoxys-style control the PointWorld paper used. The stream is paced by the robot's own clock
(``RobotState.time``), which on a real arm is real time. The Franka Hand (if present) stands in for the Robotiq: its width is
mapped linearly from ``finger_joint`` (0 rad = 0.08 m open, 0.8 rad = closed).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Literal

import numpy as np

from pwkit.control._driver import ConnectionLostError, FrankaDriver
from pwkit.control._optional import require_package
from pwkit.control._safety import (
    FINGER_CLOSED,
    FR3_LIMITS,
    ExecutionConfig,
    Trajectory,
    check_number,
)
from pwkit.errors import ConfigError

#: libfranka's joint impedance example gains (Nm/rad): stiff shoulder, soft wrist.
DEFAULT_STIFFNESS = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
HAND_MAX_WIDTH = 0.08
#: The stiffest joint impedance accepted (Nm/rad): libfranka's examples stay at or below 600.
MAX_STIFFNESS = 1500.0


def _seconds(t) -> float:
    """libfranka's state time (a franky ``Duration``) in seconds."""
    return float(t.to_sec()) if hasattr(t, "to_sec") else float(t)


class FrankyFranka(FrankaDriver):
    """A Franka Research 3 through franky-control.

    Args:
        address: the robot's FCI address (required; e.g. ``"172.16.0.2"``, or ``"127.0.0.1"``
            for franky-sim).
        realtime: ``"enforce"`` (a real robot: PREEMPT_RT kernel) or ``"ignore"`` (simulators).
        gripper: ``"franka_hand"`` to drive the Franka Hand, ``None`` for no gripper.
        stiffness: joint impedance stiffness (7,), Nm/rad; damping is critical.
        settle_s: seconds the final reference is held (and tracked) before the controller stops.
        config: execution settings; plan_dt: default seconds between plan targets.
    """

    limits = FR3_LIMITS
    backend = "franky"

    def __init__(self, address: str, *, realtime: Literal["enforce", "ignore"] = "enforce",
                 gripper: Literal["franka_hand"] | None = "franka_hand",
                 stiffness=DEFAULT_STIFFNESS, settle_s: float = 0.3,
                 config: ExecutionConfig | None = None, plan_dt: float = 0.1) -> None:  # fmt: skip
        super().__init__(config=config, plan_dt=plan_dt)
        if not isinstance(address, str) or not address:
            raise ConfigError(f"address: expected the robot's FCI host name or IP, got {address!r}")
        if realtime not in ("enforce", "ignore"):
            raise ConfigError(f"realtime {realtime!r} unknown; choose from ['enforce', 'ignore']")
        if gripper not in ("franka_hand", None):
            raise ConfigError(f"gripper {gripper!r} unknown; choose from ['franka_hand', None]")
        self.address, self.realtime, self.gripper_kind = address, realtime, gripper
        try:
            self.stiffness = np.asarray(stiffness, float)
        except (TypeError, ValueError):
            raise ConfigError(f"stiffness: expected 7 numbers (Nm/rad), got {stiffness!r}") from None
        if self.stiffness.shape != (7,) or not np.all(np.isfinite(self.stiffness)) or np.any(self.stiffness <= 0) \
                or np.any(self.stiffness > MAX_STIFFNESS):
            raise ConfigError(f"stiffness: expected 7 finite values with 0 < stiffness <= {MAX_STIFFNESS} Nm/rad, "
                              f"got {stiffness!r}")  # fmt: skip
        self.settle_s = check_number("settle_s", settle_s, 0.0, 10.0, unit="s")
        self._robot = None
        self._hand = None
        self._tracker = None
        self._finger = 0.0
        self._lock = threading.RLock()

    # -- hooks -------------------------------------------------------------------------------
    def _connect(self) -> None:
        franky = require_package("franky", what="FrankyFranka")
        rt = franky.RealtimeConfig.Enforce if self.realtime == "enforce" else franky.RealtimeConfig.Ignore
        try:
            robot = franky.Robot(self.address, realtime_config=rt)
            if robot.has_errors:
                robot.recover_from_errors()
            hand = franky.Gripper(self.address) if self.gripper_kind == "franka_hand" else None
        except Exception as e:  # franky raises NetworkException / IncompatibleVersionException ...
            raise ConnectionLostError(
                f"FrankyFranka: cannot connect to the robot at {self.address!r}: {e} "
                "(is the FCI enabled and the address right? for franky-sim start "
                "`franky-sim -s mujoco --hostname 127.0.0.1` and pass realtime='ignore')"
            ) from e
        self._franky, self._robot, self._hand = franky, robot, hand
        if hand is not None:
            self._finger = FINGER_CLOSED * (1 - float(np.clip(hand.width / HAND_MAX_WIDTH, 0, 1)))

    def _disconnect(self) -> None:
        self._robot = None
        self._hand = None

    def _lost(self, call: str, e: BaseException) -> ConnectionLostError:
        self._connected = False
        self._robot = None
        return ConnectionLostError(
            f"FrankyFranka.{call}(): lost the robot at {self.address!r}: {e}; check the robot "
            "(errors, E-stop, network), then connect() again"
        )

    def _read_state(self):
        try:
            js = self._robot.current_joint_state
            q, dq = np.asarray(js.position, float), np.asarray(js.velocity, float)
        except Exception as e:
            raise self._lost("state", e) from e
        return q, dq, self._finger, time.monotonic()

    def _halt(self) -> None:
        pass  # the streaming loop ends the tracker; idle robots already hold still

    def _stream(self, traj: Trajectory, measured: Callable[[int, np.ndarray], bool]) -> None:
        franky = self._franky
        robot = self._robot
        step = 0
        try:
            tracker = franky.JointImpedanceTracker(
                robot, stiffness=self.stiffness,
                lower_joint_limits=np.asarray(self.limits.lower), upper_joint_limits=np.asarray(self.limits.upper),
            )  # fmt: skip
            t0 = _seconds(robot.state.time)
        except Exception as e:
            raise self._lost("execute", e) from e

        def wait_until(t_rel: float):
            """Block until the robot's clock reaches ``t_rel`` s after the start (the reference is
            paced by the robot's clock: on a real arm that is the wall clock, and a simulator
            that runs slower than real time is followed, not outrun)."""
            last, t_wall = None, time.monotonic()
            while True:
                if not robot.is_in_control:
                    raise RuntimeError("the joint impedance controller stopped (robot error or connection lost)")
                st = robot.state
                now = _seconds(st.time) - t0
                if now >= t_rel - 1e-4:
                    return st
                if now != last:
                    last, t_wall = now, time.monotonic()
                elif time.monotonic() - t_wall > 2.0:
                    raise RuntimeError("no robot state for 2 s")
                time.sleep(min(0.5 * (t_rel - now), 0.004))

        g_sent = self._finger
        err: BaseException | None = None
        try:
            tracker.set_target(traj.q[0], traj.dq[0])
            for k in range(len(traj)):
                step = k
                st = wait_until(float(traj.times[k]))
                if not measured(k, np.asarray(st.q, float)):  # reference k should be reached now
                    break
                if k + 1 < len(traj):
                    tracker.set_target(traj.q[k + 1], traj.dq[k + 1])
                    g = float(traj.gripper[k + 1])
                    if self._hand is not None and abs(g - g_sent) > 0.05:
                        self._hand.move_async(HAND_MAX_WIDTH * (1 - g / FINGER_CLOSED), 0.05)
                        g_sent = self._finger = g
            else:
                tracker.set_target(traj.q[-1])  # hold the final reference while the arm settles
                wait_until(float(traj.times[-1]) + self.settle_s)
        except Exception as e:
            err = e
        try:
            tracker.stop()
        except Exception as e:
            err = err or e
        if err is not None:
            raise self._lost("execute", RuntimeError(f"at reference {step} of {len(traj)}: {err}")) from err

    def _gripper(self, finger_joint: float, wait: bool) -> None:
        if self._hand is None:
            raise ConfigError("FrankyFranka: no gripper configured (gripper=None)")
        width = HAND_MAX_WIDTH * (1 - finger_joint / FINGER_CLOSED)
        try:
            if wait:
                self._hand.move(width, 0.05)
            else:
                self._hand.move_async(width, 0.05)
        except Exception as e:
            raise self._lost("gripper_move", e) from e
        self._finger = finger_joint


__all__ = ["DEFAULT_STIFFNESS", "MAX_STIFFNESS", "FrankyFranka"]
