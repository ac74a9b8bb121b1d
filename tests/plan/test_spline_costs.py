"""Spline noise (smoothness, scale, schedule) and the cost terms on constructed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.errors import ConfigError, ShapeError
from pwkit.plan import (
    CostWeights,
    PointGoal,
    SplineNoise,
    floor_penalty,
    ik_residual,
    natural_cubic_matrix,
    noise_schedule,
    path_length,
    proximity,
    task_cost,
    total_cost,
)


def test_schedule_runs_from_start_to_end():
    s = noise_schedule(20, 0.5, 0.05)
    assert s.shape == (20,)
    assert s[0] == pytest.approx(0.5) and s[-1] == pytest.approx(0.05)
    assert np.all(np.diff(s) < 0)
    assert np.allclose(s[1:] / s[:-1], s[1] / s[0])  # geometric
    lin = noise_schedule(5, 0.5, 0.05, "linear")
    assert np.allclose(np.diff(lin), -0.1125)
    with pytest.raises(ConfigError, match="kind"):
        noise_schedule(5, kind="cosine")


def test_spline_interpolates_its_knots():
    x = np.linspace(0, 30, 4)
    B = natural_cubic_matrix(x, x)
    assert np.allclose(B, np.eye(4), atol=1e-12)
    # a straight line is reproduced exactly (natural spline of linear data)
    t = np.arange(31.0)
    assert np.allclose(natural_cubic_matrix(x, t) @ (2 * x + 1), 2 * t + 1)


def test_spline_noise_is_smooth_anchored_and_scaled():
    noise = SplineNoise(30, 7, num_knots=4)
    g = torch.Generator().manual_seed(0)
    e = noise.sample(4000, 0.5, generator=g, dtype=torch.float64)
    assert e.shape == (4000, 30, 7)
    # knots at t = 10, 20, 30 carry N(0, 0.5^2); t = 0 is pinned, so step 1 is small
    for t in (10, 20, 30):
        assert float(e[:, t - 1].std()) == pytest.approx(0.5, rel=0.05)
    assert float(e[:, 0].std()) < 0.15
    # smooth: second differences far below those of white noise of the same scale
    d2 = (e[:, 2:] - 2 * e[:, 1:-1] + e[:, :-2]).std()
    assert float(d2) < 0.05 * 0.5 * np.sqrt(6)
    # the scale is linear, per dimension
    e2 = noise.sample(4000, torch.tensor([0.05] * 6 + [0.0]), generator=torch.Generator().manual_seed(0),
                      dtype=torch.float64)
    assert torch.allclose(e2[..., :6], e[..., :6] / 10)
    assert float(e2[..., 6].abs().max()) == 0.0


def test_task_cost_sums_groups_over_steps():
    flows = torch.zeros(2, 4, 3, 3)  # B=2, H=3, N=3
    flows[1, 1:] = torch.tensor([1.0, 0.0, 0.0])  # candidate 1: every point at x=1 for t>=1
    goals = [PointGoal(np.array([0, 1]), np.array([[1.0, 0, 0], [1.0, 0, 0]])),
             PointGoal(np.array([2]), np.array([[0.0, 2.0, 0]]), weight=0.5)]
    c = task_cost(flows, goals)
    # candidate 0: group0 1.0 per step x3; group1 4.0 per step x3 x0.5
    assert c.tolist() == pytest.approx([3 * 1.0 + 0.5 * 3 * 4.0, 0.0 + 0.5 * 3 * 5.0])
    g = PointGoal.translate(np.eye(3), [0, 2], [0, 0, 1])
    assert np.allclose(g.goals, [[1, 0, 1], [0, 0, 2]])
    with pytest.raises(ShapeError, match="goals"):
        PointGoal(np.array([0, 1]), np.zeros((3, 3)))


def test_path_length_ik_proximity_floor():
    T = torch.eye(4, dtype=torch.float64).repeat(1, 3, 1, 1)
    T[0, 1, :3, 3] = torch.tensor([0.3, 0.4, 0.0])  # 0.5 m
    T[0, 2, :3, 3] = torch.tensor([0.3, 0.4, 0.0])
    c, s = np.cos(0.2), np.sin(0.2)
    T[0, 2, :3, :3] = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1.0]], dtype=torch.float64)
    assert float(path_length(T, rot_weight=0.1)[0]) == pytest.approx(0.5 + 0.1 * 0.2)
    assert ik_residual(torch.tensor([[0.01, 0.02]]), torch.tensor([[0.1, 0.0]]), rot_weight=0.1).item() == \
        pytest.approx(0.04)
    ee = torch.zeros(1, 3, 3)
    ee[0, 1:, 2] = torch.tensor([0.0, -0.02])
    flows = torch.zeros(1, 3, 2, 3)
    flows[0, :, 0] = torch.tensor([0.1, 0.0, 0.0])
    flows[0, :, 1] = torch.tensor([0.0, 0.3, 0.0])
    goals = [PointGoal(np.array([0, 1]), np.zeros((2, 3)))]
    # nearest goal point 0.1 m at t=1 and sqrt(0.1^2+0.02^2) at t=2
    assert proximity(ee, flows, goals).item() == pytest.approx((0.1 + np.hypot(0.1, 0.02)) / 2, rel=1e-5)
    assert floor_penalty(ee, floor_z=0.01).item() == pytest.approx(0.01 + 0.03)
    w = CostWeights()
    total, terms = total_cost(flows, T.expand(1, 3, 4, 4).float(), torch.zeros(1, 2), torch.zeros(1, 2), goals, w)
    assert set(terms) == {"task", "path", "ik", "proximity", "floor"}
    assert float(total) == pytest.approx(sum(getattr(w, k) * float(v) for k, v in terms.items()), rel=1e-5)
    with pytest.raises(ConfigError, match="CostWeights.task"):
        CostWeights(task=-1.0)
