"""Closed-loop planning tasks in pwkit.sim: success tests, the scene as cameras see it, the loop.

Execution goes through :class:`pwkit.control.SimFranka` (the checks of a real run: limits,
velocities, the plan's start against the measured state); a plan it refuses ends the episode,
with the reason in :attr:`EpisodeResult.refused`.

The tasks themselves (families, seeded scenes, goals, start poses) are in
:mod:`pwkit.tasks._families`. Each episode: observe RGB-D of the two external cameras, fuse the
scene point set, take the target object's points from the simulator's segmentation (standing in
for a user's click), plan, execute the first ``execute_steps`` steps, and repeat up to
``max_plans`` times or until success (:func:`task_success`).

Conventions: world = robot base, metres; the table top is z = 0.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from pwkit.errors import ConfigError
from pwkit.plan import PointGoal

#: Push tasks plan x, y and yaw at the start height (a table-top push). With z free, the shipped
#: world model (which predicts object motion the gripper does not cause) let MPPI lift the
#: gripper over the box and stall (push seed 1: 3.8 cm from the goal for 6 plans).
PLANAR_PUSH = (True, True, False, False, False, True, False)


@dataclass(frozen=True)
class TaskSpec:
    """One seeded task: the scene, the object to move, its goal and the robot's start pose.

    Two kinds of goal: an object position (``joint_goal`` None: the object's centre within ``tol``
    of ``goal_xyz``), or a joint of an articulated object (a drawer's opening in m, a door's angle
    in rad) driven from ``joint_start`` to ``joint_goal``: reached when it is at most
    ``joint_tol`` short of it (past the goal counts: a door opened further is open).
    """

    name: str
    seed: int
    scene: Any  # pwkit.sim.SceneSpec
    target: str
    goal_xyz: np.ndarray
    start_tcp: np.ndarray
    tol: float = 0.03
    action_mask: tuple[bool, ...] = (True, True, True, False, False, True, False)
    """Planned action dimensions (x, y, z, rx, ry, rz, gripper): position and yaw, gripper closed
    (push tasks: planar, see :data:`PLANAR_PUSH`)."""
    family: str = "pushing"
    joint_start: float = 0.0
    joint_goal: float | None = None
    joint_tol: float = 0.0


def _generator(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def setup_env(env, task: TaskSpec, ik, *, rng=0) -> None:
    """Reset ``env`` to the task: scene, drawer opening, robot at the start pose, gripper closed."""
    import mujoco

    from pwkit.robot import PANDA_HOME

    env.reset(scene=task.scene)
    if task.joint_start:
        env.data.qpos[env.info.object_joint_qpos[task.target]] = task.joint_start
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
    """Distance to success: object centre to goal (m), or how far the articulated object's joint
    is short of its goal (m or rad; 0 once at or past it)."""
    if task.joint_goal is not None:
        value = env.joint_value(task.target)
        if task.joint_goal >= task.joint_start:
            return max(0.0, task.joint_goal - value)
        return max(0.0, value - task.joint_goal)
    return float(np.linalg.norm(object_position(env, task) - task.goal_xyz))


def task_success(env, task: TaskSpec) -> bool:
    """Whether the task is done (see :class:`TaskSpec`)."""
    if task.joint_goal is not None:
        return task_distance(env, task) <= task.joint_tol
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
    """The target object's points (from segmentation) moved to where they are at the goal: the
    object translated to its goal, a drawer slid, a door turned about its hinge."""
    body = env.info.object_bodies[task.target]
    idx = np.flatnonzero(np.isin(body_ids, env.object_body_ids(task.target)))  # a cloth: its vertices
    if idx.size == 0:
        raise ConfigError(f"task {task.name!r} seed {task.seed}: no visible point of {task.target!r}")
    if task.joint_goal is None:
        offset = task.goal_xyz - object_position(env, task)
        offset[2] = 0.0
        return PointGoal.translate(points, idx, offset)
    remaining = task.joint_goal - env.joint_value(task.target)
    T = env.body_pose(body)
    if task.scene.object(task.target).kind == "drawer":
        return PointGoal.translate(points, idx, remaining * -T[:3, 0])  # the slide opens along -x
    from pwkit.geometry import rotation_z

    # a door: its points turned about the hinge (the panel body's origin, vertical axis)
    R = rotation_z(remaining)[:3, :3]
    p = np.asarray(points, dtype=np.float64)[idx]
    return PointGoal(idx, (p - T[:3, 3]) @ R.T + T[:3, 3])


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
    from pwkit.robot import FINGER_CLOSED, FINGER_OPEN, IKSolver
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
        hold = float(env.joint_positions()[7])
        d0 = task_distance(env, task)
        out = EpisodeResult(task.name, task.seed, False, d0, d0, 0)
        prev = None
        for k in range(max_plans):
            pts, ids, cams = observe_points(env, rng=task.seed)
            if model == "oracle":
                dyn = SimDynamics(env, pts, ids, step_frames=step_frames, nthread=nthread)
            else:
                clicked = pts[np.isin(ids, env.object_body_ids(task.target))]  # the user's clicks
                dyn = WorldModelDynamics(model, [{kk: c[kk] for kk in ("rgb", "depth", "intrinsic", "extrinsic")}
                                                 for c in cams], keep_near=clicked,
                                         seed=task.seed * 1000 + k)  # fmt: skip
                pts = dyn.points.numpy()
                ids = label_points(pts, cams)
            goal = goal_for(task, env, pts, ids)
            planner = MPPIPlanner(dyn, config, ik=ik)
            q = env.joint_positions()
            if not config.action_mask[6]:
                q[7] = hold  # an unplanned gripper stays as it started (contact can pry it open)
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
                chunk = res.joints[1 : 1 + execute_steps].numpy().astype(np.float64)
                # a planned finger starts at the measured one, which contact can push past its range
                chunk[:, 7] = np.clip(chunk[:, 7], FINGER_OPEN, FINGER_CLOSED)
                driver.execute_joint_plan(chunk)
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


__all__ = ["PLANAR_PUSH", "EpisodeResult", "TaskSpec", "color_points", "goal_for", "label_points", "object_position",
           "observe_points", "run_episode", "setup_env", "task_distance", "task_success"]
