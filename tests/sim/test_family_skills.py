"""The task families' objects in sampled scenes and the scripted skills that make their clips."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.errors import ConfigError


def _env(seed, **scene):
    import pwkit.sim as S

    cfg = dict(min_objects=0, max_objects=0, drawer_prob=0.0)
    return S.TabletopEnv(seed=seed, config=S.SimConfig(scene=S.SceneConfig(**{**cfg, **scene})))


def _run(env, skill, seed):
    from pwkit.sim._samples import _plan

    plan = _plan(env, skill, np.random.default_rng(seed))
    assert plan is not None and plan.ik_error < 0.01
    env.apply_joint_targets(plan.q_targets)
    return plan


def test_family_objects_are_drawn_only_when_asked():
    import pwkit.sim as S

    for seed in range(6):  # default scenes hold none of them (and stay as they were)
        kinds = {o.kind for o in S.sample_scene(seed).objects}
        names = {o.name for o in S.sample_scene(seed).objects}
        assert "door" not in kinds and not {"stick", "puck"} & names
    sc = S.sample_scene(0, config=S.SceneConfig(door_prob=1.0, drawer_prob=0.0, min_objects=0, max_objects=0))
    assert [o.kind for o in sc.objects] == ["door"]
    sc = S.sample_scene(0, config=S.SceneConfig(tool_prob=1.0, drawer_prob=0.0, min_objects=0, max_objects=0))
    assert sorted(o.name for o in sc.objects) == ["puck", "stick"]
    sc = S.sample_scene(3, config=S.SceneConfig(slab_prob=1.0, drawer_prob=0.0, min_objects=3, max_objects=3))
    assert all(o.size[2] <= 0.015 for o in sc.objects if o.kind == "box")
    with pytest.raises(ConfigError, match="door_prob"):
        S.SceneConfig(door_prob=1.5)


def test_door_hinge_range_is_in_radians():
    import mujoco

    from pwkit.sim._scene import DOOR_MAX_ANGLE

    with _env(0, door_prob=1.0) as env:
        j = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, "door_hinge")
        assert env.model.jnt_range[j].tolist() == pytest.approx([0.0, DOOR_MAX_ANGLE])
        env.data.qpos[env.info.object_joint_qpos["door"]] = 0.5  # it stays where it is left
        mujoco.mj_forward(env.model, env.data)
        env.step(env.joint_positions(), n_frames=8)
        assert env.joint_value("door") == pytest.approx(0.5, abs=1e-3)


def test_push_door_opens_the_door():
    with _env(1, door_prob=1.0) as env:
        _run(env, "push_door", 1)
        assert env.joint_value("door") > 0.2
        assert env.joint_positions()[7] > 0.7  # the fingers stayed closed


def test_close_drawer_starts_open_and_pushes_it_shut():
    from pwkit.sim._skills import prepare_skill

    with _env(2, drawer_prob=1.0) as env:
        prepare_skill(env, "close_drawer", np.random.default_rng(2))
        opened = env.joint_value("drawer")
        assert 0.05 <= opened <= 0.09
        _run(env, "close_drawer", 2)
        assert env.joint_value("drawer") < opened - 0.03


def test_tool_sweep_pushes_the_stick_into_the_puck():
    with _env(1, tool_prob=1.0) as env:
        puck0 = env.object_pose("puck")[:3].copy()
        plan = _run(env, "tool_sweep", 1)
        moved = env.object_pose("puck")[:3] - puck0
        assert np.linalg.norm(moved[:2]) > 0.04
        assert np.linalg.norm(env.object_pose("puck")[:2] - plan.goal_xyz[:2]) < 0.03


def test_family_skills_need_their_objects():
    from pwkit.sim._skills import plan_skill, scene_allows

    with _env(0) as env:
        for skill in ("push_door", "close_drawer", "tool_sweep"):
            assert not scene_allows(env, skill)
            with pytest.raises(ConfigError, match=skill):
                plan_skill(env, skill, 0)
        assert scene_allows(env, "reach") and not scene_allows(env, "push")
