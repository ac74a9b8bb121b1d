"""Damped-least-squares inverse kinematics on the MuJoCo model (pinch site, 6 DoF)."""

from __future__ import annotations

import numpy as np

from pwkit.sim._math import rotation_error
from pwkit.sim._scene import HOME_Q


def solve_ik(env, T_target: np.ndarray, *, q_init=None, iters: int = 100, tol: float = 1e-4,
             damping: float = 1e-3, posture_gain: float = 0.05):
    """See :meth:`pwkit.sim.TabletopEnv.solve_ik`. Returns ``(q (7,), position error m)``."""
    import mujoco

    m, d, info = env.model, env._ik_data, env.info
    lo = m.jnt_range[[m.dof_jntid[i] for i in info.arm_dof], 0]
    hi = m.jnt_range[[m.dof_jntid[i] for i in info.arm_dof], 1]
    q = np.array(env.data.qpos[info.arm_qpos] if q_init is None else q_init, dtype=np.float64)
    d.qpos[:] = env.data.qpos
    jacp = np.zeros((3, m.nv))
    jacr = np.zeros((3, m.nv))
    home = np.asarray(HOME_Q)
    R_t, p_t = T_target[:3, :3], T_target[:3, 3]
    err_p = np.inf
    for _ in range(iters):
        d.qpos[info.arm_qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        s = info.tcp_site
        p = d.site_xpos[s]
        R = d.site_xmat[s].reshape(3, 3)
        e = np.concatenate([p_t - p, rotation_error(R_t, R)])
        err_p = float(np.linalg.norm(e[:3]))
        if err_p < tol and np.linalg.norm(e[3:]) < 10 * tol:
            break
        mujoco.mj_jacSite(m, d, jacp, jacr, s)
        J = np.vstack([jacp[:, info.arm_dof], jacr[:, info.arm_dof]])
        JJt = J @ J.T + damping * np.eye(6)
        dq = J.T @ np.linalg.solve(JJt, e)
        N = np.eye(7) - J.T @ np.linalg.solve(JJt, J)
        dq += N @ (posture_gain * (home - q))
        n = np.linalg.norm(dq)
        if n > 0.3:
            dq *= 0.3 / n
        q = np.clip(q + dq, lo + 1e-3, hi - 1e-3)
    return q, err_p
