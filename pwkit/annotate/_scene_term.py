"""Cross-camera agreement of the static scene: a term of the extrinsics refinement.

A camera that sees little of the robot is fitted by a few hundred robot points at nearly one
depth. Their image position pins it to about a pixel, but a sideways shift of the camera plus a
rotation that brings those points back is almost free: at 1 m, 1 cm of shift and 0.6 degrees of
turn move them by a fraction of a pixel. The static scene (table, walls, still objects) breaks
the tie: it spans depths and directions the robot does not, and every external camera sees much
of it. So the refinement can ask that each camera's static depth, carried into the world by its
extrinsics and projected into every other camera, lands on that camera's static depth.

Static pixels are those whose stereo depth agrees (within ``tolerance``) across all refinement
frames: the moving robot and carried objects drop out, and so does most stereo noise. They are
back-projected once, in the camera's own frame; the term moves them with the extrinsics being
fitted. It is a mean truncated L1 in metres over the pairs of cameras, leaving out points hidden
behind something the other camera sees in front of them and points outside its view.

Conventions: extrinsics world-to-camera 4x4 (OpenCV axes), depth along the optical axis, m.
"""

from __future__ import annotations

import warnings

import numpy as np


def static_depth(depth: np.ndarray, *, tolerance: float, trusted: tuple[float, float],
                 min_fraction: float = 0.8) -> np.ndarray:
    """(F, H, W) depth (0 = invalid) -> (H, W) median depth where it agrees across frames, else 0.

    A pixel is static when at least ``min_fraction`` of the frames have trusted depth there and
    every such depth is within ``tolerance`` m of their median.
    """
    d = np.asarray(depth, dtype=np.float32)
    lo, hi = trusted
    valid = (d >= lo) & (d <= hi)
    n = valid.sum(0)
    enough = n >= max(1, int(np.ceil(min_fraction * d.shape[0])))
    masked = np.where(valid, d, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: their median is NaN
        med = np.nanmedian(masked, axis=0)
    with np.errstate(invalid="ignore"):
        dev = np.where(valid, np.abs(d - med[None]), 0.0).max(0)
    keep = enough & (dev <= tolerance) & np.isfinite(med)
    return np.where(keep, med, 0.0).astype(np.float32)


def static_points(static: np.ndarray, K: np.ndarray, *, stride: int, max_points: int,
                  seed: int = 0) -> np.ndarray:
    """(H, W) static depth -> (M, 3) camera-frame points on a ``stride`` px grid, at most ``max_points``."""
    H, W = static.shape
    v, u = np.mgrid[0:H:stride, 0:W:stride]
    z = static[v, u]
    ok = z > 0
    u, v, z = u[ok].astype(np.float64), v[ok].astype(np.float64), z[ok].astype(np.float64)
    if z.size > max_points:
        pick = np.random.default_rng(seed).choice(z.size, max_points, replace=False)
        u, v, z = u[pick], v[pick], z[pick]
    from pwkit.geometry import unproject_pixels

    return np.asarray(unproject_pixels(np.stack([u, v], 1), z, np.asarray(K, dtype=np.float64)), dtype=np.float32)


def scene_disagreement(E, Ks, points, static, *, truncation: float, occluder_margin: float,
                       min_points: int):
    """Mean truncated depth gap (m) of every camera's static points seen by every other camera.

    Args:
        E: (C, 4, 4) torch world-to-camera extrinsics (differentiable).
        Ks: (C, 3, 3) torch intrinsics.
        points: C torch (M_c, 3) camera-frame static points.
        static: C torch (H, W) static depth maps (0 = none).
        truncation: each point's gap is clipped at this, m.
        occluder_margin: a point whose observed depth in the other camera is this much in front
            of it is hidden there and left out, m.
        min_points: pairs with fewer usable points are left out.

    Returns:
        the mean over used ordered pairs (a torch scalar), or None when no pair is usable.
    """
    import torch

    from pwkit.geometry import project_points

    from ._outline import sample_map_corners

    terms = []
    C = E.shape[0]
    for a in range(C):
        if points[a].shape[0] == 0:
            continue
        R, t = E[a, :3, :3], E[a, :3, 3]
        world = (points[a] - t) @ R  # R^T (p - t), row vectors
        for b in range(C):
            if b == a:
                continue
            H, W = static[b].shape
            uv, z = project_points(world, Ks[b], E[b])
            inside = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1.001) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1.001)
            if int(inside.sum()) < min_points:
                continue
            uv, z = uv[inside], z[inside]
            d, lowest = sample_map_corners(static[b].reshape(-1), torch.zeros_like(z, dtype=torch.long), uv, (H, W))
            ok = (lowest > 0) & ~(d < z.detach() - occluder_margin)
            if int(ok.sum()) < min_points:
                continue
            terms.append((z[ok] - d[ok]).abs().clamp(max=truncation).mean())
    return torch.stack(terms).mean() if terms else None


__all__ = ["scene_disagreement", "static_depth", "static_points"]
