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

import numpy as np

from pwkit.errors import ConfigError
from pwkit.tasks._families import _in_workspace, _start_pose, register_task
from pwkit.tasks._tasks import PLANAR_PUSH, TaskSpec

#: How far behind the cloth's centre (opposite the goal) the gripper presses, m.
CLOTH_GRIP_BACK = 0.04
_CENTRE_RANGE = ((0.48, 0.58), (-0.10, 0.10))
_GOAL_DIST = (0.08, 0.10)


@register_task("cloth_drag", "deformable")
def _cloth_drag(seed: int, rng: np.random.Generator, base) -> TaskSpec:
    """``cloth_drag`` from its seed's stream ``rng`` and the seed's base scene (cameras, table)."""
    from pwkit.sim import CLOTH_PRESS_Z, CLOTH_RADIUS, ObjectSpec

    for _ in range(100):
        c = np.array([rng.uniform(*_CENTRE_RANGE[0]), rng.uniform(*_CENTRE_RANGE[1])])
        a = rng.uniform(-math.pi, math.pi)
        u = np.array([math.cos(a), math.sin(a)])
        goal = c + rng.uniform(*_GOAL_DIST) * u
        start = c - CLOTH_GRIP_BACK * u
        if _in_workspace(goal) and _in_workspace(start):
            break
    else:  # pragma: no cover - the ranges above always leave room
        raise ConfigError(f"cloth_drag seed {seed}: no goal inside the workspace")
    half = (float(rng.uniform(0.08, 0.1)), float(rng.uniform(0.08, 0.1)))
    hue = float(rng.uniform(0.0, 1.0))
    rgba = (0.3 + 0.5 * hue, 0.35, 0.85 - 0.5 * hue, 1.0)
    cloth = ObjectSpec("cloth", "cloth", half, (float(c[0]), float(c[1])), float(rng.uniform(-math.pi, math.pi)),
                       rgba, mass=0.05, friction=1.0)  # fmt: skip
    # the goal centroid: where the resting centroid (at the vertex height) is moved to
    return TaskSpec("cloth_drag", seed, base.replace(objects=(cloth,)), "cloth", np.r_[goal, 0.88 * CLOTH_RADIUS],
                    _start_pose(start, u, CLOTH_PRESS_Z), action_mask=PLANAR_PUSH, family="deformable")  # fmt: skip


__all__: list[str] = []
