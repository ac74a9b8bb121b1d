"""Training throughput of the tiny preset on CPU (samples per second).

Usage:
    .venv/bin/python benchmarks/bench_train.py [--batch-sizes 1 2 4] [--steps 5] [--threads 2]

Prints one JSON object per result. Each training result is compared with a baseline measured in
the same run on the same batch: the model's forward pass alone under ``torch.no_grad``
(``ratio`` = train samples/s / forward samples/s). A second result per batch size measures the
overhead of computing the full metrics dict on every step (the trainer does it only on logging
steps). Machines here are shared and noisy: read the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import json
import time


def _batch(batch_size: int, max_points: int, domains):
    from pwkit.data import PipelineConfig, collate, prepare_sample, synthetic_clip

    cfg = PipelineConfig(max_scene_points=max_points)
    key = "00000000-0000-4000-8000-0000000000{:02d}-0:11"
    samples = [prepare_sample(synthetic_clip(key=key.format(i), rng=i, points_per_camera=max_points),
                              train=False, seed=42, domains=domains, config=cfg) for i in range(batch_size)]
    return collate(samples)


def _time(fn, steps: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - t0) / steps


def main(argv: list[str] | None = None) -> int:
    import torch

    from pwkit.data import compute_norm_stats
    from pwkit.train import TrainConfig, Trainer, get_preset, make_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-points", type=int, default=None, help="scene points per sample (default: the preset's)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    preset = get_preset(a.preset)
    pts = a.max_points or preset.max_scene_points
    domains = ["droid"]
    for bs in a.batch_sizes:
        batch = _batch(bs, pts, domains)
        stats = compute_norm_stats([batch]).to_json()
        torch.manual_seed(0)
        model = make_model(preset, domains, norm_stats=stats)
        tr = Trainer(model, TrainConfig(max_steps=10**9, progress=False, log_every=10**9), device="cpu")
        n_scene = int(batch["scene_exists"][:, 0].sum())

        def fwd(model=model, batch=batch):
            model.eval()
            with torch.no_grad():
                model(batch, training=False)

        t_fwd = _time(fwd, a.steps)
        t_train = _time(lambda tr=tr, batch=batch: tr.train_step(batch), a.steps)
        t_train_m = _time(lambda tr=tr, batch=batch: tr.train_step(batch, with_metrics=True), a.steps)
        common = {"preset": a.preset, "device": "cpu", "threads": a.threads, "batch_size": bs,
                  "scene_points_total": n_scene, "steps": a.steps}
        print(json.dumps({"bench": "train_step", **common, "samples_per_s": bs / t_train, "s_per_step": t_train,
                          "baseline": "forward_no_grad", "baseline_samples_per_s": bs / t_fwd,
                          "ratio": t_fwd / t_train}))
        print(json.dumps({"bench": "train_step_with_metrics", **common, "samples_per_s": bs / t_train_m,
                          "baseline": "train_step", "baseline_samples_per_s": bs / t_train,
                          "ratio": t_train / t_train_m}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
