"""Physics sanity of the scripted skills: a pushed box moves, a grasped object rises."""

from __future__ import annotations

import numpy as np
import pytest


def test_push_moves_box(fresh_env):
    from pwkit.sim import make_skill_plan

    env = fresh_env
    before = env.object_pose("box")[:3]
    plan = make_skill_plan(env, "push", 0, target="box")
    assert plan.ik_error < 0.005
    env.apply_joint_targets(plan.q_targets)
    after = env.object_pose("box")[:3]
    moved = np.linalg.norm(after[:2] - before[:2])
    assert moved > 0.03, f"box moved only {moved:.3f} m"
    assert abs(after[2] - before[2]) < 0.01  # still on the table
    assert np.linalg.norm(env.object_pose("can")[:3] - np.array([0.52, 0.16, 0.04])) < 0.02


def test_grasp_lifts_object(fresh_env):
    from pwkit.sim import make_skill_plan

    env = fresh_env
    z0 = env.object_pose("box")[2]
    plan = make_skill_plan(env, "grasp_lift", 0, target="box")
    env.apply_joint_targets(plan.q_targets)
    z1 = env.object_pose("box")[2]
    assert z1 - z0 > 0.07, f"box rose only {z1 - z0:.3f} m"
    assert env.joint_positions()[7] > 0.2  # fingers closed on the box, not fully shut


@pytest.mark.slow
def test_drawer_opens(env):
    from pwkit.sim import ObjectSpec, SceneSpec, make_skill_plan
    from pwkit.sim._scene import default_cameras

    scene = SceneSpec(objects=(ObjectSpec("drawer", "drawer", (0.09, 0.12, 0.05), (0.72, 0.0), 0.0),),
                      cameras=default_cameras(0))
    env.reset(scene=scene)
    assert env.drawer_opening() == pytest.approx(0.0, abs=1e-3)
    plan = make_skill_plan(env, "open_drawer", 0)
    env.apply_joint_targets(plan.q_targets)
    assert env.drawer_opening() > 0.04


def test_near_miss_passes_close_and_leaves_the_object(fresh_env):
    from pwkit.sim import make_skill_plan

    env = fresh_env
    start = env.get_state()
    box = env.object_pose("box")[:3].copy()
    modes = set()
    for seed in range(4):  # both kinds: a pass beside the box and a retreat from it
        env.set_state(start)
        plan = make_skill_plan(env, "near_miss", seed, target="box")
        assert plan.ik_error < 0.005
        a, b = (k.T_world_tcp[:3, 3] for k in plan.keyframes[1:3])
        assert a[2] == b[2] == pytest.approx(0.028)  # push height
        modes.add("retreat" if np.linalg.norm(b[:2] - box[:2]) > np.linalg.norm(a[:2] - box[:2]) + 0.07
                  else "pass")  # fmt: skip
        # closest approach of the pinch point's path: within the box's footprint radius (3.5 cm)
        # plus the largest gap (NEAR_MISS_GAP, 6 cm) of the box centre
        t = np.clip((box[:2] - a[:2]) @ (b[:2] - a[:2]) / np.sum((b[:2] - a[:2]) ** 2), 0, 1)
        assert np.linalg.norm(a[:2] + t * (b[:2] - a[:2]) - box[:2]) <= 0.035 + 0.06 + 1e-6
        env.apply_joint_targets(plan.q_targets)
        moved = np.linalg.norm(env.object_pose("box")[:2] - box[:2])
        assert moved < 0.002, f"seed {seed}: the box moved {moved:.4f} m"
    assert modes == {"pass", "retreat"}
