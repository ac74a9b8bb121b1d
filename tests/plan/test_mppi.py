"""MPPI on the toy dynamics: reaches the goal, warm start, chunked rollouts, config checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.errors import ConfigError, ShapeError
from pwkit.plan import FollowGripperDynamics, MPPIConfig, MPPIPlanner, PointGoal


def test_chunked_rollout_equals_single_rollout(ik, q_home, toy_scene):
    pts, _ = toy_scene
    rng = np.random.default_rng(3)
    q = q_home + np.cumsum(rng.normal(0, 0.02, (5, 31, 8)), 1)
    q[..., 7] = 0.0
    q = torch.as_tensor(q, dtype=torch.float32)
    chunked = FollowGripperDynamics(radius=0.08, ik=ik, chunk_steps=10).rollout(pts, q)
    single = FollowGripperDynamics(radius=0.08, ik=ik, chunk_steps=30).rollout(pts, q)
    odd = FollowGripperDynamics(radius=0.08, ik=ik, chunk_steps=7).rollout(pts, q)
    assert chunked.shape == (5, 31, 50, 3)
    assert torch.allclose(chunked[:, 0], torch.as_tensor(pts, dtype=torch.float32).expand(5, 50, 3))
    assert float((chunked - single).abs().max()) == 0.0
    assert float((odd - single).abs().max()) == 0.0
    assert float((chunked[:, -1] - chunked[:, 0]).abs().max()) > 0.01  # something moved


class _CountingDynamics(FollowGripperDynamics):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.calls = []

    def predict_chunk(self, points, joints, state):
        self.calls.append(tuple(joints.shape))
        return super().predict_chunk(points, joints, state)


def test_mppi_drives_toy_dynamics_to_the_goal(ik, q_home, toy_scene):
    pts, idx = toy_scene
    goal = PointGoal.translate(pts, idx, [0.10, 0.0, 0.0])
    dyn = _CountingDynamics(radius=0.04, ik=ik)
    cfg = MPPIConfig(num_samples=96, num_iterations=12, keep_candidates=8)
    res = MPPIPlanner(dyn, cfg, ik=ik).plan(pts, q_home, goal)
    start = np.linalg.norm(pts[idx].mean(0) - goal.goals.mean(0))
    final = np.linalg.norm(res.flows[-1, idx].mean(0).numpy() - goal.goals.mean(0))
    assert start > 0.09
    assert final < 0.02, f"final distance {final:.3f} m"
    # distractors are untouched
    assert float((res.flows[-1, 20:] - torch.as_tensor(pts[20:], dtype=torch.float32)).abs().max()) < 1e-6
    # one batched call per chunk per iteration (+ 3 for the final nominal)
    assert dyn.calls[:3] == [(96, 11, 8)] * 3
    assert len(dyn.calls) == 3 * 12 + 3
    assert res.joints.shape == (31, 8) and res.T_ee.shape == (31, 4, 4)
    assert bool(res.reachable.all())
    assert res.history[-1]["cost_nominal"] < res.history[0]["cost_nominal"]
    assert res.candidates["flows"].shape == (8, 31, 50, 3)
    # the plan's joints reproduce its end-effector targets
    assert float((ik.fk(res.joints[1:])[:, :3, 3] - res.T_ee[1:, :3, 3]).norm(dim=-1).max()) < 1e-3


def test_targets_roundtrip_and_warm_start_shift(ik, q_home, toy_scene):
    pts, idx = toy_scene
    pl = MPPIPlanner(FollowGripperDynamics(ik=ik), MPPIConfig(num_samples=8, num_iterations=1), ik=ik)
    T0 = ik.fk(q_home)
    u = torch.randn(30, 7, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 0.3
    T, f = pl.targets(u, T0, 0.2)
    assert torch.allclose(T[0], T0) and f[0] == 0.2
    back = pl.actions_from_targets(T[1:], f[1:], T0, 0.2)
    ok = (f[1:] > 0) & (f[1:] < 0.8)  # the finger clamps at its limits
    assert torch.allclose(back[:, :6], u[:, :6], atol=1e-9)
    assert torch.allclose(back[ok, 6], u[ok, 6], atol=1e-9)
    res = pl.plan(pts, q_home, PointGoal.translate(pts, idx, [0.1, 0, 0]))
    # shifting by k from the plan's own step k start gives the same targets, tail held
    k = 10
    Tk = res.T_ee[k]
    u2 = pl.shift(res, k, Tk, float(res.joints[k, -1]))
    T2, _ = pl.targets(u2, Tk, float(res.joints[k, -1]))
    assert torch.allclose(T2[1 : 31 - k], res.T_ee[k + 1 :], atol=1e-9)
    assert torch.allclose(T2[-1], res.T_ee[-1], atol=1e-9)
    res2 = pl.plan(pts, q_home, PointGoal.translate(pts, idx, [0.1, 0, 0]), warm_start=u2)
    assert res2.u.shape == (30, 7)


def test_config_and_input_errors(ik, q_home, toy_scene):
    with pytest.raises(ConfigError, match="ema"):
        MPPIConfig(ema=0.0)
    with pytest.raises(ConfigError, match="normalize"):
        MPPIConfig(normalize="zscore")
    with pytest.raises(ConfigError, match="action_mask"):
        MPPIConfig(action_mask=(True,) * 6)
    with pytest.raises(ConfigError, match="dynamics"):
        MPPIPlanner(object())
    pl = MPPIPlanner(FollowGripperDynamics(ik=ik), MPPIConfig(num_samples=4, num_iterations=1), ik=ik)
    pts, idx = toy_scene
    g = PointGoal.translate(pts, idx, [0.1, 0, 0])
    with pytest.raises(ShapeError, match="q0"):
        pl.plan(pts, q_home[:7], g)
    with pytest.raises(ShapeError, match="points"):
        pl.plan(pts[:, :2], q_home, g)
    with pytest.raises(ShapeError, match="warm_start"):
        pl.plan(pts, q_home, g, warm_start=np.zeros((10, 7)))


def test_callback_returning_true_stops_planning_between_iterations(ik, q_home, toy_scene):
    pts, idx = toy_scene
    goal = PointGoal.translate(pts, idx, [0.10, 0.0, 0.0])
    seen = []

    def stop_after_two(it, info):
        seen.append(it)
        return it == 1  # a Stop button pressed during the second iteration

    res = MPPIPlanner(FollowGripperDynamics(radius=0.04, ik=ik), MPPIConfig(num_samples=8, num_iterations=6),
                      ik=ik).plan(pts, q_home, goal, callback=stop_after_two)  # fmt: skip
    assert seen == [0, 1] and len(res.history) == 2
    assert res.joints.shape == (31, 8)  # still a whole plan: the nominal after two iterations
