"""Benchmark: annotation stages (pwkit.annotate) on the sample episode, against raw StereoSGBM.

Usage:
    python benchmarks/bench_annotate.py [--episode DIR] [--max-clips 1] [--work-width 640]

Prints one JSON object per result: wall and process-CPU seconds of each pipeline stage for one
episode, and each stage's ratio to one plain OpenCV StereoSGBM call on a frame of the same
episode measured in the same run (report ratios: machines here are noisy and shared).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    import cv2

    from pwkit.annotate import AnnotateConfig, annotate_episode, load_episode
    from pwkit.data.droid import find_droid_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episode", default=None, help="episode folder (default: the first under data/samples/droid)")
    p.add_argument("--max-clips", type=int, default=1)
    p.add_argument("--work-width", type=int, default=640)
    a = p.parse_args(argv)
    ep_dir = Path(a.episode) if a.episode else find_droid_episodes(Path(__file__).parents[1] / "data/samples/droid")[0]
    ep = load_episode(ep_dir, work_width=a.work_width, max_frames=1)
    cam = next(iter(ep.cameras.values()))
    gl = cv2.cvtColor(cam.left[0], cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(cam.right[0], cv2.COLOR_RGB2GRAY)
    sgbm = cv2.StereoSGBM_create(0, 128, 5)
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        sgbm.compute(gl, gr)
        best = min(best, time.perf_counter() - t)
    print(json.dumps({"bench": "annotate", "result": "baseline_sgbm_128disp", "seconds": round(best, 4)}))
    with tempfile.TemporaryDirectory() as out:
        c0 = time.process_time()
        t0 = time.perf_counter()
        r = annotate_episode(ep_dir, out, config=AnnotateConfig(work_width=a.work_width, max_clips=a.max_clips))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    for stage, sec in r.timings.items():
        print(json.dumps({"bench": "annotate", "result": f"stage_{stage}", "seconds": sec,
                          "ratio_to_baseline": round(sec / best, 1)}))
    print(json.dumps({"bench": "annotate", "result": "episode", "clips": len(r.clips), "wall_s": round(wall, 2),
                      "cpu_s": round(cpu, 2), "ratio_to_baseline": round(wall / best, 1)}))


if __name__ == "__main__":
    main()
