"""Benchmark: MPPI planning time per iteration and per plan against the batch size.

Usage:
    .venv/bin/python benchmarks/bench_plan.py [--batches 16,64,256] [--iterations 2]
        [--dynamics toy,tiny,oracle] [--threads 2] [--checkpoint CKPT]

For each dynamics and batch size, runs ``--iterations`` MPPI iterations (30-step horizon, three
10-step chunks, one batched dynamics call per chunk) and reports the median time per iteration,
the projected time of a full plan (20 iterations plus the final nominal rollout) and the ratio
to the smallest batch of the same dynamics, measured in the same run. Dynamics: ``toy`` (points
follow the gripper), ``tiny`` (a randomly initialised tiny PointWorld on 2048 scene points from
the simulator's cameras, or the model of ``--checkpoint``, e.g. the shipped
data/samples/checkpoints/tiny-droid-sim/model-last.pt, on as many points as it was trained
with; slow on CPU) and ``oracle`` (pwkit.sim through ``mujoco.rollout``).
Prints one JSON object per result.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def _scene(kind: str, ik, checkpoint: str | None = None):
    """(dynamics factory, points, q0, goal) for one kind."""
    from pwkit.plan import FollowGripperDynamics, PointGoal
    from pwkit.robot import PANDA_HOME

    if kind == "toy":
        q0 = np.array([*PANDA_HOME, 0.0])
        ee = ik.fk(q0)[:3, 3].numpy()
        rng = np.random.default_rng(0)
        pts = np.concatenate([ee + [0.06, 0, 0] + rng.normal(0, 0.005, (200, 3)),
                              ee + rng.normal(0, 0.2, (1800, 3))]).astype(np.float32)  # fmt: skip
        return (lambda: FollowGripperDynamics(ik=ik)), pts, q0, PointGoal.translate(pts, np.arange(200), [0.1, 0, 0])
    import pwkit.sim as S
    from pwkit.plan import SimDynamics, WorldModelDynamics
    from pwkit.tasks import goal_for, label_points, make_task, observe_points, setup_env

    task = make_task("push", 0)
    env = S.TabletopEnv(scene=task.scene)
    setup_env(env, task, ik)
    pts, ids, cams = observe_points(env)
    q0 = env.joint_positions()
    if kind == "oracle":
        return (lambda: SimDynamics(env, pts, ids)), pts, q0, goal_for(task, env, pts, ids)
    from pwkit import load_model

    wm = load_model(checkpoint or "random-tiny")
    dyn = WorldModelDynamics(wm, [{k: c[k] for k in ("rgb", "depth", "intrinsic", "extrinsic")} for c in cams],
                             keep_near=pts[ids == env.info.object_bodies[task.target]])
    p = dyn.points.numpy()
    return (lambda: dyn), p, q0, goal_for(task, env, p, label_points(p, cams))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", default="16,64,256")
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--dynamics", default="toy")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--checkpoint", default=None, help="model of the 'tiny' dynamics (default: random weights)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from pwkit.plan import MPPIConfig, MPPIPlanner
    from pwkit.robot import IKSolver

    ik = IKSolver()
    batches = [int(b) for b in args.batches.split(",")]
    for kind in args.dynamics.split(","):
        make, pts, q0, goal = _scene(kind, ik, args.checkpoint)
        base = None
        for b in batches:
            cfg = MPPIConfig(num_samples=b, num_iterations=args.iterations)
            planner = MPPIPlanner(make(), cfg, ik=ik)
            t0 = time.perf_counter()
            res = planner.plan(pts, q0, goal)
            total = time.perf_counter() - t0
            per_it = float(np.median([h["seconds"] for h in res.history]))
            final = total - sum(h["seconds"] for h in res.history)
            base = base or per_it
            print(json.dumps({
                "benchmark": "plan", "dynamics": kind if kind != "tiny" or not args.checkpoint else f"tiny:{args.checkpoint}", "batch": b, "points": int(len(pts)), "horizon": cfg.horizon,
                "seconds_per_iteration": per_it, "seconds_per_plan_projected": 20 * per_it + final,
                "ratio_to_smallest_batch": per_it / base, "threads": torch.get_num_threads(),
            }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
