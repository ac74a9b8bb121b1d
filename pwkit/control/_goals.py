"""Goal specification for planning: groups of scene points and where each group should go, plus
the picking math behind ``widgets.GoalPicker`` (click ray -> point, screen rectangle -> points).

Conventions: points (N, 3) float, m, world (= robot base) frame. Screen coordinates are
normalised OpenCV image coordinates, (0, 0) top-left, (1, 1) bottom-right (as viser reports
them). Cameras are pinholes given by ``T_world_cam`` (4, 4, OpenCV axes: x right, y down,
z forward), vertical field of view (rad) and aspect (width / height).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pwkit.errors import ShapeError
from pwkit.geometry import intrinsics_from_fov, invert_transform, make_transform, quat_to_matrix
from pwkit.geometry import project_points as project_points_cv


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"points: expected shape (N, 3), got {p.shape}")
    return p


@dataclass
class GoalGroup:
    """A group of scene points and its goal: a rigid motion about the group's centroid.

    ``goal_points(points)`` = ``R @ (p - centroid) + centroid + translation`` for the group's
    points, which is what a planner's task cost pulls them toward.
    """

    indices: np.ndarray
    """(M,) int indices into the scene points."""
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) goal displacement of the centroid, m."""
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    """(3, 3) goal rotation about the centroid."""

    def __post_init__(self) -> None:
        self.indices = np.unique(np.asarray(self.indices, dtype=np.int64).reshape(-1))
        self.translation = np.asarray(self.translation, dtype=np.float64).reshape(3)
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        if self.indices.size == 0:
            raise ShapeError("GoalGroup.indices: expected at least one point index, got none")

    def centroid(self, points) -> np.ndarray:
        """(3,) centroid of the group's points, m."""
        return _points(points)[self.indices].mean(0)

    def goal_points(self, points) -> np.ndarray:
        """(M, 3) where the group's points should end up, m."""
        p = _points(points)
        if self.indices.max() >= len(p):
            raise ShapeError(f"GoalGroup.indices: index {int(self.indices.max())} out of range for {len(p)} points")
        sel = p[self.indices]
        c = sel.mean(0)
        return (sel - c) @ self.rotation.T + c + self.translation

    def goal_centroid(self, points) -> np.ndarray:
        """(3,) the goal of the centroid, m."""
        return self.centroid(points) + self.translation


def transfer_group(group: GoalGroup, points, new_points, *, radius: float = 0.015) -> GoalGroup:
    """The same goal on another point set of the same scene (e.g. the world model's own,
    capped point set): the points of ``new_points`` whose nearest point in ``points`` is one of
    the group's and lies within ``radius`` (m), with the translation adjusted so that every
    point gets the same rigid motion as before (rotation about the original centroid).

    Args:
        group: a group over ``points``.
        points: (N, 3) the points ``group`` indexes, m, world frame.
        new_points: (M, 3) the other point set, m, world frame.
        radius: largest distance (m) from a new point to its nearest old point.

    Raises:
        ShapeError: no point of ``new_points`` lies within ``radius`` of the group.
    """
    from scipy.spatial import cKDTree

    p, q = _points(points), _points(new_points)
    in_group = np.zeros(len(p), bool)
    in_group[group.indices] = True
    dist, nearest = cKDTree(p).query(q, k=1)
    idx = np.flatnonzero((dist <= radius) & in_group[nearest])
    if idx.size == 0:
        raise ShapeError(f"transfer_group: none of the {len(q)} new points lies within {radius} m of the "
                         f"group's {group.indices.size} points")  # fmt: skip
    c, c_new = group.centroid(p), q[idx].mean(0)
    t_new = group.rotation @ (c_new - c) + c - c_new + group.translation
    return GoalGroup(idx, t_new, group.rotation.copy())


def goal_points(points, groups: list[GoalGroup]) -> tuple[np.ndarray, np.ndarray]:
    """All groups' ``(indices (M,), goals (M, 3))`` concatenated (a planner's task-cost input)."""
    if not groups:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    return (np.concatenate([g.indices for g in groups]),
            np.concatenate([g.goal_points(points) for g in groups]))  # fmt: skip


def nearest_point_to_ray(points, origin, direction, *, radius: float = 0.01,
                         mask: np.ndarray | None = None) -> int | None:  # fmt: skip
    """Index of the scene point a click ray hits: among points in front of ``origin`` whose
    distance to the ray is within ``radius`` of the smallest such distance, the one nearest the
    camera (so a click on an object's face does not pick the table behind it).

    Args:
        points: (N, 3) m.
        origin: (3,) ray origin, m. direction: (3,) ray direction (any length).
        radius: tolerance on the distance to the ray, m (about a point's drawn size).
        mask: (N,) bool, points that may be picked (default all).

    Returns:
        The index, or None when no point lies in front of the camera.
    """
    p = _points(points)
    o = np.asarray(origin, float).reshape(3)
    d = np.asarray(direction, float).reshape(3)
    d = d / np.linalg.norm(d)
    v = p - o
    t = v @ d
    perp = np.linalg.norm(v - t[:, None] * d, axis=1)
    ok = t > 0
    if mask is not None:
        ok &= np.asarray(mask, bool)
    if not ok.any():
        return None
    dmin = perp[ok].min()
    cand = np.flatnonzero(ok & (perp <= dmin + radius))
    return int(cand[np.argmin(t[cand])])


def project_points(points, T_world_cam, fov_y: float, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised screen coordinates (N, 2) and depth (N,) (m, along the optical axis) of points
    seen by a pinhole camera."""
    p = _points(points)
    T = np.asarray(T_world_cam, float)
    # a 1 x 1 image of width ``aspect`` "pixels": normalised coordinates are pixel ones over (aspect, 1)
    K = intrinsics_from_fov(fov_y, aspect, 1.0)
    uv, z = project_points_cv(p, K, invert_transform(T))
    return uv / [aspect, 1.0], z


def points_in_rect(points, T_world_cam, fov_y: float, aspect: float, screen_min, screen_max,
                   *, mask: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Indices (M,) of the points in front of the camera whose projection falls in the screen
    rectangle ``screen_min`` .. ``screen_max`` (normalised (u, v))."""
    uv, z = project_points(points, T_world_cam, fov_y, aspect)
    lo, hi = np.minimum(screen_min, screen_max), np.maximum(screen_min, screen_max)
    ok = (z > 0) & np.all((uv >= lo) & (uv <= hi), axis=1)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    return np.flatnonzero(ok)


def grow_region(points, seed: int, *, radius: float = 0.025, mask: np.ndarray | None = None) -> np.ndarray:
    """Indices of the points connected to ``seed`` through neighbours closer than ``radius`` (m),
    within ``mask``: the object a clicked point belongs to, when it stands apart from the rest."""
    from scipy.spatial import cKDTree

    p = _points(points)
    allowed = np.ones(len(p), bool) if mask is None else np.asarray(mask, bool).copy()
    allowed[seed] = True
    idx = np.flatnonzero(allowed)
    tree = cKDTree(p[idx])
    pos = {int(i): k for k, i in enumerate(idx)}
    seen = np.zeros(len(idx), bool)
    seen[pos[seed]] = True
    frontier = [pos[seed]]
    while frontier:
        nb = tree.query_ball_point(p[idx[frontier]], radius)
        new = {j for lst in nb for j in lst if not seen[j]}
        for j in new:
            seen[j] = True
        frontier = list(new)
    return np.sort(idx[seen])


def camera_matrix_from_viser(position, wxyz) -> np.ndarray:
    """``T_world_cam`` (4, 4) OpenCV from a viser camera's position and wxyz orientation
    (viser's camera frame is already OpenCV: x right, y down, z forward)."""
    w, x, y, z = np.asarray(wxyz, float)
    return make_transform(quat_to_matrix(np.array([x, y, z, w])), np.asarray(position, float))


__all__ = [
    "GoalGroup",
    "camera_matrix_from_viser",
    "goal_points",
    "grow_region",
    "nearest_point_to_ray",
    "points_in_rect",
    "project_points",
    "transfer_group",
]
