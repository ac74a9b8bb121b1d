"""Inference-time model inputs: RGB-D cameras -> scene points; joint trajectories -> robot points.

Conventions: world = robot base, metres; cameras are dicts ``rgb (H, W, 3) uint8``, ``depth (H, W)``
float metres (0 = invalid), ``intrinsic (3, 3)``, ``extrinsic (4, 4)`` world -> camera (OpenCV).
The model works in a centred frame: ``centred = world - centre``; extrinsics are updated to match
(``t' = t + R @ centre``). Feature layouts and maths are the data-model contract of `pwkit.data` (scene 31 / 42, robot
16 / 17 columns), shared with the data pipeline.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pwkit.data import flow_derivatives, robot_distances  # flow_derivatives re-exported (model API)
from pwkit.data import robot_features as _contract_robot_features
from pwkit.data import scene_features as _contract_scene_features
from pwkit.errors import ShapeError
from pwkit.geometry import backproject_depth, voxel_first  # voxel_first re-exported (model API)

GRIPPER_OPEN_BELOW = 0.1  # finger_joint rad: open when below (the release's gripper_open rule)


@dataclass
class SceneSet:
    """The scene point set used by the model (world frame)."""

    points: torch.Tensor  # (Ns, 3) float32, m
    colors: torch.Tensor  # (Ns, 3) float32 in [0, 1]
    normals: torch.Tensor  # (Ns, 3) float32 unit
    cameras: list[dict[str, torch.Tensor]]  # rgb, depth, intrinsic, extrinsic (world frame)
    origin: torch.Tensor | None = None  # (3,) world position of the model frame's origin, if fixed


def _t(x, dtype=torch.float32) -> torch.Tensor:
    return x.to(dtype) if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=dtype)


def backproject(camera: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Valid depth pixels -> world points, colours in [0, 1] and camera-facing normals."""
    rgb = _t(camera["rgb"], torch.uint8)
    depth = _t(camera["depth"])
    K = _t(camera["intrinsic"]).double()
    E = _t(camera["extrinsic"]).double()
    if rgb.ndim != 3 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:2]:
        raise ShapeError(f"camera: rgb must be (H, W, 3) and depth (H, W); got {tuple(rgb.shape)}, {tuple(depth.shape)}")
    z = depth.double()
    p = backproject_depth(z, K)  # (H, W, 3) camera frame
    valid = z > 0
    dx = torch.zeros_like(p)
    dy = torch.zeros_like(p)
    dx[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dy[1:-1] = p[2:] - p[:-2]
    n = torch.cross(dx, dy, dim=-1)
    nv = torch.zeros_like(valid)
    nv[1:-1, 1:-1] = valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    norm = n.norm(dim=-1, keepdim=True)
    ok = nv & (norm.squeeze(-1) > 0)
    fallback = -p / p.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    n = torch.where(ok[..., None], n / norm.clamp(min=1e-12), fallback)
    n = torch.where(((n * p).sum(-1, keepdim=True) > 0), -n, n)  # face the camera
    R, t = E[:3, :3], E[:3, 3]
    pc, nc = p[valid], n[valid]
    pw = (pc - t) @ R  # R^T (p - t)
    nw = nc @ R
    col = rgb[valid].float() / 255.0
    return pw.float(), col, nw.float()


def scene_from_cameras(cameras: Sequence[Mapping[str, Any]], *, grid_size: float = 0.015,
                       max_points: int = 12000, seed: int = 0, keep_near=None) -> SceneSet:
    """Fuse RGB-D cameras into one voxel-downsampled scene point set (world frame).

    Above ``max_points`` a random subset is kept, except that voxel points within ``grid_size``
    of any of the (K, 3) world points ``keep_near`` (e.g. the points a user clicked on the
    object to move) are always kept, so a small object cannot drop out of the set.
    """
    if not cameras:
        raise ShapeError("observation: expected at least one camera")
    pts, cols, nrms, cams = [], [], [], []
    for i, cam in enumerate(cameras):
        for key in ("rgb", "depth", "intrinsic", "extrinsic"):
            if key not in cam:
                raise ShapeError(f"camera {i}: missing {key!r}; expected rgb, depth, intrinsic, extrinsic")
        p, c, n = backproject(cam)
        pts.append(p)
        cols.append(c)
        nrms.append(n)
        cams.append({"rgb": _t(cam["rgb"], torch.uint8), "depth": _t(cam["depth"]),
                     "intrinsic": _t(cam["intrinsic"]), "extrinsic": _t(cam["extrinsic"])})
    p, c, n = torch.cat(pts), torch.cat(cols), torch.cat(nrms)
    if p.shape[0] == 0:
        raise ShapeError("observation: no valid depth in any camera")
    keep = voxel_first(p.double(), grid_size)  # float64 voxel coordinates
    if keep.numel() > max_points:
        must = torch.zeros(keep.numel(), dtype=torch.bool)
        if keep_near is not None and len(keep_near):
            q = torch.as_tensor(np.asarray(keep_near, np.float32)).reshape(-1, 3)
            for i in range(0, keep.numel(), 4096):  # chunks bound the distance matrix
                must[i:i + 4096] = (torch.cdist(p[keep[i:i + 4096]].float(), q) <= grid_size).any(1)
        rng = np.random.default_rng(seed)
        must_idx = torch.nonzero(must).flatten().numpy()[:max_points]
        rest = torch.nonzero(~must).flatten().numpy()
        extra = rng.choice(rest, size=max_points - len(must_idx), replace=False)
        keep = keep[torch.from_numpy(np.sort(np.concatenate([must_idx, extra])))]
    return SceneSet(p[keep], c[keep], n[keep], cams)


def _grippers(gripper_open: torch.Tensor, num_grippers: int) -> torch.Tensor:
    """(B, T) or (B, T, G) open flags -> (B, T, num_grippers) float; missing (left) grippers = 0."""
    g = gripper_open.float()
    if g.ndim == 2:
        g = g.unsqueeze(-1)
    if g.shape[-1] < num_grippers:
        g = torch.cat([g, g.new_zeros(*g.shape[:2], num_grippers - g.shape[-1])], -1)
    return g[..., :num_grippers]


def robot_features(points: torch.Tensor, normals: torch.Tensor, gripper_open: torch.Tensor,
                   *, num_grippers: int = 1) -> torch.Tensor:
    """(B, T, Nr, 3) points / normals (centred frame), (B, T[, G]) open flags -> (B, T, Nr, 15 + G).

    Layout: xyz, (1, 0, 1), normal, gripper open (right[, left]), velocity, acceleration
    (`pwkit.data.robot_features`, shared with the data pipeline).
    """
    return _contract_robot_features(points, normals, _grippers(gripper_open, num_grippers))


def scene_features(points0: torch.Tensor, colors: torch.Tensor, normals: torch.Tensor,
                   robot_points: torch.Tensor, gripper_open: torch.Tensor,
                   robot_exists: torch.Tensor | None = None, *, num_grippers: int = 1) -> torch.Tensor:
    """(B, Ns, 3) centred t=0 points, (Ns, 3) colours / normals, (B, T, Nr, 3) robot points,
    (B, T[, G]) open flags -> (B, 1, Ns, 9 + (G + 1) T) scene features.

    Layout: xyz, rgb in [0, 1], normal, gripper open per step (t-major, right then left),
    distance to the nearest robot point of each step (`pwkit.data.scene_features`, shared with
    the data pipeline)."""
    dist = robot_distances(points0, robot_points, robot_exists)
    return _contract_scene_features(points0, colors, normals, _grippers(gripper_open, num_grippers), dist)


__all__ = ["SceneSet", "backproject", "flow_derivatives", "robot_features", "scene_features",
           "scene_from_cameras", "voxel_first"]
