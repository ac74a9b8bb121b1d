"""The simulated robot is kinematically the pwkit.robot embodiment."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")


def test_sim_fk_agrees_with_pwkit_robot(fresh_env):
    from pwkit.robot import franka_robotiq_2f85

    emb = franka_robotiq_2f85()
    env = fresh_env
    rng = np.random.default_rng(0)
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    pairs = [("left_outer_knuckle", "left_driver"), ("right_outer_knuckle", "right_driver"),
             ("left_inner_knuckle", "left_spring_link"), ("right_inner_knuckle", "right_spring_link"),
             ("left_inner_finger", "left_follower"), ("right_inner_finger", "right_follower")]
    for g in (0.0, 0.4, 0.75):
        q = np.r_[home + rng.uniform(-0.3, 0.3, 7), g]
        env.set_joint_positions(q)
        env.step(q, n_frames=15)  # let the 4-bar linkage settle at the finger target
        qm = env.joint_positions()
        fk = {k: v.numpy() for k, v in emb.fk(torch.tensor(qm, dtype=torch.float64)).items()}
        for i in range(9):
            name = f"panda_link{i}"
            np.testing.assert_allclose(fk[name], env.body_pose(name), atol=1e-6, err_msg=name)
        # Robotiq base: same origin; URDF base_link is yawed +90 deg from Menagerie "base"
        # (whose frame is the URDF base_link_inertia).
        np.testing.assert_allclose(fk["base_link_inertia"], env.body_pose("base"), atol=1e-6)
        for urdf_link, sim_body in pairs:
            d = np.linalg.norm(fk[urdf_link][:3, 3] - env.body_pose(sim_body)[:3, 3])
            assert d < 2e-3, f"{urdf_link} vs {sim_body}: {d * 1000:.2f} mm at g={qm[7]:.2f}"
    # Left finger at +y of panda_link8.
    T8 = env.link8_pose()
    left = np.linalg.inv(T8) @ np.r_[env.body_pose("left_driver")[:3, 3], 1]
    assert left[1] > 0.02
