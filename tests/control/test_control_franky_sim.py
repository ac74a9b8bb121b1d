"""FrankyFranka against a real libfranka protocol peer: franky-sim (MuJoCo FR3) on loopback.

franky-sim has no safety reflexes, so these also show that pwkit's own checks refuse unsafe plans.
The tracking errors measured here are printed as JSON (run with ``-s`` to see them).
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

pytest.importorskip("franky", reason="franky-control is not installed (pip install franky-control==2.0.0)")
pytest.importorskip("franky_sim", reason="franky-sim is not installed (pip install franky-sim==1.0.4)")

from pwkit.control import (  # noqa: E402
    ConnectionLostError,
    FrankyFranka,
    NotConnectedError,
    UnsafePlanError,
)

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def robot(franky_sim):
    with FrankyFranka(franky_sim.host, realtime="ignore", settle_s=0.15) as r:
        yield r


def _wave(q0, steps=40, dt=0.05, amp=0.2):
    t = np.arange(1, steps + 1) * dt
    return q0 + np.outer(np.sin(np.pi * t / t[-1]) * amp, [1.0, 0.5, 0.0, 0.5, 0.0, 0.3, 0.0])


def test_address_is_required_and_nothing_connects_on_construction():
    with pytest.raises(TypeError):
        FrankyFranka()  # type: ignore[call-arg]
    r = FrankyFranka("192.0.2.1")  # TEST-NET: never contacted
    assert not r.is_connected
    with pytest.raises(NotConnectedError, match=r"connect\(\)"):
        r.state()


def test_reach_a_configuration(robot):
    rep = robot.move_to_joints(HOME)
    q = robot.state().q
    print(json.dumps({"franky_sim_move_to_joints": rep.summary()}))
    assert rep.n_sent == rep.n_references and not rep.stopped
    assert np.abs(q - HOME).max() < 0.01


def test_follow_a_20hz_plan_with_bounded_tracking_error(robot):
    robot.move_to_joints(HOME)
    plan = _wave(robot.state().q, steps=30)
    rep = robot.execute_joint_plan(plan, plan_dt=0.05)  # one target every 50 ms
    print(json.dumps({"franky_sim_20hz_joint_plan": rep.summary()}))
    assert rep.n_sent == rep.n_references
    assert 1 / rep.stream_dt >= 20
    assert rep.max_joint_error < 0.03, rep.summary()
    assert rep.max_ee_error < 0.01 and rep.final_joint_error < 0.01

    # the same through the end-effector path (IK per interpolated pose)
    T0 = robot.state().ee_pose
    ee = np.repeat(T0[None], 12, 0)
    ee[:, 1, 3] += np.linspace(0.005, 0.06, 12)
    rep = robot.execute_ee_plan(ee, plan_dt=0.05)
    print(json.dumps({"franky_sim_20hz_ee_plan": rep.summary()}))
    assert rep.max_ee_error < 0.01 and rep.final_ee_error < 0.005
    np.testing.assert_allclose(robot.state().ee_pose[:3, 3], ee[-1, :3, 3], atol=0.005)


def test_out_of_workspace_plan_refused_and_nothing_moves(robot):
    q_before = robot.state().q
    T = robot.state().ee_pose
    plan = np.repeat(T[None], 10, 0)
    plan[:, 0, 3] = np.linspace(T[0, 3], 1.2, 10)  # 35 cm past the box's front face
    with pytest.raises(UnsafePlanError, match="outside the workspace box"):
        robot.execute_ee_plan(plan)
    time.sleep(0.2)
    assert np.abs(robot.state().q - q_before).max() < 2e-3


def test_stop_mid_motion(robot):
    robot.move_to_joints(HOME)
    q0 = robot.state().q
    plan = q0 + np.outer(np.linspace(0, 0.6, 41)[1:], [1.0, 0, 0, 0, 0, 0, 0])  # 4 s
    midway = threading.Event()
    h = robot.execute_joint_plan(plan, wait=False, on_step=lambda k, q: k >= 8 and midway.set())
    assert midway.wait(timeout=30)
    t = time.perf_counter()
    robot.stop()
    rep = h.wait(timeout=10)
    print(json.dumps({"franky_sim_stop_latency_s": round(time.perf_counter() - t, 3)}))
    assert rep.stopped and 0 < rep.n_sent < rep.n_references
    time.sleep(0.3)
    st = robot.state()
    assert 0.02 < st.q[0] - q0[0] < 0.5
    assert np.abs(st.dq).max() < 0.05


def test_lost_connection_is_an_error(franky_sim_disposable):
    r = FrankyFranka(franky_sim_disposable.host, realtime="ignore").connect()
    q0 = r.state().q
    midway = threading.Event()
    h = r.execute_joint_plan(_wave(q0, steps=60), plan_dt=0.05, wait=False, on_step=lambda k, q: k >= 5 and midway.set())
    assert midway.wait(timeout=30)
    franky_sim_disposable.kill()
    with pytest.raises(ConnectionLostError, match="lost the robot at"):
        h.wait(timeout=20)
    with pytest.raises(NotConnectedError):
        r.state()


def test_cannot_connect_is_an_error(franky_sim_disposable):
    franky_sim_disposable.kill()
    with pytest.raises(ConnectionLostError, match="cannot connect"):
        FrankyFranka(franky_sim_disposable.host, realtime="ignore").connect()


def test_kinematics_agree_with_the_robots_own_pose(robot):
    """pwkit's flange FK equals libfranka's O_T_EE with the hand's F_T_EE removed."""
    from pwkit.control import forward_kinematics

    s = robot._robot.state
    O_T_EE, F_T_EE = np.asarray(s.O_T_EE.matrix), np.asarray(s.F_T_EE.matrix)
    np.testing.assert_allclose(forward_kinematics(robot.state().q, ee_frame="link8"),
                               O_T_EE @ np.linalg.inv(F_T_EE), atol=1e-4)  # fmt: skip


def test_gripper_moves_the_franka_hand(robot):
    robot.gripper_move(0.4)  # half closed: 4 cm
    assert abs(robot._hand.width - 0.04) < 0.005
    robot.gripper_open()
    assert robot._hand.width > 0.07 and robot.state().gripper == 0.0


def test_stale_trajectory_refused_and_recovery_on_franky_sim(robot):
    """The stream check and the slow recovery on the libfranka-protocol backend: joint 7 is put
    just inside the normal margin, then a stricter margin (0.3 rad) leaves it outside: plans are
    refused naming the recovery, and recover_into_limits() brings it back slowly."""
    from pwkit.control import ExecutionConfig

    robot.move_to_joints(HOME)
    stale = robot.prepare(HOME + np.outer(np.linspace(0, 0.05, 6)[1:], [1.0, 0, 0, 0, 0, 0, 0]), kind="joint")
    q7 = HOME.copy()
    q7[6] = 2.85  # FR3 joint 7 hard limit 3.0159
    robot.move_to_joints(q7)
    with pytest.raises(UnsafePlanError, match=r"stale trajectory: it starts \d\.\d+ rad away"):
        robot.execute_trajectory(stale)
    cfg = robot.config
    robot.config = ExecutionConfig(position_margin=0.3)  # joint 7 allowed up to 2.7159 now
    try:
        with pytest.raises(UnsafePlanError, match=r"panda_joint7 = 2.8\d+ rad.*recover_into_limits\(\)"):
            robot.move_to_joints(HOME)
        rep = robot.recover_into_limits(speed=0.15)
        print(json.dumps({"franky_sim_recover_into_limits": rep.summary()}))
        time.sleep(0.2)
        q = robot.state().q
        assert q[6] < 3.0159 - 0.3 + 0.005 and rep.n_sent == rep.n_references
        np.testing.assert_allclose(q[:6], q7[:6], atol=0.01)
        assert robot.recover_into_limits() is None  # inside now: nothing to do
    finally:
        robot.config = cfg
    robot.move_to_joints(HOME)
    assert np.abs(robot.state().q - HOME).max() < 0.01
