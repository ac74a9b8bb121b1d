"""SimFranka: the default backend on pwkit.sim (Panda + Robotiq 2F-85)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("mujoco")

from pwkit.control import NotConnectedError, SimFranka, UnsafePlanError  # noqa: E402


@pytest.fixture(scope="module")
def robot():
    with SimFranka(seed=0) as r:
        yield r


def test_not_connected_errors_name_the_fix():
    r = SimFranka()
    with pytest.raises(NotConnectedError, match=r"SimFranka.state\(\): not connected; call connect\(\)"):
        r.state()


def test_ee_plan_tracks_and_reaches(robot):
    robot.move_to_joints([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0])
    T0 = robot.state().ee_pose
    plan = np.repeat(T0[None], 10, 0)
    plan[:, 0, 3] += np.linspace(0.01, 0.1, 10)
    plan[:, 2, 3] -= np.linspace(0.01, 0.1, 10)
    rep = robot.execute_ee_plan(plan, gripper=np.linspace(0.04, 0.4, 10))
    assert rep.n_sent == rep.n_references and not rep.stopped
    assert rep.max_ee_error < 0.02 and rep.final_ee_error < 0.005
    st = robot.state()
    np.testing.assert_allclose(st.ee_pose[:3, 3], plan[-1, :3, 3], atol=0.005)
    assert abs(st.gripper - 0.4) < 0.08
    robot.gripper_open()
    assert robot.state().gripper < 0.05


def test_unsafe_plan_refused_before_moving(robot):
    q_before = robot.state().q
    T = robot.state().ee_pose
    plan = np.repeat(T[None], 5, 0)
    plan[:, 2, 3] = -0.2  # below the table
    with pytest.raises(UnsafePlanError, match="outside the workspace box"):
        robot.execute_ee_plan(plan)
    np.testing.assert_allclose(robot.state().q, q_before, atol=1e-6)


def test_stop_mid_motion(robot):
    q0 = robot.state().q
    plan = q0 + np.outer(np.linspace(0, 0.5, 30)[1:], [1, 0, 0, 0, 0, 0, 0])
    robot.realtime = True
    try:
        h = robot.execute_joint_plan(plan, wait=False)
        time.sleep(0.6)
        robot.stop()
        rep = h.wait(timeout=10)
    finally:
        robot.realtime = False
    assert rep.stopped and 0 < rep.n_sent < rep.n_references
    robot.stop()  # idle: harmless
    q = robot.state().q
    assert 0.02 < q[0] - q0[0] < 0.45  # moved, but not to the end
    assert np.abs(robot.state().dq).max() < 0.05  # and holds still


def test_one_motion_at_a_time(robot):
    from pwkit.control import RobotBusyError

    q0 = robot.state().q
    plan = q0 + np.outer(np.linspace(0, 0.2, 11)[1:], [0, 0, 0, 0, 0, 0, 1.0])
    robot.realtime = True
    try:
        h = robot.execute_joint_plan(plan, wait=False)
        with pytest.raises(RobotBusyError, match="already running"):
            robot.execute_joint_plan(plan)
        h.wait(timeout=10)
    finally:
        robot.realtime = False
    np.testing.assert_allclose(robot.state().q[6], plan[-1, 6], atol=0.01)


REACH = np.array([0.0, 1.0, 0.0, -0.3, 0.0, 1.0, 0.785])  # leaning forward, the TCP inside the box


def test_stale_and_hand_built_trajectories_refused_on_the_simulator(robot):
    from pwkit.control import Trajectory, forward_kinematics

    robot.move_to_joints(REACH)
    q0 = robot.state().q
    stale = robot.prepare(q0 + np.outer(np.linspace(0, 0.1, 6)[1:], [1.0, 0, 0, 0, 0, 0, 0]), kind="joint")
    robot.move_to_joints(q0 + [0.3, 0, 0, 0, 0, 0, 0])  # the arm moves on; the prepared trajectory is now stale
    q1 = robot.state().q
    with pytest.raises(UnsafePlanError, match=r"stale trajectory: it starts 0\.(29|30)\d\d rad away"):
        robot.execute_trajectory(stale)
    # hand-built: joint 4 driven slowly past its datasheet limit (-0.0698 rad)
    K = 200
    q = np.tile(q1, (K, 1))
    q[:, 3] = np.linspace(q1[3], -0.02, K + 1)[1:]
    hand = Trajectory(0.01 * np.arange(1, K + 1), q, np.zeros((K, 7)), np.zeros(K), forward_kinematics(q), np.arange(K))
    with pytest.raises(UnsafePlanError, match=r"panda_joint4 = -0\.\d+ rad is outside the panda limits"):
        robot.execute_trajectory(hand)
    np.testing.assert_allclose(robot.state().q, q1, atol=1e-6)  # nothing moved


def test_recovery_from_outside_the_margin(robot):
    robot.move_to_joints(REACH)
    q_out = REACH.copy()
    q_out[3] = -0.08  # between the margin (-0.0898) and the hard limit (-0.0698)
    robot.env.set_joint_positions(np.r_[q_out, 0.0])
    robot.env.step(np.r_[q_out, 0.0], n_frames=20)
    assert -0.0898 < robot.state().q[3] < -0.0698
    with pytest.raises(UnsafePlanError, match=r"recover_into_limits\(\)"):
        robot.move_to_joints(REACH)
    with pytest.raises(UnsafePlanError, match=r"recover_into_limits\(\)"):
        robot.execute_ee_plan(robot.state().ee_pose[None])
    rep = robot.recover_into_limits(speed=0.1)
    assert rep.n_sent == rep.n_references and not rep.stopped
    q = robot.state().q
    assert q[3] < -0.0898 and abs(q[3] - (-0.0998)) < 0.005
    np.testing.assert_allclose(np.delete(q, 3), np.delete(q_out, 3), atol=0.01)  # only joint 4 moved
    assert robot.recover_into_limits() is None
    robot.move_to_joints(REACH)  # plans run again
    np.testing.assert_allclose(robot.state().q, REACH, atol=0.01)
