"""Simulation speed: camera-frames per second and time per generated training clip.

Usage:
    .venv/bin/python benchmarks/bench_sim.py [--clips 4]

Prints one JSON object per result. The baseline, measured in the same run, renders the same
scene with MuJoCo's defaults (full-resolution robot meshes, shadows, 4x offscreen
multisampling); ``speedup`` is the ratio to it (machines here are noisy: compare ratios).
"""

from __future__ import annotations

import argparse
import json
import time


def _fps(env, camera: str, n: int, **kw) -> float:
    env.render(camera, **kw)  # warm up
    t = time.perf_counter()
    for _ in range(n):
        env.render(camera, **kw)
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=4, help="clips to generate for the timing")
    ap.add_argument("--frames", type=int, default=30, help="renders per measurement")
    args = ap.parse_args()

    import pwkit.sim as sim
    from pwkit.sim import SampleConfig, TabletopEnv, build_spec, generate_clips, sample_scene

    scene = sample_scene(0)
    env = TabletopEnv(scene=scene)
    base = TabletopEnv(scene=scene)
    mujoco = sim.import_mujoco()

    spec = build_spec(scene, render_max_faces=None)
    spec.visual.quality.shadowsize = 4096
    spec.visual.quality.offsamples = 4
    for light in spec.lights:
        light.castshadow = True
    base.model = spec.compile()
    base.data = mujoco.MjData(base.model)
    mujoco.mj_forward(base.model, base.data)
    base._renderers = {}
    res = {"backend": sim.render_backend(), "size": [env.config.width, env.config.height]}
    for mode, kw in (("rgb", dict(rgb=True, depth=False)), ("depth", dict(rgb=False, depth=True)),
                     ("segmentation", dict(rgb=False, depth=False, segmentation=True))):
        f = _fps(env, "ext1_left", args.frames, **kw)
        b = _fps(base, "ext1_left", max(5, args.frames // 3), **kw)
        print(json.dumps({"bench": "sim_render", "mode": mode, "camera_frames_per_s": round(f, 1),
                          "baseline_camera_frames_per_s": round(b, 1), "speedup": round(f / b, 2), **res}))
    f = _fps(env, "ext1_left", max(5, args.frames // 3), width=640, height=360, rgb=True, depth=False)
    print(json.dumps({"bench": "sim_render", "mode": "rgb", "camera_frames_per_s": round(f, 1),
                      "backend": res["backend"], "size": [640, 360]}))
    q = env.joint_positions()
    t = time.perf_counter()
    for _ in range(30):
        env.step(q)
    dt = (time.perf_counter() - t) / 30
    print(json.dumps({"bench": "sim_physics", "control_frames_per_s": round(1 / dt, 1),
                      "realtime_factor": round(env.dt / dt, 2)}))
    env.close()
    base.close()
    t = time.perf_counter()
    n = sum(1 for _ in generate_clips(args.clips, seed=0, config=SampleConfig()))
    per = (time.perf_counter() - t) / max(n, 1)
    print(json.dumps({"bench": "sim_clip", "clips": n, "seconds_per_clip": round(per, 2),
                      "note": "includes scene compile, IK planning, physics, rendering and GT tracks"}))


if __name__ == "__main__":
    main()
