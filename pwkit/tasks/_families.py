"""The task families and their seeded instances (:func:`make_task`).

Families (:data:`FAMILIES`), after the paper's real-robot tasks:

- ``pushing``: ``push`` (a box), ``push_cylinder`` (a cylinder past an obstacle box beside its
  path), ``push_slab`` (a flat, book-like slab 2.4-3 cm thick), each to a goal 10 cm away.
  Success: the object's centre within 3 cm of its goal.
- ``articulation``: ``open_door`` (a panel on a vertical hinge, pushed open to a goal angle of
  0.45-0.65 rad; success: opened to at least 0.1 rad short of it), ``open_drawer`` (a closed
  drawer pulled out 5-7 cm with the closed fingers hooked behind its handle; success: opened to
  at least 1.5 cm short of the goal) and ``close_drawer`` (a drawer opened 6-8 cm, pushed shut;
  success: at most 1.5 cm open).
- ``tool``: ``tool_sweep`` (a stick lies across the way between the gripper and a small puck;
  the gripper pushes the stick, which sweeps the puck to a goal 8 cm beyond it; success: the
  puck's centre within 3 cm of its goal).
- ``deformable``: ``cloth_drag`` (a cloth dragged 8-10 cm across the table by the pressed closed
  fingertips; success: its vertex centroid within 3 cm of the goal), in
  :mod:`pwkit.tasks._deformable`.

Each instance is drawn from its seed alone (the same seed gives the same scene, goal and start on
every machine); the goal a planner gets is target points (:func:`pwkit.tasks.goal_for`), as a user
would click them.

Conventions: world = robot base, metres, radians; the table top is z = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from pwkit.errors import ConfigError, UnknownNameError
from pwkit.tasks._tasks import PLANAR_PUSH, TaskSpec

_WORKSPACE = (0.40, 0.66, -0.20, 0.20)
#: Height of the tool centre point for table-top pushes, m (the closed pads reach ~1.3 cm lower).
PUSH_Z = 0.028

#: Each task's key into its seed's random stream (fixed forever: a task's instances must not change
#: when tasks are added).
_STREAM = {"push": 0, "push_cylinder": 1, "close_drawer": 2, "push_slab": 3, "open_door": 4,
           "open_drawer": 5, "tool_sweep": 6, "cloth_drag": 7}  # fmt: skip

_BUILDERS: dict[str, Callable[[int, np.random.Generator, object], TaskSpec]] = {}
FAMILIES: dict[str, tuple[str, ...]] = {"pushing": (), "articulation": (), "deformable": (), "tool": ()}


def register_task(name: str, family: str):
    """Decorator: register ``builder(seed, rng, base_scene) -> TaskSpec`` as task ``name``."""
    if family not in FAMILIES:
        raise ConfigError(f"unknown task family {family!r}; choose from {list(FAMILIES)}")
    if name not in _STREAM:
        raise ConfigError(f"task {name!r} has no random stream key; add it to _STREAM")

    def wrap(builder):
        _BUILDERS[name] = builder
        if name not in FAMILIES[family]:
            FAMILIES[family] = (*FAMILIES[family], name)
        return builder

    return wrap


def task_names() -> tuple[str, ...]:
    """Every registered task, family by family."""
    return tuple(t for names in FAMILIES.values() for t in names)


def family_of(name: str) -> str:
    """The family of task ``name``."""
    for fam, names in FAMILIES.items():
        if name in names:
            return fam
    raise UnknownNameError(f"unknown task {name!r}; choose from {list(task_names())}")


def expand_tasks(text: str) -> list[str]:
    """Task names from a comma-separated list of task names, family names or ``all``."""
    out: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if part == "all":
            names = task_names()
        elif part in FAMILIES:
            names = FAMILIES[part]
        elif part in _BUILDERS:
            names = (part,)
        else:
            raise UnknownNameError(f"unknown task or family {part!r}; choose from 'all', "
                                   f"{list(FAMILIES)} or {list(task_names())}")  # fmt: skip
        out += [n for n in names if n not in out]
    if not out:
        raise ConfigError(f"expected at least one task name, got {text!r}")
    return out


def make_task(name: str, seed: int) -> TaskSpec:
    """Draw task ``name`` (one of :func:`task_names`) from ``seed`` (deterministic)."""
    from pwkit.sim import SceneConfig, sample_scene

    if name not in _BUILDERS:
        raise UnknownNameError(f"unknown task {name!r}; choose from {list(task_names())}")
    rng = np.random.default_rng([seed, _STREAM[name]])
    base = sample_scene(int(seed), config=SceneConfig(min_objects=0, max_objects=0, drawer_prob=0.0))
    return _BUILDERS[name](int(seed), rng, base)


# ---------------------------------------------------------------------------------------------
# helpers


def _topdown(u: np.ndarray) -> np.ndarray:
    """Tool-frame rotation pointing down with its x axis along the push direction u, so the
    fingers (which close along the tool frame's y) sit side by side across the push: a wide,
    thin pusher."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.array([u[0], u[1], 0.0]) / np.hypot(u[0], u[1])
    y = np.cross(z, x)
    return np.stack([x, y, z], 1)


def _start_pose(xy, u, z: float) -> np.ndarray:
    """Tool pose at ``xy``, height ``z``, pointing down, pushing along ``u`` (see _topdown)."""
    T = np.eye(4)
    T[:3, :3] = _topdown(np.r_[u, 0.0])
    T[:3, 3] = [xy[0], xy[1], z]
    return T


def _in_workspace(p) -> bool:
    x0, x1, y0, y1 = _WORKSPACE
    return x0 <= p[0] <= x1 and y0 <= p[1] <= y1


def _push_line(rng, *, behind: float, reach: float = 0.10, x_range=(0.45, 0.60), y_range=(-0.12, 0.12)):
    """Object centre, push direction, goal and gripper start (start ``behind`` m behind the
    centre, goal ``reach`` m ahead), redrawn until all lie in the workspace."""
    for _ in range(100):
        xy = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        a = rng.uniform(-math.pi, math.pi)
        u = np.array([math.cos(a), math.sin(a)])
        goal, start = xy + reach * u, xy - behind * u
        if _in_workspace(goal) and _in_workspace(start) and start[0] > 0.36:
            break
    return xy, u, goal, start


def _side(rng, u) -> np.ndarray:
    return np.array([-u[1], u[0]]) * rng.choice([-1.0, 1.0])


# ---------------------------------------------------------------------------------------------
# pushing


@register_task("push", "pushing")
def _push(seed, rng, base) -> TaskSpec:
    from pwkit.sim import ObjectSpec

    xy, u, goal, start = _push_line(rng, behind=0.085)
    size = (rng.uniform(0.025, 0.03), rng.uniform(0.025, 0.03), rng.uniform(0.025, 0.035))
    objs = [ObjectSpec("target", "box", size, tuple(xy), float(rng.uniform(-math.pi, math.pi)),
                       (0.85, 0.25, 0.2, 1.0), mass=0.1)]  # fmt: skip
    # a distractor well away from the path
    objs.append(ObjectSpec("distractor", "box", (0.025, 0.025, 0.03), tuple(xy + 0.16 * _side(rng, u)),
                           0.3, (0.2, 0.4, 0.85, 1.0), mass=0.1))  # fmt: skip
    return TaskSpec("push", seed, base.replace(objects=tuple(objs)), "target", np.r_[goal, objs[0].height / 2],
                    _start_pose(start, u, 0.03), action_mask=PLANAR_PUSH, family="pushing")  # fmt: skip


@register_task("push_cylinder", "pushing")
def _push_cylinder(seed, rng, base) -> TaskSpec:
    from pwkit.sim import ObjectSpec

    xy, u, goal, start = _push_line(rng, behind=0.085)
    objs = [ObjectSpec("target", "cylinder", (0.03, 0.035), tuple(xy), 0.0, (0.2, 0.75, 0.3, 1.0), mass=0.1)]
    mid = xy + 0.05 * u + 0.085 * _side(rng, u)
    objs.append(ObjectSpec("obstacle", "box", (0.02, 0.03, 0.04), tuple(mid), float(math.atan2(u[1], u[0])),
                           (0.5, 0.5, 0.55, 1.0), mass=0.3))  # fmt: skip
    return TaskSpec("push_cylinder", seed, base.replace(objects=tuple(objs)), "target",
                    np.r_[goal, objs[0].height / 2], _start_pose(start, u, 0.03), action_mask=PLANAR_PUSH,
                    family="pushing")  # fmt: skip


@register_task("push_slab", "pushing")
def _push_slab(seed, rng, base) -> TaskSpec:
    from pwkit.sim import ObjectSpec

    size = (rng.uniform(0.055, 0.07), rng.uniform(0.04, 0.05), rng.uniform(0.012, 0.015))
    yaw = float(rng.uniform(-math.pi, math.pi))
    # the gripper starts 3.5 cm behind the slab's edge along the push, wherever the push points
    xy, u, goal, start = _push_line(rng, behind=math.hypot(size[0], size[1]) + 0.035)
    objs = [ObjectSpec("target", "box", size, tuple(xy), yaw, (0.25, 0.3, 0.7, 1.0), mass=0.15, friction=0.6)]
    return TaskSpec("push_slab", seed, base.replace(objects=tuple(objs)), "target", np.r_[goal, size[2]],
                    _start_pose(start, u, PUSH_Z), action_mask=PLANAR_PUSH, family="pushing")  # fmt: skip


# ---------------------------------------------------------------------------------------------
# articulation


def _drawer(rng):
    from pwkit.sim import ObjectSpec

    size = (rng.uniform(0.08, 0.1), rng.uniform(0.1, 0.13), rng.uniform(0.045, 0.06))
    xy = np.array([rng.uniform(0.68, 0.72), rng.uniform(-0.08, 0.08)])
    yaw = math.atan2(-xy[1], -xy[0]) + math.pi + rng.uniform(-0.15, 0.15)
    front = np.array([math.cos(yaw), math.sin(yaw)])  # local +x (back) in world; pull is -x
    return ObjectSpec("drawer", "drawer", size, tuple(xy), yaw, (0.6, 0.55, 0.3, 1.0), mass=0.3), xy, front


@register_task("close_drawer", "articulation")
def _close_drawer(seed, rng, base) -> TaskSpec:
    o, xy, front = _drawer(rng)
    opening = float(rng.uniform(0.06, 0.08))
    handle = xy - front * (o.size[0] + opening + 0.05)
    T = _start_pose(handle - front * 0.05, front, o.size[2])
    return TaskSpec("close_drawer", seed, base.replace(objects=(o,)), "drawer", np.array([xy[0], xy[1], o.size[2]]),
                    T, joint_start=opening, joint_goal=0.0, joint_tol=0.015, family="articulation")  # fmt: skip


@register_task("open_drawer", "articulation")
def _open_drawer(seed, rng, base) -> TaskSpec:
    o, xy, front = _drawer(rng)
    goal = float(rng.uniform(0.05, 0.07))
    # the closed fingers stand in the slot between the drawer's front and its handle bar
    hook = xy - front * (o.size[0] + 0.028)
    T = _start_pose(hook, -front, o.size[2] - 0.004)
    return TaskSpec("open_drawer", seed, base.replace(objects=(o,)), "drawer", np.array([xy[0], xy[1], o.size[2]]),
                    T, joint_goal=goal, joint_tol=0.015, action_mask=PLANAR_PUSH,
                    family="articulation")  # fmt: skip


@register_task("open_door", "articulation")
def _open_door(seed, rng, base) -> TaskSpec:
    from pwkit.geometry import rotation_z
    from pwkit.sim import ObjectSpec

    hw, hh = rng.uniform(0.06, 0.075), rng.uniform(0.028, 0.032)
    centre = np.array([rng.uniform(0.56, 0.62), rng.uniform(-0.06, 0.06)])
    yaw = math.pi + rng.uniform(-0.3, 0.3)  # the door's +x faces the robot: it opens away from it
    R = rotation_z(yaw)[:2, :2]
    hinge = centre - R @ np.array([0.0, hw])
    o = ObjectSpec("door", "door", (hw, 0.006, hh), tuple(hinge), float(yaw), (0.75, 0.6, 0.35, 1.0), mass=0.2)
    # Push 4 cm off the panel's face, at 70 % of its width from the hinge. The panel is 6 cm
    # tall, so it meets the closed pads only, not the fingers' open linkage above them.
    start = hinge + R @ np.array([0.006 + 0.04, 1.4 * hw])
    T = _start_pose(start, R @ np.array([-1.0, 0.0]), 0.035)
    return TaskSpec("open_door", seed, base.replace(objects=(o,)), "door", np.r_[hinge, 0.0], T,
                    joint_goal=float(rng.uniform(0.45, 0.65)), joint_tol=0.1, action_mask=PLANAR_PUSH,
                    family="articulation")  # fmt: skip


# ---------------------------------------------------------------------------------------------
# tool use


@register_task("tool_sweep", "tool")
def _tool_sweep(seed, rng, base) -> TaskSpec:
    from pwkit.sim import ObjectSpec

    r = float(rng.uniform(0.02, 0.025))
    half_len = float(rng.uniform(0.08, 0.1))
    gap = 0.012 + r + 0.015  # stick half-width, puck radius, 1.5 cm between them
    xy, u, goal, start = _push_line(rng, behind=gap + 0.012 + 0.035, reach=0.08, x_range=(0.5, 0.6))
    stick_xy = xy - gap * u
    objs = [ObjectSpec("puck", "cylinder", (r, 0.02), tuple(xy), 0.0, (0.9, 0.75, 0.15, 1.0), mass=0.05),
            ObjectSpec("stick", "box", (0.012, half_len, 0.012), tuple(stick_xy), float(math.atan2(u[1], u[0])),
                       (0.45, 0.3, 0.2, 1.0), mass=0.1)]  # fmt: skip
    return TaskSpec("tool_sweep", seed, base.replace(objects=tuple(objs)), "puck", np.r_[goal, 0.02],
                    _start_pose(start, u, PUSH_Z), action_mask=PLANAR_PUSH, family="tool")  # fmt: skip


from pwkit.tasks import _deformable  # noqa: E402, F401  (registers the deformable family)

#: Every task name, family by family.
TASKS: tuple[str, ...] = task_names()

__all__ = ["FAMILIES", "TASKS", "PUSH_Z", "expand_tasks", "family_of", "make_task", "register_task", "task_names"]
