from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.errors import ShapeError, UnknownNameError
from pwkit.robot import DROID_T_LINK8_TCP, IKSolver


def test_fk_matches_embodiment(ik):
    rng = np.random.default_rng(1)
    lo, hi = ik.embodiment.joint_limits
    q = rng.uniform(lo, hi, (50, 8))
    T = ik.fk(q)
    ref = ik.embodiment.fk(q, ["panda_link8"])["panda_link8"].double() @ torch.tensor(DROID_T_LINK8_TCP)
    assert T.shape == (50, 4, 4)
    assert float((T - ref).abs().max()) < 1e-9


def test_reachable_poses_to_sub_millimetre_within_limits(ik, q_home):
    rng = np.random.default_rng(2)
    q_true = q_home + np.concatenate([rng.uniform(-0.5, 0.5, (64, 7)), np.zeros((64, 1))], 1)
    lo, hi = ik.embodiment.joint_limits
    q_true = np.clip(q_true, lo + 0.01, hi - 0.01)
    T = ik.fk(q_true)
    res = ik.solve(T, q_home, iters=100, restarts=2)
    assert bool(res.reachable.all())
    assert float(res.pos_err.max()) < 1e-3
    assert float(res.rot_err.max()) < 5e-3
    q = res.q.numpy()
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    # the gripper joint is passed through from q_init
    assert np.allclose(q[:, 7], q_home[7])
    # and FK of the solution reproduces the target
    assert float((ik.fk(res.q)[:, :3, 3] - T[:, :3, 3]).norm(dim=-1).max()) < 1e-3


def test_unreachable_poses_are_reported(ik, q_home):
    T = ik.fk(np.stack([q_home] * 3)).clone()
    T[0, 0, 3] += 2.0  # 2 m out of reach
    T[1, 2, 3] -= 1.5  # far below the base
    res = ik.solve(T, q_home, iters=60, restarts=1)
    assert res.reachable.tolist() == [False, False, True]
    assert float(res.pos_err[0]) > 0.5 and float(res.pos_err[1]) > 0.3
    lo, hi = ik.embodiment.joint_limits
    assert np.all(res.q.numpy() >= lo - 1e-9) and np.all(res.q.numpy() <= hi + 1e-9)


def test_batched_broadcast_and_errors(ik, q_home):
    T = ik.fk(np.stack([q_home] * 6)).reshape(2, 3, 4, 4)
    res = ik.solve(T, q_home, iters=5)
    assert res.q.shape == (2, 3, 8) and res.pos_err.shape == (2, 3)
    with pytest.raises(ShapeError, match="T_target"):
        ik.solve(np.eye(3), q_home)
    with pytest.raises(ShapeError, match="q_init"):
        ik.solve(np.eye(4), q_home[:7])
    with pytest.raises(UnknownNameError, match="ee_link"):
        IKSolver(ik.embodiment, ee_link="nope")
