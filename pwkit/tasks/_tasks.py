"""Closed-loop planning tasks in pwkit.sim: seeded scenes, goals, success tests, the episode loop.

Execution goes through :class:`pwkit.control.SimFranka` (the checks of a real run: limits,
velocities, the plan's start against the measured state); a plan it refuses ends the episode,
with the reason in :attr:`EpisodeResult.refused`.

Tasks (``TASKS``): ``push`` (a box to a goal 10 cm away), ``push_cylinder`` (a cylinder to a
goal 10 cm away past an obstacle box beside its path) and ``close_drawer`` (a drawer opened
6-8 cm, to be pushed shut). Each episode: observe RGB-D of the two external cameras, fuse the
scene point set, take the target object's points from the simulator's segmentation (standing in
for a user's click), plan, execute the first ``execute_steps`` steps, and repeat up to
``max_plans`` times or until success. Success: the object's centre within ``tol`` (3 cm) of its
goal, or for the drawer an opening of at most 1.5 cm. The gripper starts closed, pointing down, at
push height 8.5 cm behind the object (opposite the goal), or 5 cm in front of the drawer handle.

Conventions: world = robot base, metres; the table top is z = 0.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from pwkit.errors import ConfigError, UnknownNameError
from pwkit.plan import PointGoal

TaskName = Literal["push", "push_cylinder", "close_drawer"]
TASKS: tuple[str, ...] = ("push", "push_cylinder", "close_drawer")
_WORKSPACE = (0.40, 0.66, -0.20, 0.20)
DRAWER_CLOSED_BELOW = 0.015
#: Push tasks plan x, y and yaw at the start height (a table-top push). With z free, the shipped
#: world model (which predicts object motion the gripper does not cause) let MPPI lift the
#: gripper over the box and stall (push seed 1: 3.8 cm from the goal for 6 plans).
PLANAR_PUSH = (True, True, False, False, False, True, False)


@dataclass(frozen=True)
class TaskSpec:
    """One seeded task: the scene, the object to move, its goal and the robot's start pose."""

    name: str
    seed: int
    scene: Any  # pwkit.sim.SceneSpec
    target: str
    goal_xyz: np.ndarray
    start_tcp: np.ndarray
    drawer_open: float = 0.0
    tol: float = 0.03
    action_mask: tuple[bool, ...] = (True, True, True, False, False, True, False)
    """Planned action dimensions (x, y, z, rx, ry, rz, gripper): position and yaw, gripper closed
    (push tasks: planar, see :data:`PLANAR_PUSH`)."""


def _topdown(u: np.ndarray) -> np.ndarray:
    """Tool-frame rotation pointing down with its x axis along the push direction u, so the
    fingers (which close along the tool frame's y) sit side by side across the push: a wide,
    thin pusher."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.array([u[0], u[1], 0.0]) / np.hypot(u[0], u[1])
    y = np.cross(z, x)
    return np.stack([x, y, z], 1)


def _generator(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _in_workspace(p) -> bool:
    x0, x1, y0, y1 = _WORKSPACE
    return x0 <= p[0] <= x1 and y0 <= p[1] <= y1


def make_task(name: str, seed: int) -> TaskSpec:
    """Draw task ``name`` (one of :data:`TASKS`) from ``seed`` (deterministic)."""
    from pwkit.sim import ObjectSpec, SceneConfig, sample_scene

    if name not in TASKS:
        raise UnknownNameError(f"unknown task {name!r}; choose from {list(TASKS)}")
    rng = np.random.default_rng([seed, TASKS.index(name)])
    base = sample_scene(int(seed), config=SceneConfig(min_objects=0, max_objects=0, drawer_prob=0.0))
    objs = []
    if name in ("push", "push_cylinder"):
        for _ in range(100):
            xy = np.array([rng.uniform(0.45, 0.60), rng.uniform(-0.12, 0.12)])
            a = rng.uniform(-math.pi, math.pi)
            u = np.array([math.cos(a), math.sin(a)])
            goal = xy + 0.10 * u
            start = xy - 0.085 * u
            if _in_workspace(goal) and _in_workspace(start) and start[0] > 0.36:
                break
        if name == "push":
            size = (rng.uniform(0.025, 0.03), rng.uniform(0.025, 0.03), rng.uniform(0.025, 0.035))
            objs.append(ObjectSpec("target", "box", size, tuple(xy), float(rng.uniform(-math.pi, math.pi)),
                                   (0.85, 0.25, 0.2, 1.0), mass=0.1))  # fmt: skip
            # a distractor well away from the path
            v = np.array([-u[1], u[0]]) * rng.choice([-1.0, 1.0])
            objs.append(ObjectSpec("distractor", "box", (0.025, 0.025, 0.03), tuple(xy + 0.16 * v),
                                   0.3, (0.2, 0.4, 0.85, 1.0), mass=0.1))  # fmt: skip
        else:
            objs.append(ObjectSpec("target", "cylinder", (0.03, 0.035), tuple(xy), 0.0,
                                   (0.2, 0.75, 0.3, 1.0), mass=0.1))  # fmt: skip
            v = np.array([-u[1], u[0]]) * rng.choice([-1.0, 1.0])
            mid = xy + 0.05 * u + 0.085 * v
            objs.append(ObjectSpec("obstacle", "box", (0.02, 0.03, 0.04), tuple(mid),
                                   float(math.atan2(u[1], u[0])), (0.5, 0.5, 0.55, 1.0), mass=0.3))  # fmt: skip
        h = objs[0].height
        goal_xyz = np.array([goal[0], goal[1], h / 2])
        T = np.eye(4)
        T[:3, :3] = _topdown(np.r_[u, 0.0])
        T[:3, 3] = [start[0], start[1], 0.03]
        return TaskSpec(name, int(seed), base.replace(objects=tuple(objs)), "target", goal_xyz, T,
                        action_mask=PLANAR_PUSH)
    # close_drawer
    size = (rng.uniform(0.08, 0.1), rng.uniform(0.1, 0.13), rng.uniform(0.045, 0.06))
    xy = np.array([rng.uniform(0.68, 0.72), rng.uniform(-0.08, 0.08)])
    yaw = math.atan2(-xy[1], -xy[0]) + math.pi + rng.uniform(-0.15, 0.15)
    objs.append(ObjectSpec("drawer", "drawer", size, tuple(xy), yaw, (0.6, 0.55, 0.3, 1.0), mass=0.3))
    opening = float(rng.uniform(0.06, 0.08))
    front = np.array([math.cos(yaw), math.sin(yaw)])  # local +x (back) in world; pull is -x
    handle = xy - front * (size[0] + opening + 0.05)
    T = np.eye(4)
    T[:3, :3] = _topdown(np.r_[front, 0.0])
    T[:3, 3] = [*(handle - front * 0.05), size[2]]
    goal_xyz = np.array([xy[0], xy[1], size[2]])  # the drawer body's origin when closed
    return TaskSpec(name, int(seed), base.replace(objects=tuple(objs)), "drawer", goal_xyz, T, drawer_open=opening)


def setup_env(env, task: TaskSpec, ik, *, rng=0) -> None:
    """Reset ``env`` to the task: scene, drawer opening, robot at the start pose, gripper closed."""
    import mujoco

    from pwkit.robot import PANDA_HOME

    env.reset(scene=task.scene)
    if task.drawer_open > 0:
        env.data.qpos[env.info.drawer_joint_qpos] = task.drawer_open
        mujoco.mj_forward(env.model, env.data)
    res = ik.solve(task.start_tcp, np.array([*PANDA_HOME, 0.8]), iters=200, restarts=3, rng=rng)
    if not bool(res.reachable):
        raise ConfigError(f"task {task.name!r} seed {task.seed}: start pose unreachable "
                          f"({float(res.pos_err) * 1000:.1f} mm)")  # fmt: skip
    q = res.q.numpy().astype(np.float64)
    env.set_joint_positions(q)
    env.step(q, n_frames=8)


def object_position(env, task: TaskSpec) -> np.ndarray:
    return env.object_pose(task.target)[:3]


def task_distance(env, task: TaskSpec) -> float:
    """Distance to success: object centre to goal (m), or the drawer's remaining opening (m)."""
    if task.name == "close_drawer":
        return max(0.0, float(env.drawer_opening()))
    return float(np.linalg.norm(object_position(env, task) - task.goal_xyz))


def task_success(env, task: TaskSpec) -> bool:
    if task.name == "close_drawer":
        return float(env.drawer_opening()) <= DRAWER_CLOSED_BELOW
    return env.success(task.target, task.goal_xyz, tol=task.tol)


def observe_points(env, *, cameras=("ext1_left", "ext2_left"), voxel: float = 0.015,
                   max_points: int = 12000, rng=0) -> tuple[np.ndarray, np.ndarray, list[dict]]:  # fmt: skip
    """Fused scene points (N, 3), their body ids (N,) from segmentation, and the camera dicts.

    Robot bodies, invalid depth and points off the table's workspace (below its top, or outside
    x in [0.15, 0.95], |y| < 0.45) are dropped; one point per ``voxel`` cell (the first in
    pixel order), at most ``max_points`` (random subset from ``rng``).
    """
    from pwkit.geometry import backproject_depth, invert_transform, voxel_first

    obs = env.observe(list(cameras), segmentation=True)
    robot = set(env.info.robot_bodies.tolist())
    pts, ids, cams = [], [], []
    for name in cameras:
        o = obs[name]
        P = backproject_depth(o.depth.astype(np.float64), o.K, invert_transform(o.T_cam_world))
        ok = (o.depth > 0) & ~np.isin(o.segmentation, list(robot))
        ok &= (P[..., 2] > -0.01) & (np.abs(P[..., 1]) < 0.45) & (P[..., 0] > 0.15) & (P[..., 0] < 0.95)
        pts.append(P[ok])
        ids.append(o.segmentation[ok])
        cams.append({"rgb": o.rgb, "depth": o.depth, "intrinsic": o.K, "extrinsic": o.T_cam_world,
                     "segmentation": o.segmentation})  # fmt: skip
    p, b = np.concatenate(pts), np.concatenate(ids)
    first = voxel_first(p, voxel)
    if len(first) > max_points:
        first = np.sort(_generator(rng).choice(first, max_points, replace=False))
    return p[first].astype(np.float32), b[first].astype(np.int64), cams


def _seen_by(points: np.ndarray, cam: dict, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which points (N, 3) camera ``cam`` sees (its depth within ``tol`` m of theirs), and the
    pixel rows / columns of each."""
    from pwkit.geometry import project_points

    uv, z = project_points(points, np.asarray(cam["intrinsic"], np.float64), np.asarray(cam["extrinsic"], np.float64))
    H, W = cam["depth"].shape
    u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    d = np.zeros(len(points))
    d[ok] = cam["depth"][v[ok], u[ok]]
    return ok & (np.abs(d - z) < tol), v, u


def label_points(points, cams: list[dict], *, tol: float = 0.01) -> np.ndarray:
    """Body id (N,) of each point from the cameras' segmentation (-1 where no camera sees it)."""
    pts = np.asarray(points, dtype=np.float64)
    out = np.full(len(pts), -1, dtype=np.int64)
    for c in cams:
        ok, v, u = _seen_by(pts, c, tol)
        ok &= out < 0
        out[ok] = c["segmentation"][v[ok], u[ok]]
    return out


def color_points(points, cams: list[dict], *, tol: float = 0.01) -> np.ndarray:
    """Colour (N, 3) uint8 of each point from the first camera's RGB that sees it (depth
    within ``tol``, m); grey where none does."""
    pts = np.asarray(points, dtype=np.float64)
    out = np.full((len(pts), 3), 128, dtype=np.uint8)
    done = np.zeros(len(pts), bool)
    for c in cams:
        ok, v, u = _seen_by(pts, c, tol)
        ok &= ~done
        out[ok] = np.asarray(c["rgb"])[v[ok], u[ok], :3]
        done |= ok
    return out


def goal_for(task: TaskSpec, env, points: np.ndarray, body_ids: np.ndarray) -> PointGoal:
    """The target object's points (from segmentation) moved so the object reaches its goal."""
    body = env.info.object_bodies[task.target]
    idx = np.flatnonzero(body_ids == body)
    if idx.size == 0:
        raise ConfigError(f"task {task.name!r} seed {task.seed}: no visible point of {task.target!r}")
    if task.name == "close_drawer":
        offset = -task_distance(env, task) * _pull_dir(env, task)  # push it back in by the opening
    else:
        offset = task.goal_xyz - object_position(env, task)
        offset[2] = 0.0
    return PointGoal.translate(points, idx, offset)


def _pull_dir(env, task: TaskSpec) -> np.ndarray:
    T = env.body_pose(env.info.object_bodies[task.target])
    return -T[:3, 0]


@dataclass
class EpisodeResult:
    """What :func:`run_episode` reports (JSON-friendly)."""

    task: str
    seed: int
    success: bool
    final_distance: float
    initial_distance: float
    plans: int
    plan_seconds: list[float] = field(default_factory=list)
    steps: int = 0
    #: object-to-goal distance after each executed plan, m (shows near misses vs stalls)
    distances: list[float] = field(default_factory=list)
    #: why pwkit.control refused the last plan (the episode stopped there); None when none was
    refused: str | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"task": self.task, "seed": self.seed, "success": self.success,
                "final_distance": self.final_distance, "initial_distance": self.initial_distance,
                "plans": self.plans, "steps": self.steps,
                "plan_seconds_mean": float(np.mean(self.plan_seconds)) if self.plan_seconds else None,
                "plan_seconds": self.plan_seconds, "distances": self.distances,
                "refused": self.refused}  # fmt: skip


def run_episode(task: TaskSpec, *, model: Any | Literal["oracle"] = "oracle", config=None,
                max_plans: int = 6, execute_steps: int = 10, step_frames: int = 2, env=None, ik=None,
                nthread: int | None = None, on_plan=None, warm_start: bool = False) -> EpisodeResult:  # fmt: skip
    """Closed loop: observe, plan, execute ``execute_steps``, until success.

    Args:
        task: from :func:`make_task`.
        model: ``"oracle"`` (:class:`pwkit.plan.SimDynamics`) or a ``WorldModel``.
        config: :class:`pwkit.plan.MPPIConfig`.
        max_plans: most plans per episode.
        execute_steps: planned steps executed before replanning.
        step_frames: environment control periods per planning step.
        env: a :class:`pwkit.sim.TabletopEnv` to reuse (reset to the task).
        on_plan: ``on_plan(k, env, points, plan_result)`` after each plan (for viewing).
        warm_start: start each replan from the previous plan shifted by the executed steps.
            Off by default: a 30-step plan often pushes and then pulls the gripper back (the
            cost does not care once the object is predicted at rest), and the shifted plan
            starts with that retreat; with the shipped model, push seeds 6 and 7 stalled at
            4.7 and 3.5 cm warm-started and succeeded planned afresh.
    """
    import dataclasses

    from pwkit.control import SimFranka, UnsafePlanError, plan_speed_limits
    from pwkit.plan import MPPIConfig, MPPIPlanner, SimDynamics, WorldModelDynamics
    from pwkit.robot import IKSolver
    from pwkit.sim import TabletopEnv

    ik = ik or IKSolver()
    own = env is None
    env = env or TabletopEnv(scene=task.scene)
    # one planning step = step_frames control periods, held by nothing after the last reference
    driver = SimFranka(env, plan_dt=step_frames * env.dt, settle_s=0.0)
    # plan within the speeds the executor accepts (it refuses a faster plan outright)
    config = dataclasses.replace(config or MPPIConfig(), action_mask=task.action_mask, step_dt=driver.plan_dt,
                                 max_joint_speed=plan_speed_limits(driver.limits, driver.config))  # fmt: skip
    try:
        setup_env(env, task, ik)
        driver.connect()
        d0 = task_distance(env, task)
        out = EpisodeResult(task.name, task.seed, False, d0, d0, 0)
        prev = None
        for k in range(max_plans):
            pts, ids, cams = observe_points(env, rng=task.seed)
            if model == "oracle":
                dyn = SimDynamics(env, pts, ids, step_frames=step_frames, nthread=nthread)
            else:
                clicked = pts[ids == env.info.object_bodies[task.target]]  # the user's clicks
                dyn = WorldModelDynamics(model, [{kk: c[kk] for kk in ("rgb", "depth", "intrinsic", "extrinsic")}
                                                 for c in cams], keep_near=clicked,
                                         seed=task.seed * 1000 + k)  # fmt: skip
                pts = dyn.points.numpy()
                ids = label_points(pts, cams)
            goal = goal_for(task, env, pts, ids)
            planner = MPPIPlanner(dyn, config, ik=ik)
            q = env.joint_positions()
            warm = None
            if prev is not None and warm_start:
                warm = planner.shift(prev, execute_steps, ik.fk(q), float(q[-1]))
            t0 = time.perf_counter()
            res = planner.plan(pts, q, goal, warm_start=warm, rng=task.seed * 1000 + k)
            out.plan_seconds.append(time.perf_counter() - t0)
            out.plans += 1
            if on_plan is not None:
                on_plan(k, env, pts, res)
            try:
                driver.execute_joint_plan(res.joints[1 : 1 + execute_steps].numpy().astype(np.float64))
            except UnsafePlanError as e:
                out.refused = str(e)
                break
            out.steps += execute_steps
            out.distances.append(task_distance(env, task))
            prev = res
            if task_success(env, task):
                break
        out.final_distance = task_distance(env, task)
        out.success = task_success(env, task)
        return out
    finally:
        driver.disconnect()
        if own:
            env.close()


__all__ = ["PLANAR_PUSH", "TASKS", "EpisodeResult", "TaskSpec", "color_points", "goal_for", "label_points", "make_task", "object_position",
           "observe_points", "run_episode", "setup_env", "task_distance", "task_success"]
