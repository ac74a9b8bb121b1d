"""The scene the model sees: fused points of one or more calibrated RGB-D frames.

Robot pixels are removed by rendering the robot's surface at the frame's joints into each camera
(``pwkit.robot.robot_mask``, dilated, occluders in front of the robot kept); the rest is
back-projected into the robot base, cropped to a workspace box, thinned to one point per 1.5 cm
voxel and capped to the model's budget (12000 points): points within ``keep_radius`` of the
clicked object (``keep_near``) are always kept, the rest are a seeded random subset.

Conventions: world = robot base, metres; the table top is z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwkit.errors import ConfigError, ShapeError

from ._frame import RGBDFrame

#: The default workspace box ((x lo, x hi), (y lo, y hi), (z lo, z hi)), m, robot base frame:
#: the table in front of the robot, from just below its top to 0.8 m above it.
WORKSPACE = ((0.15, 0.95), (-0.45, 0.45), (-0.01, 0.8))
VOXEL_M = 0.015
MAX_SCENE_POINTS = 12000


@dataclass
class ScenePoints:
    """Model scene points and where each came from.

    Attributes:
        points: (N, 3) float32, m, world frame.
        colors: (N, 3) uint8 colour of each point.
        camera: (N,) int64 index of the frame it came from.
        pixel: (N,) int64 flat (row-major) pixel index in that frame.
        kept_near: (N,) bool, within ``keep_radius`` of ``keep_near`` (always kept).
        robot_pixels: per frame, the number of pixels removed as robot.
    """

    points: np.ndarray
    colors: np.ndarray
    camera: np.ndarray
    pixel: np.ndarray
    kept_near: np.ndarray
    robot_pixels: list[int]

    def __len__(self) -> int:
        return len(self.points)


def robot_pixels(frame: RGBDFrame, joints: np.ndarray | None = None, *, dilate_px: int = 3,
                 robot_points: int = 20000) -> np.ndarray:  # fmt: skip
    """(H, W) bool: the pixels of ``frame`` covered by the robot at ``joints`` (default the
    frame's), rendered from the robot's surface through the frame's calibration."""
    from pwkit.annotate import robot_points_world
    from pwkit.robot import robot_mask

    q = frame.joints if joints is None else np.asarray(joints, dtype=np.float64)
    if q is None:
        raise ConfigError(f"frame {frame.index} of camera {frame.serial or frame.name!r}: no robot joints, so the "
                          "robot cannot be removed; pass joints= or remove_robot=False")  # fmt: skip
    pts = robot_points_world(np.asarray(q, dtype=np.float64)[None], n=robot_points)[0]
    return robot_mask(pts, frame.K, frame.T_cam_world, (frame.height, frame.width), dilate_px=dilate_px,
                      scene_depth=frame.depth)  # fmt: skip


def scene_points(frames: RGBDFrame | list[RGBDFrame], *, joints: np.ndarray | None = None,
                 remove_robot: bool = True, workspace=WORKSPACE, voxel: float = VOXEL_M,
                 max_points: int = MAX_SCENE_POINTS, keep_near: np.ndarray | None = None,
                 keep_radius: float = 0.05, dilate_px: int = 3,
                 rng: np.random.Generator | int | None = 0) -> ScenePoints:  # fmt: skip
    """Fuse frames into the model's scene points (see the module docstring).

    Args:
        frames: one frame or frames of several cameras taken together.
        joints: (8,) robot joints to render the robot at (default each frame's ``joints``).
        remove_robot: remove robot pixels (needs joints).
        workspace: ((x lo, x hi), (y lo, y hi), (z lo, z hi)) crop box, m, world frame.
        voxel: voxel edge, m (one point per voxel: the first in camera then pixel order).
        max_points: the model's point budget.
        keep_near: (K, 3) world points (the clicked object) whose neighbourhood is always kept.
        keep_radius: radius of that neighbourhood, m.
        dilate_px: robot mask dilation, px.
        rng: seeds the random subset when the scene is over budget.

    Returns:
        :class:`ScenePoints`.

    Raises:
        ConfigError: bad options, or robot removal without joints.
        ShapeError: ``keep_near`` not (K, 3).
    """
    from pwkit.geometry import voxel_first

    frames = [frames] if isinstance(frames, RGBDFrame) else list(frames)
    if not frames:
        raise ConfigError("scene_points: no frames given")
    if not voxel > 0 or max_points < 1:
        raise ConfigError(
            f"scene_points: voxel > 0 and max_points >= 1 expected, got {voxel!r} / {max_points!r}"
        )
    box = np.asarray(workspace, dtype=np.float64)
    if box.shape != (3, 2) or not (box[:, 0] < box[:, 1]).all():
        raise ConfigError(
            f"workspace: expected ((x lo, x hi), (y lo, y hi), (z lo, z hi)) with lo < hi, got {workspace!r}"
        )
    pts, cols, cam, pix, removed = [], [], [], [], []
    for ci, f in enumerate(frames):
        P, idx = f.points_world()
        if remove_robot:
            m = robot_pixels(f, joints, dilate_px=dilate_px).reshape(-1)
            removed.append(int(m.sum()))
            keep = ~m[idx]
            P, idx = P[keep], idx[keep]
        else:
            removed.append(0)
        inside = ((P >= box[:, 0]) & (P <= box[:, 1])).all(1)
        P, idx = P[inside], idx[inside]
        pts.append(P)
        cols.append(f.rgb.reshape(-1, 3)[idx])
        cam.append(np.full(len(idx), ci, dtype=np.int64))
        pix.append(idx.astype(np.int64))
    P = np.concatenate(pts)
    C, K_, X = np.concatenate(cols), np.concatenate(cam), np.concatenate(pix)
    first = voxel_first(P, voxel) if len(P) else np.zeros(0, np.int64)
    near = np.zeros(len(first), dtype=bool)
    if keep_near is not None:
        kn = np.asarray(keep_near, dtype=np.float64)
        if kn.ndim != 2 or kn.shape[1] != 3:
            raise ShapeError(f"keep_near: expected (K, 3) points, got {kn.shape}")
        if len(kn) and len(first):
            from scipy.spatial import cKDTree

            d, _ = cKDTree(kn).query(P[first], distance_upper_bound=keep_radius)
            near = np.isfinite(d)
    if len(first) > max_points:
        g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        n_near = int(near.sum())
        if (
            n_near >= max_points
        ):  # the neighbourhood alone fills the budget: keep its closest points
            order = np.argsort(d[near], kind="stable")[:max_points]
            sel = np.flatnonzero(near)[order]
        else:
            rest = np.flatnonzero(~near)
            sel = np.concatenate(
                [np.flatnonzero(near), g.choice(rest, max_points - n_near, replace=False)]
            )
        sel = np.sort(sel)
        first, near = first[sel], near[sel]
    return ScenePoints(points=P[first].astype(np.float32), colors=C[first].astype(np.uint8), camera=K_[first],
                       pixel=X[first], kept_near=near, robot_pixels=removed)  # fmt: skip


def model_observation(frames: RGBDFrame | list[RGBDFrame], *, joints: np.ndarray | None = None,
                      remove_robot: bool = True, workspace=WORKSPACE, dilate_px: int = 3) -> list[dict]:  # fmt: skip
    """Frames as the camera dicts a :class:`pwkit.model.WorldModel` reads (``rgb``, ``depth``,
    ``intrinsic``, ``extrinsic``), with the depth of robot pixels and of pixels outside the
    workspace set to 0 (invalid), so the model's own voxel grid and point cap (which keep
    ``keep_near``'s neighbourhood) see the same scene as :func:`scene_points`.

    Use: ``WorldModelDynamics(model, model_observation(frames), keep_near=clicked_points)``.
    """
    frames = [frames] if isinstance(frames, RGBDFrame) else list(frames)
    if not frames:
        raise ConfigError("model_observation: no frames given")
    box = np.asarray(workspace, dtype=np.float64)
    out = []
    for f in frames:
        from pwkit.geometry import backproject_depth, invert_transform

        P = backproject_depth(f.depth.astype(np.float64), f.K, invert_transform(f.T_cam_world))
        keep = (f.depth > 0) & ((P >= box[:, 0]) & (P <= box[:, 1])).all(-1)
        if remove_robot:
            keep &= ~robot_pixels(f, joints, dilate_px=dilate_px)
        out.append({"rgb": f.rgb, "depth": np.where(keep, f.depth, 0).astype(np.float32), "intrinsic": f.K,
                    "extrinsic": f.T_cam_world})  # fmt: skip
    return out


__all__ = [
    "MAX_SCENE_POINTS",
    "VOXEL_M",
    "WORKSPACE",
    "ScenePoints",
    "robot_pixels",
    "scene_points",
]
