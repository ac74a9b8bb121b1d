"""The deformable family: ``cloth_drag`` instances are seeded, start pressed on the cloth, get a
goal of target points on the cloth, and the simulator oracle solves one."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")


def test_cloth_drag_is_registered_and_seeded():
    from pwkit.tasks import FAMILIES, TASKS, expand_tasks, family_of, make_task

    assert FAMILIES["deformable"] == ("cloth_drag",) and "cloth_drag" in TASKS
    assert expand_tasks("deformable") == ["cloth_drag"] and family_of("cloth_drag") == "deformable"
    a, b, c = make_task("cloth_drag", 3), make_task("cloth_drag", 3), make_task("cloth_drag", 4)
    assert a.scene == b.scene and np.allclose(a.goal_xyz, b.goal_xyz)
    assert not np.allclose(a.goal_xyz, c.goal_xyz)
    for seed in range(10):
        t = make_task("cloth_drag", seed)
        cloth = t.scene.object("cloth")
        assert cloth.kind == "cloth" and t.family == "deformable" and t.target == "cloth"
        assert 0.08 <= np.linalg.norm(t.goal_xyz[:2] - np.asarray(cloth.xy)) <= 0.10
        # the gripper presses 4 cm behind the centre, opposite the goal, pointing down
        back = np.asarray(cloth.xy) - t.start_tcp[:2, 3]
        assert np.linalg.norm(back) == pytest.approx(0.04, abs=1e-9)
        assert back @ (t.goal_xyz[:2] - np.asarray(cloth.xy)) > 0
        assert t.start_tcp[2, 2] == pytest.approx(-1.0)


def test_cloth_drag_start_and_goal_points(ik):
    from pwkit.sim import CLOTH_PRESS_Z, TabletopEnv
    from pwkit.tasks import (
        goal_for,
        make_task,
        observe_points,
        setup_env,
        task_distance,
        task_success,
    )

    task = make_task("cloth_drag", 5)
    env = TabletopEnv(scene=task.scene)
    try:
        setup_env(env, task, ik)
        # pressed on the cloth without disturbing it
        c = env.object_pose("cloth")[:3]
        assert np.linalg.norm(c[:2] - np.asarray(task.scene.object("cloth").xy)) < 0.005
        assert abs(env.tcp_pose()[2, 3] - CLOTH_PRESS_Z) < 0.003
        assert 0.075 < task_distance(env, task) < 0.105 and not task_success(env, task)
        pts, ids, _ = observe_points(env)
        g = goal_for(task, env, pts, ids)
        assert len(g.indices) > 100
        assert np.isin(ids[g.indices], env.info.cloth_vertex_bodies["cloth"]).all()
        assert np.allclose(
            (g.goals - pts[g.indices]).mean(0)[:2], (task.goal_xyz - c)[:2], atol=1e-6
        )
    finally:
        env.close()


@pytest.mark.slow
def test_oracle_solves_cloth_drag(ik):
    """The documented reduced MPPI (32 samples x 6 iterations) on seed 0: one plan, ~40 s here."""
    from pwkit.plan import MPPIConfig
    from pwkit.tasks import make_task, run_episode

    r = run_episode(make_task("cloth_drag", 0), config=MPPIConfig(num_samples=32, num_iterations=6),
                    max_plans=2, nthread=1, ik=ik)  # fmt: skip
    assert r.refused is None
    assert r.success, f"final distance {r.final_distance * 100:.1f} cm after {r.plans} plans"
    assert r.final_distance < 0.03 < r.initial_distance
