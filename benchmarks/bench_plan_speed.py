"""Benchmark: one reduced CPU plan through the shipped world model, today's path against the
faster ones, in the same process.

Usage:
    .venv/bin/python benchmarks/bench_plan_speed.py [--reps 3] [--seed 21] [--variants baseline,workers2]

The plan is the one ``pwkit bench plan`` and notebook 05 make: MPPI with 32 samples x 6
iterations over 30 steps (three 10-step model calls per iteration, plus the final nominal
rollout), the shipped sample model (``data/samples/checkpoints/tiny-droid-sim/model-last.pt``),
on the push task's scene from the simulator's two cameras. Variants:

- ``baseline``: one torch thread, all 32 candidates in one model call (the path before the
  worker groups; what ``--threads 1`` still does);
- ``threads2``: the same call with two torch intra-op threads;
- ``workers2_threads``: the candidates split into two groups of 16 run at once on two threads,
  one torch thread each (the default before the worker processes). Exact: the same predictions
  as the two groups run one after another;
- ``workers2``: the same two groups on two worker processes (the default on a 2-core machine):
  no GIL between them. Exact, as above;
- ``bf16``: ``workers2`` under bfloat16 autocast (lower precision: counts only where
  ``pwkit bench plan`` success does not drop).

Variants run in turn, ``--reps`` rounds, rotating which goes first; the JSON line per variant
gives min / median seconds per plan and the ratio of medians to the baseline. Timings on a
shared 2-core machine are noisy: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

CHECKPOINT = "data/samples/checkpoints/tiny-droid-sim/model-last.pt"
VARIANTS = {
    "baseline": {"threads": 1, "workers": 1, "backend": "thread", "dtype": None},
    "threads2": {"threads": 2, "workers": 1, "backend": "thread", "dtype": None},
    "workers2_threads": {"threads": 2, "workers": 2, "backend": "thread", "dtype": None},
    "workers2": {"threads": 2, "workers": 2, "backend": "process", "dtype": None},
    "bf16": {"threads": 2, "workers": 2, "backend": "process", "dtype": torch.bfloat16},
}


def _setup(seed: int, checkpoint: str):
    """The model, the task, its scene as the model sees it, the goal and the start joints."""
    import pwkit
    from pwkit.plan import WorldModelDynamics
    from pwkit.robot import IKSolver
    from pwkit.sim import TabletopEnv
    from pwkit.tasks import goal_for, label_points, make_task, observe_points, setup_env

    model = pwkit.load_model(checkpoint)
    task = make_task("push", seed)
    ik = IKSolver()
    env = TabletopEnv(scene=task.scene)
    try:
        setup_env(env, task, ik)
        pts, ids, cams = observe_points(env, rng=seed)
        clicked = pts[ids == env.info.object_bodies[task.target]]
        obs = [{k: c[k] for k in ("rgb", "depth", "intrinsic", "extrinsic")} for c in cams]
        scene = WorldModelDynamics(model, obs, keep_near=clicked).scene
        pts = scene.points.numpy()
        goal = goal_for(task, env, pts, label_points(pts, cams))
        q = env.joint_positions()
    finally:
        env.close()
    return model, task, ik, scene, goal, q


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=21, help="push task seed of the scene")
    ap.add_argument("--variants", default="baseline,workers2_threads,workers2")
    ap.add_argument("--checkpoint", default=CHECKPOINT)
    args = ap.parse_args()
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        raise SystemExit(f"unknown variants {unknown}; choose from {sorted(VARIANTS)}")

    from pwkit.plan import MPPIConfig, MPPIPlanner, WorldModelDynamics

    model, task, ik, scene, goal, q = _setup(args.seed, args.checkpoint)
    torch.set_num_threads(2)
    model.start_workers(2)  # started ahead, as the planning front-ends do
    pts = scene.points.numpy()
    cfg = MPPIConfig(num_samples=32, num_iterations=6, horizon=30, action_mask=task.action_mask)
    times: dict[str, list[float]] = {n: [] for n in names}
    costs: dict[str, list[float]] = {n: [] for n in names}
    for r in range(args.reps):
        order = names[r % len(names):] + names[: r % len(names)]
        for n in order:
            v = VARIANTS[n]
            torch.set_num_threads(v["threads"])
            model.dtype = v["dtype"]
            model._pools.backend = v["backend"]
            dyn = WorldModelDynamics(model, scene, workers=v["workers"], seed=r)
            t0 = time.perf_counter()
            res = MPPIPlanner(dyn, cfg, ik=ik).plan(pts, q, goal, rng=r)
            times[n].append(time.perf_counter() - t0)
            costs[n].append(res.cost)
    base = statistics.median(times[names[0]])
    for n in names:
        med = statistics.median(times[n])
        info = {k: (str(x) if k == "dtype" else x) for k, x in VARIANTS[n].items()}
        print(json.dumps({"variant": n, **info, "plan_s_min": round(min(times[n]), 2),
                          "plan_s_median": round(med, 2), f"speedup_vs_{names[0]}": round(base / med, 2),
                          "plan_cost_median": round(statistics.median(costs[n]), 5), "reps": args.reps}))


if __name__ == "__main__":
    main()
