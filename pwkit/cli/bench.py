"""``pwkit bench plan``: closed-loop planning benchmark in pwkit.sim.

Usage::

    pwkit bench plan --model oracle --tasks all --seeds 0-9 --json out.json
    pwkit bench plan --model oracle --tasks articulation,push --seeds 0-9 --json out.json
    pwkit bench plan --model data/samples/checkpoints/tiny-droid-sim/model-last.pt --tasks push --seeds 0-19 --json m.json

``--tasks`` takes task names, family names (pushing, articulation, deformable, tool) or ``all``.
``--model`` is ``oracle`` (the simulator itself as dynamics), ``random-tiny`` (a randomly
initialised tiny PointWorld, for wiring checks) or a checkpoint path. It prints a table (one row
per task and per family: success, median final distance, seconds per plan) and writes JSON with
one entry per episode, the per-task and per-family summaries, and the overall success rate.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from pwkit.cli._options import check_number
from pwkit.errors import ConfigError
from pwkit.utils import atomic_write_json

NAME = "bench"
HELP = "benchmarks: closed-loop planning in simulation (bench plan)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="BENCH")
    p = sub.add_parser("plan", help="MPPI planning closed loop in pwkit.sim", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--model", required=True, help="'oracle', 'random-tiny' or a checkpoint path")
    p.add_argument("--tasks", default="push",
                   help="comma-separated task names, family names (pushing, articulation, deformable, tool) or 'all'")
    p.add_argument("--seeds", default="0-9", help="seed range A-B (inclusive) or a comma list")
    p.add_argument("--json", dest="json_out", required=True, help="output JSON file")
    p.add_argument("--samples", type=int, default=None, help="MPPI samples per iteration (default 256)")
    p.add_argument("--iterations", type=int, default=None, help="MPPI iterations per plan (default 20)")
    p.add_argument("--max-plans", type=int, default=6, help="plans per episode (replanning)")
    p.add_argument("--execute-steps", type=int, default=10, help="planned steps executed per plan")
    p.add_argument("--threads", type=int, default=None, help="torch / MuJoCo rollout threads")
    p.add_argument("--device", default="cpu", help="torch device of the world model")
    p.add_argument("--weights", default=None,
                   help="cost-weight overrides, e.g. 'proximity=0.2,path=0.05' (pwkit.plan.CostWeights fields)")
    p.add_argument("--warm-start", action="store_true",
                   help="start each replan from the previous plan (default: plan afresh)")
    p.add_argument("--workers", type=int, default=1,
                   help="episodes run in parallel processes, each with its own model and simulator "
                        "(use one per CPU core with --threads 1)")


def parse_seeds(text: str) -> list[int]:
    """'3-7' -> [3, 4, 5, 6, 7]; '1,4,9' -> [1, 4, 9]."""
    try:
        if "-" in text and "," not in text:
            a, b = (int(v) for v in text.split("-", 1))
            if b < a:
                raise ValueError
            return list(range(a, b + 1))
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--seeds: expected a range A-B (A <= B) or a comma list of ints, got {text!r}") from None


def parse_weights(text: str | None) -> dict[str, float]:
    """'proximity=0.2,path=0.05' -> {"proximity": 0.2, "path": 0.05} (checked against CostWeights)."""
    import dataclasses

    from pwkit.cli._options import parse_name_values
    from pwkit.plan import CostWeights

    if not text:
        return {}
    return dict(parse_name_values(text, "--weights", names={f.name for f in dataclasses.fields(CostWeights)}))


def _dynamics(spec: str, *, device: str = "cpu"):
    """'oracle' -> 'oracle' (the simulator as dynamics); anything else -> ``pwkit.load_model(spec)``."""
    if spec == "oracle":
        return "oracle"
    from pwkit import MODEL_NAMES, load_model

    if spec not in MODEL_NAMES and not os.path.isfile(spec):
        raise ConfigError(f"--model: {spec!r} is neither 'oracle', {', '.join(map(repr, MODEL_NAMES))} "
                          "nor an existing checkpoint file")
    return load_model(spec, device=device)


_WORKER: dict = {}


def _exit_with_parent(parent: int) -> None:
    """A spawned worker outlives a killed ``pwkit bench`` (it keeps running queued episodes):
    poll the parent and exit when it is gone."""
    import os
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(2.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="pwkit-parent-watch").start()


def _worker_init(model: str, device: str, threads: int | None, parent: int | None = None) -> None:
    if parent is not None:
        _exit_with_parent(parent)
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    _WORKER["dyn"] = _dynamics(model, device=device)


def _run_one(name: str, seed: int, cfg, max_plans: int, execute_steps: int, threads: int | None,
             warm_start: bool = False) -> dict:
    from pwkit.tasks import make_task, run_episode

    try:
        r = run_episode(make_task(name, seed), model=_WORKER["dyn"], config=cfg, max_plans=max_plans,
                        execute_steps=execute_steps, nthread=threads, warm_start=warm_start)
    except Exception as e:  # one broken episode is recorded as a failure and the rest still run
        return {"task": name, "seed": seed, "success": False, "final_distance": None, "initial_distance": None,
                "plans": 0, "steps": 0, "plan_seconds_mean": None, "plan_seconds": [], "distances": [],
                "error": f"{type(e).__name__}: {e}"}
    return r.to_json()


def _summary(eps: list[dict]) -> dict:
    """Success rate, errors, final distances and seconds per plan of some episodes."""
    import numpy as np

    dists = [e["final_distance"] for e in eps if e["final_distance"] is not None]
    secs = [s for e in eps for s in e["plan_seconds"]]
    return {
        "episodes": len(eps),
        "success_rate": float(np.mean([e["success"] for e in eps])) if eps else 0.0,
        "errors": sum("error" in e for e in eps),
        "final_distance_mean": float(np.mean(dists)) if dists else None,
        "final_distance_median": float(np.median(dists)) if dists else None,
        "plan_seconds_mean": float(np.mean(secs)) if secs else None,
    }


#: Tasks whose distance to success is an angle (rad); the others' are in metres.
ANGLE_TASKS = ("open_door",)


def format_table(out: dict) -> str:
    """The per-task and per-family table of a :func:`run_plan_bench` result (text). A family's
    median final distance is shown only where its tasks share a unit."""

    def row(name: str, v: dict, unit: str | None) -> str:
        med, sec = v["final_distance_median"], v["plan_seconds_mean"]
        if med is None or unit is None:
            dist = "-"
        else:
            dist = f"{med:.3f} rad" if unit == "rad" else f"{med * 100:.2f} cm"
        done = round(v["success_rate"] * v["episodes"])
        return (f"{name:<16} {done:>3d}/{v['episodes']:<3d} {v['success_rate']:>5.0%} {dist:>13}"
                f" {'-' if sec is None else f'{sec:.1f}':>7}")

    def unit(task: str) -> str:
        return "rad" if task in ANGLE_TASKS else "cm"

    lines = [f"{'task':<16} {'success':>7} {'rate':>5} {'median final':>13} {'s/plan':>7}"]
    lines += [row(name, v, unit(name)) for name, v in out["tasks"].items()]
    for fam, v in out.get("families", {}).items():
        units = {unit(t) for t in v["tasks"]}
        lines.append(row(f"[{fam}]", v, units.pop() if len(units) == 1 else None))
    return "\n".join(lines)


def run_plan_bench(model: str, tasks: list[str], seeds: list[int], *, samples: int | None = None,
                   iterations: int | None = None, max_plans: int = 6, execute_steps: int = 10,
                   threads: int | None = None, device: str = "cpu", workers: int = 1,
                   weights: dict[str, float] | None = None, warm_start: bool = False, log=print) -> dict:  # fmt: skip
    """Run every (task, seed) episode and summarise; see the module docstring.

    ``workers > 1`` runs episodes in that many spawned processes (results keep the task/seed order).
    """
    import dataclasses

    import numpy as np

    from pwkit.plan import MPPIConfig
    from pwkit.tasks import TASKS, family_of

    for t in tasks:
        if t not in TASKS:
            raise ConfigError(f"--tasks: unknown task {t!r}; choose from {list(TASKS)}")
    if workers < 1:
        raise ConfigError(f"--workers: expected >= 1, got {workers!r}")
    cfg = MPPIConfig()
    over = {k: v for k, v in (("num_samples", samples), ("num_iterations", iterations)) if v is not None}
    if weights:
        over["weights"] = dataclasses.replace(cfg.weights, **weights)
    cfg = dataclasses.replace(cfg, **over)
    jobs = [(name, seed) for name in tasks for seed in seeds]
    episodes = []
    t_all = time.perf_counter()
    if workers == 1:
        _worker_init(model, device, threads)
        for name, seed in jobs:
            episodes.append(_run_one(name, seed, cfg, max_plans, execute_steps, threads, warm_start))
            log(json.dumps(episodes[-1]))
    else:
        import multiprocessing as mp
        import os
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                 initargs=(model, device, threads, os.getpid())) as pool:
            futures = [pool.submit(_run_one, name, seed, cfg, max_plans, execute_steps, threads, warm_start)
                       for name, seed in jobs]
            for f in futures:
                episodes.append(f.result())
                log(json.dumps(episodes[-1]))
    per_task = {name: _summary([e for e in episodes if e["task"] == name]) for name in tasks}
    families: dict[str, list[str]] = {}
    for name in tasks:
        families.setdefault(family_of(name), []).append(name)
    per_family = {f: {**_summary([e for e in episodes if e["task"] in names]), "tasks": names}
                  for f, names in families.items()}  # fmt: skip
    return {
        "model": model,
        "config": {"num_samples": cfg.num_samples, "num_iterations": cfg.num_iterations, "horizon": cfg.horizon,
                   "max_plans": max_plans, "execute_steps": execute_steps, "threads": threads,
                   "workers": workers, "warm_start": warm_start, "weights": dataclasses.asdict(cfg.weights)},
        "success_rate": float(np.mean([e["success"] for e in episodes])) if episodes else 0.0,
        "tasks": per_task,
        "families": per_family,
        "episodes": episodes,
        "seconds": time.perf_counter() - t_all,
    }


def run(args: argparse.Namespace) -> int:
    if getattr(args, "bench", None) != "plan":
        raise ConfigError("bench: expected a benchmark name; available: ['plan']")
    for opt, value in (("--samples", args.samples), ("--iterations", args.iterations),
                       ("--max-plans", args.max_plans), ("--execute-steps", args.execute_steps),
                       ("--threads", args.threads), ("--workers", args.workers)):  # fmt: skip
        check_number(value, opt, minimum=1)
    from pwkit.errors import UnknownNameError
    from pwkit.tasks import expand_tasks

    try:
        tasks = expand_tasks(args.tasks)
    except (ConfigError, UnknownNameError) as e:
        raise ConfigError(f"--tasks: {e}") from None
    seeds = parse_seeds(args.seeds)
    out = run_plan_bench(args.model, tasks, seeds, samples=args.samples, iterations=args.iterations,
                         max_plans=args.max_plans, execute_steps=args.execute_steps, threads=args.threads,
                         device=args.device, workers=args.workers, weights=parse_weights(args.weights),
                         warm_start=args.warm_start)  # fmt: skip
    atomic_write_json(args.json_out, out, indent=2, newline=False)
    print(format_table(out))
    print(json.dumps({"success_rate": out["success_rate"],
                      **{k: v["success_rate"] for k, v in out["tasks"].items()}}))  # fmt: skip
    return 0
