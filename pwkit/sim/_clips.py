"""PointWorld training clips (the released DROID-domain raw-sample layout) from recordings.

A clip is 11 frames at 7.5 Hz: recording frames ``start, start + 2, ..., start + 20`` of a
15 Hz recording. Each camera contributes ground-truth tracks (:func:`compute_tracks`) and its
first-frame RGB-D; clip-level robot state comes from the simulator. Keys, dtypes and shapes
follow ``pwkit.data._keys`` (the released format): ``camera_{i}_scene_flows`` (11, N, 3)
float16, ``..._scene_colors`` uint8, ``..._scene_normals`` int8 (x127), ``..._scene_visibility``
and ``..._scene_depth_valid_mask`` bool (11, N), ``..._initial_rgb`` (180, 320, 3) uint8,
``..._initial_depth`` (180, 320) uint16 mm, ``..._intrinsic`` (3, 3) and ``..._extrinsic``
(4, 4, world-to-camera) float32; ``joint_positions`` (11, 7), ``gripper_positions`` (11,)
finger_joint rad, ``gripper_open`` (11, 1) bool (= gripper_positions < 0.1) and ``gripper_pose``
(11, 7) panda_link8 ``[x, y, z, qx, qy, qz, qw]``.
"""

from __future__ import annotations

import numpy as np

from pwkit.data import keys as K
from pwkit.errors import ConfigError
from pwkit.geometry import matrix_to_pose7
from pwkit.sim._gt import compute_tracks
from pwkit.sim._scene import as_rng

CLIP_FRAMES = 11
CLIP_HZ = 7.5
GRIPPER_OPEN_BELOW = 0.1


def clip_frames(start: int, rec_hz: float = 15.0) -> np.ndarray:
    """Recording frame indices (11,) of a clip starting at ``start``."""
    stride = int(round(rec_hz / CLIP_HZ))
    return start + stride * np.arange(CLIP_FRAMES)


def clip_starts(n_frames: int, *, every: int = 10, rec_hz: float = 15.0) -> list[int]:
    """Start frames of clips that fit in ``n_frames``, one every ``every`` frames."""
    last = int(clip_frames(0, rec_hz)[-1])
    return list(range(0, n_frames - last, every))


def motion_starts(rec, k: int, *, min_gap: int = 6, moving_share: float = 0.75,
                  threshold: float = 0.01) -> list[int]:
    """Up to ``k`` clip starts, most of them (``moving_share``) where an object moves.

    Motion of a window is the largest displacement of any movable body's origin between its
    first and last clip frame; moving windows (> ``threshold`` m) are taken greedily by motion,
    at least ``min_gap`` frames apart; the rest are evenly spaced still windows.
    """
    last = int(clip_frames(0, rec.hz)[-1])
    cands = list(range(0, rec.n_frames - last, 2))
    if not cands or k <= 0:
        return []
    mov = rec.movable_bodies if rec.movable_bodies is not None else np.zeros(0, np.int64)
    pos = rec.body_poses[:, mov][:, :, :3, 3] if len(mov) else np.zeros((rec.n_frames, 0, 3))
    motion = np.array([np.linalg.norm(pos[s + last] - pos[s], axis=-1).max(initial=0.0) for s in cands])
    chosen: list[int] = []
    n_move = int(np.ceil(k * moving_share))
    for i in np.argsort(-motion, kind="stable"):
        if len(chosen) >= n_move or motion[i] <= threshold:
            break
        if all(abs(cands[i] - c) >= min_gap for c in chosen):
            chosen.append(cands[i])
    still = [c for c, mval in zip(cands, motion, strict=True) if mval <= threshold]
    rest = k - len(chosen)
    if rest > 0 and still:
        idx = np.linspace(0, len(still) - 1, min(rest, len(still))).round().astype(int)
        chosen += [still[i] for i in sorted(set(idx.tolist())) if all(abs(still[i] - c) >= min_gap for c in chosen)]
    return sorted(chosen)


def build_clip(
    rec,
    start: int,
    *,
    key: str,
    cameras=("ext1_left", "ext2_left"),
    voxel: float = 0.01,
    max_points: int = 2000,
    rng=None,
) -> dict:
    """One raw sample (see module docstring) from recording ``rec`` starting at ``start``.

    Cameras are stored as ``camera_0``, ``camera_1``, ... in the order given.
    """
    rng = as_rng(rng)
    frames = clip_frames(start, rec.hz)
    if frames[-1] >= rec.n_frames:
        raise ConfigError(
            f"clip start {start}: needs recording frames up to {frames[-1]}, the recording has "
            f"{rec.n_frames}"
        )
    s: dict = {K.KEY: key}
    for i, cam in enumerate(cameras):
        gt = compute_tracks(rec, cam, frames, voxel=voxel, max_points=max_points, rng=rng)
        p = f"camera_{i}_"
        s[p + K.SCENE_FLOWS] = gt.points.astype(np.float16)
        s[p + K.SCENE_COLORS] = np.broadcast_to(gt.colors, gt.points.shape).astype(np.uint8)
        s[p + K.SCENE_NORMALS] = np.clip(np.rint(gt.normals * 127), -127, 127).astype(np.int8)
        s[p + K.SCENE_VISIBILITY] = gt.visibility
        s[p + K.SCENE_DEPTH_VALID_MASK] = gt.depth_valid
        s[p + K.INITIAL_RGB] = np.ascontiguousarray(rec.rgb[cam][start], dtype=np.uint8)
        d = rec.depth[cam][start]
        s[p + K.INITIAL_DEPTH] = np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)
        s[p + K.INTRINSIC] = rec.K[cam].astype(np.float32)
        s[p + K.EXTRINSIC] = rec.T_cam_world[cam][start].astype(np.float32)
    q = rec.q[frames]
    s[K.JOINT_POSITIONS] = q[:, :7].astype(np.float32)
    s[K.GRIPPER_POSITIONS] = q[:, 7].astype(np.float32)
    s[K.GRIPPER_OPEN] = (q[:, 7:8] < GRIPPER_OPEN_BELOW)
    s[K.GRIPPER_POSE] = matrix_to_pose7(rec.T_world_link8[frames]).astype(np.float32)
    return s


def build_clips(rec, starts, *, uuid: str, rng=None, **kw) -> list[dict]:
    """Clips of ``rec`` at ``starts``; keys ``f"{uuid}-{start}:{end}"`` (end = last frame)."""
    rng = as_rng(rng)
    out = []
    for st in starts:
        end = int(clip_frames(st, rec.hz)[-1])
        out.append(build_clip(rec, st, key=f"{uuid}-{st}:{end}", rng=rng, **kw))
    return out
