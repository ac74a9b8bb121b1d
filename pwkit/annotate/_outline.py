"""The robot's outline against image edges: the silhouette term of the extrinsics refinement.

Stereo depth on a flat-coloured robot link is smooth and biased near silhouettes, so a fit on
depth alone is flat within about a centimetre. The outline of the robot in the image is sharp
(white or black links against the table or the background), so it pins the camera to about a
pixel in the image plane: at the frame's joints the robot's dense surface samples are splatted
into the camera, the pixels on the boundary of that splat mask (the silhouette, not internal
creases) are kept where the sample is the front surface and its normal is nearly perpendicular
to the viewing ray (a contour point, which projects onto the true outline), and each such point
costs its distance to the nearest image edge (Canny on each colour channel of the left image,
since a grey link on a brown table has almost no luminance edge, then a distance transform),
truncated so that edges of other objects and occluders cost a constant.

Conventions: pixel centres at integers (x right, y down); distances in pixels; extrinsics
world-to-camera 4x4 (OpenCV axes).
"""

from __future__ import annotations

import numpy as np

from pwkit.errors import ShapeError


def edge_distance_maps(
    images: np.ndarray, *, canny: tuple[float, float] = (40.0, 120.0), blur_sigma: float = 1.0
) -> np.ndarray:
    """Distance (px) from every pixel to the nearest image edge.

    Args:
        images: (F, H, W, 3) uint8 RGB frames.
        canny: Canny's (low, high) gradient thresholds, grey levels.
        blur_sigma: Gaussian blur before Canny, px (keeps speckle texture out of the edges).

    Returns:
        (F, H, W) float32 distances, px (the L2 distance transform of the edge map).
    """
    import cv2

    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ShapeError(f"images: expected (F, H, W, 3) uint8, got {images.shape} {images.dtype}")
    k = 2 * max(1, round(2.5 * blur_sigma)) + 1
    out = np.empty(images.shape[:3], np.float32)
    for i, im in enumerate(images):
        g = np.ascontiguousarray(im)
        if blur_sigma > 0:
            g = cv2.GaussianBlur(g, (k, k), blur_sigma)
        # per colour channel: a grey link against a brown table has almost no luminance edge
        edges = np.maximum.reduce(
            [cv2.Canny(np.ascontiguousarray(g[..., ch]), canny[0], canny[1]) for ch in range(3)]
        )
        out[i] = cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 5)
    return out


def outline_points(
    pc,
    nc,
    K,
    image_hw: tuple[int, int],
    *,
    grazing: float = 0.5,
    tolerance: float = 0.02,
    border: int = 2,
):
    """Which robot samples lie on the robot's outline in one camera, frame by frame.

    Args:
        pc: (F, M, 3) torch robot surface samples in the camera frame, m (dense: neighbours
            closer than a pixel or two, so the splat mask has no holes after a 1-px dilation).
        nc: (F, M, 3) their unit normals in the camera frame.
        K: (3, 3) torch intrinsics.
        image_hw: (H, W).
        grazing: keep samples whose |normal . unit viewing ray| is below this.
        tolerance: keep samples within this of the nearest robot depth around their pixel, m.
        border: boundary pixels this close to the image border are not outline (cut by the frame).

    Returns:
        (F, M) torch bool: the outline samples.
    """
    import cv2
    import torch

    from pwkit.geometry import project_points

    H, W = image_hw
    F, M = pc.shape[:2]
    uv, z = project_points(pc, K)
    ui, vi = uv[..., 0].round().long(), uv[..., 1].round().long()
    inside = (z > 0.05) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    flat = torch.arange(F).unsqueeze(1) * (H * W) + vi.clamp(0, H - 1) * W + ui.clamp(0, W - 1)
    hit = torch.zeros(F * H * W, dtype=torch.uint8)
    hit[flat[inside]] = 1
    zb = torch.full((F * H * W,), 1e3, dtype=torch.float32)
    zb.scatter_reduce_(0, flat[inside], z[inside].float(), reduce="amin")
    hit_np = hit.reshape(F, H, W).numpy()
    zb_np = zb.reshape(F, H, W).numpy()
    k3 = np.ones((3, 3), np.uint8)
    k5 = np.ones((5, 5), np.uint8)
    band = np.zeros((F, H, W), np.uint8)
    near = np.empty((F, H, W), np.float32)
    for f in range(F):
        mask = cv2.morphologyEx(cv2.dilate(hit_np[f], k3), cv2.MORPH_CLOSE, k5)
        band[f] = mask & (1 - cv2.erode(mask, k3, iterations=2))
        near[f] = cv2.erode(zb_np[f], k5)  # nearest robot depth around each pixel
    if border > 0:
        band[:, :border], band[:, -border:], band[:, :, :border], band[:, :, -border:] = 0, 0, 0, 0
    band_t = torch.from_numpy(band.reshape(-1)).bool()
    near_t = torch.from_numpy(near.reshape(-1))
    ray = pc / pc.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    graze = (nc * ray).sum(-1).abs() < grazing
    return inside & band_t[flat] & (z <= near_t[flat] + tolerance) & graze


def sample_map(maps_flat, frame, uv, image_hw: tuple[int, int]):
    """Bilinear values of per-frame maps at pixel positions (differentiable in ``uv``).

    Args:
        maps_flat: (F * H * W,) torch map values, frame-major.
        frame: (P,) long frame index of each position. uv: (P, 2) pixel positions.
        image_hw: (H, W).

    Returns:
        (P,) values (positions are clamped into the image).
    """
    return sample_map_corners(maps_flat, frame, uv, image_hw)[0]


def sample_map_corners(maps_flat, frame, uv, image_hw: tuple[int, int]):
    """:func:`sample_map` and the lowest of the four map values each position interpolates
    (``> 0`` there: every corner holds data, for maps where 0 means none)."""
    H, W = image_hw
    u = uv[:, 0].clamp(0, W - 1.001)
    v = uv[:, 1].clamp(0, H - 1.001)
    x0, y0 = u.detach().floor(), v.detach().floor()
    wx, wy = u - x0, v - y0
    base = frame * (H * W) + y0.long() * W + x0.long()
    d00, d01 = maps_flat[base], maps_flat[base + 1]
    d10, d11 = maps_flat[base + W], maps_flat[base + W + 1]
    value = (d00 * (1 - wx) + d01 * wx) * (1 - wy) + (d10 * (1 - wx) + d11 * wx) * wy
    return value, d00.minimum(d01).minimum(d10.minimum(d11))


__all__ = ["edge_distance_maps", "outline_points", "sample_map", "sample_map_corners"]
