"""Robot points seen through a camera: point z-buffers and robot masks (used by annotation)."""

from __future__ import annotations

import numpy as np

from pwkit.errors import ShapeError


def render_point_depth(points_world, K, T_cam_world, image_size: tuple[int, int]):
    """Z-buffer of points splatted into a pinhole camera (nearest point wins per pixel).

    Args:
        points_world: (..., N, 3) points, m, world frame.
        K: (..., 3, 3) intrinsics.
        T_cam_world: (..., 4, 4) world-to-camera extrinsics.
        image_size: (H, W).

    Returns:
        (..., H, W) depth in metres, 0 where no point projects; same array kind as the points.
    """
    import torch

    from pwkit.geometry import project_points

    is_numpy = isinstance(points_world, np.ndarray)
    p = torch.as_tensor(points_world)
    if p.shape[-1] != 3:
        raise ShapeError(f"points_world: expected shape (..., N, 3), got {tuple(p.shape)}")
    H, W = image_size
    uv, z = project_points(p, torch.as_tensor(K, dtype=p.dtype), torch.as_tensor(T_cam_world, dtype=p.dtype))
    lead = p.shape[:-2]
    uv = uv.reshape(-1, p.shape[-2], 2)
    z = z.reshape(-1, p.shape[-2])
    u = torch.round(uv[..., 0]).long()
    v = torch.round(uv[..., 1]).long()
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    batch = torch.arange(uv.shape[0]).unsqueeze(-1).expand_as(u)
    flat = (batch * H * W + v * W + u)[ok]
    depth = torch.full((uv.shape[0] * H * W,), float("inf"), dtype=p.dtype)
    depth.scatter_reduce_(0, flat, z[ok], reduce="amin")
    depth = torch.where(torch.isinf(depth), torch.zeros_like(depth), depth).reshape(*lead, H, W)
    return depth.numpy() if is_numpy else depth


def robot_mask(points_world, K, T_cam_world, image_size: tuple[int, int], *, dilate_px: int = 2,
               scene_depth=None, depth_margin: float = 0.02) -> np.ndarray:
    """Boolean mask of the pixels covered by the robot in one camera.

    Robot surface points are splatted, then the mask is dilated by ``dilate_px`` to close the
    gaps between samples. With ``scene_depth`` (H, W, m, 0 = invalid), pixels where the observed
    scene is clearly in front of the robot (occluders) are removed.

    Args:
        points_world: (N, 3) robot surface points, m, world frame (dense, e.g. a few thousand).
        K: (3, 3) intrinsics. T_cam_world: (4, 4) extrinsics. image_size: (H, W).

    Returns:
        (H, W) bool mask.
    """
    import cv2

    depth = np.asarray(render_point_depth(np.asarray(points_world, dtype=np.float64),
                                          np.asarray(K, dtype=np.float64),
                                          np.asarray(T_cam_world, dtype=np.float64), image_size))
    if depth.ndim != 2:
        raise ShapeError(f"points_world: expected shape (N, 3) for one camera, got {np.shape(points_world)}")
    hit = depth > 0
    if dilate_px > 0:
        k = np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8)
        grown = cv2.dilate(np.where(hit, depth, 0).astype(np.float32), k)  # farthest neighbour depth
        near = cv2.erode(np.where(hit, depth, np.inf).astype(np.float32), k)  # nearest neighbour depth
        hit = cv2.dilate(hit.astype(np.uint8), k).astype(bool)
        depth = np.where(np.isfinite(near), near, grown)
    if scene_depth is not None:
        scene_depth = np.asarray(scene_depth)
        occluded = (scene_depth > 0) & (scene_depth < depth - depth_margin)
        hit &= ~occluded
    return hit
