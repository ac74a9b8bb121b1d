"""The simulated robot is kinematically the pwkit.robot embodiment."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")


def test_sim_fk_agrees_with_pwkit_robot(fresh_env):
    from pwkit.robot import franka_robotiq_2f85, tool_pose

    emb = franka_robotiq_2f85()
    env = fresh_env
    rng = np.random.default_rng(0)
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    for g in (0.0, 0.4, 0.75):
        q = np.r_[home + rng.uniform(-0.3, 0.3, 7), g]
        env.set_joint_positions(q)
        env.step(q, n_frames=15)
        qm = env.joint_positions()
        fk = {k: v.numpy() for k, v in emb.fk(torch.tensor(qm, dtype=torch.float64)).items()}
        for i in range(9):
            name = f"panda_link{i}"
            np.testing.assert_allclose(fk[name], env.body_pose(name), atol=1e-6, err_msg=name)
        # The gripper base sits where the released description puts it. (The simulated gripper's
        # finger linkage is still MuJoCo Menagerie's, whose link frames differ from the URDF's.)
        np.testing.assert_allclose(fk["robotiq_85_base_link"][:3, 3], env.body_pose("base")[:3, 3], atol=1e-6)
        # The one tool frame: the sim's tcp site is pwkit.robot's TCP.
        np.testing.assert_allclose(env.tcp_pose(), tool_pose(qm), atol=1e-6)
    # Left finger at +y of panda_link8.
    T8 = env.link8_pose()
    left = np.linalg.inv(T8) @ np.r_[env.body_pose("left_driver")[:3, 3], 1]
    assert left[1] > 0.02
