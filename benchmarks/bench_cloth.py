"""Physics cost of a cloth: milliseconds per simulated second, with and without a cloth.

Usage:
    .venv/bin/python benchmarks/bench_cloth.py [--batch 8] [--seconds 2] [--repeats 3]

The robot starts pressed on the cloth (closed gripper, pointing down, TCP at 1.4 cm) and follows
a 10 cm planar drag, simulated with ``mujoco.rollout`` (one thread) as the planner's oracle does,
at the environment's physics step (1/600 s) and at the oracle's (1/150 s). The baseline is the
same scene and motion without the cloth (a box stands where the cloth was, away from the path),
measured interleaved in the same run; ``ratio`` is cloth / baseline (machines here are noisy:
compare ratios). Prints one JSON object per result.
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import numpy as np


def _scene(with_cloth: bool):
    from pwkit.sim import ObjectSpec, SceneSpec
    from pwkit.sim._scene import default_cameras

    box = ObjectSpec("box", "box", (0.025, 0.025, 0.03), (0.45, 0.2), 0.0, mass=0.1)
    cloth = ObjectSpec("cloth", "cloth", (0.1, 0.1), (0.55, 0.0), 0.0, mass=0.05)
    return SceneSpec(objects=(box, cloth) if with_cloth else (box,), cameras=default_cameras(0))


def _drag_ctrl(env, seconds: float, substeps: int) -> np.ndarray:
    """Controls (n_steps, nu) of a pressed 10 cm drag along +x, then holding."""
    from pwkit.robot import FINGER_CLOSED
    from pwkit.sim import CLOTH_PRESS_Z

    def tcp(x):
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = [x, 0.0, CLOTH_PRESS_Z]
        return T

    n_frames = int(round(seconds * env.config.control_hz))
    q, _ = env.solve_ik(tcp(0.50))
    qs = [q]
    for k in range(1, n_frames + 1):
        q, _ = env.solve_ik(tcp(0.50 + 0.10 * min(1.0, k / (0.7 * n_frames))), q_init=q)
        qs.append(q)
    Q = np.c_[np.array(qs), np.full(len(qs), 0.8)]
    a = (np.arange(1, substeps + 1) / substeps)[None, :, None]
    ramp = (Q[:-1, None] + (Q[1:, None] - Q[:-1, None]) * a).reshape(-1, 8)
    u = np.zeros((len(ramp), env.model.nu))
    u[:, env.info.arm_act] = ramp[:, :7]
    u[:, env.info.grip_act] = np.clip(ramp[:, 7] / FINGER_CLOSED, 0.0, 1.0) * 255.0
    return u


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=8, help="rollouts per call")
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per rollout")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats (best is kept)")
    args = ap.parse_args()

    from mujoco import rollout

    from pwkit.sim import CLOTH_PRESS_Z, TabletopEnv, import_mujoco

    mujoco = import_mujoco()
    setups = {}
    for name, with_cloth in (("baseline", False), ("cloth", True)):
        env = TabletopEnv(scene=_scene(with_cloth))
        q, _ = env.solve_ik(
            np.array([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, CLOTH_PRESS_Z], [0, 0, 0, 1.0]])
        )
        env.set_joint_positions(np.r_[q, 0.8])
        env.step(np.r_[q, 0.8], n_frames=8)
        setups[name] = env
    for dt_name, substeps in (("env_1/600s", 40), ("oracle_1/150s", 10)):
        best = {}
        extra = {}
        for _ in range(args.repeats):
            for name, env in setups.items():
                m = copy.deepcopy(env.model)
                m.opt.timestep = 1.0 / (env.config.control_hz * substeps)
                spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
                s0 = np.empty(mujoco.mj_stateSize(m, spec))
                mujoco.mj_getState(env.model, env.data, s0, spec)
                ctrl = _drag_ctrl(env, args.seconds, substeps)
                datas = [mujoco.MjData(m)]
                t = time.perf_counter()
                states, _ = rollout.rollout(m, datas, np.repeat(s0[None], args.batch, 0),
                                            np.repeat(ctrl[None], args.batch, 0))  # fmt: skip
                ms = (time.perf_counter() - t) * 1000 / (args.batch * args.seconds)
                best[name] = min(best.get(name, np.inf), ms)
                if name == "cloth":
                    d = mujoco.MjData(m)
                    mujoco.mj_setState(m, d, states[0, -1], spec)
                    mujoco.mj_forward(m, d)
                    V = d.xpos[env.info.cloth_vertex_bodies["cloth"]]
                    extra = {
                        "cloth_moved_m": float(V[:, 0].mean() - 0.55),
                        "nv": int(m.nv),
                        "nefc_end": int(d.nefc),
                    }
        print(json.dumps({"bench": "cloth_physics", "step": dt_name, "batch": args.batch,
                          "baseline_ms_per_sim_s": round(best["baseline"], 2),
                          "cloth_ms_per_sim_s": round(best["cloth"], 2),
                          "ratio": round(best["cloth"] / best["baseline"], 2), **extra}))  # fmt: skip
    for env in setups.values():
        env.close()


if __name__ == "__main__":
    main()
