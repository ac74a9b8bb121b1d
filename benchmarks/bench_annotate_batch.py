"""Benchmark: episodes per hour of `annotate_batch` at 1 and more workers (local processes, Ray).

Usage:
    python benchmarks/bench_annotate_batch.py [--episode DIR] [--copies 4] [--workers 1,2] [--ray]
        [--max-clips 1] [--work-width 640]

Copies one episode (default: the committed sample episode) ``--copies`` times under fresh uuids
into a DROID tree, then annotates the tree once per worker count into a fresh folder. Prints one
JSON object per run: wall seconds (worker start-up included), episodes per hour and the speed-up
over the 1-worker run measured in the same invocation (machines here are shared: compare ratios).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
import uuid as uuidlib
from pathlib import Path


def copy_episode(src: Path, dst_root: Path, i: int) -> Path:
    """``src`` copied to ``dst_root/BENCH/success/2026-12-01/ep<i>`` under a fresh uuid."""
    meta = next(src.glob("metadata_*.json"))
    new = str(uuidlib.UUID(int=0x19B00000_0000_4000_8000_000000000000 + i))
    dst = dst_root / "BENCH" / "success" / "2026-12-01" / f"ep{i}"
    shutil.copytree(src, dst)
    (dst / meta.name).unlink()
    js = json.loads(meta.read_text())
    js["uuid"] = new
    (dst / f"metadata_{new}.json").write_text(json.dumps(js))
    return dst


def main(argv: list[str] | None = None) -> None:
    from pwkit.annotate import AnnotateConfig, annotate_batch
    from pwkit.data.droid import find_droid_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--episode",
        default=None,
        help="episode folder (default: the first under data/samples/droid)",
    )
    p.add_argument(
        "--copies", type=int, default=4, help="episodes in the batch (copies of --episode)"
    )
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    p.add_argument(
        "--ray", action="store_true", help="also run each count > 1 on a local Ray instance"
    )
    p.add_argument("--max-clips", type=int, default=1)
    p.add_argument("--work-width", type=int, default=640)
    a = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    src = (
        Path(a.episode)
        if a.episode
        else find_droid_episodes(Path(__file__).parents[1] / "data/samples/droid")[0]
    )
    cfg = AnnotateConfig(work_width=a.work_width, max_clips=a.max_clips)
    runs = [(int(w), None) for w in a.workers.split(",")]
    if a.ray:
        runs += [(w, "local") for w, _ in runs if w > 1]
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "droid"
        dirs = [copy_episode(src, tree, i) for i in range(a.copies)]
        base = None
        for w, ray in runs:
            out = Path(tmp) / f"out-{w}-{ray or 'proc'}"
            t0 = time.perf_counter()
            rep = annotate_batch(dirs, out, config=cfg, workers=w, ray_address=ray, progress=False)
            wall = time.perf_counter() - t0
            s = rep["summary"]["this_batch"]
            eph = s["episodes"] / wall * 3600
            base = eph if base is None and w == 1 and ray is None else base
            print(
                json.dumps(
                    {
                        "bench": "annotate_batch",
                        "workers": w,
                        "runner": "ray" if ray else "processes",
                        "episodes": s["episodes"],
                        "done": s["done"],
                        "rejected": s["rejected"],
                        "failed": s["failed"],
                        "clips": s["clips"],
                        "wall_s": round(wall, 1),
                        "episodes_per_hour": round(eph, 1),
                        "speedup_vs_1_worker": round(eph / base, 2) if base else None,
                        "cpu_count": os.cpu_count(),
                        "load_avg_1min": round(os.getloadavg()[0], 1),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
