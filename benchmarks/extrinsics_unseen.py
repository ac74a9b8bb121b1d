"""Benchmark: robot-depth extrinsics refinement on simulated episodes it was not tuned on.

Usage:
    python benchmarks/extrinsics_unseen.py [--seeds 110-119] [--cache DIR] [--work-width 320]

Each seed is one simulated DROID episode (``pwkit.sim`` sample episode generator: a grasp-lift
skill, two external ZED stereo cameras whose metadata calibration is off by exactly 3 cm / 3
degrees in random directions). The episode is written once into ``--cache`` and re-used. The
refinement runs as ``pwkit annotate`` runs it (SGBM depth at the refinement frames, texture mask,
robot-depth fit) and each external camera's final error against the simulator's truth is
printed as one JSON object per seed, then a summary (how many seeds have every camera within
1 cm and 1 degree; which ones the release's rejection rule rejects; which ones the result's
``flagged`` marks). Tuning seeds of the default settings: 100-129 (which setting on which
seeds: :mod:`pwkit.annotate._extrinsics`); 130 and up were never tuned on. The outline term and
the restarts were tuned on 100-109 with ``--set stability_check=False``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def episode_dir(cache: Path, seed: int) -> Path:
    """The cached simulated episode of ``seed`` (simulated and written when missing)."""
    from pwkit.data.droid import write_droid_episode
    from pwkit.sim._samples import simulate_droid_episode

    d = cache / f"seed{seed}"
    if not (d / "ground_truth.json").exists():
        ep, truth, arrays, _ = simulate_droid_episode(seed)
        write_droid_episode(d, ep, ground_truth=truth, ground_truth_arrays=arrays)
    return d


def run_seed(d: Path, *, work_width: int, refine=None, depth_options: dict | None = None) -> dict:
    """Refine one episode's external cameras; errors against truth per camera. ``depth_options``:
    :class:`pwkit.annotate.SGBMConfig` overrides."""
    import numpy as np

    from pwkit.annotate import (
        RefineConfig,
        load_episode,
        make_depth_estimator,
        pose_error,
        refine_extrinsics,
        refinement_frames,
    )
    from pwkit.data.droid import read_droid_ground_truth

    cfg = refine or RefineConfig()
    ep = load_episode(d, work_width=work_width)
    fr = refinement_frames(ep.n_frames, cfg.num_frames)
    est = make_depth_estimator("sgbm", **(depth_options or {}))
    serials = list(ep.cameras)
    t0 = time.perf_counter()
    depth = {
        s: np.stack([est(c.left[i], c.right[i], c.K, c.baseline) for i in fr])
        for s, c in ep.cameras.items()
    }
    t_depth = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = refine_extrinsics(
        {s: ep.cameras[s].extrinsic_init for s in serials},
        depth,
        {s: ep.cameras[s].K for s in serials},
        ep.q[fr],
        config=cfg,
        images={s: ep.cameras[s].left[fr] for s in serials},
    )
    t_ref = time.perf_counter() - t0
    gt, _ = read_droid_ground_truth(d)
    cams, within = {}, []
    for s in serials:
        E_true = np.asarray(gt["cameras"][s]["extrinsic"])
        ti, ri = pose_error(ep.cameras[s].extrinsic_init, E_true)
        tf, rf = pose_error(res.extrinsics[s], E_true)
        within.append(tf <= 0.01 and rf <= 1.0)  # unrounded: 1.004 cm is a miss
        px = res.outline_px.get(s, (float("nan"), float("nan")))[1]
        cams[s] = {"loss_m": round(res.per_camera_loss[s][1], 4), "outline_px": round(px, 2),
                   "points": int(np.median(res.points[s])), "initial_cm": round(ti * 100, 2),
                   "initial_deg": round(ri, 2), "cm": round(tf * 100, 3), "deg": round(rf, 3)}  # fmt: skip
    ok = all(within)
    return {"cameras": cams, "within_1cm_1deg": ok, "accepted": res.accepted, "flagged": getattr(res, "flagged", {}),
            "final_loss_m": round(res.final_loss, 4), "scene_m": res.scene_loss, "depth_s": round(t_depth, 1), "refine_s": round(t_ref, 1)}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="110-119", help="e.g. 110-119 or 100,101,102")
    p.add_argument(
        "--cache", default="/tmp/pwkit_extrinsics_unseen", help="where simulated episodes are kept"
    )
    p.add_argument("--work-width", type=int, default=640)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a RefineConfig field (Python literal), e.g. --set num_frames=20",
    )
    p.add_argument("--subpixel-window", type=int, default=None,
                   help="SGBMConfig.subpixel_window (0: SGBM's own sub-pixel values; default: the library's)")
    a = p.parse_args(argv)
    import ast
    import dataclasses

    from pwkit.annotate import RefineConfig

    over = {k: ast.literal_eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    refine = dataclasses.replace(RefineConfig(), **over)
    depth = {} if a.subpixel_window is None else {"subpixel_window": a.subpixel_window}
    cache = Path(a.cache)
    rows = []
    for seed in _seeds(a.seeds):
        r = {
            "bench": "extrinsics_unseen",
            "seed": seed,
            **run_seed(episode_dir(cache, seed), work_width=a.work_width, refine=refine, depth_options=depth),
            "overrides": over, "depth_options": depth,
        }
        rows.append(r)
        print(json.dumps(r), flush=True)
    good = [r["seed"] for r in rows if r["within_1cm_1deg"]]
    print(json.dumps({"bench": "extrinsics_unseen", "result": "summary", "seeds": len(rows),
                      "within_1cm_1deg": len(good), "failed_seeds": [r["seed"] for r in rows if not r["within_1cm_1deg"]],
                      "rejected_seeds": [r["seed"] for r in rows if not r["accepted"]],
                      "flagged_seeds": [r["seed"] for r in rows if r["flagged"]]}))  # fmt: skip


if __name__ == "__main__":
    main()
