"""From a recorded RealSense file to franky-sim: frames -> scene points -> MPPI plan -> safety checks -> arm.

The recording is a real SDK file written from the simulator through the software device; the plan
uses the simulator-free toy dynamics (pwkit.plan.FollowGripperDynamics) with a tiny MPPI config.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip(
    "pyrealsense2", reason="pyrealsense2 is not installed (pip install 'pwkit[realsense]')"
)
pytest.importorskip(
    "franky", reason="franky-control is not installed (pip install franky-control==2.0.0)"
)
pytest.importorskip(
    "franky_sim", reason="franky-sim is not installed (pip install franky-sim==1.0.4)"
)

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.mark.slow
def test_plan_from_a_recorded_realsense_file_runs_on_franky_sim(franky_sim, tmp_path):
    import torch

    import pwkit.sim as S
    from pwkit.control import FrankyFranka, UnsafePlanError
    from pwkit.plan import FollowGripperDynamics, MPPIConfig, MPPIPlanner, PointGoal
    from pwkit.robot import IKSolver
    from pwkit.sense import RealSenseSource, SimCameraSource, record_realsense, scene_points

    torch.set_num_threads(1)
    ik = IKSolver()
    q_rec = np.array([*HOME, 0.0])
    env = S.TabletopEnv(seed=4)
    try:
        env.set_joint_positions(q_rec)
        src = SimCameraSource(env, "ext1")
        rec = record_realsense([src.read()], tmp_path / "cam.db3")
        centres = {n: env.object_pose(n)[:3] for n in env.object_names()}
    finally:
        env.close()
    with RealSenseSource(rec) as cam:
        frame = cam.read()
    assert frame.joints is not None and np.allclose(frame.joints, q_rec, atol=0.01)
    sp = scene_points(frame)
    # the user's click: the object nearest the gripper's reach, its points within 4 cm
    tcp = ik.fk(torch.as_tensor(q_rec)).numpy()[:3, 3]
    name = min(centres, key=lambda n: np.linalg.norm(centres[n][:2] - tcp[:2]))
    idx = np.flatnonzero(np.linalg.norm(sp.points - centres[name], axis=1) < 0.04)
    assert len(idx) > 5, name
    goal = PointGoal.translate(sp.points, idx, np.array([0.0, 0.05, 0.0]))
    cfg = MPPIConfig(num_samples=8, num_iterations=2, horizon=20)
    with FrankyFranka(franky_sim.host, realtime="ignore", settle_s=0.15) as robot:
        robot.move_to_joints(HOME)
        q0 = np.array([*robot.state().q, 0.0])
        res = MPPIPlanner(FollowGripperDynamics(ik=ik), cfg, ik=ik).plan(sp.points, q0, goal, rng=0)
        plan = res.joints[1:, :7].numpy().astype(np.float64)
        assert plan.shape == (20, 7)
        rep = robot.execute_joint_plan(plan)  # every pwkit.control check, then streamed
        print(json.dumps({"recorded_camera_plan_on_franky_sim": rep.summary()}))
        assert rep.n_sent == rep.n_references and not rep.stopped
        assert rep.final_joint_error < 0.01
        np.testing.assert_allclose(robot.state().q, plan[-1], atol=0.01)
        # the same checks refuse a plan from this scene that leaves the workspace
        bad = plan.copy()
        bad[:, 1] = np.linspace(plan[0, 1], plan[0, 1] + 3.0, len(plan))
        with pytest.raises(UnsafePlanError):
            robot.execute_joint_plan(bad)
