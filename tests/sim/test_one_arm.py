"""One arm: every consumer puts the DROID tool frame at the same point and orientation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.robot import DROID_T_LINK8_TCP, PANDA_HOME, IKSolver, franka_robotiq_2f85, tool_pose


@pytest.fixture(scope="module")
def qs():
    rng = np.random.default_rng(11)
    q = np.array(PANDA_HOME) + rng.uniform(-0.4, 0.4, (5, 7))
    return np.concatenate([q, rng.uniform(0, 0.8, (5, 1))], -1)


def test_every_consumer_agrees_on_the_tool_frame(qs, fresh_env):
    from pwkit.control import forward_kinematics

    emb = franka_robotiq_2f85()
    ref = emb.link_pose(qs, "panda_link8") @ DROID_T_LINK8_TCP
    np.testing.assert_allclose(tool_pose(qs), ref, atol=1e-9)  # pwkit.robot
    np.testing.assert_allclose(IKSolver().fk(torch.tensor(qs)).numpy(), ref, atol=1e-9)  # plan (MPPI)
    np.testing.assert_allclose(forward_kinematics(qs), ref, atol=1e-9)  # control (execution)
    for q, T in zip(qs, ref, strict=True):  # sim (skills, oracle)
        fresh_env.set_joint_positions(q)
        np.testing.assert_allclose(fresh_env.tcp_pose(), T, atol=1e-6)


def test_one_ik_serves_planning_execution_and_the_simulator(qs, fresh_env):
    from pwkit.control import PANDA_LIMITS, solve_ik

    target = tool_pose(qs[0])
    start = np.array([*PANDA_HOME, 0.0])
    batched = IKSolver().solve(target, start, iters=100)
    assert bool(batched.reachable)
    r = solve_ik(target, start[:7], lower=np.asarray(PANDA_LIMITS.lower), upper=np.asarray(PANDA_LIMITS.upper))
    assert r.position_error < 1e-4 and r.rotation_error < 1e-3
    q_sim, err = fresh_env.solve_ik(target, q_init=start[:7])
    assert err < 1e-4
    for q in (batched.q.numpy()[:7], r.q, q_sim):
        np.testing.assert_allclose(tool_pose(q)[:3, 3], target[:3, 3], atol=5e-4)
