"""Every path that streams to a backend is checked right before streaming: shapes, finite values,
joint limits with margin, velocities and accelerations at the trajectory's period, and a start
that matches the measured state (stale trajectories are refused). An arm outside its margin can
be moved only by the slow ``recover_into_limits()``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pwkit.control import (
    PANDA_LIMITS,
    RECOVERY_MAX_SPEED,
    ExecutionConfig,
    FrankaDriver,
    Trajectory,
    UnsafePlanError,
    forward_kinematics,
    recovery_trajectory,
    validate_trajectory,
)
from pwkit.errors import ConfigError, ShapeError

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: leaning forward, elbow almost straight (the TCP at about (0.68, 0, 0.43) m, inside the box)
REACH = np.array([0.0, 1.0, 0.0, -0.3, 0.0, 1.0, 0.785])
CFG = ExecutionConfig()


class FakeArm(FrankaDriver):
    """A driver whose arm jumps to every streamed reference (records what it was sent)."""

    limits = PANDA_LIMITS
    backend = "fake"

    def __init__(self, q=HOME, **kw):
        super().__init__(**kw)
        self.q = np.array(q, float)
        self.streamed: list[np.ndarray] = []

    def _connect(self):
        pass

    def _disconnect(self):
        pass

    def _read_state(self):
        return self.q.copy(), np.zeros(7), 0.0, 0.0

    def _stream(self, traj, measured):
        for k in range(len(traj)):
            self.streamed.append(traj.q[k].copy())
            self.q = traj.q[k].copy()
            if not measured(k, self.q):
                return

    def _halt(self):
        pass

    def _gripper(self, finger_joint, wait):
        pass


def hand_built(q0, q, dt=0.01) -> Trajectory:
    """A trajectory built by hand (no prepare()), streaming ``q`` (K, 7) every ``dt`` s."""
    q = np.asarray(q, float)
    K = len(q)
    dq = np.gradient(np.concatenate([np.asarray(q0)[None], q]), dt, axis=0)[1:]
    return Trajectory(dt * np.arange(1, K + 1), q, dq, np.zeros(K), forward_kinematics(q), np.arange(K))


def ramp(q0, joint, delta, duration, dt=0.01):
    """A smooth (minimum-jerk) move of one joint by ``delta`` rad over ``duration`` s."""
    K = int(round(duration / dt))
    s = np.arange(1, K + 1) / K
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    q = np.tile(np.asarray(q0, float), (K, 1))
    q[:, joint] += h * delta
    return q


@pytest.fixture()
def arm():
    with FakeArm() as a:
        yield a


# -- hand-built and stale trajectories -----------------------------------------------------------


def test_a_gentle_hand_built_trajectory_streams(arm):
    rep = arm.execute_trajectory(hand_built(HOME, ramp(HOME, 0, 0.1, 1.0)))
    assert rep.n_sent == rep.n_references == 100
    assert arm.q[0] == pytest.approx(0.1)


def test_hand_built_trajectory_past_the_joint4_limit_refused(arm):
    # joint 4's datasheet upper limit is -0.0698 rad; this one drives it to -0.03 (slowly)
    q0 = HOME.copy()
    q0[3] = -0.2
    arm.q = q0.copy()
    q = ramp(q0, 3, 0.17, 2.0)
    with pytest.raises(UnsafePlanError, match=r"panda_joint4 = -0\.\d+ rad is outside the panda limits \[-3.0518, -0.0898\]"):
        arm.execute_trajectory(hand_built(q0, q))
    assert arm.streamed == []


def test_stale_trajectory_refused_saying_by_how_much(arm):
    traj = arm.prepare(ramp(HOME, 0, 0.2, 1.0, dt=0.1), kind="joint")
    arm.execute_trajectory(traj)  # fine once
    n = len(arm.streamed)
    # the arm is now 0.2 rad further on joint 1: streaming the same trajectory again would jump back
    with pytest.raises(UnsafePlanError, match=r"stale trajectory: it starts 0.2000 rad away .*\(panda_joint1: trajectory 0.0000 rad, arm 0.2000 rad"):
        arm.execute_trajectory(traj)
    assert len(arm.streamed) == n


def test_hand_built_trajectory_that_does_not_start_at_the_arm_refused(arm):
    q = ramp(HOME, 1, 0.3, 1.0) + [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3]  # joint 7 jumps 0.3 rad at once
    with pytest.raises(UnsafePlanError, match=r"reference 0 .*panda_joint7 would move at 30.000 rad/s"):
        arm.execute_trajectory(hand_built(HOME, q))
    assert arm.streamed == []


def test_too_fast_trajectory_refused(arm):
    q = ramp(HOME, 0, 1.5, 1.0)  # peak 2.8 rad/s, above 0.5 x 2.175
    with pytest.raises(UnsafePlanError, match=r"panda_joint1 would move at \d\.\d+ rad/s, above 1.087 rad/s"):
        arm.execute_trajectory(hand_built(HOME, q))
    assert arm.streamed == []


def test_too_abrupt_trajectory_refused_by_the_acceleration_limit(arm):
    # constant 1 rad/s on joint 2 from the first reference: from rest in one 0.1 s window
    q = np.tile(HOME, (50, 1))
    q[:, 1] += 0.01 * np.arange(1, 51)
    with pytest.raises(UnsafePlanError, match=r"panda_joint2 would accelerate at 10.00 rad/s\^2 \(over 0.1 s\), above 7.50"):
        arm.execute_trajectory(hand_built(HOME, q))
    assert arm.streamed == []


def test_reference_velocities_and_values_checked(arm):
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0))
    tr.dq[10, 2] = 5.0  # a feed-forward velocity nobody could follow
    with pytest.raises(UnsafePlanError, match=r"reference 10 .*dq of panda_joint3 = 5.000 rad/s"):
        arm.execute_trajectory(tr)
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0))
    tr.q[5, 4] = math.nan
    with pytest.raises(UnsafePlanError, match=r"trajectory.q: contains NaN or inf \(reference 5\)"):
        arm.execute_trajectory(tr)
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0))
    tr.times[3] += 0.5
    with pytest.raises(UnsafePlanError, match=r"expected one reference every 0.01 s, but times\[3\]"):
        arm.execute_trajectory(tr)
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0, dt=0.2), dt=0.2)
    with pytest.raises(UnsafePlanError, match=r"stream period 0.2 s outside \[0.001, 0.05\] s"):
        arm.execute_trajectory(tr)
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0))
    tr.gripper[:] = 2.0
    with pytest.raises(UnsafePlanError, match="finger_joint 2.0 outside"):
        arm.execute_trajectory(tr)
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0))
    tr.q = tr.q[:, :6]
    with pytest.raises(ShapeError, match=r"trajectory.q: expected shape \(100, 7\)"):
        arm.execute_trajectory(tr)
    with pytest.raises(ShapeError, match="expected a Trajectory"):
        arm.execute_trajectory(np.zeros((10, 7)))
    assert arm.streamed == []


def test_the_check_runs_inside_every_backends_stream():
    """A backend's _stream is wrapped when the class is created: even a direct call is checked
    against freshly read joints (the single choke point)."""
    arm = FakeArm().connect()
    assert getattr(type(arm)._stream, "_pwkit_checked", False)
    from pwkit.control import SimFranka

    assert getattr(SimFranka._stream, "_pwkit_checked", False)
    import pwkit.control._franky as franky_mod

    assert getattr(franky_mod.FrankyFranka._stream, "_pwkit_checked", False)
    bad = hand_built(HOME, ramp(HOME, 0, 1.5, 1.0))
    with pytest.raises(UnsafePlanError, match="would move at"):
        arm._stream(bad, lambda k, q: True)
    assert arm.streamed == []

    class Sub(FakeArm):  # a subclass overriding _stream is wrapped too
        def _stream(self, traj, measured):
            self.streamed.append("raw")

    s = Sub().connect()
    with pytest.raises(UnsafePlanError):
        s._stream(bad, lambda k, q: True)
    assert s.streamed == []


def test_wait_false_refuses_synchronously(arm):
    with pytest.raises(UnsafePlanError, match="would move at"):
        arm.execute_trajectory(hand_built(HOME, ramp(HOME, 0, 1.5, 1.0)), wait=False)
    # the motion lock was released: a good one runs
    arm.execute_trajectory(hand_built(HOME, ramp(HOME, 0, 0.1, 1.0)), wait=False).wait(5)
    assert arm.q[0] == pytest.approx(0.1)


def test_prepared_plans_pass_the_stream_check():
    q_plan = ramp(HOME, 0, 0.3, 2.0, dt=0.1)
    from pwkit.control import prepare_joint_plan

    tr = prepare_joint_plan(q_plan, q_start=HOME, gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=CFG)
    validate_trajectory(tr, q_now=HOME, limits=PANDA_LIMITS, config=CFG)
    np.testing.assert_allclose(tr.q_start, HOME)
    # drift within start_tolerance_rad is accepted, more is stale
    validate_trajectory(tr, q_now=HOME + 0.009, limits=PANDA_LIMITS, config=CFG)
    with pytest.raises(UnsafePlanError, match="stale"):
        validate_trajectory(tr, q_now=HOME + 0.02, limits=PANDA_LIMITS, config=CFG)


# -- outside the margin: only the recovery moves the arm -----------------------------------------


def _outside(arm, joint=3, value=-0.08):
    """Put joint 4 between its margin (-0.0898) and its hard limit (-0.0698)."""
    q = REACH.copy()
    q[joint] = value
    arm.q = q
    return q


def test_plans_starting_outside_the_margin_name_the_recovery(arm):
    q = _outside(arm)
    with pytest.raises(UnsafePlanError, match=r"outside its position limits less the 0.02 rad margin: panda_joint4 = -0.0800 rad.*recover_into_limits\(\)"):
        arm.execute_joint_plan(np.tile(q, (3, 1)))
    with pytest.raises(UnsafePlanError, match=r"recover_into_limits\(\)"):
        arm.move_to_joints(REACH)
    with pytest.raises(UnsafePlanError, match=r"recover_into_limits\(\)"):
        arm.execute_ee_plan(forward_kinematics(q)[None])
    with pytest.raises(UnsafePlanError, match=r"recover_into_limits\(\)"):
        arm.execute_trajectory(hand_built(q, np.tile(q, (5, 1))))
    assert arm.streamed == []


def test_recovery_brings_the_arm_back_slowly_then_plans_run(arm):
    q0 = _outside(arm)
    rep = arm.recover_into_limits(speed=0.1)
    assert rep.n_sent == rep.n_references > 0
    path = np.array(arm.streamed)
    assert path[-1, 3] == pytest.approx(-0.0698 - 0.02 - 0.01)  # 1 cm inside the margin
    np.testing.assert_array_equal(np.delete(path, 3, axis=1), np.tile(np.delete(q0, 3), (len(path), 1)))
    speed = np.abs(np.diff(np.concatenate([q0[None], path]), axis=0)).max() / 0.01
    assert speed <= 0.1 + 1e-6
    assert np.all(np.diff(path[:, 3]) <= 1e-12)  # only inward
    assert arm.recover_into_limits() is None  # already inside: nothing moves
    arm.move_to_joints(REACH)
    np.testing.assert_allclose(arm.q, REACH)


def test_recovery_refuses_outside_the_hard_limits_and_bad_speeds(arm):
    _outside(arm, value=-0.05)  # beyond the hard limit -0.0698
    with pytest.raises(UnsafePlanError, match="outside the panda hard limits.*Franka Desk"):
        arm.recover_into_limits()
    _outside(arm)
    for bad in (0.0, -0.1, math.nan, math.inf, RECOVERY_MAX_SPEED * 2):
        with pytest.raises(ConfigError, match=r"speed: expected a finite number with 0 < speed <= 0.25 rad/s"):
            arm.recover_into_limits(speed=bad)
    assert arm.streamed == []


def test_recovery_rules_hold_for_hand_made_recovery_trajectories(arm):
    q0 = _outside(arm)
    good = recovery_trajectory(q0, 0.0, limits=PANDA_LIMITS, config=CFG, speed=0.2)
    # moving a joint that is inside its limits is refused
    bad = dataclasses.replace(good, q=good.q.copy())
    bad.q[:, 0] += np.linspace(0, 0.01, len(bad))
    with pytest.raises(UnsafePlanError, match="panda_joint1 is inside its limits and would move"):
        arm.execute_trajectory(bad)
    # moving outward is refused
    bad = dataclasses.replace(good, q=np.tile(q0, (len(good), 1)))
    bad.q[:, 3] += np.linspace(0, 0.005, len(bad))
    with pytest.raises(UnsafePlanError, match="farther outside"):
        arm.execute_trajectory(bad)
    # fast is refused (the recovery limit is 0.25 rad/s)
    fast = dataclasses.replace(good, q=good.q.copy(), times=good.times / 4)
    with pytest.raises(UnsafePlanError, match=r"stream period|recovery speed limit"):
        arm.execute_trajectory(fast)
    # a recovery that does not end inside is refused
    short = dataclasses.replace(good, q=good.q[:5], dq=good.dq[:5], times=good.times[:5], gripper=good.gripper[:5],
                                ee=good.ee[:5], plan_index=good.plan_index[:5])  # fmt: skip
    with pytest.raises(UnsafePlanError, match="still outside"):
        arm.execute_trajectory(short)
    # a recovery trajectory must carry its start
    with pytest.raises(ShapeError, match="q_start"):
        arm.execute_trajectory(dataclasses.replace(good, q_start=None))
    assert arm.streamed == []
    arm.execute_trajectory(good)
    assert arm.q[3] < -0.0898


def test_what_is_checked_is_what_streams():
    """Editing a trajectory after the check (e.g. from another thread while wait=False starts)
    cannot change what streams: the backend gets a read-only copy of what was checked."""
    seen = []

    class Peek(FakeArm):
        def _stream(self, traj, measured):
            seen.append(traj)
            assert not traj.q.flags.writeable
            super()._stream(traj, measured)

    arm = Peek().connect()
    tr = hand_built(HOME, ramp(HOME, 0, 0.1, 1.0))
    arm.execute_trajectory(tr)
    assert seen[0] is not tr
    np.testing.assert_array_equal(seen[0].q, tr.q)
