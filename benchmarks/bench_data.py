"""Data-layer benchmark: preprocessing time per sample at 12000 points, loader throughput.

Usage:
    .venv/bin/python benchmarks/bench_data.py [--clips 16] [--workers 2] [--repeat 5]

Prints one JSON object per result. Machines here are noisy, so each result carries a baseline
measured in the same process and the ratio to it:
- ``prepare_sample_12000``: eval `prepare_sample` on a clip of 3 x 8000 points spread so that
  more than 12000 survive the voxel grid (the cap is hit); baseline: `decode_sample` of the
  same clip (the unavoidable decode work).
- ``prepare_sample_12000_stable_ties``: the same with ``voxel_ties="stable"``; baseline: the
  default (official tie order, a Python re-implementation of numpy 1.26's AVX-512 argsort).
- ``loader_samples_per_s``: `make_dataloader` with ``--workers`` workers over shards on disk;
  baseline: the same loader with 0 workers (in-process).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np


def big_clip(key: str, *, points_per_camera: int = 8000, rng: int = 0) -> dict:
    from pwkit.data import synthetic_clip

    s = synthetic_clip(key=key, num_cameras=3, points_per_camera=points_per_camera, rng=rng)
    g = np.random.default_rng(rng)
    for c in range(3):
        f = s[f"camera_{c}_scene_flows"].astype(np.float32)
        spread = g.uniform([-0.5, -1.0, 0.0], [1.5, 1.0, 1.0], (f.shape[1], 3)).astype(np.float32)
        f = f - f[:1] + spread  # same motion, points spread over 2 x 2 x 1 m
        s[f"camera_{c}_scene_flows"] = f.astype(np.float16)
    return s


def timeit(fn, repeat: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--points-per-camera", type=int, default=1500, help="for the loader clips")
    args = ap.parse_args(argv)

    import torch

    from pwkit.data import (
        decode_sample,
        make_dataloader,
        prepare_sample,
        synthetic_robot_surface,
        write_wds_shards,
    )

    torch.set_num_threads(1)
    clip = big_clip("bench-0:11")
    surf = synthetic_robot_surface(clip, n=500)
    out = prepare_sample(clip, train=False, seed=42, robot_surface=surf)
    n_scene = int(out["scene_flows"].shape[1])
    t_prep = timeit(lambda: prepare_sample(clip, train=False, seed=42, robot_surface=surf), args.repeat)
    t_dec = timeit(lambda: decode_sample(clip), args.repeat)
    print(json.dumps({"name": "prepare_sample_12000", "scene_points_in": 24000, "cameras_kept": 2, "scene_points_out": n_scene,
                      "robot_points": int(out["robot_flows"].shape[1]), "seconds_per_sample": round(t_prep, 4),
                      "baseline": "decode_sample", "baseline_seconds": round(t_dec, 4), "ratio": round(t_prep / t_dec, 2)}))  # fmt: skip
    from pwkit.data import PipelineConfig

    stable = PipelineConfig(voxel_ties="stable")
    t_stable = timeit(lambda: prepare_sample(clip, train=False, seed=42, robot_surface=surf, config=stable), args.repeat)
    print(json.dumps({"name": "prepare_sample_12000_stable_ties", "seconds_per_sample": round(t_stable, 4),
                      "baseline": "prepare_sample eval (official ties)", "baseline_seconds": round(t_prep, 4),
                      "ratio": round(t_stable / t_prep, 2)}))  # fmt: skip
    t_train = timeit(lambda: prepare_sample(clip, train=True, seed=1, robot_surface=surf), args.repeat)
    print(json.dumps({"name": "prepare_sample_train_12000", "seconds_per_sample": round(t_train, 4),
                      "baseline": "prepare_sample eval", "baseline_seconds": round(t_prep, 4), "ratio": round(t_train / t_prep, 2)}))  # fmt: skip

    from pwkit.data import synthetic_clip

    with tempfile.TemporaryDirectory() as tmp:
        clips = [synthetic_clip(key=f"ep{i:03d}-0:11", num_cameras=3, points_per_camera=args.points_per_camera, rng=i)
                 for i in range(args.clips)]  # fmt: skip
        write_wds_shards(clips, tmp, samples_per_shard=max(1, args.clips // 4))
        kw = {"robot_surface": synthetic_robot_surface}

        def run(workers: int) -> tuple[float, float, float]:
            dl = make_dataloader(tmp, split="train", train=False, batch_size=4, num_workers=workers, prepare_kwargs=kw,
                                 persistent_workers=False)  # fmt: skip
            t = time.perf_counter()
            it = iter(dl)
            n = len(next(it)["__key__"])
            t_first = time.perf_counter() - t
            n += sum(len(b["__key__"]) for b in it)
            total = time.perf_counter() - t
            assert n == args.clips
            return n / total, (n - 4) / max(total - t_first, 1e-9), t_first

        base, base_steady, base_first = run(0)
        par, par_steady, par_first = run(args.workers)
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        print(json.dumps({"name": "loader_samples_per_s", "workers": args.workers, "samples": args.clips,
                          "points_per_camera": args.points_per_camera, "samples_per_s": round(par, 2),
                          "steady_samples_per_s": round(par_steady, 2), "first_batch_s": round(par_first, 2),
                          "baseline": "0 workers", "baseline_samples_per_s": round(base, 2),
                          "baseline_steady_samples_per_s": round(base_steady, 2), "ratio": round(par / base, 2),
                          "steady_ratio": round(par_steady / base_steady, 2), "cpus": os.cpu_count(), "loadavg_1min": load}))  # fmt: skip


if __name__ == "__main__":
    main()
