"""Benchmark: camera-to-robot calibration (``pwkit.sense.calibrate_camera``) on unseen simulated rigs.

Usage:
    python benchmarks/calibrate_unseen.py [--seeds 100-104] [--cameras ext1,ext2] [--frames 4]
        [--guess-cm 3] [--guess-deg 3] [--depth sensor]

Each seed draws a new simulated scene (its cameras are jittered around the DROID-like rig), a
starting guess off the true pose by exactly ``--guess-cm`` and ``--guess-deg`` in random
directions, and ``--frames`` arm configurations. Prints one JSON object per seed and camera
(translation / rotation error of the guess and of the result against the simulator's truth,
losses, seconds) and a summary with the worst errors and how many met 1 cm / 1 degree.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def main(argv: list[str] | None = None) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np
    import torch

    import pwkit.sim as S
    from pwkit.annotate import perturb_extrinsic, pose_error
    from pwkit.errors import FormatError
    from pwkit.sense import (
        CalibrationConfig,
        calibrate_camera,
        calibration_poses,
        sim_calibration_frames,
    )

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--seeds",
        default="100-104",
        help="scene seeds, e.g. 100-104 or 7,9 (unseen: tests use 0-99)",
    )
    p.add_argument("--cameras", default="ext1,ext2")
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--guess-cm", type=float, default=3.0)
    p.add_argument("--guess-deg", type=float, default=3.0)
    p.add_argument("--depth", choices=["sensor", "stereo"], default="sensor")
    p.add_argument(
        "--texture-threshold",
        default="auto",
        help="count only textured pixels' depth: a Sobel threshold, 'none', or 'auto' (4 for stereo)",
    )
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    tex = {"auto": 4.0 if a.depth == "stereo" else None, "none": None}.get(a.texture_threshold)
    tex = float(a.texture_threshold) if a.texture_threshold not in ("auto", "none") else tex
    cfg = CalibrationConfig(texture_threshold=tex)
    rows, failed = [], []
    for seed in parse_seeds(a.seeds):
        env = S.TabletopEnv(seed=seed)
        try:
            rng = np.random.default_rng(seed)
            q = calibration_poses(a.frames, rng=rng)
            for cam in a.cameras.split(","):
                truth = env.extrinsic(f"{cam}_left")
                guess = perturb_extrinsic(
                    truth, translation_m=a.guess_cm / 100, rotation_deg=a.guess_deg, rng=rng
                )
                frames = sim_calibration_frames(env, cam, q, depth=a.depth, T_cam_world=guess)
                t0 = time.perf_counter()
                try:
                    res = calibrate_camera(frames, config=cfg)
                except FormatError as e:  # e.g. no frame shows enough robot depth: a failed run, not a crash
                    row = {"seed": seed, "camera": cam, "depth": a.depth, "frames": a.frames, "error": str(e)}
                    failed.append(row)
                    print(json.dumps(row), flush=True)
                    continue
                dt, dr = pose_error(res.T_cam_world, truth)
                row = {
                    "seed": seed,
                    "camera": cam,
                    "depth": a.depth,
                    "frames": a.frames,
                    "guess_error_cm": round(100 * pose_error(guess, truth)[0], 3),
                    "guess_error_deg": round(pose_error(guess, truth)[1], 3),
                    "error_cm": round(100 * dt, 3),
                    "error_deg": round(dr, 3),
                    "initial_loss_m": round(res.initial_loss_m, 4),
                    "final_loss_m": round(res.final_loss_m, 4),
                    "ok": res.ok,
                    "seconds": round(time.perf_counter() - t0, 2),
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
        finally:
            env.close()
    met = [r for r in rows if r["error_cm"] < 1.0 and r["error_deg"] < 1.0]
    print(
        json.dumps(
            {
                "summary": "calibrate_unseen",
                "runs": len(rows) + len(failed),
                "within_1cm_1deg": len(met),
                "failed": [f"{r['seed']}/{r['camera']}" for r in failed],
                "max_error_cm": max((r["error_cm"] for r in rows), default=None),
                "max_error_deg": max((r["error_deg"] for r in rows), default=None),
                "mean_seconds": round(sum(r["seconds"] for r in rows) / len(rows), 2) if rows else None,
            }
        )
    )


if __name__ == "__main__":
    main()
