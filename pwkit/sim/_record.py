"""Recording a simulated episode at the control rate (15 Hz).

Physics runs first and stores every frame's position state; images are rendered afterwards
from those states, only at the frames asked for (choosable after seeing the motion).

A :class:`Recording` holds, per recorded frame ``t = 0..T-1`` (frame 0 is the state before the
first target is applied): joint positions, finger angle, ``panda_link8`` poses, every body's
world pose, and per recorded camera the depth images (model resolution) plus RGB and body
segmentation at the frames asked for. Video-resolution RGB for the DROID writer is kept
separately in ``video`` (all six stereo eyes, every frame) when requested.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pwkit.sim._backend import import_mujoco


@dataclass
class Recording:
    """Everything recorded from one episode. Shapes use T frames, H x W model resolution."""

    hz: float
    q: np.ndarray  # (T, 8) arm joints + finger_joint, rad
    q_target: np.ndarray  # (T, 8) the target applied after frame t (last row repeats)
    T_world_link8: np.ndarray  # (T, 4, 4)
    body_poses: np.ndarray  # (T, nbody, 4, 4)
    robot_bodies: np.ndarray  # (nr,) body ids of the robot
    body_names: list[str]
    cameras: list[str]
    K: dict[str, np.ndarray]  # (3, 3) at model resolution
    T_cam_world: dict[str, np.ndarray]  # (T, 4, 4) per camera
    depth: dict[str, np.ndarray]  # (T, H, W) float32 m, 0 invalid
    rgb: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # cam -> {t: (H, W, 3)}
    segmentation: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # body ids
    video: dict[str, np.ndarray] = field(default_factory=dict)  # eye -> (T, Hv, Wv, 3) uint8
    video_K: dict[str, np.ndarray] = field(default_factory=dict)  # eye -> (3, 3) at video res
    video_T_cam_world: dict[str, np.ndarray] = field(default_factory=dict)  # eye -> (T, 4, 4)
    object_names: list[str] = field(default_factory=list)
    object_poses: np.ndarray | None = None  # (T, n_obj, 7)
    meta: dict = field(default_factory=dict)
    depth_frames: np.ndarray | None = None  # frames with rendered depth (None: all)
    qpos: np.ndarray | None = None  # (T, nq) full simulator position state per frame
    movable_bodies: np.ndarray | None = None  # body ids that can move (objects, drawer, cloth vertices)
    #: per cloth: (vertex body ids (V,), triangles (E, 3) vertex indices), for the cloth's GT flow
    cloth_meshes: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.q.shape[0])

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.hz


def record_episode(
    env,
    q_targets: np.ndarray,
    *,
    cameras=("ext1_left", "ext2_left"),
    rgb_frames=None,
    depth_frames=None,
    video_eyes=(),
    video_size: tuple[int, int] = (640, 360),
    before_frame=None,
) -> Recording:
    """Run ``q_targets`` (T-1, 8) on ``env`` and record T frames.

    Args:
        env: a :class:`pwkit.sim.TabletopEnv`, already reset.
        q_targets: joint targets at the control rate.
        cameras: cameras whose depth is rendered every frame (model resolution).
        rgb_frames: frame indices at which RGB and segmentation of ``cameras`` are also
            rendered; None means every frame; a callable gets the recording (physics filled
            in, no images yet) and returns the indices, e.g. to pick clips where things move.
        depth_frames: frame indices at which depth is rendered (others stay all-zero and are
            listed as missing in ``Recording.depth_frames``); None means every frame; may be a
            callable like ``rgb_frames``.
        video_eyes: camera eyes (e.g. ``"ext1_left"``, ``"ext1_right"``) rendered at
            ``video_size`` (W, H) every frame for the DROID writer.
        video_size: (width, height) of the video frames.
        before_frame: optional ``f(env, t)`` called just before frame t is recorded (tests use
            it to move things, e.g. an occluder).
    """
    mujoco = import_mujoco()

    from pwkit.sim._cloth import cloth_triangles

    q_targets = np.asarray(q_targets, dtype=np.float64)
    n = len(q_targets) + 1
    qs, l8, poses, obj, states = [], [], [], [], []
    names = env.object_names()
    m, d = env.model, env.data

    # Phase 1: physics only; the full position state of every frame is kept.
    def on_frame(env, t):
        if before_frame is not None:
            before_frame(env, t)
        qs.append(env.joint_positions())
        l8.append(env.link8_pose())
        poses.append(env.body_poses())
        obj.append([env.object_pose(nm) for nm in names] or np.zeros((0, 7)))  # a cloth's: its centroid
        states.append(d.qpos.copy())

    env.apply_joint_targets(q_targets, on_frame=on_frame)
    assert len(qs) == n
    rec = Recording(
        hz=env.config.control_hz,
        q=np.asarray(qs),
        q_target=np.concatenate([q_targets, q_targets[-1:]], axis=0),
        T_world_link8=np.asarray(l8),
        body_poses=np.asarray(poses),
        robot_bodies=np.asarray(env.info.robot_bodies),
        body_names=[m.body(i).name for i in range(m.nbody)],
        cameras=list(cameras),
        K={c: env.intrinsic(c) for c in cameras},
        T_cam_world={},
        depth={},
        object_names=names,
        object_poses=np.asarray(obj, dtype=np.float64).reshape(n, len(names), 7),
        qpos=np.asarray(states),
        cloth_meshes={nm: (vb, cloth_triangles(m, nm)) for nm, vb in env.info.cloth_vertex_bodies.items()},
        movable_bodies=np.array(
            [b for nm, b in env.info.object_bodies.items()
             if env.model.body_weldid[b] != 0 and nm not in env.info.cloth_vertex_bodies]  # not welded
            + [int(b) for vb in env.info.cloth_vertex_bodies.values() for b in vb],
            dtype=np.int64,
        ),  # fmt: skip
    )
    # Phase 2: render the frames asked for from the stored states (rendering depends on
    # positions only), then put the simulation back where phase 1 left it.
    if callable(rgb_frames):
        rgb_frames = rgb_frames(rec)
    if callable(depth_frames):
        depth_frames = depth_frames(rec)
    want_rgb = set(range(n)) if rgb_frames is None else {int(t) for t in rgb_frames}
    want_depth = set(range(n)) if depth_frames is None else {int(t) for t in depth_frames}
    want_depth |= want_rgb
    vw, vh = video_size
    H, W = env.config.height, env.config.width
    rec.depth = {c: np.zeros((n, H, W), np.float32) for c in cameras}
    rec.T_cam_world = {c: np.zeros((n, 4, 4)) for c in cameras}
    rec.rgb = {c: {} for c in cameras}
    rec.segmentation = {c: {} for c in cameras}
    vid = {e: np.zeros((n, vh, vw, 3), np.uint8) for e in video_eyes}
    vid_T = {e: np.zeros((n, 4, 4)) for e in video_eyes}
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    saved = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, saved, spec)
    try:
        for t in range(n):
            d.qpos[:] = states[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for c in cameras:
                rec.T_cam_world[c][t] = env.extrinsic(c)
                if t not in want_depth:
                    continue
                full = t in want_rgb
                o = env.render(c, rgb=full, depth=True, segmentation=full)
                rec.depth[c][t] = o.depth
                if full:
                    rec.rgb[c][t] = o.rgb
                    rec.segmentation[c][t] = o.segmentation
            for e in video_eyes:
                o = env.render(e, width=vw, height=vh, rgb=True, depth=False)
                vid[e][t] = o.rgb
                vid_T[e][t] = o.T_cam_world
    finally:
        mujoco.mj_setState(m, d, saved, spec)
        mujoco.mj_forward(m, d)
    rec.video = vid
    rec.video_T_cam_world = vid_T
    rec.video_K = {e: env.intrinsic(e, vw, vh) for e in video_eyes}
    rec.depth_frames = np.array(sorted(want_depth), dtype=np.int64)
    return rec
