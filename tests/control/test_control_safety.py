"""Plan checking and densifying: workspace box, 5 mm / 1 degree interpolation, IK, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pwkit.control import (
    FR3_LIMITS,
    PANDA_LIMITS,
    ExecutionConfig,
    UnsafePlanError,
    WorkspaceBox,
    forward_kinematics,
    prepare_ee_plan,
    prepare_joint_plan,
    solve_ik,
)
from pwkit.control._kinematics import rotation_error
from pwkit.errors import ConfigError, ShapeError
from pwkit.robot import PANDA_HOME

HOME = np.array(PANDA_HOME)
CFG = ExecutionConfig()


def _line_plan(T0, dx, dz, steps):
    plan = np.repeat(T0[None], steps, 0)
    s = np.arange(1, steps + 1) / steps
    plan[:, 0, 3] += dx * s
    plan[:, 2, 3] += dz * s
    return plan


def test_fk_matches_pwkit_robot_flange():
    from pwkit.robot import franka_robotiq_2f85

    emb = franka_robotiq_2f85()
    lo, hi = emb.joint_limits
    q = np.random.default_rng(0).uniform(lo, hi, (16, 8))
    np.testing.assert_allclose(forward_kinematics(q, ee_frame="link8"), emb.link_pose(q, "panda_link8"), atol=1e-6)


def test_ik_reaches_reachable_pose_and_respects_limits():
    rng = np.random.default_rng(1)
    lo, hi = np.array(PANDA_LIMITS.lower), np.array(PANDA_LIMITS.upper)
    for _ in range(5):
        q_true = HOME + rng.uniform(-0.3, 0.3, 7)
        r = solve_ik(forward_kinematics(q_true), HOME, lower=lo, upper=hi)
        assert r.position_error < 1e-3 and r.rotation_error < 1e-2
        assert np.all(r.q >= lo) and np.all(r.q <= hi)


def test_ee_plan_is_interpolated_within_5mm_and_1deg():
    T0 = forward_kinematics(HOME)
    plan = _line_plan(T0, 0.12, -0.1, 10)
    # add a 20 degree yaw over the plan
    for k in range(10):
        a = math.radians(20) * (k + 1) / 10
        Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        plan[k, :3, :3] = Rz @ T0[:3, :3]
    tr = prepare_ee_plan(plan, q_start=HOME, gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=CFG)
    ee = np.concatenate([T0[None], tr.ee])
    step = np.linalg.norm(np.diff(ee[:, :3, 3], axis=0), axis=1)
    ang = [np.linalg.norm(rotation_error(ee[i + 1, :3, :3], ee[i, :3, :3])) for i in range(len(tr))]
    assert step.max() <= 0.005 + 1e-4
    assert max(ang) <= math.radians(1) + 1e-3
    assert 1 / tr.dt >= 20 - 1e-9
    # every interpolated pose was solved: the IK'd joints reproduce the plan's targets
    np.testing.assert_allclose(tr.ee[tr.plan_index == 9][-1][:3, 3], plan[-1, :3, 3], atol=2e-3)
    assert tr.n_clipped == 0


def test_ee_targets_slightly_outside_the_box_are_clipped_far_ones_refused():
    T0 = forward_kinematics(HOME)
    box = WorkspaceBox(lower=(0.15, -0.6, 0.35), upper=(0.85, 0.6, 0.8))
    cfg = ExecutionConfig(workspace=box, clip_tolerance=0.02)
    plan = _line_plan(T0, 0.0, 0.34 - T0[2, 3], 5)  # ends at z = 0.34: 1 cm below the box
    tr = prepare_ee_plan(plan, q_start=HOME, gripper_start=0.0, plan_dt=0.2, limits=PANDA_LIMITS, config=cfg)
    assert tr.n_clipped >= 1 and 0.009 < tr.max_clip_m < 0.011
    assert tr.ee[:, 2, 3].min() >= 0.35 - 2e-3
    far = _line_plan(T0, 0.0, -0.3, 5)
    with pytest.raises(UnsafePlanError, match=r"plan step \d: target .* outside the workspace box"):
        prepare_ee_plan(far, q_start=HOME, gripper_start=0.0, plan_dt=0.2, limits=PANDA_LIMITS, config=cfg)


def test_joint_plan_refusals_name_step_joint_and_limit():
    far = np.tile(HOME, (3, 1))
    far[:, 3] = -0.01  # joint 4 above its upper limit -0.0698
    with pytest.raises(UnsafePlanError, match=r"plan step 0: panda_joint4 = -0.0100 rad is outside the panda limits"):
        prepare_joint_plan(far, q_start=HOME, gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=CFG)
    fast = np.tile(HOME, (2, 1))
    fast[:, 0] += 0.5  # 0.5 rad in 0.1 s
    with pytest.raises(UnsafePlanError, match=r"panda_joint1 would move at 5.000 rad/s, above 1.087 rad/s"):
        prepare_joint_plan(fast, q_start=HOME, gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=CFG)
    # FR3 is tighter on joint 6: PANDA_HOME's 1.571 is fine, 0.3 is not
    low6 = np.tile(HOME, (1, 1))
    low6[0, 5] = 0.3
    with pytest.raises(UnsafePlanError, match="panda_joint6 .* fr3 limits"):
        prepare_joint_plan(low6, q_start=HOME, gripper_start=0.0, plan_dt=0.1, limits=FR3_LIMITS, config=CFG)


def test_joint_plan_dense_steps_within_5mm_and_1deg():
    q = np.tile(HOME, (5, 1))
    q[:, 0] += np.linspace(0.1, 0.5, 5)  # a base swing: a curved Cartesian path
    q[:, 3] += np.linspace(0.05, 0.25, 5)
    tr = prepare_joint_plan(q, q_start=HOME, gripper_start=0.0, plan_dt=0.4, limits=PANDA_LIMITS, config=CFG)
    ee = np.concatenate([forward_kinematics(HOME)[None], tr.ee])
    assert np.linalg.norm(np.diff(ee[:, :3, 3], axis=0), axis=1).max() <= 0.005 + 1e-6
    assert np.abs(np.diff(np.concatenate([HOME[None], tr.q]), axis=0)).max() <= math.radians(1) + 1e-9
    np.testing.assert_allclose(tr.q[-1], q[-1])


def test_joint_plan_leaving_the_workspace_is_refused():
    q = np.tile(HOME, (20, 1))
    q[:, 3] += np.linspace(0.05, 1.0, 20)  # elbow stretches: the gripper rises above the box top
    with pytest.raises(UnsafePlanError, match="outside the workspace box"):
        prepare_joint_plan(q, q_start=HOME, gripper_start=0.0, plan_dt=0.2, limits=PANDA_LIMITS, config=CFG)


def test_unreachable_pose_refused():
    T = forward_kinematics(HOME)
    T[:3, 3] = [0.84, 0.55, 0.79]  # inside the box, beyond the arm's reach
    cfg = ExecutionConfig(velocity_scale=1.0)
    with pytest.raises(UnsafePlanError, match="not reachable"):
        prepare_ee_plan(T[None], q_start=HOME, gripper_start=0.0, plan_dt=10.0, limits=PANDA_LIMITS, config=cfg)


def test_bad_inputs():
    with pytest.raises(ShapeError, match=r"expected shape \(T, 7\) or \(T, 8\)"):
        prepare_joint_plan(np.zeros((3, 6)), q_start=HOME, gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=CFG)
    with pytest.raises(ConfigError, match="velocity_scale"):
        ExecutionConfig(velocity_scale=1.5)
    with pytest.raises(ConfigError, match="lower"):
        WorkspaceBox(lower=(1, 0, 0), upper=(0, 1, 1))
    with pytest.raises(UnsafePlanError, match="gripper step 1"):
        prepare_ee_plan(np.repeat(forward_kinematics(HOME)[None], 2, 0), gripper=[0.0, 1.2], q_start=HOME,
                        gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=CFG)  # fmt: skip
