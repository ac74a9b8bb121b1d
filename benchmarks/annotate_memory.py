"""Benchmark: peak memory of loading a DROID episode for annotation (frames decoded as a stream).

Usage:
    python benchmarks/annotate_memory.py [--frames 300] [--size 1280x720] [--work-width 640]

Synthesises a DROID raw episode (three ZED cameras, side-by-side stereo MP4s at ``--size`` per
eye, written frame by frame so the writer holds one frame), then loads it with
``pwkit.annotate.load_episode`` in a fresh process and prints that process's peak resident
memory (``ru_maxrss``) as one JSON object, beside the size one full-size decode of every frame
would take (what the loader did before it streamed). Target for 300 frames at 1280x720: < 1.5 GB.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
from pathlib import Path


def synthesise(root: Path, frames: int, size: tuple[int, int]) -> Path:
    """Write the episode under ``root``; returns its folder."""
    import cv2
    import numpy as np

    from pwkit.data.droid import DroidCamera, DroidEpisode, pose_to_droid6, write_droid_episode
    from pwkit.robot import PANDA_HOME

    W, H = size
    K = np.array([[0.41 * W, 0, (W - 1) / 2], [0, 0.41 * W, (H - 1) / 2], [0, 0, 1.0]])
    six = np.tile([0.5, 0.5, 0.5, -2.0, 0.0, -2.4], (frames, 1))
    cams = {s: DroidCamera(serial=s, role=r, extrinsics_left=six, extrinsics_right=six, K_left=K, K_right=K,
                           baseline=0.12, video_size=(W, H))
            for s, r in (("30000001", "ext1"), ("30000002", "ext2"), ("30000003", "wrist"))}  # fmt: skip
    q = np.tile(np.asarray(PANDA_HOME), (frames, 1))
    ep = DroidEpisode(uuid="00000000-0000-4000-8000-0000000m3m0r", joint_positions=q, gripper_position=np.zeros(frames),
                      cartesian_position=pose_to_droid6(np.tile(np.eye(4), (frames, 1, 1))),
                      timestamps_ms=1000 + np.arange(frames) * 67, cameras=cams, hz=15.0)  # fmt: skip
    d = root / "episode"
    write_droid_episode(d, ep, video=False)
    mp4 = d / "recordings" / "MP4"
    mp4.mkdir(parents=True, exist_ok=True)
    yy, xx = np.mgrid[0:H, 0:W]
    for s in cams:
        w = cv2.VideoWriter(
            str(mp4 / f"{s}-stereo.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (2 * W, H)
        )
        for t in range(frames):
            f = np.stack([(xx + 3 * t) % 256, (yy + t) % 256, np.full_like(xx, 90)], -1).astype(
                np.uint8
            )
            w.write(np.concatenate([f, np.roll(f, -8, axis=1)], axis=1))
        w.release()
    return d


def _load(d: str, work_width: int, out) -> None:
    import resource

    from pwkit.annotate import load_episode

    ep = load_episode(d, work_width=work_width, include_wrist=True)
    held = sum(c.left.nbytes + c.right.nbytes for c in ep.cameras.values())
    out.put({"frames": ep.n_frames, "held_bytes": held,
             "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--size", default="1280x720")
    p.add_argument("--work-width", type=int, default=640)
    a = p.parse_args(argv)
    W, H = (int(v) for v in a.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        d = synthesise(Path(tmp), a.frames, (W, H))
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        pr = ctx.Process(target=_load, args=(str(d), a.work_width, q))
        pr.start()
        r = q.get()
        pr.join()
    full = 3 * a.frames * H * 2 * W * 3
    print(json.dumps({"bench": "annotate_memory", "frames": a.frames, "cameras": 3, "size": [W, H],
                      "work_width": a.work_width, "peak_rss_mb": round(r["peak_rss_mb"], 1),
                      "frames_held_mb": round(r["held_bytes"] / 2**20, 1),
                      "full_size_decode_mb": round(full / 2**20, 1), "target_mb": 1536,
                      "meets_target": r["peak_rss_mb"] < 1536}))  # fmt: skip


if __name__ == "__main__":
    main()
