"""GoalPicker's world-model planner callback without a browser: the model's own point set is
built around the clicked points, the goal moves onto it, progress is reported per MPPI
iteration and Stop ends the plan early (a randomly initialised tiny model: wiring, not quality)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("viser")
pytest.importorskip("mujoco")


@pytest.fixture()
def push_picker():
    import torch

    from pwkit import load_model
    from pwkit.control import SimFranka
    from pwkit.plan import MPPIConfig
    from pwkit.robot import IKSolver
    from pwkit.sim import TabletopEnv
    from pwkit.tasks import PLANAR_PUSH, make_task, observe_points, setup_env
    from widgets.goal_picker import GoalPicker, world_model_callback

    torch.set_num_threads(1)
    ik = IKSolver()
    task = make_task("push", 2)
    env = TabletopEnv(scene=task.scene)
    setup_env(env, task, ik)
    robot = SimFranka(env, plan_dt=2 * env.dt, settle_s=0.0).connect()
    points, bodies, cams = observe_points(env, rng=2)
    config = MPPIConfig(num_samples=4, num_iterations=3, horizon=10, action_mask=PLANAR_PUSH)
    plan_fn = world_model_callback(load_model("random-tiny"), cams, robot, config, ik=ik)
    picker = GoalPicker(points, planner=plan_fn, driver=robot, ignore_below_z=0.004)
    target = np.flatnonzero(bodies == env.info.object_bodies[task.target])
    try:
        yield picker, target, points
    finally:
        picker.close()
        robot.disconnect()
        env.close()


def test_world_model_callback_plans_on_the_models_points_with_progress(push_picker):
    picker, target, points = push_picker
    picker.add_group(target, translation=[0.0, 0.08, 0.0])
    seen = []
    res = picker.planner(points, picker.value, progress=lambda it, n: seen.append((it, n)) and False)
    assert seen == [(0, 3), (1, 3), (2, 3)]
    flows, mpts, groups = res["flows"], res["flow_points"], res["flow_groups"]
    assert flows.shape == (11, len(mpts), 3) and "predicted_points" not in res  # the model's own points
    np.testing.assert_allclose(flows[0], mpts, atol=1e-5)
    g = groups[0]
    # the group moved onto the model's points near the clicked ones, with the same goal motion
    near = np.linalg.norm(mpts[g.indices][:, None] - points[target][None], axis=-1).min(1)
    assert len(g.indices) >= 10 and near.max() <= 0.015
    np.testing.assert_allclose(g.translation, [0.0, 0.08, 0.0], atol=1e-9)
    assert res["joint_plan"].shape == (10, 8) and res["ee_plan"].shape == (10, 4, 4)

    # through the picker: flows drawn; Stop during the first iteration ends it after that one
    picker.planner = _stop_after_first(picker.planner, picker)
    picker.plan()
    assert picker.stopped_plan and len(picker.last_plan["result"].history) == 1
    assert "rollout_gripper" in picker._nodes


def _stop_after_first(plan_fn, picker):
    def wrapped(points, groups, *, progress=None):
        def progress_then_stop(it, n):
            picker.stop()  # as the Stop button does, from another thread
            return progress(it, n)

        return plan_fn(points, groups, progress=progress_then_stop)

    wrapped.supports_progress = True
    return wrapped
