"""Clip slicing on the 7.5 Hz annotation timeline and the release's keep rules.

Clips are 11 frames starting every 5 frames (``range(0, max(1, T - 11 + 1), 5)``); the key is
``"start:end"`` with ``end = min(start + 11, T)`` (exclusive); a clip shorter than 11 frames
(only when T < 11) is padded with its last frame. A clip is kept when the gripper changes state
(open = finger_joint < 0.1 rad) within it, or when the end-effector path is long enough: summed
frame-to-frame position change >= 0.20 m or rotation change >= 90 degrees, or with the gripper
closed most of the clip, >= 0.10 m or >= 60 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwkit.errors import ConfigError, ShapeError
from pwkit.geometry import rotation_angle

GRIPPER_OPEN_BELOW = 0.1


@dataclass(frozen=True)
class ClipConfig:
    """Slicing and keep rules (defaults: the release's)."""

    frames_per_clip: int = 11
    """Frames per clip (1 context + 10 predicted)."""
    every: int = 5
    """A clip starts every this many frames."""
    ee_pos_threshold: float = 0.20
    """Kept when the summed end-effector translation reaches this, m."""
    ee_rot_threshold_deg: float = 90.0
    """... or the summed rotation reaches this, degrees."""
    closed_ee_pos_threshold: float = 0.10
    """Thresholds when the gripper is closed for most of the clip, m."""
    closed_ee_rot_threshold_deg: float = 60.0
    gripper_open_below: float = GRIPPER_OPEN_BELOW
    """finger_joint (rad) below which the gripper counts as open."""
    keep_all: bool = False
    """Keep every clip (ignore the motion rules)."""

    def __post_init__(self) -> None:
        if self.frames_per_clip < 2 or self.every < 1:
            raise ConfigError(f"ClipConfig: frames_per_clip >= 2 and every >= 1 expected, got {self.frames_per_clip!r}/{self.every!r}")


@dataclass(frozen=True)
class ClipSpec:
    """One clip: canonical frame indices (frames_per_clip,), key, keep decision and why."""

    key: str
    start: int
    frames: np.ndarray
    kept: bool
    reason: str
    ee_path_m: float
    ee_rot_deg: float


def clip_starts(n_frames: int, config: ClipConfig = ClipConfig()) -> list[int]:
    """Start indices of the clips of an ``n_frames`` timeline."""
    return list(range(0, max(1, n_frames - config.frames_per_clip + 1), config.every))


def slice_clips(
    T_world_ee: np.ndarray,
    finger_joint: np.ndarray,
    *,
    config: ClipConfig = ClipConfig(),
) -> list[ClipSpec]:
    """Slice a timeline into clips and apply the keep rules.

    Args:
        T_world_ee: (T, 4, 4) end-effector (panda_link8) poses, world frame.
        finger_joint: (T,) Robotiq finger_joint, rad.
        config: :class:`ClipConfig`.

    Returns:
        Every clip (kept or not) as :class:`ClipSpec`, in start order.
    """
    T_world_ee = np.asarray(T_world_ee, dtype=np.float64)
    g = np.asarray(finger_joint, dtype=np.float64)
    n = T_world_ee.shape[0]
    if T_world_ee.shape != (n, 4, 4) or g.shape != (n,):
        raise ShapeError(f"T_world_ee (T, 4, 4) and finger_joint (T,) expected, got {T_world_ee.shape} and {g.shape}")
    L = config.frames_per_clip
    out = []
    for s in clip_starts(n, config):
        idx = np.arange(s, s + L)
        idx = np.minimum(idx, n - 1)  # pad with the last frame
        end = min(s + L, n)
        P = T_world_ee[idx]
        op = g[idx] < config.gripper_open_below
        change = bool(np.any(np.diff(op.astype(int)) != 0))
        path = float(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum())
        rot = float(np.degrees(rotation_angle(P[1:, :3, :3] @ np.swapaxes(P[:-1, :3, :3], -1, -2)).sum()))
        closed = float(np.mean(op)) < 0.5
        pt = config.closed_ee_pos_threshold if closed else config.ee_pos_threshold
        rt = config.closed_ee_rot_threshold_deg if closed else config.ee_rot_threshold_deg
        if config.keep_all:
            kept, why = True, "keep_all"
        elif change:
            kept, why = True, "gripper_change"
        elif path >= pt or rot >= rt:
            kept, why = True, "closed_ee_motion" if closed else "ee_motion"
        else:
            kept, why = False, f"ee motion {path:.3f} m / {rot:.1f} deg below {pt} m / {rt} deg"
        out.append(ClipSpec(key=f"{s}:{end}", start=s, frames=idx, kept=kept, reason=why,
                            ee_path_m=path, ee_rot_deg=rot))
    return out


__all__ = ["ClipConfig", "ClipSpec", "clip_starts", "slice_clips"]
