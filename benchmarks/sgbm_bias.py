"""Benchmark: bias of pwkit's SGBM stereo depth against the simulator's true depth.

Usage:
    python benchmarks/sgbm_bias.py [--seeds 120,125,127] [--cache /work/cache_extr] [--frames 3]

Each seed is a simulated DROID episode (as in ``benchmarks/extrinsics_unseen.py``; written into
``--cache`` when missing). The stereo pairs are loaded at the resolution of the ground-truth depth
(320 px wide here, so no resampling enters the comparison), SGBM depth is computed with the
texture mask the extrinsics refinement uses, and on pixels where both are in 0.3-2.0 m and
within 5 cm of each other it prints, per camera and depth band, the median disparity error
(px, ``fx B / sgbm - fx B / true``) and the median depth ratio minus one.

Each camera is printed twice: ``sgbm_raw`` (SGBM's own sub-pixel values, ``subpixel_window=0``)
and ``sgbm`` (the default, with the Lucas-Kanade sub-pixel refinement).

Measured 2026-12-17 (seeds 120, 125, 127, 3 frames each), raw SGBM: disparity -0.11 to -0.13 px
at 320 px wide, flat over 0.3-1.2 m, so depth is 0.25-0.5 % too far (about 5 mm at 1 m) on every
camera. It is SGBM's sub-pixel step locking towards whole pixels (on an exactly shifted texture
it is 0.14-0.34 px off at fractional disparities, ``tests/annotate/test_depth.py``), not the
simulated cameras. Fitting a per-camera offset in the extrinsics refinement (tried) did not move
the misses of seeds 120 and 127; removing the bias at its source did (2026-12-18, see
``pwkit/annotate/_extrinsics.py``).

Measured 2026-12-18 (same seeds and frames, ``benchmarks/results/sgbm_bias_subpixel_seeds120-127.jsonl``):
raw -0.09 to -0.13 px over 0.3-1.2 m; refined -0.014 to +0.062 px there (depth -0.27 % to
+0.03 %). Beyond 1.2 m (few pixels, the far end of the table and the background) the refined
values spread more: -0.22 to +0.41 px on single cameras, against -0.06 to +0.09 raw.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BANDS = ((0.3, 0.6), (0.6, 0.9), (0.9, 1.2), (1.2, 2.0))


def camera_bias(ep, truth, serial: str, frames, *, subpixel_window: int | None = None) -> list[dict]:
    """Per depth band: pixel count, median disparity error (px), median depth ratio - 1.
    ``subpixel_window``: the SGBM setting (None: the default; 0: SGBM's own sub-pixel values)."""
    from pwkit.annotate import make_depth_estimator
    from pwkit.annotate._extrinsics import textured

    est = make_depth_estimator("sgbm", **({} if subpixel_window is None else {"subpixel_window": subpixel_window}))
    c = ep.cameras[serial]
    fb = float(c.K[0, 0]) * float(c.baseline)
    gt_all = truth[f"{serial}_depth_mm"] / 1000.0
    sg_all, gt = [], []
    for i in frames:
        sg = est(c.left[i], c.right[i], c.K, c.baseline)
        sg_all.append(np.where(textured(c.left[i], threshold=4.0, window=5), sg, 0))
        gt.append(gt_all[min(int(i), len(gt_all) - 1)])
    sg, g = np.stack(sg_all), np.stack(gt)
    if sg.shape != g.shape:
        raise SystemExit(f"camera {serial}: SGBM depth {sg.shape} vs true depth {g.shape}; load at the truth's width")
    m = (sg > 0.3) & (sg < 2.0) & (g > 0.3) & (g < 2.0) & (np.abs(sg - g) < 0.05)
    s, t = sg[m], g[m]
    rows = []
    for lo, hi in BANDS:
        k = (t >= lo) & (t < hi)
        if k.sum() >= 50:
            rows.append({"band_m": [lo, hi], "pixels": int(k.sum()),
                         "disparity_error_px": round(float(np.median(fb / s[k] - fb / t[k])), 4),
                         "depth_ratio_minus_1": round(float(np.median(s[k] / t[k]) - 1), 5)})  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="120,125,127")
    p.add_argument("--cache", default="/tmp/pwkit_extrinsics_unseen")
    p.add_argument("--frames", type=int, default=3, help="refinement frames per camera (the first N of 10)")
    a = p.parse_args(argv)
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from extrinsics_unseen import episode_dir

    from pwkit.annotate import load_episode, refinement_frames

    for seed in (int(s) for s in a.seeds.split(",")):
        d = episode_dir(Path(a.cache), seed)
        truth = np.load(d / "ground_truth.npz")
        width = next(truth[k] for k in truth.files if k.endswith("_depth_mm")).shape[-1]
        ep = load_episode(d, work_width=width)
        frames = refinement_frames(ep.n_frames, 10)[: a.frames]
        for serial in ep.cameras:
            for name, window in (("sgbm_raw", 0), ("sgbm", None)):
                print(json.dumps({"bench": "sgbm_bias", "seed": seed, "camera": serial, "width": width,
                                  "depth": name, "bands": camera_bias(ep, truth, serial, frames, subpixel_window=window)}))  # fmt: skip


if __name__ == "__main__":
    main()
