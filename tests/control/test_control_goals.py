"""Picking math: click ray -> nearest point (front-most), rectangle -> projected points, groups."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.control import (
    GoalGroup,
    camera_matrix_from_viser,
    goal_points,
    grow_region,
    nearest_point_to_ray,
    points_in_rect,
    project_points,
)
from pwkit.errors import ShapeError


def test_nearest_point_to_ray_prefers_the_front_surface():
    pts = np.array([[0.0, 0.0, 1.0], [0.001, 0.0, 2.0], [0.5, 0.0, 1.0], [0.0, 0.0, -1.0]])
    assert nearest_point_to_ray(pts, [0, 0, 0], [0, 0, 1]) == 0  # both on the ray: the nearer
    assert nearest_point_to_ray(pts, [0, 0, 0], [0.5, 0, 1.0]) == 2
    assert nearest_point_to_ray(pts, [0, 0, 5], [0, 0, 1]) is None  # all behind


def test_projection_and_rect_select():
    T = camera_matrix_from_viser([0, 0, 0], [1, 0, 0, 0])  # OpenCV camera at the origin
    pts = np.array([[0.0, 0.0, 1.0], [0.2, 0.1, 1.0], [0.0, 0.0, -1.0]])
    uv, z = project_points(pts, T, fov_y=np.pi / 2, aspect=2.0)
    np.testing.assert_allclose(uv[0], [0.5, 0.5])
    np.testing.assert_allclose(uv[1], [0.5 + 0.5 * 0.2 / 2.0, 0.5 + 0.5 * 0.1])
    assert list(points_in_rect(pts, T, np.pi / 2, 2.0, (0.45, 0.45), (0.52, 0.52))) == [0]
    assert list(points_in_rect(pts, T, np.pi / 2, 2.0, (0.0, 0.0), (1.0, 1.0))) == [0, 1]


def test_goal_group_and_region_growing():
    a = np.random.default_rng(0).normal(0, 0.005, (30, 3))
    b = a + [0.3, 0, 0]
    pts = np.concatenate([a, b])
    assert set(grow_region(pts, 3, radius=0.03)) == set(range(30))
    g = GoalGroup(np.arange(30), translation=[0.1, 0.0, 0.0])
    np.testing.assert_allclose(g.goal_points(pts), a + [0.1, 0, 0])
    idx, goals = goal_points(pts, [g, GoalGroup([30, 31])])
    assert idx.shape == (32,) and goals.shape == (32, 3)
    np.testing.assert_allclose(goals[30:], pts[30:32])


def test_transfer_group_keeps_the_rigid_goal_on_another_point_set():
    from pwkit.control import transfer_group

    rng = np.random.default_rng(1)
    box = rng.uniform([0.48, -0.02, 0.0], [0.52, 0.02, 0.05], (80, 3))
    table = rng.uniform([0.3, -0.3, -0.001], [0.8, 0.3, 0.0], (300, 3))
    pts = np.concatenate([box, table])
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    g = GoalGroup(np.arange(80), translation=[0.0, 0.1, 0.0], rotation=Rz)
    # another sampling of the same scene: a subset of the box (shifted 1 mm) and far points
    new = np.concatenate([box[::3] + 0.001, rng.uniform([0.7, 0.2, 0.0], [0.8, 0.3, 0.0], (20, 3))])
    t = transfer_group(g, pts, new, radius=0.005)
    assert list(t.indices) == list(range(len(box[::3])))
    # every transferred point gets the original rigid motion (about the original centroid)
    c = box.mean(0)
    expect = (new[t.indices] - c) @ Rz.T + c + g.translation
    np.testing.assert_allclose(t.goal_points(new), expect, atol=1e-9)
    with pytest.raises(ShapeError, match="within 0.005 m"):
        transfer_group(g, pts, new[-20:], radius=0.005)
