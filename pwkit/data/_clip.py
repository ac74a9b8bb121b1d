"""A typed view of one stored clip (DROID layout): cameras with their scene points and images.

Conventions: arrays keep their stored dtypes (flows float16, normals int8 x127, depth uint16 mm);
the accessors return decoded float32 values (metres, unit normals). World = robot base.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _keys as K
from ._schema import validate_sample


@dataclass
class CameraView:
    """One camera of a clip: its tracked scene points and its first RGB-D frame."""

    name: str
    """The camera prefix, e.g. ``camera_0``."""
    scene_flows: np.ndarray
    """(T, N, 3) float16, m, world frame."""
    scene_colors: np.ndarray
    """(T, N, 3) uint8."""
    scene_normals: np.ndarray
    """(T, N, 3) int8 (x127)."""
    scene_visibility: np.ndarray
    """(T, N) bool."""
    scene_depth_valid_mask: np.ndarray
    """(T, N) bool."""
    initial_rgb: np.ndarray
    """(180, 320, 3) uint8 RGB."""
    initial_depth: np.ndarray
    """(180, 320) uint16 mm."""
    intrinsic: np.ndarray
    """(3, 3) float32."""
    extrinsic: np.ndarray
    """(4, 4) float32 world-to-camera (OpenCV)."""

    @property
    def num_points(self) -> int:
        return int(self.scene_flows.shape[1])

    def points(self, t: int = 0) -> np.ndarray:
        """(N, 3) float32 world positions at step ``t``."""
        return self.scene_flows[t].astype(np.float32)

    def normals(self, t: int = 0) -> np.ndarray:
        """(N, 3) float32 unit normals at step ``t``."""
        return self.scene_normals[t].astype(np.float32) / 127.0

    def depth_m(self) -> np.ndarray:
        """(180, 320) float32 depth in metres, 0 = invalid."""
        return self.initial_depth.astype(np.float32) / 1000.0

    def T_world_cam(self) -> np.ndarray:
        """(4, 4) camera-to-world."""
        return np.linalg.inv(self.extrinsic.astype(np.float64)).astype(np.float32)


@dataclass
class Clip:
    """One DROID-layout clip: cameras plus clip-level robot state."""

    key: str
    cameras: dict[str, CameraView]
    joint_positions: np.ndarray
    """(T, 7) float32 rad."""
    gripper_positions: np.ndarray
    """(T,) float32, Robotiq finger_joint rad."""
    gripper_open: np.ndarray
    """(T, 1) bool."""
    gripper_pose: np.ndarray
    """(T, 7) float32 wrist pose [x, y, z, qx, qy, qz, qw]."""
    extra: dict = field(default_factory=dict)
    """Any other stored keys, unchanged."""

    @property
    def num_steps(self) -> int:
        return int(self.joint_positions.shape[0])

    @classmethod
    def from_sample(cls, sample: dict) -> Clip:
        """Build from a raw sample dict (validated against the released contract)."""
        validate_sample(sample, rgb_encoded_ok=False)
        cams = {}
        used = {K.KEY, K.JOINT_POSITIONS, K.GRIPPER_POSITIONS, K.GRIPPER_OPEN, K.GRIPPER_POSE}
        for c in K.camera_names(sample):
            kw = {m: sample[f"{c}_{m}"] for m in K.CAMERA_KEYS}
            used |= {f"{c}_{m}" for m in K.CAMERA_KEYS}
            cams[c] = CameraView(name=c, **kw)
        extra = {k: v for k, v in sample.items() if k not in used}
        return cls(
            key=sample[K.KEY], cameras=cams, joint_positions=sample[K.JOINT_POSITIONS],
            gripper_positions=sample[K.GRIPPER_POSITIONS], gripper_open=sample[K.GRIPPER_OPEN],
            gripper_pose=sample[K.GRIPPER_POSE], extra=extra,
        )  # fmt: skip

    def to_sample(self) -> dict:
        """The flat raw-sample dict (what the writers take)."""
        out = {K.KEY: self.key}
        for c, cam in self.cameras.items():
            for m in K.CAMERA_KEYS:
                out[f"{c}_{m}"] = getattr(cam, m)
        out[K.JOINT_POSITIONS] = self.joint_positions
        out[K.GRIPPER_POSITIONS] = self.gripper_positions
        out[K.GRIPPER_OPEN] = self.gripper_open
        out[K.GRIPPER_POSE] = self.gripper_pose
        out.update(self.extra)
        return out

    def scene_points(self, t: int = 0, *, cameras: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Merged (N, 3) float32 positions and (N, 3) uint8 colours of the chosen cameras at ``t``."""
        names = cameras or list(self.cameras)
        p = np.concatenate([self.cameras[c].points(t) for c in names])
        col = np.concatenate([self.cameras[c].scene_colors[t] for c in names])
        return p, col

    def scene_flows(self, *, cameras: list[str] | None = None) -> np.ndarray:
        """(T, N, 3) float32 merged flows of the chosen cameras."""
        names = cameras or list(self.cameras)
        return np.concatenate([self.cameras[c].scene_flows.astype(np.float32) for c in names], axis=1)

    def __repr__(self) -> str:
        n = {c: v.num_points for c, v in self.cameras.items()}
        return f"Clip({self.key!r}, T={self.num_steps}, points={n})"
