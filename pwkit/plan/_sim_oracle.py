"""The simulator as an oracle dynamics: every candidate is played out in pwkit.sim's MuJoCo model.

Conventions: a planning step lasts ``step_frames`` control periods of the environment (15 Hz);
the default 2 gives 7.5 Hz, the rate of pwkit.sim's training clips. Within a step the servo
targets ramp linearly from the previous step's joints to this step's, exactly as
:class:`pwkit.control.SimFranka` streams a joint plan with ``plan_dt = step_frames * env.dt``, so
the oracle predicts what execution does.
Scene points are labelled with the body they belong to (from the simulator's segmentation) and
move rigidly with it; unlabelled points stay. Robot bodies are not part of the scene.

For speed the oracle simulates a copy of the environment's model with a coarser physics step
(``physics_substeps`` per control period, default 10, i.e. 1/150 s instead of 1/600 s) and, by
default, without contacts of the arm links above the gripper (the gripper keeps its contacts).
On a scripted 17 cm push the object's final position agrees with the full simulation to ~2 mm.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from pwkit.errors import ConfigError, ShapeError
from pwkit.plan._dynamics import Dynamics
from pwkit.robot import FINGER_CLOSED as _FINGER_CLOSED  # the actuator is fully closed here


def _pose(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.zeros((*xpos.shape[:-1], 4, 4))
    T[..., :3, :3] = xmat.reshape(*xpos.shape[:-1], 3, 3)
    T[..., :3, 3] = xpos
    T[..., 3, 3] = 1.0
    return T


def _ctrl(env, q: np.ndarray) -> np.ndarray:
    """Joint targets (..., 8) -> actuator controls (..., nu) of the environment's model."""
    info = env.info
    u = np.zeros((*q.shape[:-1], env.model.nu))
    u[..., info.arm_act] = q[..., :7]
    u[..., info.grip_act] = np.clip(q[..., 7] / _FINGER_CLOSED, 0.0, 1.0) * 255.0
    return u


class SimDynamics(Dynamics):
    """Oracle dynamics that simulates each candidate from the environment's current state.

    Args:
        env: a :class:`pwkit.sim.TabletopEnv`; its state at construction (or at :meth:`sync`) is
            the starting state of every rollout.
        points: (N, 3) scene points, m, world frame.
        body_ids: (N,) MuJoCo body id of each point (-1: static / unknown).
        step_frames: control periods per planning step.
        nthread: threads of ``mujoco.rollout`` (default: the CPU count, at most 16).
        chunk_steps: steps per call.
        physics_substeps: physics steps per control period (None: the environment's own).
        arm_contacts: keep contacts of the arm links (not only the gripper's).
    """

    def __init__(self, env, points, body_ids, *, step_frames: int = 2, nthread: int | None = None,
                 chunk_steps: int = 10, physics_substeps: int | None = 10,
                 arm_contacts: bool = False) -> None:  # fmt: skip
        if step_frames < 1:
            raise ConfigError(f"step_frames: expected >= 1, got {step_frames!r}")
        if physics_substeps is not None and physics_substeps < 1:
            raise ConfigError(f"physics_substeps: expected >= 1 or None, got {physics_substeps!r}")
        self.physics_substeps, self.arm_contacts = physics_substeps, bool(arm_contacts)
        pts = np.asarray(points, dtype=np.float64)
        ids = np.asarray(body_ids)
        if pts.ndim != 2 or pts.shape[1] != 3 or ids.shape != (pts.shape[0],):
            raise ShapeError(f"points (N, 3) and body_ids (N,): got {pts.shape} and {ids.shape}")
        self.env, self.step_frames, self.chunk_steps = env, int(step_frames), int(chunk_steps)
        self.nthread = int(nthread or min(16, os.cpu_count() or 1))
        self.points, self.body_ids = pts, ids.astype(np.int64)
        # only bodies that can move (not welded to the world) carry points
        weld = env.model.body_weldid
        valid = (self.body_ids >= 0) & (self.body_ids < env.model.nbody)
        movable = np.zeros(len(ids), dtype=bool)
        movable[valid] = weld[self.body_ids[valid]] != 0
        self.body_ids = np.where(movable, self.body_ids, -1)
        self.bodies = np.unique(self.body_ids[self.body_ids >= 0])
        self.sync()

    def sync(self) -> None:
        """Take the environment's current state as the start of every rollout."""
        import mujoco

        m, d = self.env.model, self.env.data
        self._model = self._fast_model()
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state0 = np.empty(mujoco.mj_stateSize(m, self._spec))
        mujoco.mj_getState(m, d, self.state0, self._spec)
        T = _pose(d.xpos[self.bodies], d.xmat[self.bodies])
        inv = np.linalg.inv(T)
        self._local = np.zeros_like(self.points)
        self._slot = np.full(len(self.points), -1)
        for k, b in enumerate(self.bodies):
            sel = self.body_ids == b
            self._local[sel] = self.points[sel] @ inv[k, :3, :3].T + inv[k, :3, 3]
            self._slot[sel] = k
        self._datas = [mujoco.MjData(self._model) for _ in range(self.nthread)]
        self._kin = mujoco.MjData(self._model)

    def _fast_model(self):
        import copy

        env = self.env
        m = copy.deepcopy(env.model)
        if self.physics_substeps is not None:
            m.opt.timestep = 1.0 / (env.config.control_hz * self.physics_substeps)
            self._substeps = int(self.physics_substeps)
        else:
            self._substeps = int(env.n_substeps)
        if not self.arm_contacts:
            link8 = env.info.link8_body
            robot = set(env.info.robot_bodies.tolist())

            def under_link8(b: int) -> bool:
                while b > 0:
                    if b == link8:
                        return True
                    b = int(m.body_parentid[b])
                return False

            arm = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in robot and not under_link8(int(m.geom_bodyid[g]))]
            m.geom_contype[arm] = 0
            m.geom_conaffinity[arm] = 0
        return m

    def initial_state(self, batch: int) -> Any:
        return np.repeat(self.state0[None], batch, 0)

    def predict_chunk(self, points, joints, state):
        import mujoco
        from mujoco import rollout

        env, m = self.env, self._model
        q = joints.detach().cpu().numpy().astype(np.float64)
        B, k1 = q.shape[:2]
        n_sub = self._substeps * self.step_frames
        # per-substep linear ramps between consecutive planned configurations
        a = (np.arange(1, n_sub + 1) / n_sub)[None, None, :, None]
        qs = q[:, :-1, None] + (q[:, 1:, None] - q[:, :-1, None]) * a  # (B, k, n_sub, 8)
        ctrl = _ctrl(env, qs.reshape(B, -1, 8))
        states, _ = rollout.rollout(m, self._datas, state, ctrl)
        ends = states[:, n_sub - 1 :: n_sub]  # (B, k, nstate)
        poses = np.empty((B, k1 - 1, len(self.bodies), 4, 4))
        d = self._kin
        for b in range(B):
            for t in range(k1 - 1):
                mujoco.mj_setState(m, d, ends[b, t], self._spec)
                mujoco.mj_kinematics(m, d)
                poses[b, t] = _pose(d.xpos[self.bodies], d.xmat[self.bodies])
        out = points.new_empty(B, k1, *points.shape[1:])
        out[:, 0] = points
        moving = self._slot >= 0
        cur = points.detach().cpu().numpy()
        slots = self._slot[moving]
        local = self._local[moving]
        for t in range(k1 - 1):
            nxt = cur.copy()
            if moving.any():
                P = poses[:, t]  # (B, n_bodies, 4, 4)
                moved = np.empty((B, len(slots), 3))
                for kb in range(len(self.bodies)):
                    sel = slots == kb
                    moved[:, sel] = local[sel] @ P[:, kb, :3, :3].transpose(0, 2, 1) + P[:, kb, None, :3, 3]
                nxt[:, moving] = moved
            out[:, t + 1] = torch.as_tensor(nxt, dtype=points.dtype)
            cur = nxt
        return out, np.ascontiguousarray(states[:, -1])


__all__ = ["SimDynamics"]
