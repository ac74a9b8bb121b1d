"""Recording a simulated episode at the control rate (15 Hz).

A :class:`Recording` holds, per recorded frame ``t = 0..T-1`` (frame 0 is the state before the
first target is applied): joint positions, finger angle, ``panda_link8`` poses, every body's
world pose, and per recorded camera the depth images (model resolution) plus RGB and body
segmentation at the frames asked for. Video-resolution RGB for the DROID writer is kept
separately in ``video`` (all six stereo eyes, every frame) when requested.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
            rendered; None means every frame.
        depth_frames: frame indices at which depth is rendered (others stay all-zero and are
            listed as missing in ``Recording.depth_frames``); None means every frame.
        video_eyes: camera eyes (e.g. ``"ext1_left"``, ``"ext1_right"``) rendered at
            ``video_size`` (W, H) every frame for the DROID writer.
        video_size: (width, height) of the video frames.
        before_frame: optional ``f(env, t)`` called just before frame t is recorded (tests use
            it to move things, e.g. an occluder).
    """
    from pwkit.sim._math import T_to_pose7

    q_targets = np.asarray(q_targets, dtype=np.float64)
    n = len(q_targets) + 1
    want_rgb = None if rgb_frames is None else set(int(t) for t in rgb_frames)
    want_depth = None if depth_frames is None else set(int(t) for t in depth_frames)
    if want_depth is not None and want_rgb is not None:
        want_depth |= want_rgb
    done_depth: list[int] = []
    qs, l8, poses, obj = [], [], [], []
    T_cw = {c: [] for c in cameras}
    depth = {c: [] for c in cameras}
    rgb = {c: {} for c in cameras}
    seg = {c: {} for c in cameras}
    vid = {e: [] for e in video_eyes}
    vid_T = {e: [] for e in video_eyes}
    names = env.object_names()
    vw, vh = video_size

    def on_frame(env, t):
        if before_frame is not None:
            before_frame(env, t)
        qs.append(env.joint_positions())
        l8.append(env.link8_pose())
        poses.append(env.body_poses())
        obj.append([T_to_pose7(env.body_pose(env.info.object_bodies[nm])) for nm in names] or np.zeros((0, 7)))
        need_d = want_depth is None or t in want_depth
        if need_d:
            done_depth.append(t)
        for c in cameras:
            full = want_rgb is None or t in want_rgb
            if not (need_d or full):
                T_cw[c].append(env.extrinsic(c))
                depth[c].append(np.zeros((env.config.height, env.config.width), np.float32))
                continue
            o = env.render(c, rgb=full, depth=True, segmentation=full)
            T_cw[c].append(o.T_cam_world)
            depth[c].append(o.depth)
            if full:
                rgb[c][t] = o.rgb
                seg[c][t] = o.segmentation
        for e in video_eyes:
            o = env.render(e, width=vw, height=vh, rgb=True, depth=False)
            vid[e].append(o.rgb)
            vid_T[e].append(o.T_cam_world)

    env.apply_joint_targets(q_targets, on_frame=on_frame)
    assert len(qs) == n
    m = env.model
    return Recording(
        hz=env.config.control_hz,
        q=np.asarray(qs),
        q_target=np.concatenate([q_targets, q_targets[-1:]], axis=0),
        T_world_link8=np.asarray(l8),
        body_poses=np.asarray(poses),
        robot_bodies=np.asarray(env.info.robot_bodies),
        body_names=[m.body(i).name for i in range(m.nbody)],
        cameras=list(cameras),
        K={c: env.intrinsic(c) for c in cameras},
        T_cam_world={c: np.asarray(v) for c, v in T_cw.items()},
        depth={c: np.asarray(v, dtype=np.float32) for c, v in depth.items()},
        rgb=rgb,
        segmentation=seg,
        video={e: np.asarray(v) for e, v in vid.items()},
        video_K={e: env.intrinsic(e, vw, vh) for e in video_eyes},
        video_T_cam_world={e: np.asarray(v) for e, v in vid_T.items()},
        object_names=names,
        object_poses=np.asarray(obj, dtype=np.float64).reshape(n, len(names), 7),
        depth_frames=np.asarray(done_depth, dtype=np.int64),
    )
