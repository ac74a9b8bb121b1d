"""Lifting 2D tracks to 3D point flows and cleaning them up, as the release does.

Steps per clip and camera: a keep mask at the first frame (inside the projected workspace box
and off the robot), back-projection of every track with the depth of its frame and the refined
extrinsic (depth outside (0, 4] m gives ``depth_valid = False`` and is lifted as 0, i.e. to the
camera centre, like the release), normals per frame (Open3D, radius 0.1 m, 30 neighbours,
oriented to the camera). Per clip over all cameras: the relaxed workspace filter (a track is
dropped when it leaves the workspace box grown by half its size on every side at any frame)
and multi-scale DBSCAN (eps 0.02 and 0.05 m, 5 points; a track that is noise in at least 20 %
of its valid frames is dropped). Normals are stored as int8 (x127).

Conventions: world = robot base, metres; extrinsics world-to-camera; pixels with integer centres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwkit.errors import ShapeError
from pwkit.geometry import project_points, unproject_pixels

from ._depth import MAX_DEPTH_M

WORKSPACE_BOUNDS_MIN = np.array([0.00, -0.40, -0.30])
WORKSPACE_BOUNDS_MAX = np.array([0.70, 0.40, 1.20])
_RANGE = WORKSPACE_BOUNDS_MAX - WORKSPACE_BOUNDS_MIN
WORKSPACE_BOUNDS_MIN_RELAXED = WORKSPACE_BOUNDS_MIN - 0.5 * _RANGE
WORKSPACE_BOUNDS_MAX_RELAXED = WORKSPACE_BOUNDS_MAX + 0.5 * _RANGE


@dataclass(frozen=True)
class LiftConfig:
    """Lifting and clean-up settings (defaults: the release's)."""

    grid_step: int = 2
    """Tracks are seeded every this many pixels at the working resolution."""
    max_depth: float = MAX_DEPTH_M
    """Depth in (0, max_depth] is valid, m."""
    workspace_min: tuple[float, float, float] = tuple(WORKSPACE_BOUNDS_MIN)
    workspace_max: tuple[float, float, float] = tuple(WORKSPACE_BOUNDS_MAX)
    relaxed_margin: float = 0.5
    """The 3D filter grows the workspace by this fraction of its size on every side."""
    dbscan_eps: tuple[float, ...] = (0.02, 0.05)
    """DBSCAN radii, m (a track is noise when noise at any scale)."""
    dbscan_min_points: int = 5
    outlier_frames_ratio: float = 0.2
    """Drop a track that is noise in at least this share of its valid frames."""
    outlier_scope: str = "global"
    """``"global"`` (all cameras of a clip together), ``"per_camera"`` or ``"none"``."""
    normal_radius: float = 0.1
    normal_max_nn: int = 30
    robot_mask_dilate_px: int = 4
    """Robot mask growth at the first frame, px at the working resolution."""
    robot_mask_points: int = 20000
    """Robot surface samples splatted for the masks."""
    robot_occlusion_points: int = 8000
    """Robot surface samples splatted per frame for the occlusion test."""
    robot_occlusion: bool = True
    """Tracks turn invisible once they land on robot pixels (robot in front) - a pwkit addition."""


def workspace_mask(K: np.ndarray, E: np.ndarray, size: tuple[int, int], *,
                   bounds_min=WORKSPACE_BOUNDS_MIN, bounds_max=WORKSPACE_BOUNDS_MAX, density: int = 24) -> np.ndarray:
    """(H, W) bool: pixels inside the convex hull of the projected workspace box (its faces
    sampled on a ``density`` grid; points behind the camera are left out)."""
    import cv2

    W, H = size
    lo, hi = np.asarray(bounds_min, float), np.asarray(bounds_max, float)
    g = np.linspace(0, 1, density)
    a, b = np.meshgrid(g, g)
    a, b = a.ravel(), b.ravel()
    faces = []
    for ax in range(3):
        o = [i for i in range(3) if i != ax]
        for side in (0.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, ax] = side
            p[:, o[0]], p[:, o[1]] = a, b
            faces.append(p)
    P = lo + np.concatenate(faces) * (hi - lo)
    uv, z = project_points(P, np.asarray(K, np.float64), np.asarray(E, np.float64))
    uv = uv[z > 0.01]
    mask = np.zeros((H, W), np.uint8)
    if len(uv) < 3:
        return np.ones((H, W), bool)
    uv = np.clip(uv, -4 * W, 5 * W).astype(np.float32)
    hull = cv2.convexHull(uv.reshape(-1, 1, 2))
    cv2.fillConvexPoly(mask, np.rint(hull).astype(np.int32), 1)
    return mask.astype(bool)


def robot_pixels(q: np.ndarray, K: np.ndarray, E: np.ndarray, size: tuple[int, int], *, n: int = 20000,
                 dilate_px: int = 4, scene_depth: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool robot mask for one joint vector ``q`` (8,) (see ``pwkit.robot.robot_mask``)."""
    from pwkit.robot import robot_mask

    from ._extrinsics import robot_points_world

    pts = robot_points_world(np.asarray(q, dtype=np.float64)[None], n=n, seed=1)[0]
    W, H = size
    return robot_mask(pts, K, E, (H, W), dilate_px=dilate_px, scene_depth=scene_depth)


def lift_tracks(tracks: np.ndarray, depth: np.ndarray, K: np.ndarray, E: np.ndarray, *,
                max_depth: float = MAX_DEPTH_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-project tracks with the depth of their frame.

    Args:
        tracks: (T, N, 2) pixel positions. depth: (T, H, W) m. K: (3, 3). E: (4, 4) world-to-camera.

    Returns:
        ``(points (T, N, 3) float32 world, depth_valid (T, N) bool, inside (T, N) bool)``; pixels
        are rounded to the nearest integer as in the release; invalid depth lifts as z = 0.
    """
    tracks = np.asarray(tracks, dtype=np.float64)
    T, N, _ = tracks.shape
    if depth.shape[0] != T:
        raise ShapeError(f"depth: expected {T} frames, got {depth.shape}")
    H, W = depth.shape[1:]
    inside = (tracks[..., 0] >= 0) & (tracks[..., 0] <= W - 1) & (tracks[..., 1] >= 0) & (tracks[..., 1] <= H - 1)
    xi = np.clip(np.rint(tracks[..., 0]).astype(np.int64), 0, W - 1)
    yi = np.clip(np.rint(tracks[..., 1]).astype(np.int64), 0, H - 1)
    z = depth[np.arange(T)[:, None], yi, xi].astype(np.float64)
    valid = (z > 0) & (z <= max_depth) & inside
    z = np.where(valid, z, 0.0)
    pc = unproject_pixels(np.stack([xi, yi], -1).astype(np.float64), z, np.asarray(K, np.float64))
    R, t = E[:3, :3], E[:3, 3]
    pw = (pc - t) @ R  # R^T (pc - t)
    return pw.astype(np.float32), valid, inside


def estimate_normals(points: np.ndarray, E: np.ndarray, *, radius: float = 0.1, max_nn: int = 30,
                     valid: np.ndarray | None = None) -> np.ndarray:
    """Unit normals (T, N, 3) float32 per frame (Open3D hybrid search), facing the camera.

    ``valid`` (T, N) limits each frame's estimate to those points (tracks without valid depth
    all sit at the camera centre, which only slows the neighbour search down); the others get
    zero normals.
    """
    import open3d as o3d

    points = np.asarray(points, dtype=np.float64)
    T, N, _ = points.shape
    cam = -E[:3, :3].T @ E[:3, 3]
    out = np.zeros((T, N, 3), np.float32)
    for t in range(T):
        idx = np.arange(N) if valid is None else np.nonzero(valid[t])[0]
        if idx.size == 0:
            continue
        P = points[t, idx]
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
        n = np.asarray(pcd.normals)
        n = np.where(np.isfinite(n), n, 0.0)
        flip = ((cam - P) * n).sum(1) < 0
        n[flip] *= -1
        out[t, idx] = n
    return out


def relaxed_workspace_keep(points: np.ndarray, *, bounds_min=WORKSPACE_BOUNDS_MIN, bounds_max=WORKSPACE_BOUNDS_MAX,
                           margin: float = 0.5) -> np.ndarray:
    """(N,) bool: tracks inside the relaxed workspace box at every frame of (T, N, 3)."""
    lo, hi = np.asarray(bounds_min, float), np.asarray(bounds_max, float)
    r = hi - lo
    lo, hi = lo - margin * r, hi + margin * r
    inb = np.all((points >= lo) & (points <= hi), axis=-1)
    return inb.all(axis=0)


def dbscan_noise(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """(N,) bool: DBSCAN noise of (N, 3) points, exactly as DBSCAN defines it (a core point has
    at least ``min_points`` points, itself included, within ``eps``; noise is neither core nor
    within ``eps`` of a core point). See :func:`dbscan_noise_multi` for how it is computed."""
    return dbscan_noise_multi(points, (eps,), min_points)[0]


def dbscan_noise_multi(points: np.ndarray, eps, min_points: int) -> list[np.ndarray]:
    """DBSCAN noise of (N, 3) points at several radii ``eps`` (a list of (N,) bool, one per radius),
    exact, computed without full neighbourhoods:

    - a voxel grid of side ``min(eps) / sqrt(3)`` (any two points in one voxel are within every
      ``eps``): the points of voxels holding at least ``min_points`` points are core at every radius;
    - the other points get one k-nearest-neighbour query (k = ``min_points``, bounded by the
      largest radius), shared by all radii;
    - a non-core point is noise unless a core point lies within ``eps`` (ball query of the few
      non-core points only).
    """
    from scipy.spatial import cKDTree

    P = np.asarray(points, dtype=np.float64)
    eps = [float(e) for e in eps]
    n = len(P)
    if n == 0:
        return [np.zeros(0, bool) for _ in eps]
    if n < min_points:
        return [np.ones(n, bool) for _ in eps]
    side = min(eps) / np.sqrt(3.0) * (1 - 1e-9)
    g = np.floor((P - P.min(0)) / side).astype(np.int64)
    dims = g.max(0) + 1
    key = (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2**62:
        _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:  # far-flung points: exact row-wise voxels
        _, inv, counts = np.unique(g, axis=0, return_inverse=True, return_counts=True)
    dense = counts[inv.reshape(-1)] >= min_points
    kth = np.zeros(n)  # distance to the min_points-th neighbour (itself included); 0 for dense voxels
    tree = cKDTree(P)
    sparse = np.nonzero(~dense)[0]
    if sparse.size:
        d, _ = tree.query(P[sparse], k=min_points, distance_upper_bound=max(eps) * (1 + 1e-9))
        kth[sparse] = d[:, -1] if d.ndim == 2 else d
    out = []
    for e in eps:
        core = kth <= e
        noise = ~core
        cand = np.nonzero(noise)[0]
        if cand.size and core.any():
            for i, nb in zip(cand, tree.query_ball_point(P[cand], r=e), strict=True):
                if core[nb].any():
                    noise[i] = False
        out.append(noise)
    return out


def dbscan_outliers(flows: np.ndarray, valid: np.ndarray, *, eps=(0.02, 0.05), min_points: int = 5,
                    frames_ratio: float = 0.2) -> np.ndarray:
    """(N,) bool: tracks that DBSCAN calls noise (at any of the ``eps`` scales) in at least
    ``frames_ratio`` of their valid frames.

    Args:
        flows: (T, N, 3) m. valid: (T, N) bool (visible and depth-valid).
    """
    T, N, _ = flows.shape
    count = np.zeros(N, np.int64)
    for t in range(T):
        idx = np.nonzero(valid[t])[0]
        if idx.size == 0:
            continue
        P = np.asarray(flows[t, idx], dtype=np.float64)
        noise = np.zeros(idx.size, bool)
        for nz in dbscan_noise_multi(P, eps, int(min_points)):
            noise |= nz
        count[idx[noise]] += 1
    frames = np.maximum(valid.sum(0), 1)
    return count / frames >= frames_ratio


__all__ = [
    "WORKSPACE_BOUNDS_MAX",
    "WORKSPACE_BOUNDS_MAX_RELAXED",
    "WORKSPACE_BOUNDS_MIN",
    "WORKSPACE_BOUNDS_MIN_RELAXED",
    "LiftConfig",
    "dbscan_noise",
    "dbscan_noise_multi",
    "dbscan_outliers",
    "estimate_normals",
    "lift_tracks",
    "relaxed_workspace_keep",
    "robot_pixels",
    "workspace_mask",
]
