"""`SimFranka`: the driver on ``pwkit.sim``'s MuJoCo Panda + Robotiq 2F-85 tabletop.

Conventions: as :mod:`pwkit.control._driver`. The simulation runs as fast as it can unless
``realtime=True`` (then it paces itself to the wall clock, for live views). The trajectory is
resampled onto the environment's control grid (``env.dt``), where the position servos ramp
linearly between references.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from pwkit.control._driver import FrankaDriver
from pwkit.control._safety import PANDA_LIMITS, ExecutionConfig, Trajectory, check_number
from pwkit.errors import UnknownNameError
from pwkit.geometry import invert_transform, unproject_pixels, voxel_select


class SimFranka(FrankaDriver):
    """The default backend: a simulated Franka Panda with a Robotiq 2F-85.

    Args:
        env: a ``pwkit.sim.TabletopEnv`` to drive (its scene, cameras and objects are yours to
            observe). Default: a new one built on ``connect()`` from ``seed`` at 100 Hz control.
        seed: scene seed for the default environment.
        control_hz: control rate of the default environment.
        realtime: pace the simulation to the wall clock.
        settle_s: seconds the final reference is held after a plan.
        config: execution settings (workspace box, interpolation, limits).
        plan_dt: default seconds between plan targets.
    """

    limits = PANDA_LIMITS
    backend = "sim"

    def __init__(self, env=None, *, seed: int | None = 0, control_hz: float = 100.0, realtime: bool = False,
                 settle_s: float = 0.2, config: ExecutionConfig | None = None, plan_dt: float = 0.1) -> None:  # fmt: skip
        super().__init__(config=config, plan_dt=plan_dt)
        self._env = env
        self._own_env = env is None
        self.seed, self.realtime = seed, bool(realtime)
        self.control_hz = check_number("control_hz", control_hz, 10.0, 2000.0, unit="Hz")
        self.settle_s = check_number("settle_s", settle_s, 0.0, 10.0, unit="s")

    @property
    def env(self):
        """The ``pwkit.sim.TabletopEnv`` (after ``connect()``)."""
        self._require("env")
        return self._env

    # -- hooks -------------------------------------------------------------------------------
    def _connect(self) -> None:
        if self._env is None:
            from pwkit.sim import SimConfig, TabletopEnv

            self._env = TabletopEnv(seed=self.seed, config=SimConfig(control_hz=self.control_hz))

    def _disconnect(self) -> None:
        if self._own_env and self._env is not None:
            self._env.close()
            self._env = None

    def _read_state(self):
        env = self._env
        q8 = env.joint_positions()
        dq = np.asarray(env.data.qvel[env.info.arm_dof], float)
        return q8[:7], dq, float(q8[7]), env.time

    def _halt(self) -> None:
        pass  # the streaming loop sees the stop flag at its next step and holds position

    def _hold(self, q7: np.ndarray, g: float, frames: int) -> None:
        self._env.step(np.concatenate([q7, [g]]), n_frames=frames)

    def _stream(self, traj: Trajectory, measured: Callable[[int, np.ndarray], bool]) -> None:
        env = self._env
        q0, _, g0, _ = self._read_state()
        t_ref = np.concatenate([[0.0], traj.times])
        q_ref = np.concatenate([q0[None], traj.q])
        g_ref = np.concatenate([[g0], traj.gripper])
        n = int(np.ceil(traj.times[-1] / env.dt - 1e-9))
        t_wall = time.perf_counter()
        for i in range(1, n + 1):
            t = min(i * env.dt, traj.times[-1])
            q = np.array([np.interp(t, t_ref, q_ref[:, j]) for j in range(7)])
            g = float(np.interp(t, t_ref, g_ref))
            env.step(np.concatenate([q, [g]]))
            if self.realtime:
                time.sleep(max(0.0, t_wall + i * env.dt - time.perf_counter()))
            k = int(np.searchsorted(traj.times, t + 1e-9) - 1)
            if k < 0:
                continue
            q_meas = env.joint_positions()
            # compare with the reference at this instant (the servo target just reached)
            if not measured(k, q_meas[:7] + (traj.q[k] - q)):
                q_now = env.joint_positions()
                self._hold(q_now[:7], float(q_now[7]), 3)
                return
        self._hold(traj.q[-1], float(traj.gripper[-1]), max(1, int(round(self.settle_s / env.dt))))

    def observe_points(self, cameras=("ext1_left", "ext2_left"), *, voxel: float = 0.015,
                       max_points: int = 12000, bounds=((-0.1, -0.7, -0.02), (1.1, 0.7, 0.6)),
                       rng: int | np.random.Generator | None = 0):  # fmt: skip
        """The scene as points, as a user's RGB-D cameras would see it.

        Renders RGB-D and body segmentation of ``cameras``, back-projects every valid pixel to
        the world frame, keeps those inside ``bounds`` (min xyz, max xyz; m; None: all) and one
        point per ``voxel`` (m) grid cell (at most ``max_points``).

        Returns:
            ``(points (N, 3) float32 m, colors (N, 3) uint8, bodies (N,) int32)`` where
            ``bodies`` are MuJoCo body ids (see :meth:`object_body`; -1 none).
        """
        env = self.env
        P, C, B = [], [], []
        for obs in env.observe(list(cameras), segmentation=True).values():
            ok = obs.depth > 0
            v, u = np.nonzero(ok)
            uv = np.stack([u, v], 1).astype(np.float64)
            P.append(unproject_pixels(uv, obs.depth[ok].astype(np.float64), np.asarray(obs.K, np.float64),
                                      invert_transform(np.asarray(obs.T_cam_world, np.float64))))  # fmt: skip
            C.append(obs.rgb[ok])
            B.append(obs.segmentation[ok])
        P, C, B = np.concatenate(P), np.concatenate(C), np.concatenate(B)
        if bounds is not None:
            inside = np.all((P >= np.asarray(bounds[0])) & (P <= np.asarray(bounds[1])), axis=1)
            P, C, B = P[inside], C[inside], B[inside]
        keep = voxel_select(P, voxel)  # lowest index per voxel, in voxel order
        if len(keep) > max_points:
            gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            keep = gen.choice(keep, max_points, replace=False)
        keep = np.sort(keep)
        return P[keep].astype(np.float32), C[keep].astype(np.uint8), B[keep].astype(np.int32)

    def object_body(self, name: str) -> int:
        """MuJoCo body id of object ``name`` (matches :meth:`observe_points`' ``bodies``)."""
        bodies = self.env.info.object_bodies
        if name not in bodies:
            raise UnknownNameError(f"unknown object {name!r}; choose from {sorted(bodies)}")
        return int(bodies[name])

    def _gripper(self, finger_joint: float, wait: bool) -> None:
        q = self._env.joint_positions()
        frames = max(1, int(round(0.6 / self._env.dt))) if wait else 1
        self._hold(q[:7], finger_joint, frames)


__all__ = ["SimFranka"]
