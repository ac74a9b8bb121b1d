"""The deformable task family: a cloth dragged across the table to a goal.

``cloth_drag``: a square-ish cloth (16-20 cm a side, :mod:`pwkit.sim._cloth`, a MuJoCo flex grid)
lies flat on the table at a random position and yaw; its goal is the same cloth moved 8-10 cm in a
random direction, given as target points (the cloth's observed points moved by that offset, as a
user would drag them in a 3D view). The gripper starts closed, pointing down, pressing the cloth
4 cm behind its centre (opposite the goal) with the tool frame at ``CLOTH_PRESS_Z`` (1.4 cm), and the
planner moves it in x, y and yaw at that height (:data:`pwkit.tasks.PLANAR_PUSH`): pressed
fingertips drag the cloth by friction (a closed gripper pushing the cloth's edge at low height
slides over it instead; see tests/sim/test_cloth.py). Success: the cloth's vertex centroid within
``tol`` (3 cm) of the goal centroid.

Conventions: world = robot base, metres; the table top is z = 0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pwkit.errors import ConfigError

#: How far behind the cloth's centre (opposite the goal) the gripper presses, m.
CLOTH_GRIP_BACK = 0.04
_CENTRE_RANGE = ((0.48, 0.58), (-0.10, 0.10))
_GOAL_DIST = (0.08, 0.10)


def _topdown(u: np.ndarray) -> np.ndarray:
    z = np.array([0.0, 0.0, -1.0])
    x = np.array([u[0], u[1], 0.0]) / math.hypot(u[0], u[1])
    return np.stack([x, np.cross(z, x), z], 1)


def make_cloth_drag(
    seed: int, rng: np.random.Generator, *, workspace=(0.40, 0.66, -0.20, 0.20)
) -> dict[str, Any]:
    """Draw a ``cloth_drag`` instance: the cloth, its goal centroid and the start pose.

    Args:
        seed: the task seed (for the camera rig and colours drawn by ``sample_scene``).
        rng: the task's generator (everything else is drawn from it).
        workspace: (x_min, x_max, y_min, y_max) the goal and the gripper must stay in, m.

    Returns:
        ``scene`` (SceneSpec with the cloth ``"cloth"``), ``target`` (``"cloth"``), ``goal_xyz``
        (3,) goal centroid and ``start_tcp`` (4, 4) tool pose.
    """
    from pwkit.sim import CLOTH_PRESS_Z, CLOTH_RADIUS, ObjectSpec, SceneConfig, sample_scene

    base = sample_scene(
        int(seed), config=SceneConfig(min_objects=0, max_objects=0, drawer_prob=0.0)
    )
    x0, x1, y0, y1 = workspace
    for _ in range(100):
        c = np.array([rng.uniform(*_CENTRE_RANGE[0]), rng.uniform(*_CENTRE_RANGE[1])])
        a = rng.uniform(-math.pi, math.pi)
        u = np.array([math.cos(a), math.sin(a)])
        goal = c + rng.uniform(*_GOAL_DIST) * u
        start = c - CLOTH_GRIP_BACK * u
        if all(x0 <= p[0] <= x1 and y0 <= p[1] <= y1 for p in (goal, start)):
            break
    else:  # pragma: no cover - the ranges above always leave room
        raise ConfigError(f"cloth_drag seed {seed}: no goal inside the workspace {workspace!r}")
    half = (float(rng.uniform(0.08, 0.1)), float(rng.uniform(0.08, 0.1)))
    hue = rng.uniform(0.0, 1.0)
    rgba = (float(0.3 + 0.5 * hue), 0.35, float(0.85 - 0.5 * hue), 1.0)
    cloth = ObjectSpec("cloth", "cloth", half, (float(c[0]), float(c[1])), float(rng.uniform(-math.pi, math.pi)),
                       rgba, mass=0.05, friction=1.0)  # fmt: skip
    T = np.eye(4)
    T[:3, :3] = _topdown(u)
    T[:3, 3] = [start[0], start[1], CLOTH_PRESS_Z]
    return {"scene": base.replace(objects=(cloth,)), "target": "cloth",
            "goal_xyz": np.array([goal[0], goal[1], CLOTH_RADIUS]), "start_tcp": T}  # fmt: skip


def cloth_point_indices(env, name: str, body_ids: np.ndarray) -> np.ndarray:
    """Indices of the points labelled with any vertex body of cloth ``name``."""
    vb = env.info.cloth_vertex_bodies.get(name)
    if vb is None:
        raise ConfigError(
            f"{name!r} is not a cloth of this scene; cloths: {sorted(env.info.cloth_vertex_bodies)}"
        )
    return np.flatnonzero(np.isin(body_ids, vb))


def cloth_goal(env, name: str, goal_xyz: np.ndarray, points: np.ndarray, body_ids: np.ndarray):
    """:class:`pwkit.plan.PointGoal`: cloth ``name``'s points moved by goal minus its centroid
    (in the table plane)."""
    from pwkit.plan import PointGoal

    idx = cloth_point_indices(env, name, body_ids)
    if idx.size == 0:
        raise ConfigError(f"no visible point of cloth {name!r}")
    offset = np.asarray(goal_xyz, dtype=np.float64) - env.object_pose(name)[:3]
    offset[2] = 0.0
    return PointGoal.translate(points, idx, offset)
