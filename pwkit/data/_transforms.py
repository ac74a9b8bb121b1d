"""Point-set transforms of the PointWorld sample pipeline (numpy, in place on a working dict).

Conventions: the working dict ("ws") holds merged scene arrays ``scene_flows`` (T, N, 3) float32,
``scene_colors`` (T, N, 3), ``scene_normals`` (T, N, 3), ``scene_visibility`` /
``scene_depth_valid_mask`` (T, N) bool, robot arrays ``robot_flows`` / ``robot_normals``
(T, Nr, 3), poses ``*gripper_pose`` (T, 7) [x, y, z, qx, qy, qz, qw] and per-camera
``cam{i}_extrinsic`` (4, 4) world-to-camera. Every transform of the world frame also updates the
extrinsics (``E_new = E @ W^-1``) and the poses, so projections stay consistent.
"""

from __future__ import annotations

import hashlib
from typing import Literal

import numpy as np

from pwkit import geometry as G
from pwkit.errors import ConfigError, FormatError

from . import _keys as K

FNV_OFFSET, FNV_PRIME, fnv_hash_rows = G.FNV_OFFSET, G.FNV_PRIME, G.fnv_hash_rows


def stable_seed(*parts) -> int:
    """32-bit seed from md5 of the concatenated ``str(part)`` (the official per-key seeding)."""
    m = hashlib.md5()
    for p in parts:
        m.update(str(p).encode("utf-8"))
    return int.from_bytes(m.digest()[:4], byteorder="little", signed=False)


# ----------------------------------------------------------------------------- rotations
# The release's exact float behaviour, from pwkit.geometry: quaternions used as given (no
# renormalisation) and Shoemake's trace branch without a sign fix, in the dtype of the input.
def quat_to_matrix_np(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw quaternion to (..., 3, 3), in the dtype of ``q`` (no normalisation)."""
    return G.quat_to_matrix(np.asarray(q), normalize=False)


def matrix_to_quat_np(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) to (N, 4) xyzw by Shoemake's branch on the trace (w > 0 when trace > 0)."""
    return G.matrix_to_quat(np.asarray(R), method="release")


def pose7_to_mat(p: np.ndarray) -> np.ndarray:
    """(T, 7) [xyz, xyzw] to (T, 4, 4) in the dtype of ``p``."""
    return G.pose7_to_matrix(np.asarray(p), normalize=False)


def mat_to_pose7(T: np.ndarray) -> np.ndarray:
    """(T, 4, 4) to (T, 7) [xyz, xyzw]."""
    return G.matrix_to_pose7(np.asarray(T), method="release")


def _pose_keys(ws: dict) -> list[str]:
    return [k for k in ws if k.endswith(K.GRIPPER_POSE)]


def _extrinsic_keys(ws: dict) -> list[str]:
    return [k for k in ws if k.endswith("_" + K.EXTRINSIC)]


# ----------------------------------------------------------------------------- transforms
def center_shift(ws: dict) -> np.ndarray:
    """Subtract the mean of [scene t=0 ; robot t=0] from everything; returns the shift (3,)."""
    dtype = ws[K.SCENE_FLOWS].dtype
    combined = np.concatenate([ws[K.SCENE_FLOWS][0], ws[K.ROBOT_FLOWS][0]], axis=0)
    shift = combined.mean(axis=0).astype(dtype)
    ws[K.SCENE_FLOWS] -= shift
    ws[K.ROBOT_FLOWS] -= shift
    for k in _pose_keys(ws):
        ws[k][:, :3] -= shift
    for k in _extrinsic_keys(ws):
        E = ws[k]
        E[:3, 3] = E[:3, 3] + E[:3, :3] @ shift
    ws[K.SHIFT_AMOUNT] = ws.get(K.SHIFT_AMOUNT, np.zeros(3, dtype)) - shift
    return shift


def _select_scene(ws: dict, idx: np.ndarray, n_before: int) -> None:
    for k in list(ws):
        v = ws[k]
        if k.startswith("scene_") and isinstance(v, np.ndarray) and v.ndim >= 2 and v.shape[1] == n_before:
            ws[k] = v[:, idx]


def filter_within_bounds(ws: dict, bound: float = 3.0) -> int:
    """Drop scene points outside the open box (-bound, bound)^3 at ANY step; returns the count
    kept. Sets ``__out_of_bounds__`` when any point was dropped."""
    f = ws[K.SCENE_FLOWS]
    n = f.shape[1]
    lo = np.asarray(-bound, dtype=f.dtype)
    hi = np.asarray(bound, dtype=f.dtype)
    keep = np.all((f > lo) & (f < hi), axis=(0, 2))
    ws[K.OUT_OF_BOUNDS] = bool(keep.sum() < n)
    if not keep.all():
        _select_scene(ws, np.nonzero(keep)[0], n)
    if ws[K.SCENE_FLOWS].shape[1] == 0:
        raise FormatError(f"sample {ws.get('__key__')!r}: no scene points left inside +-{bound} m")
    return int(keep.sum())


def voxel_select(
    points: np.ndarray,
    grid_size: float,
    *,
    rng: np.random.Generator | None,
    ties: Literal["official", "stable"] = "stable",
) -> np.ndarray:
    """Indices keeping one point per voxel of ``floor(p / grid_size)``, in the order of the
    sorted FNV keys: the first point of each voxel (``rng is None``) or a random one of it.

    ``ties`` orders the points of one voxel before "first" is taken: ``"official"`` reproduces
    the official pipeline as run with numpy 1.25/1.26 on an AVX-512 CPU (its unstable default
    argsort, see `pwkit.data._avx512_argsort`; this is how the golden fixtures were made),
    ``"stable"`` takes the lowest input index (portable and faster). The voxels and their
    order are the same either way."""
    if ties == "official":
        from ._avx512_argsort import numpy1_avx512_argsort

        argsort = numpy1_avx512_argsort
    elif ties == "stable":
        argsort = None
    else:
        raise ConfigError(f"voxel ties {ties!r} unknown; choose from ['official', 'stable']")
    return G.voxel_select(points, grid_size, key="fnv", rng=rng, argsort=argsort)


def grid_sample(
    ws: dict,
    grid_size: float,
    *,
    rng: np.random.Generator | None,
    indices: tuple[np.ndarray, np.ndarray] | None = None,
    ties: Literal["official", "stable"] = "stable",
) -> tuple[np.ndarray, np.ndarray]:
    """Voxelise scene and robot points by their t = 0 positions (separately), applied to every
    step. ``indices`` replaces the selection (scene, robot), e.g. to replay a recorded one."""
    if indices is not None:
        idx_s, idx_r = (np.asarray(i, dtype=np.int64) for i in indices)
    else:
        idx_s = voxel_select(ws[K.SCENE_FLOWS][0], grid_size, rng=rng, ties=ties)
        idx_r = voxel_select(ws[K.ROBOT_FLOWS][0], grid_size, rng=rng, ties=ties)
    _select_scene(ws, idx_s, ws[K.SCENE_FLOWS].shape[1])
    nr = ws[K.ROBOT_FLOWS].shape[1]
    for k in (K.ROBOT_FLOWS, K.ROBOT_NORMALS):
        if k in ws and ws[k].shape[1] == nr:
            ws[k] = ws[k][:, idx_r]
    return idx_s, idx_r


def enforce_max_points(ws: dict, max_points: int, *, rs) -> np.ndarray | None:
    """Subsample the scene to ``max_points`` without replacement (sorted indices) when above it.
    ``rs`` has a ``choice`` (a ``RandomState`` for the official eval seeding, or a Generator)."""
    ns = ws[K.SCENE_FLOWS].shape[1]
    ws[K.SCENE_EXCEEDS_MAX] = bool(ns > max_points)
    if ns <= max_points:
        return None
    idx = np.sort(rs.choice(ns, max_points, replace=False))
    _select_scene(ws, idx, ns)
    return idx


def sphere_crop(
    ws: dict,
    rng: np.random.Generator,
    *,
    prob: float = 1.0,
    min_radius: float = 0.10,
    max_radius: float = 0.80,
    buffer: float = 0.25,
    num_candidates: int = 10,
    max_num_spheres: int = 3,
    max_scene_points: int = 12000,
) -> int:
    """Remove up to ``max_num_spheres`` balls of scene points far from the robot (the official
    multi-sphere crop): at least one ball, then more while above ``max_scene_points``. Each ball
    is centred on one of the ``num_candidates`` points farthest from any robot point, radius
    ``clip(d - buffer, min_radius, max_radius)``, choosing the candidate that removes the most.
    Returns the number of balls removed."""
    from scipy.spatial import cKDTree

    if rng.random() > prob:
        return 0
    robot_tree = cKDTree(ws[K.ROBOT_FLOWS].reshape(-1, 3))
    used = 0
    while used < max_num_spheres and (used == 0 or ws[K.SCENE_FLOWS].shape[1] > max_scene_points):
        pts0 = ws[K.SCENE_FLOWS][0]
        d2r, _ = robot_tree.query(pts0, k=1)
        cand = np.argsort(-d2r)[:num_candidates]
        tree = cKDTree(pts0)
        best, best_c, best_r = 0, None, None
        for i in cand:
            d = d2r[i]
            if d <= buffer + min_radius:
                continue
            r = min(max_radius, max(min_radius, d - buffer))
            cnt = len(tree.query_ball_point(pts0[i], r))
            if cnt > best:
                best, best_c, best_r = cnt, i, r
        if best_c is None:
            break
        remove = np.asarray(tree.query_ball_point(pts0[best_c], best_r), dtype=np.int64)
        if remove.size >= pts0.shape[0]:
            break
        keep = np.setdiff1d(np.arange(pts0.shape[0]), remove)
        _select_scene(ws, keep, pts0.shape[0])
        used += 1
    return used


def _apply_world_linear(ws: dict, A: np.ndarray, b: np.ndarray) -> None:
    """x -> A x + b on poses and extrinsics (E_new = E @ W^-1), A orthogonal times a scale."""
    dtype = ws[K.SCENE_FLOWS].dtype
    W = np.eye(4, dtype=dtype)
    W[:3, :3] = A
    W[:3, 3] = b
    Winv = np.linalg.inv(W.astype(np.float64)).astype(dtype)
    for k in _extrinsic_keys(ws):
        ws[k] = (ws[k] @ Winv).astype(dtype)


def rotate_z(ws: dict, angle: float) -> None:
    """Rotate the world by ``angle`` about the z axis through the centre of the scene's t = 0
    bounding box (flows, normals, poses, extrinsics)."""
    dtype = ws[K.SCENE_FLOWS].dtype
    R = G.rotation_z(angle).astype(dtype)
    xyz0 = ws[K.SCENE_FLOWS][0]
    center = ((xyz0.min(0) + xyz0.max(0)) * 0.5).astype(dtype)
    for k in (K.SCENE_FLOWS, K.ROBOT_FLOWS):
        ws[k] = ((ws[k] - center) @ R.T + center).astype(dtype)
    for k in (K.SCENE_NORMALS, K.ROBOT_NORMALS):
        if k in ws:
            ws[k] = (ws[k] @ R.T).astype(dtype)
    for k in _pose_keys(ws):
        M = pose7_to_mat(ws[k])
        M[:, :3, :3] = R @ M[:, :3, :3]
        M[:, :3, 3] = M[:, :3, 3] @ R.T + (center - R @ center)
        ws[k] = mat_to_pose7(M)
    _apply_world_linear(ws, R, center - R @ center)


def scale(ws: dict, s: float) -> None:
    """Scale the world uniformly by ``s`` about the origin."""
    dtype = ws[K.SCENE_FLOWS].dtype
    s = np.asarray(s, dtype=dtype)
    for k in (K.SCENE_FLOWS, K.ROBOT_FLOWS):
        ws[k] = ws[k] * s
    for k in _pose_keys(ws):
        ws[k][:, :3] *= s
    for k in _extrinsic_keys(ws):
        ws[k][:3, :3] *= 1.0 / s
    if K.SHIFT_AMOUNT in ws:
        ws[K.SHIFT_AMOUNT] = ws[K.SHIFT_AMOUNT] * s


def reflect(ws: dict, axis: int) -> None:
    """Mirror the world across the plane ``axis = 0`` (x) or ``1`` (y); poses stay proper
    (R' = S R S)."""
    dtype = ws[K.SCENE_FLOWS].dtype
    sign = np.ones(3, dtype=dtype)
    sign[axis] = -1
    S = np.diag(sign)
    for k in (K.SCENE_FLOWS, K.ROBOT_FLOWS, K.SCENE_NORMALS, K.ROBOT_NORMALS):
        if k in ws:
            ws[k] = ws[k] * sign
    for k in _pose_keys(ws):
        M = pose7_to_mat(ws[k])
        M[:, :3, 3] = M[:, :3, 3] * sign
        M[:, :3, :3] = S @ M[:, :3, :3] @ S
        ws[k] = mat_to_pose7(M)
    S4 = np.eye(4, dtype=dtype)
    S4[:3, :3] = S
    for k in _extrinsic_keys(ws):
        ws[k] = ws[k] @ S4
    if K.SHIFT_AMOUNT in ws:
        ws[K.SHIFT_AMOUNT] = ws[K.SHIFT_AMOUNT] * sign


def chromatic_auto_contrast(colors: np.ndarray, rng: np.random.Generator, *, p: float = 0.2, blend: float = 0.2, min_range: float = 50.0) -> np.ndarray:
    """Stretch each colour channel to [0, 255] using the t = 0 range, blended by ``blend``
    (scaled down for near-uniform colours); the same mapping for every step. 0-255 floats."""
    if rng.random() >= p:
        return colors
    t0 = colors[0].astype(np.float32)
    lo = t0.min(0, keepdims=True)
    hi = t0.max(0, keepdims=True)
    rngc = hi - lo
    eff = blend
    if np.any(rngc < min_range):
        eff = blend * float(np.min(np.clip(rngc / min_range, 0, 1)))
    sc = 255.0 / np.where(rngc > 1e-8, rngc, 1.0)
    c = colors.astype(np.float32)
    out = (1 - eff) * c + eff * ((c - lo) * sc)
    return np.clip(out, 0, 255).astype(colors.dtype)


def chromatic_translation(colors: np.ndarray, rng: np.random.Generator, *, p: float = 0.95, ratio: float = 0.02) -> np.ndarray:
    """Add one random RGB offset in +-255 * ratio to every point and step (0-255 floats)."""
    if rng.random() >= p:
        return colors
    tr = (rng.random((1, 3)) - 0.5) * 255 * 2 * ratio
    return np.clip(colors + tr, 0, 255).astype(colors.dtype)


def chromatic_jitter(colors: np.ndarray, rng: np.random.Generator, *, p: float = 0.95, std: float = 0.02) -> np.ndarray:
    """Add per-point Gaussian colour noise (std 255 * std), the same for every step."""
    if rng.random() >= p:
        return colors
    noise = rng.standard_normal((colors.shape[1], 3)) * std * 255
    return np.clip(colors + noise, 0, 255).astype(colors.dtype)


def nearest_distances(points: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """(Ns,) distance from each point to the nearest of ``robot`` (Nr, 3); exact (KD-tree)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(robot).query(points)
    return d
