"""The task families: registry, seeded instances, goals, and the simulator oracle solving each task."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pwkit.errors import ConfigError, UnknownNameError


def test_registry_covers_every_family_and_expands_names():
    from pwkit.tasks import FAMILIES, TASKS, expand_tasks, family_of, make_task

    assert set(FAMILIES) == {"pushing", "articulation", "deformable", "tool"}
    assert {"push", "push_cylinder", "push_slab"} <= set(FAMILIES["pushing"])
    assert {"open_door", "open_drawer", "close_drawer"} <= set(FAMILIES["articulation"])
    assert "tool_sweep" in FAMILIES["tool"]
    assert set(TASKS) == {t for names in FAMILIES.values() for t in names}
    assert expand_tasks("all") == list(TASKS)
    assert expand_tasks("tool,push,pushing") == ["tool_sweep", "push", "push_cylinder", "push_slab"]
    assert family_of("open_door") == "articulation"
    with pytest.raises(UnknownNameError, match="juggle"):
        expand_tasks("push,juggle")
    with pytest.raises(ConfigError, match="at least one"):
        expand_tasks(" , ")
    with pytest.raises(UnknownNameError, match="unknown task"):
        make_task("juggle", 0)
    for name in TASKS:  # seeded: the same seed gives the same instance, another seed another
        a, b, c = make_task(name, 5), make_task(name, 5), make_task(name, 6)
        assert a.scene == b.scene and np.allclose(a.start_tcp, b.start_tcp) and a.family == family_of(name)
        assert a.scene != c.scene or not np.allclose(a.start_tcp, c.start_tcp)


def test_joint_goals_measure_and_move_articulated_parts(ik):
    import pwkit.sim as S
    from pwkit.tasks import (
        goal_for,
        make_task,
        observe_points,
        setup_env,
        task_distance,
        task_success,
    )

    task = make_task("open_door", 0)
    with S.TabletopEnv(scene=task.scene) as env:
        setup_env(env, task, ik)
        assert env.joint_value("door") == pytest.approx(0.0, abs=1e-3)
        assert task_distance(env, task) == pytest.approx(task.joint_goal, abs=1e-3) and not task_success(env, task)
        pts, ids, _ = observe_points(env)
        g = goal_for(task, env, pts, ids)
        hinge = env.body_pose(env.info.object_bodies["door"])[:3, 3]
        p, q = pts[g.indices] - hinge, g.goals - hinge
        # turned about the vertical hinge axis by the remaining angle: radius and height kept
        assert np.allclose(np.hypot(p[:, 0], p[:, 1]), np.hypot(q[:, 0], q[:, 1]), atol=1e-5)
        assert np.allclose(p[:, 2], q[:, 2])
        turn = np.arctan2(q[:, 1], q[:, 0]) - np.arctan2(p[:, 1], p[:, 0])
        assert np.allclose(np.angle(np.exp(1j * turn)), task.joint_goal, atol=1e-4)
        env.data.qpos[env.info.object_joint_qpos["door"]] = task.joint_goal + 0.2  # past the goal is open
        assert task_distance(env, task) == 0.0 and task_success(env, task)
        with pytest.raises(UnknownNameError, match="no joint"):
            env.joint_value("door_frame")
    task = make_task("open_drawer", 0)
    with S.TabletopEnv(scene=task.scene) as env:
        setup_env(env, task, ik)
        pts, ids, _ = observe_points(env)
        g = goal_for(task, env, pts, ids)
        pull = -env.body_pose(env.info.object_bodies["drawer"])[:3, 0]
        shift = (g.goals - pts[g.indices]).mean(0)
        assert np.allclose(shift, pull * task_distance(env, task), atol=1e-5)  # slid out by what remains


@pytest.mark.parametrize("name", ["push_slab", "open_door", "open_drawer", "close_drawer", "tool_sweep"])
def test_the_oracle_solves_a_seeded_instance(name, ik):
    """The simulator oracle with the reduced MPPI (32 x 6) solves seed 0 of each task (tuned there)."""
    from pwkit.plan import MPPIConfig
    from pwkit.tasks import make_task, run_episode

    cfg = dataclasses.replace(MPPIConfig(), num_samples=32, num_iterations=6)
    r = run_episode(make_task(name, 0), config=cfg, max_plans=3, nthread=1, ik=ik)
    assert r.success, (r.distances, r.refused)
    assert r.final_distance < r.initial_distance and r.refused is None


def test_bench_table_has_a_row_per_task_and_family():
    from pwkit.cli.bench import format_table

    ep = {"episodes": 2, "success_rate": 0.5, "final_distance_median": 0.02, "plan_seconds_mean": 3.0}
    text = format_table({"tasks": {"push": ep, "open_door": {**ep, "final_distance_median": 0.1}},
                         "families": {"pushing": {**ep, "tasks": ["push"]},
                                      "articulation": {**ep, "tasks": ["open_door", "open_drawer"]}}})  # fmt: skip
    lines = text.splitlines()
    assert lines[1].split()[:4] == ["push", "1/2", "50%", "2.00"] and "0.100 rad" in lines[2]
    assert lines[3].startswith("[pushing]") and lines[4].split()[3] == "-"  # mixed units: no median


def test_readme_table_script_renders_one_column_per_run(tmp_path):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "plan_table.py"
    spec = importlib.util.spec_from_file_location("plan_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ep = {"episodes": 3, "success_rate": 2 / 3, "final_distance_median": 0.012, "plan_seconds_mean": 4.0}
    run = {"tasks": {"push": ep, "open_door": ep}, "families": {"pushing": {**ep, "tasks": ["push"]}}}
    (tmp_path / "a.json").write_text(json.dumps(run))
    text = mod.table({"oracle": run, "model": {"tasks": {"push": ep}, "families": {}}})
    lines = text.splitlines()
    assert lines[0].count("success, median final") == 2
    assert lines[2] == "| `push` | 2/3, 1.20 cm, 4.0 s | 2/3, 1.20 cm, 4.0 s |"
    assert "0.012 rad" in lines[3] and lines[3].endswith("| - |")  # missing in the second run
    assert lines[4].startswith("| **pushing** |") and lines[4].endswith("| - |")
    assert mod.main([f"oracle={tmp_path / 'a.json'}"]) == 0 and mod.main(["nope"]) == 2
