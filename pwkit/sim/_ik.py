"""The simulator's IK: pwkit.robot's solver, kept inside the MuJoCo model's joint ranges."""

from __future__ import annotations

import functools

import numpy as np


@functools.cache
def _solver():
    from pwkit.robot import IKSolver

    # unit rotation weight: keyframes fix the gripper's orientation as firmly as its position
    return IKSolver(rot_weight=1.0, damping=1e-2, max_step=0.3, limit_margin=0.0)


def solve_ik(env, T_target: np.ndarray, *, q_init=None, iters: int = 100, tol: float = 1e-4):
    """See :meth:`pwkit.sim.TabletopEnv.solve_ik`. Returns ``(q (7,), position error m)``."""
    m, info = env.model, env.info
    lo = m.jnt_range[[m.dof_jntid[i] for i in info.arm_dof], 0] + 1e-3
    hi = m.jnt_range[[m.dof_jntid[i] for i in info.arm_dof], 1] - 1e-3
    q = np.zeros(8)
    q[:7] = env.data.qpos[info.arm_qpos] if q_init is None else np.asarray(q_init, dtype=np.float64)[:7]
    r = _solver().solve(np.asarray(T_target, dtype=np.float64), q, iters=iters, pos_tol=tol, rot_tol=10 * tol,
                     lower=lo, upper=hi)  # fmt: skip
    return r.q.numpy()[:7].copy(), float(r.pos_err)
