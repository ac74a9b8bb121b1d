"""Closed-loop tabletop environment: reset, observe, apply joint targets, object poses, success.

Conventions: world = robot base, metres, radians, seconds. Joint targets are ``(8,)`` =
``panda_joint1..7`` then ``finger_joint`` (rad, 0 open .. 0.8 closed). Control runs at
``control_hz`` (15 Hz, DROID's rate); within a control period the position-servo targets are
interpolated linearly at every physics step. Camera observations are OpenCV pinhole cameras:
``K`` (3, 3) and ``T_cam_world`` (4, 4) world-to-camera; depth in metres along the optical
axis, 0 where invalid (nothing within ``max_depth``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pwkit.errors import ConfigError, ShapeError, UnknownNameError
from pwkit.geometry import invert_transform, make_transform, matrix_to_pose7
from pwkit.robot import FINGER_CLOSED, PANDA_HOME
from pwkit.sim._backend import import_mujoco, select_gl_backend
from pwkit.sim._math import R_CV_MJ
from pwkit.sim._scene import (
    SceneConfig,
    SceneSpec,
    as_rng,
    build_model,
    sample_scene,
)


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings shared by the environment, the recorder and the clip builder."""

    control_hz: float = 15.0
    """Rate of joint targets and of recorded frames, Hz (DROID records at 15 Hz)."""
    width: int = 320
    """Width of model-resolution images, px."""
    height: int = 180
    """Height of model-resolution images, px."""
    max_depth: float = 3.0
    """Depth beyond this (m) is invalid (0), like a stereo camera's range."""
    settle_s: float = 0.3
    """Seconds simulated after reset before the first observation, letting objects settle."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """How scenes are sampled on ``reset(seed)``."""

    def __post_init__(self) -> None:
        if self.control_hz <= 0:
            raise ConfigError(f"SimConfig.control_hz: expected > 0, got {self.control_hz!r}")
        if self.width < 8 or self.height < 8:
            raise ConfigError(
                f"SimConfig.width/height: expected >= 8 px, got {self.width!r}x{self.height!r}"
            )


@dataclass
class CameraObservation:
    """One camera image set. rgb (H, W, 3) uint8; depth (H, W) float32 m (0 invalid);
    segmentation (H, W) int32 body id (-1 none); K (3, 3); T_cam_world (4, 4) world-to-camera."""

    name: str
    K: np.ndarray
    T_cam_world: np.ndarray
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    segmentation: np.ndarray | None = None


def intrinsic_matrix(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole K (3, 3) of a MuJoCo camera: square pixels, centred principal point, pixel
    centres at integer coordinates (so ``cx = (W - 1) / 2``)."""
    fy = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array(
        [[fy, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


class TabletopEnv:
    """The Franka + Robotiq tabletop scene as a closed-loop environment.

    Usage::

        with TabletopEnv(seed=0) as env:
            obs = env.observe(["ext1_left"])
            env.apply_joint_targets(q_targets)   # (T, 8) at 15 Hz
            env.success("obj0", goal_xyz)
    """

    def __init__(
        self,
        scene: SceneSpec | None = None,
        *,
        seed: int | None = None,
        config: SimConfig | None = None,
    ) -> None:
        self.backend = select_gl_backend()
        self.config = config or SimConfig()
        self._renderers: dict[tuple[int, int], object] = {}
        self.model = None
        self.reset(seed, scene=scene)

    # -- lifecycle -----------------------------------------------------------------------

    def reset(
        self, seed: int | np.random.Generator | None = None, *, scene: SceneSpec | None = None
    ) -> SceneSpec:
        """Build (or rebuild) the scene and put the robot at home, gripper open.

        Args:
            seed: draws a new scene with :func:`sample_scene` when ``scene`` is None.
            scene: an explicit scene; takes precedence over ``seed``.

        Returns:
            The scene in use.
        """
        mujoco = import_mujoco()

        if scene is None:
            scene = sample_scene(seed, config=self.config.scene)
        self.scene = scene
        self._close_renderers()
        self.model, self.info = build_model(scene)
        self.data = mujoco.MjData(self.model)
        self._ik_data = mujoco.MjData(self.model)
        self.n_substeps = int(round(1.0 / (self.config.control_hz * self.model.opt.timestep)))
        self.set_joint_positions(np.array([*PANDA_HOME, 0.0]))
        self.time_index = 0
        self._settle(self.config.settle_s)
        return scene

    def _settle(self, seconds: float) -> None:
        mujoco = import_mujoco()

        for _ in range(int(round(seconds / self.model.opt.timestep))):
            mujoco.mj_step(self.model, self.data)

    def set_joint_positions(self, q: np.ndarray) -> None:
        """Teleport the robot to ``q`` (8,) (arm + finger) with zero velocity; targets follow."""
        mujoco = import_mujoco()

        q = self._check_q(q)
        d = self.data
        d.qpos[self.info.arm_qpos] = q[:7]
        d.qvel[self.info.arm_dof] = 0.0
        d.ctrl[self.info.arm_act] = q[:7]
        d.ctrl[self.info.grip_act] = self._finger_to_ctrl(q[7])
        mujoco.mj_forward(self.model, d)
        self._target = q.copy()

    def get_state(self) -> np.ndarray:
        """The full integration state (1-D float64, MuJoCo ``mjSTATE_INTEGRATION``: time,
        positions, velocities, controls, warm start) plus the servo targets; after
        :meth:`set_state` the simulation continues as it did (to ~1e-6, not bit for bit)."""
        mujoco = import_mujoco()

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        st = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, st, spec)
        return np.concatenate([st, self._target, [self.time_index]])

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (same scene), e.g. to branch rollouts."""
        mujoco = import_mujoco()

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        n = mujoco.mj_stateSize(self.model, spec)
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (n + 9,):
            raise ShapeError(f"state: expected shape ({n + 9},) from get_state() of this scene, got {state.shape}")
        mujoco.mj_setState(self.model, self.data, state[:n], spec)
        mujoco.mj_forward(self.model, self.data)
        self._target = state[n:n + 8].copy()
        self.time_index = int(state[-1])

    def robot_state(self) -> dict[str, np.ndarray]:
        """``joint_positions`` (7,), ``gripper_position`` (finger_joint rad), ``T_world_link8``
        (4, 4) and ``tcp_pose`` (4, 4)."""
        q = self.joint_positions()
        return {"joint_positions": q[:7], "gripper_position": np.float64(q[7]),
                "T_world_link8": self.link8_pose(), "tcp_pose": self.tcp_pose()}

    def close(self) -> None:
        """Free the renderers (GL contexts)."""
        self._close_renderers()

    def _close_renderers(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers = {}

    def __enter__(self) -> TabletopEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- state ---------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.config.control_hz

    @property
    def time(self) -> float:
        return float(self.data.time)

    def joint_positions(self) -> np.ndarray:
        """(8,) measured arm joints then finger_joint, rad."""
        return np.concatenate(
            [self.data.qpos[self.info.arm_qpos], [self.data.qpos[self.info.finger_qpos]]]
        ).astype(np.float64)

    def body_pose(self, body: str | int) -> np.ndarray:
        """(4, 4) world pose of a body (``T_world_body``)."""
        b = self._body_id(body)
        return make_transform(self.data.xmat[b].reshape(3, 3), self.data.xpos[b])

    def body_poses(self) -> np.ndarray:
        """(nbody, 4, 4) world poses of every body."""
        return make_transform(self.data.xmat.reshape(-1, 3, 3), self.data.xpos)

    def link8_pose(self) -> np.ndarray:
        """(4, 4) ``T_world_link8`` (DROID's cartesian_position frame)."""
        return self.body_pose(self.info.link8_body)

    def tcp_pose(self) -> np.ndarray:
        """(4, 4) pose of the tool frame (:data:`pwkit.robot.DROID_T_LINK8_TCP`)."""
        s = self.info.tcp_site
        return make_transform(self.data.site_xmat[s].reshape(3, 3), self.data.site_xpos[s])

    def object_names(self) -> list[str]:
        return [o.name for o in self.scene.objects]

    def object_pose(self, name: str) -> np.ndarray:
        """(7,) pose ``[x, y, z, qx, qy, qz, qw]`` of an object (the drawer's moving part; for a
        cloth its vertex centroid with the identity rotation)."""
        if name in self.info.cloth_vertex_bodies:
            return np.concatenate([self.cloth_vertices(name).mean(0), [0.0, 0.0, 0.0, 1.0]])
        return matrix_to_pose7(self.body_pose(self._object_body(name)))

    def object_body_ids(self, name: str) -> np.ndarray:
        """(k,) int64 ids of the bodies that carry object ``name``'s points in segmentation: the
        object's body, or for a cloth its vertex bodies (see :meth:`render`)."""
        if name in self.info.cloth_vertex_bodies:
            return self.info.cloth_vertex_bodies[name].copy()
        return np.array([self._object_body(name)], dtype=np.int64)

    def cloth_vertices(self, name: str) -> np.ndarray:
        """(V, 3) world positions of cloth ``name``'s vertices (flex vertex order), m."""
        if name not in self.info.cloth_vertex_bodies:
            raise UnknownNameError(
                f"unknown cloth {name!r}; choose from {sorted(self.info.cloth_vertex_bodies)}"
            )
        return self.data.xpos[self.info.cloth_vertex_bodies[name]].astype(np.float64)

    def object_poses(self) -> dict[str, np.ndarray]:
        """Poses (7,) of every object by name."""
        return {n: self.object_pose(n) for n in self.object_names()}

    def drawer_opening(self) -> float | None:
        """How far the drawer is pulled out, m (None without a drawer)."""
        q = self.info.drawer_joint_qpos
        return None if q is None else float(self.data.qpos[q])

    def joint_value(self, name: str) -> float:
        """The joint of articulated object ``name``: a drawer's opening (m) or a door's angle (rad)."""
        q = self.info.object_joint_qpos.get(name)
        if q is None:
            raise UnknownNameError(
                f"object {name!r} has no joint; articulated objects: {sorted(self.info.object_joint_qpos)}"
            )
        return float(self.data.qpos[q])

    def success(self, name: str, goal_xyz, *, tol: float = 0.03) -> bool:
        """Whether object ``name`` is within ``tol`` metres of ``goal_xyz`` (3,)."""
        goal = np.asarray(goal_xyz, dtype=np.float64)
        if goal.shape != (3,):
            raise ShapeError(f"goal_xyz: expected shape (3,), got {goal.shape}")
        return bool(np.linalg.norm(self.object_pose(name)[:3] - goal) <= tol)

    def _object_body(self, name: str) -> int:
        if name not in self.info.object_bodies:
            raise UnknownNameError(
                f"unknown object {name!r}; choose from {sorted(self.info.object_bodies)}"
            )
        return self.info.object_bodies[name]

    def _body_id(self, body: str | int) -> int:
        mujoco = import_mujoco()

        if isinstance(body, (int, np.integer)):
            return int(body)
        b = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
        if b < 0:
            names = [self.model.body(i).name for i in range(self.model.nbody)]
            raise UnknownNameError(f"unknown body {body!r}; choose from {names}")
        return b

    # -- control -------------------------------------------------------------------------

    @staticmethod
    def _finger_to_ctrl(g: float) -> float:
        return float(np.clip(g / FINGER_CLOSED, 0.0, 1.0) * 255.0)

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (8,):
            raise ShapeError(f"joint targets: expected shape (8,) (7 arm + finger_joint), got {q.shape}")
        return q

    def step(self, q_target, *, n_frames: int = 1) -> None:
        """Move toward joint targets ``(8,)`` for ``n_frames`` control periods.

        The servo target ramps linearly from the previous target to ``q_target`` over the first
        period and is then held.
        """
        mujoco = import_mujoco()

        q_target = self._check_q(q_target)
        m, d, info = self.model, self.data, self.info
        prev = self._target
        for f in range(n_frames):
            for k in range(self.n_substeps):
                a = min(1.0, (f * self.n_substeps + k + 1) / self.n_substeps)
                q = prev + a * (q_target - prev)
                d.ctrl[info.arm_act] = q[:7]
                d.ctrl[info.grip_act] = self._finger_to_ctrl(q[7])
                mujoco.mj_step(m, d)
            self.time_index += 1
        self._target = q_target.copy()

    def apply_joint_targets(self, q_targets, *, on_frame=None) -> None:
        """Follow a ``(T, 8)`` target sequence at ``control_hz``; ``on_frame(env, t)`` is called
        before each target is applied and once after the last (``t = T``)."""
        q_targets = np.asarray(q_targets, dtype=np.float64)
        if q_targets.ndim != 2 or q_targets.shape[1] != 8:
            raise ShapeError(f"q_targets: expected shape (T, 8), got {q_targets.shape}")
        for t, q in enumerate(q_targets):
            if on_frame is not None:
                on_frame(self, t)
            self.step(q)
        if on_frame is not None:
            on_frame(self, len(q_targets))

    # -- cameras -------------------------------------------------------------------------

    def camera_names(self) -> list[str]:
        return list(self.info.cameras)

    def _cam_id(self, name: str) -> int:
        if name not in self.info.cameras:
            raise UnknownNameError(f"unknown camera {name!r}; choose from {sorted(self.info.cameras)}")
        return self.info.cameras[name]

    def intrinsic(self, name: str, width: int | None = None, height: int | None = None) -> np.ndarray:
        """(3, 3) K of camera ``name`` at ``width`` x ``height`` (default model resolution)."""
        c = self._cam_id(name)
        w = width or self.config.width
        h = height or self.config.height
        return intrinsic_matrix(float(self.model.cam_fovy[c]), w, h)

    def extrinsic(self, name: str) -> np.ndarray:
        """(4, 4) world-to-camera ``T_cam_world`` (OpenCV axes) at the current state."""
        c = self._cam_id(name)
        R_mj = self.data.cam_xmat[c].reshape(3, 3)
        T_world_cam = make_transform(R_mj @ R_CV_MJ, self.data.cam_xpos[c])
        return invert_transform(T_world_cam)

    def _renderer(self, width: int, height: int):
        mujoco = import_mujoco()

        key = (width, height)
        if key not in self._renderers:
            try:
                self._renderers[key] = mujoco.Renderer(self.model, height=height, width=width)
            except mujoco.FatalError as e:
                raise ConfigError(
                    f"MUJOCO_GL={self.backend!r}: cannot create an OpenGL context ({e}). Set "
                    "MUJOCO_GL=egl (or osmesa) before anything imports mujoco, or import "
                    "pwkit.sim first so it can choose"
                ) from e
        return self._renderers[key]

    def _pose_robot_visuals(self) -> None:
        """Pose the released robot meshes (what cameras see) at the current joints."""
        from pwkit.sim._robot_visual import pose_released_robot

        pose_released_robot(self.model, self.data, self.info.visual_mocap, list(self.info.visual_links),
                            self.joint_positions())  # fmt: skip

    def render(
        self,
        name: str,
        *,
        width: int | None = None,
        height: int | None = None,
        rgb: bool = True,
        depth: bool = True,
        segmentation: bool = False,
    ) -> CameraObservation:
        """Render one camera at the current state."""
        mujoco = import_mujoco()

        w = width or self.config.width
        h = height or self.config.height
        cam = self._cam_id(name)
        r = self._renderer(w, h)
        self._pose_robot_visuals()
        out = CameraObservation(name, self.intrinsic(name, w, h), self.extrinsic(name))
        r.update_scene(self.data, camera=cam)
        if rgb:
            out.rgb = r.render().copy()
        z_raw = None
        if depth:
            z_raw = self._render_depth(r)
            z = z_raw.copy()
            z[(z <= 0) | (z > self.config.max_depth)] = 0.0
            out.depth = z
        if segmentation:
            r.enable_segmentation_rendering()
            s = r.render()
            r.disable_segmentation_rendering()
            geom = s[..., 0]
            is_geom = s[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            body = np.full(geom.shape, -1, dtype=np.int32)
            body[is_geom] = self.model.geom_bodyid[geom[is_geom]]
            is_flex = s[..., 1] == int(mujoco.mjtObj.mjOBJ_FLEX)
            if is_flex.any():  # a cloth: each pixel takes the body of its nearest vertex
                from pwkit.sim._cloth import flex_pixel_bodies

                if z_raw is None:
                    z_raw = self._render_depth(r)
                fb = flex_pixel_bodies(np.where(is_flex, geom, -1), z_raw, out.K, out.T_cam_world,
                                       self.model, self.data)  # fmt: skip
                body[is_flex] = fb[is_flex]
            out.segmentation = body
        return out

    @staticmethod
    def _render_depth(r) -> np.ndarray:
        r.enable_depth_rendering()
        z = r.render().astype(np.float32)
        r.disable_depth_rendering()
        return z

    def observe(
        self,
        cameras: list[str] | tuple[str, ...] = ("ext1_left", "ext2_left"),
        *,
        width: int | None = None,
        height: int | None = None,
        segmentation: bool = False,
    ) -> dict[str, CameraObservation]:
        """RGB-D (and optionally body segmentation) of the chosen cameras with K and extrinsics."""
        return {
            c: self.render(c, width=width, height=height, segmentation=segmentation)
            for c in cameras
        }

    # -- inverse kinematics ----------------------------------------------------------------

    def solve_ik(self, T_world_tcp, *, q_init=None, iters: int = 100, tol: float = 1e-4):
        """Arm joints (7,) placing the tool frame at ``T_world_tcp`` (4, 4).

        pwkit's one IK (:class:`pwkit.robot.IKSolver`), inside the simulated arm's joint ranges.
        Returns ``(q, err)`` with the final position error in metres.
        """
        from pwkit.sim._ik import solve_ik

        return solve_ik(self, np.asarray(T_world_tcp, dtype=np.float64), q_init=q_init, iters=iters, tol=tol)


#: Named simulation presets (``make_env`` accepts these names).
PRESETS: dict[str, SimConfig] = {
    "tabletop": SimConfig(),
    "tabletop_few_objects": SimConfig(scene=SceneConfig(min_objects=1, max_objects=2, drawer_prob=0.0)),
    "tabletop_drawer": SimConfig(scene=SceneConfig(drawer_prob=1.0)),
}


def make_env(
    config: str | SimConfig = "tabletop", *, seed: int | None = None, scene: SceneSpec | None = None
) -> TabletopEnv:
    """A :class:`TabletopEnv` from a preset name in :data:`PRESETS` or a :class:`SimConfig`."""
    if isinstance(config, str):
        if config not in PRESETS:
            raise UnknownNameError(f"unknown sim preset {config!r}; choose from {sorted(PRESETS)}")
        config = PRESETS[config]
    return TabletopEnv(scene, seed=seed, config=config)


__all__ = [
    "PRESETS",
    "make_env","CameraObservation", "SimConfig", "TabletopEnv", "intrinsic_matrix", "as_rng"]
