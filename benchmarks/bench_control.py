"""Benchmark: plan checking and densifying (pwkit.control) against forward kinematics alone.

Usage:
    python benchmarks/bench_control.py

Prints one JSON object per result: seconds to prepare a 30-step end-effector plan (clip,
5 mm / 1 degree interpolation, IK per pose, limit checks) and a joint plan, and their ratio to
plain FK over the same number of poses measured in the same run (report ratios: machines here
are noisy).
"""

from __future__ import annotations

import json
import time

import numpy as np


def _best(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    from pwkit.control import (
        PANDA_LIMITS,
        ExecutionConfig,
        forward_kinematics,
        prepare_ee_plan,
        prepare_joint_plan,
    )
    from pwkit.robot import PANDA_HOME

    home = np.array(PANDA_HOME)
    cfg = ExecutionConfig()
    T0 = forward_kinematics(home)
    plan = np.repeat(T0[None], 30, 0)
    plan[:, 0, 3] += np.linspace(0.005, 0.15, 30)
    plan[:, 1, 3] += 0.1 * np.sin(np.linspace(0, np.pi, 30))
    tr = prepare_ee_plan(plan, q_start=home, gripper_start=0.0, plan_dt=0.1, limits=PANDA_LIMITS, config=cfg)
    n = len(tr)
    t_fk = _best(lambda: forward_kinematics(tr.q))
    t_ee = _best(lambda: prepare_ee_plan(plan, q_start=home, gripper_start=0.0, plan_dt=0.1,
                                         limits=PANDA_LIMITS, config=cfg))  # fmt: skip
    t_j = _best(lambda: prepare_joint_plan(tr.q[4::5], q_start=home, gripper_start=0.0, plan_dt=0.1,
                                           limits=PANDA_LIMITS, config=cfg))  # fmt: skip
    print(json.dumps({"bench": "control.fk_baseline", "poses": n, "seconds": round(t_fk, 5)}))
    print(json.dumps({"bench": "control.prepare_ee_plan", "plan_steps": 30, "references": n,
                      "seconds": round(t_ee, 4), "ratio_to_fk": round(t_ee / t_fk, 1)}))  # fmt: skip
    print(json.dumps({"bench": "control.prepare_joint_plan", "plan_steps": len(tr.q[4::5]),
                      "seconds": round(t_j, 4), "ratio_to_fk": round(t_j / t_fk, 1)}))  # fmt: skip


if __name__ == "__main__":
    main()
