"""Picking math: click ray -> nearest point (front-most), rectangle -> projected points, groups."""

from __future__ import annotations

import numpy as np

from pwkit.control import (
    GoalGroup,
    camera_matrix_from_viser,
    goal_points,
    grow_region,
    nearest_point_to_ray,
    points_in_rect,
    project_points,
)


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
