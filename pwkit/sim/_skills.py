"""Scripted manipulation skills: Cartesian keyframes for the pinch point, then IK joint targets.

Skills: ``push``, ``grasp_lift``, ``drag``, ``open_drawer``, ``sweep``, ``reach`` (free
motion, no contact), ``near_miss`` (a push-height pass beside an object, or a retreat from
it, without touching it), and the task families' interactions: ``push_door`` (a door pushed
open along its arc), ``close_drawer`` (an open drawer pushed shut: :func:`prepare_skill` opens
it first), ``tool_sweep`` (the stick pushed into the puck in front of it) and ``cloth_drag`` (the
closed fingertips pressed onto a cloth drag it across the table; needs a cloth in the scene,
see :func:`scene_with_cloth`). Each returns keyframes of the tool centre point (the Robotiq ``pinch``
site, whose z axis is the approach direction and y axis the finger closing direction) which
:func:`keyframes_to_joint_targets` turns into ``(T, 8)`` joint targets at the control rate by
minimum-jerk interpolation and damped-least-squares IK (warm-started frame to frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pwkit.errors import ConfigError
from pwkit.geometry import axis_angle_to_matrix, make_transform, rotation_error
from pwkit.robot import FINGER_CLOSED
from pwkit.sim._backend import import_mujoco
from pwkit.sim._scene import as_rng

SkillName = Literal["push", "grasp_lift", "drag", "open_drawer", "sweep", "reach", "near_miss", "push_door",
                    "close_drawer", "tool_sweep", "cloth_drag"]  # fmt: skip
SKILLS: tuple[str, ...] = ("push", "grasp_lift", "drag", "open_drawer", "sweep", "reach", "near_miss",
                           "push_door", "close_drawer", "tool_sweep", "cloth_drag")  # fmt: skip
#: What each skill needs in the scene (object kinds or names); skills not listed need a loose object.
#: ``cloth_drag`` needs nothing: the sample generator adds its cloth (:func:`scene_with_cloth`).
SKILL_NEEDS = {"open_drawer": "drawer", "close_drawer": "drawer", "push_door": "door", "tool_sweep": "stick",
               "reach": None, "cloth_drag": None}  # fmt: skip
#: Distance range between a near miss's path (the pinch point) and the object's footprint
#: circle, m. The closed fingers reach about 1.5 cm from the pinch point, so this leaves gaps of
#: about 0.5-4.5 cm (more on a box's flat side).
NEAR_MISS_GAP = (0.02, 0.06)

OPEN = 0.0
CLOSED = FINGER_CLOSED
_HOVER = 0.12


@dataclass(frozen=True)
class Keyframe:
    """Reach ``T_world_tcp`` (4, 4) with finger target ``finger`` (rad) after ``duration`` s."""

    T_world_tcp: np.ndarray
    finger: float
    duration: float


@dataclass
class SkillPlan:
    """A planned skill: its name, target object, keyframes and, once solved, joint targets."""

    skill: str
    target: str | None
    keyframes: list[Keyframe]
    q_targets: np.ndarray | None = None
    ik_error: float = 0.0
    goal_xyz: np.ndarray | None = None


def topdown_rotation(closing_axis, *, reference: np.ndarray | None = None) -> np.ndarray:
    """Pinch-site rotation (3, 3) pointing down with fingers closing along ``closing_axis``.

    The sign of the axis (a parallel gripper is symmetric) is chosen closest to ``reference``'s
    closing axis, so the wrist turns the short way.
    """
    d = np.asarray(closing_axis, dtype=np.float64).copy()
    d[2] = 0.0
    d /= np.linalg.norm(d)
    if reference is not None and float(d @ reference[:, 1]) < 0:
        d = -d
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(d, z)
    return np.stack([x, d, z], axis=1)


def _obj_frame(env, name: str):
    T = env.body_pose(env.info.object_bodies[name])
    return T


def _footprint(o) -> float:
    return math.hypot(o.size[0], o.size[1]) if o.kind == "box" else o.size[0]


def _loose(env) -> list:
    return [o for o in env.scene.objects if o.kind in ("box", "cylinder")]


def _near_miss(o, c: np.ndarray, R_now: np.ndarray, rng: np.random.Generator) -> SkillPlan:
    """A push-like motion at push height that misses the object (it should not move).

    Half of them pass beside it, parallel to a push but offset sideways; the other half start
    just behind it and back away. Without such clips a model can learn that objects near a
    moving gripper move with it, contact or not. ``goal_xyz`` is where the object already is.
    """
    up = np.array([0, 0, 1.0])
    a = rng.uniform(-math.pi, math.pi)
    u = np.array([math.cos(a), math.sin(a), 0.0])
    to_c = np.array([0.52, 0.0, 0.0]) - np.r_[c[:2], 0]
    if u @ to_c < 0:
        u = -u  # toward the workspace centre, so the gripper stays over the table
    v = np.cross(up, u)
    stand_off = _footprint(o) + rng.uniform(*NEAR_MISS_GAP)
    dist = float(rng.uniform(0.08, 0.16))
    R = topdown_rotation(u, reference=R_now)
    if rng.uniform() < 0.5:  # pass beside: from behind it to past it, offset sideways
        start = c - u * (dist / 2) + v * stand_off * rng.choice([-1.0, 1.0])
        end = start + u * dist
    else:  # retreat: from just behind it, away from it
        start = c - u * stand_off
        end = start - u * dist
    start[2] = end[2] = 0.028
    kfs = [
        Keyframe(make_transform(R, start + up * _HOVER), CLOSED, 1.1),
        Keyframe(make_transform(R, start), CLOSED, 0.8),
        Keyframe(make_transform(R, end), CLOSED, 1.4),
        Keyframe(make_transform(R, end + up * _HOVER), CLOSED, 0.7),
    ]
    return SkillPlan("near_miss", o.name, kfs, goal_xyz=c.copy())


def _closing_axis_for(o, T_obj) -> np.ndarray:
    if o.kind == "box" and o.size[0] > o.size[1]:
        return T_obj[:3, 1]
    return T_obj[:3, 0]


def plan_skill(env, skill: SkillName, rng=None, *, target: str | None = None) -> SkillPlan:
    """Keyframes for ``skill`` on the env's current state.

    Args:
        env: a :class:`pwkit.sim.TabletopEnv`.
        skill: one of :data:`SKILLS`.
        rng: generator or seed for the random choices (target, direction, distances).
        target: object name; drawn from the suitable objects when None.

    Raises:
        ConfigError: unknown skill, or no object suits it (e.g. ``open_drawer`` without drawer).
    """
    rng = as_rng(rng)
    if skill not in SKILLS:
        raise ConfigError(f"unknown skill {skill!r}; choose from {list(SKILLS)}")
    R_now = env.tcp_pose()[:3, :3]
    if skill == "cloth_drag":
        return _cloth_drag(env, rng, R_now, target)
    loose = _loose(env)
    if skill == "reach":
        kfs = []
        R = R_now
        for _ in range(3):
            p = np.array([rng.uniform(0.35, 0.65), rng.uniform(-0.2, 0.2), rng.uniform(0.12, 0.3)])
            yaw = rng.uniform(-0.6, 0.6)
            R = axis_angle_to_matrix([0, 0, 1], yaw) @ topdown_rotation(R_now[:, 1])
            kfs.append(Keyframe(make_transform(R, p), float(rng.choice([OPEN, CLOSED * 0.6])), 1.3))
        return SkillPlan(skill, None, kfs)
    if skill == "open_drawer":
        drawers = [o for o in env.scene.objects if o.kind == "drawer"]
        if not drawers:
            raise ConfigError("skill 'open_drawer' needs a drawer in the scene; none present")
        o = drawers[0]
        T = env.body_pose(env.info.object_bodies[o.name])
        hx = o.size[0]
        u = -T[:3, 0]  # pull direction (toward the robot)
        hook = T[:3, :3] @ np.array([-hx - 0.026, 0.0, 0.0]) + T[:3, 3]
        hook[2] = T[2, 3] - 0.004
        R = topdown_rotation(T[:3, 1], reference=R_now)
        pull = float(rng.uniform(0.07, 0.11))
        up = np.array([0, 0, 1.0])
        kfs = [
            Keyframe(make_transform(R, hook + up * _HOVER), CLOSED, 1.2),
            Keyframe(make_transform(R, hook), CLOSED, 0.9),
            Keyframe(make_transform(R, hook + u * pull), CLOSED, 1.6),
            Keyframe(make_transform(R, hook + u * (pull - 0.012)), CLOSED, 0.3),
            Keyframe(make_transform(R, hook + u * (pull - 0.012) + up * _HOVER), CLOSED, 0.8),
        ]
        return SkillPlan(skill, o.name, kfs, goal_xyz=None)
    if skill == "close_drawer":
        return _close_drawer(env, rng, R_now)
    if skill == "push_door":
        return _push_door(env, rng, R_now)
    if skill == "tool_sweep":
        return _tool_sweep(env, rng, R_now)
    if not loose:
        raise ConfigError(f"skill {skill!r} needs a loose object; the scene has none")
    o = loose[int(rng.integers(len(loose)))] if target is None else env.scene.object(target)
    T = env.body_pose(env.info.object_bodies[o.name])
    c = T[:3, 3].copy()
    top = c[2] + o.height / 2
    up = np.array([0, 0, 1.0])
    if skill in ("push", "sweep"):
        # Aim roughly toward the workspace centre so objects stay on the table.
        centre = np.array([0.52, 0.0, c[2]]) + np.r_[rng.uniform(-0.08, 0.08, 2), 0]
        u = centre - c
        u[2] = 0
        if np.linalg.norm(u) < 0.03:
            a = rng.uniform(-math.pi, math.pi)
            u = np.array([math.cos(a), math.sin(a), 0.0])
        u /= np.linalg.norm(u)
        a = rng.uniform(-0.5, 0.5)
        u = axis_angle_to_matrix(up, a) @ u
        dist = float(rng.uniform(0.06, 0.12))
        z = 0.028
        start = c - u * (_footprint(o) + 0.035)
        start[2] = z
        end = start + u * (dist + 0.02)
        if skill == "push":
            R = topdown_rotation(u, reference=R_now)
            R_end = R
        else:
            v = np.cross(up, u)
            R = topdown_rotation(v, reference=R_now)
            R_end = axis_angle_to_matrix(up, rng.uniform(-0.4, 0.4)) @ R
            start = start - v * rng.uniform(-0.02, 0.02)
        kfs = [
            Keyframe(make_transform(R, start + up * _HOVER), CLOSED, 1.1),
            Keyframe(make_transform(R, start), CLOSED, 0.8),
            Keyframe(make_transform(R_end, end), CLOSED, 1.4 if skill == "push" else 1.0),
            Keyframe(make_transform(R_end, end + up * _HOVER), CLOSED, 0.7),
        ]
        goal = c + u * dist
        return SkillPlan(skill, o.name, kfs, goal_xyz=goal)
    if skill == "near_miss":
        return _near_miss(o, c, R_now, rng)
    # grasp_lift / drag
    R = topdown_rotation(_closing_axis_for(o, T), reference=R_now)
    z = max(top - 0.022, 0.021)
    g = np.array([c[0], c[1], z])
    kfs = [
        Keyframe(make_transform(R, g + up * _HOVER), OPEN, 1.1),
        Keyframe(make_transform(R, g), OPEN, 0.8),
        Keyframe(make_transform(R, g), CLOSED, 0.6),
    ]
    if skill == "grasp_lift":
        lift = float(rng.uniform(0.1, 0.16))
        kfs += [Keyframe(make_transform(R, g + up * lift), CLOSED, 1.0),
                Keyframe(make_transform(R, g + up * lift), CLOSED, 0.4)]
        goal = c + up * lift
    else:
        a = rng.uniform(-math.pi, math.pi)
        u = np.array([math.cos(a), math.sin(a), 0.0])
        to_c = np.array([0.52, 0.0, 0.0]) - np.r_[c[:2], 0]
        if u @ to_c < 0:
            u = -u
        dist = float(rng.uniform(0.07, 0.12))
        h = g + up * 0.006
        kfs += [Keyframe(make_transform(R, h + u * dist), CLOSED, 1.4),
                Keyframe(make_transform(R, h + u * dist), OPEN, 0.4),
                Keyframe(make_transform(R, h + u * dist + up * _HOVER), OPEN, 0.7)]
        goal = c + u * dist
    return SkillPlan(skill, o.name, kfs, goal_xyz=goal)


def _cloth_drag(env, rng: np.random.Generator, R_now: np.ndarray, target: str | None) -> SkillPlan:
    """Press the closed fingertips onto a cloth (tool frame at ``CLOTH_PRESS_Z``) at a point
    within 5 cm of its centre, drag it 6-12 cm toward the workspace, turning up to 0.4 rad, lift.
    ``goal_xyz`` is the cloth centroid moved by the drag (the cloth follows ~93 % of it)."""
    from pwkit.sim._cloth import CLOTH_PRESS_Z

    cloths = sorted(env.info.cloth_vertex_bodies) if target is None else [target]
    if not cloths:
        raise ConfigError("skill 'cloth_drag' needs a cloth in the scene; none present")
    name = cloths[int(rng.integers(len(cloths)))]
    c = env.object_pose(name)[:3]
    up = np.array([0, 0, 1.0])
    to_c = np.array([0.52, 0.0, 0.0]) + np.r_[rng.uniform(-0.08, 0.08, 2), 0.0] - np.r_[c[:2], 0.0]
    a = math.atan2(to_c[1], to_c[0]) + rng.uniform(-0.8, 0.8)
    u = np.array([math.cos(a), math.sin(a), 0.0])
    press = c + np.r_[rng.uniform(-0.05, 0.05, 2), 0.0] - u * 0.02
    press[2] = CLOTH_PRESS_Z
    dist = float(rng.uniform(0.06, 0.12))
    R = topdown_rotation(np.cross(up, u), reference=R_now)
    R_end = axis_angle_to_matrix(up, rng.uniform(-0.4, 0.4)) @ R
    end = press + u * dist
    kfs = [
        Keyframe(make_transform(R, press + up * _HOVER), CLOSED, 1.1),
        Keyframe(make_transform(R, press), CLOSED, 0.9),
        Keyframe(make_transform(R_end, end), CLOSED, 1.5),
        Keyframe(make_transform(R_end, end + up * _HOVER), CLOSED, 0.7),
    ]
    return SkillPlan("cloth_drag", name, kfs, goal_xyz=c + u * dist * 0.93)


def scene_with_cloth(scene, rng=None, *, name: str = "cloth"):
    """``scene`` with a cloth (16-20 cm a side) added in the workspace; the loose objects within
    3 cm of it are dropped, and any drawer or door (there is no room for both beside the cloth)."""
    from pwkit.sim._scene import ObjectSpec, _color

    rng = as_rng(rng)
    half = (float(rng.uniform(0.08, 0.1)), float(rng.uniform(0.08, 0.1)))
    xy = np.array([rng.uniform(0.46, 0.6), rng.uniform(-0.12, 0.12)])
    cloth = ObjectSpec(name, "cloth", half, (float(xy[0]), float(xy[1])), float(rng.uniform(-math.pi, math.pi)),
                       _color(rng), mass=0.05, friction=1.0)  # fmt: skip
    keep = [o for o in scene.objects if o.kind in ("box", "cylinder")
            and np.linalg.norm(np.asarray(o.xy) - xy) > math.hypot(*half) + _footprint(o) + 0.03]  # fmt: skip
    return scene.replace(objects=(*keep, cloth))


def scene_allows(env, skill: str) -> bool:
    """Whether the scene holds what ``skill`` needs (see :data:`SKILL_NEEDS`)."""
    need = SKILL_NEEDS.get(skill, "loose")
    if need is None:
        return True
    if need == "loose":
        return bool(_loose(env))
    return any(o.kind == need or o.name == need for o in env.scene.objects)


def prepare_skill(env, skill: str, rng=None) -> None:
    """Put the scene in the state ``skill`` starts from (``close_drawer``: the drawer opened
    5-9 cm); other skills start from the scene as it is."""
    if skill != "close_drawer":
        return
    mujoco = import_mujoco()
    rng = as_rng(rng)
    o = _first(env, "drawer", "close_drawer")
    env.data.qpos[env.info.object_joint_qpos[o.name]] = float(rng.uniform(0.05, 0.09))
    mujoco.mj_forward(env.model, env.data)


def _first(env, kind: str, skill: str):
    for o in env.scene.objects:
        if o.kind == kind or o.name == kind:
            return o
    raise ConfigError(f"skill {skill!r} needs a {kind} in the scene; none present")


def _close_drawer(env, rng, R_now) -> SkillPlan:
    """From 5 cm in front of the open drawer's handle, at its height, push it shut (and a little
    past, which its stop absorbs)."""
    o = _first(env, "drawer", "close_drawer")
    T = env.body_pose(env.info.object_bodies[o.name])
    front = T[:3, 0]  # into the cabinet
    opening = env.joint_value(o.name)
    handle = T[:3, :3] @ np.array([-o.size[0] - 0.056, 0.0, 0.0]) + T[:3, 3]
    start = handle - front * 0.04 + np.cross([0, 0, 1.0], front) * rng.uniform(-0.02, 0.02)
    start[2] = T[2, 3]
    R = topdown_rotation(np.cross([0, 0, 1.0], front), reference=R_now)
    up = np.array([0, 0, 1.0])
    end = start + front * (0.04 + opening + rng.uniform(-0.02, 0.01))
    kfs = [Keyframe(make_transform(R, start + up * _HOVER), CLOSED, 1.1),
           Keyframe(make_transform(R, start), CLOSED, 0.8),
           Keyframe(make_transform(R, end), CLOSED, 1.4),
           Keyframe(make_transform(R, end - front * 0.02 + up * _HOVER), CLOSED, 0.8)]  # fmt: skip
    return SkillPlan("close_drawer", o.name, kfs)


def _push_door(env, rng, R_now) -> SkillPlan:
    """Push the door open by 0.25-0.8 rad: the gripper follows the arc of a point at 55-80 % of
    the panel's width, 1.5 cm off its face (the pads' half thickness), in four keyframes."""
    from pwkit.geometry import rotation_z

    o = _first(env, "door", "push_door")
    T = env.body_pose(env.info.object_bodies[o.name])  # the panel: origin on the hinge
    hw, ht = o.size[0], o.size[1]
    r = 2 * hw * rng.uniform(0.55, 0.8)
    angle = float(rng.uniform(0.25, 0.8))
    z = 0.035
    up = np.array([0, 0, 1.0])

    def at(theta: float, off: float) -> np.ndarray:
        p = T[:3, :3] @ rotation_z(theta)[:3, :3] @ np.array([ht + off, r, 0.0]) + T[:3, 3]
        p[2] = z
        return p

    def rot(theta: float) -> np.ndarray:
        push = T[:3, :3] @ rotation_z(theta)[:3, :3] @ np.array([-1.0, 0.0, 0.0])
        return topdown_rotation(np.cross(up, push), reference=R_now)

    kfs = [Keyframe(make_transform(rot(0.0), at(0.0, 0.045) + up * _HOVER), CLOSED, 1.1),
           Keyframe(make_transform(rot(0.0), at(0.0, 0.045)), CLOSED, 0.8)]  # fmt: skip
    for th in np.linspace(angle / 3, angle, 3):
        kfs.append(Keyframe(make_transform(rot(th), at(th, 0.015)), CLOSED, 0.7))
    kfs.append(Keyframe(make_transform(rot(angle), at(angle, 0.05) + up * _HOVER), CLOSED, 0.8))
    return SkillPlan("push_door", o.name, kfs)


def _tool_sweep(env, rng, R_now) -> SkillPlan:
    """Push the stick at a point near its middle toward the puck in front of it, so the stick
    sweeps the puck 4-10 cm."""
    stick, puck = _first(env, "stick", "tool_sweep"), _first(env, "puck", "tool_sweep")
    Ts = env.body_pose(env.info.object_bodies[stick.name])
    cp = env.body_pose(env.info.object_bodies[puck.name])[:3, 3]
    cs = Ts[:3, 3]
    u = Ts[:3, 0].copy()  # the stick's short axis
    u[2] = 0.0
    u /= np.linalg.norm(u)
    if u @ (cp - cs) < 0:
        u = -u
    up = np.array([0, 0, 1.0])
    along = Ts[:3, 1] * rng.uniform(-0.3, 0.3) * stick.size[1]
    start = cs + along - u * (stick.size[0] + 0.035)
    start[2] = 0.028
    dist = float(np.linalg.norm((cp - cs)[:2])) + rng.uniform(0.04, 0.1)
    R = topdown_rotation(np.cross(up, u), reference=R_now)
    end = start + u * dist
    kfs = [Keyframe(make_transform(R, start + up * _HOVER), CLOSED, 1.1),
           Keyframe(make_transform(R, start), CLOSED, 0.8),
           Keyframe(make_transform(R, end), CLOSED, 1.6),
           Keyframe(make_transform(R, end + up * _HOVER), CLOSED, 0.7)]  # fmt: skip
    return SkillPlan("tool_sweep", puck.name, kfs, goal_xyz=cp + u * (dist - 0.035 - stick.size[0]))


def _minjerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def keyframes_to_joint_targets(env, keyframes: list[Keyframe], *, start_q=None) -> tuple[np.ndarray, float]:
    """Dense ``(T, 8)`` joint targets at ``env.config.control_hz`` following the keyframes.

    Returns ``(q_targets, worst IK position error in m)``.
    """
    hz = env.config.control_hz
    q = np.asarray(env.joint_positions() if start_q is None else start_q, dtype=np.float64)
    T_prev = env.tcp_pose()
    f_prev = float(q[7])
    q_arm = q[:7].copy()
    out = []
    worst = 0.0
    for kf in keyframes:
        n = max(1, int(round(kf.duration * hz)))
        p0, p1 = T_prev[:3, 3], kf.T_world_tcp[:3, 3]
        R0, R1 = T_prev[:3, :3], kf.T_world_tcp[:3, :3]
        w = rotation_error(R1, R0)
        ang = np.linalg.norm(w)
        for k in range(1, n + 1):
            s = float(_minjerk(np.array(k / n)))
            p = p0 + s * (p1 - p0)
            R = (axis_angle_to_matrix(w, s * ang) if ang > 1e-9 else np.eye(3)) @ R0
            q_arm, err = env.solve_ik(make_transform(R, p), q_init=q_arm, iters=60)
            worst = max(worst, err)
            f = f_prev + min(1.0, 2.0 * k / n) * (kf.finger - f_prev)
            out.append(np.r_[q_arm, f])
        T_prev = kf.T_world_tcp
        f_prev = kf.finger
    return np.asarray(out), worst


def make_skill_plan(env, skill: SkillName, rng=None, *, target: str | None = None) -> SkillPlan:
    """:func:`plan_skill` then :func:`keyframes_to_joint_targets`."""
    plan = plan_skill(env, skill, rng, target=target)
    plan.q_targets, plan.ik_error = keyframes_to_joint_targets(env, plan.keyframes)
    return plan
