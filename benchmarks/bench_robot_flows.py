"""Benchmark: robot_flows for 256 x 30 configurations x 500 gripper points.

Usage:
    .venv/bin/python benchmarks/bench_robot_flows.py [--batch 256] [--steps 30] [--points 500]

Compares, in the same process, pwkit's batched path (one FK pass, one GEMM per link) against a
naive loop that runs FK and transforms the points once per configuration. Prints one JSON object
per result; ratios are what to compare across machines.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    best = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best.append(time.perf_counter() - t0)
    return float(np.median(best))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--points", type=int, default=500)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--naive-configs", type=int, default=64,
                   help="configurations timed for the naive loop (scaled up to the full batch)")
    args = p.parse_args(argv)

    from pwkit.robot import franka_robotiq_2f85

    emb = franka_robotiq_2f85()
    samples = emb.sample_surface(args.points, seed=0)
    lo, hi = emb.joint_limits
    q = torch.as_tensor(np.random.default_rng(0).uniform(lo, hi, (args.batch, args.steps, 8)),
                        dtype=torch.float32)  # fmt: skip
    M = args.batch * args.steps

    batched = timed(lambda: emb.robot_flows(q, samples=samples), args.repeats)
    bufs = (torch.empty(args.batch, args.steps, args.points, 3), torch.empty(args.batch, args.steps, args.points, 3))
    reused = timed(lambda: emb.robot_flows(q, samples=samples, out=bufs), args.repeats)
    fk_tree = timed(lambda: emb.fk(q.reshape(M, 8), samples.link_names), args.repeats)
    fk_pk = timed(lambda: emb.fk(q.reshape(M, 8), samples.link_names, backend="pytorch_kinematics"),
                  args.repeats)  # fmt: skip

    P = torch.as_tensor(samples.points)
    Nn = torch.as_tensor(samples.normals)
    idx = torch.as_tensor(samples.link_index)
    flat = q.reshape(M, 8)[: args.naive_configs]

    def naive():
        for m in range(flat.shape[0]):
            T = emb.fk(flat[m], samples.link_names)
            Ts = torch.stack([T[n] for n in samples.link_names])[idx]  # (N, 4, 4)
            (Ts[:, :3, :3] @ P[:, :, None]).squeeze(-1) + Ts[:, :3, 3]
            (Ts[:, :3, :3] @ Nn[:, :, None]).squeeze(-1)

    naive_s = timed(naive, max(1, args.repeats // 3)) * M / flat.shape[0]
    common = {"configs": M, "points": args.points, "threads": torch.get_num_threads()}
    for name, sec in [("robot_flows", batched), ("robot_flows_reused_buffers", reused),
                      ("fk_tree", fk_tree), ("fk_pytorch_kinematics", fk_pk),
                      ("naive_per_config_loop", naive_s)]:  # fmt: skip
        print(json.dumps({"bench": name, "seconds": round(sec, 5), "ms": round(sec * 1e3, 2),
                          "speedup_vs_naive": round(naive_s / sec, 1), **common}))  # fmt: skip


if __name__ == "__main__":
    main()
