"""Annotation quality metrics: robot-depth reprojection L1, two-view F1, errors against truth.

Conventions: metres and degrees in the returned dicts (keys say the unit); depth 0 = invalid.
"""

from __future__ import annotations

import numpy as np

from pwkit.geometry import project_points, unproject_pixels


def two_view_f1(depth_a: np.ndarray, K_a: np.ndarray, E_a: np.ndarray, depth_b: np.ndarray, K_b: np.ndarray,
                E_b: np.ndarray, *, thresholds=(0.005, 0.02), stride: int = 1, bounds=None,
                max_points: int = 20000, seed: int = 0) -> dict:
    """Agreement of two cameras' clouds at one instant: precision (A's points near B's), recall,
    F1 per threshold. Only points inside ``bounds`` (min, max) and seen by the other camera
    (projecting inside its image with valid depth) count; distances are measured against the
    other camera's full cloud (``stride`` 1 keeps every pixel, as 5 mm needs).

    Returns:
        ``{"f1@5mm": ..., "precision@5mm": ..., "recall@5mm": ..., ...}``.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)

    def cloud(d, K, E):
        H, W = d.shape
        v, u = np.mgrid[0:H:stride, 0:W:stride]
        z = d[v, u]
        m = z > 0
        z, u, v = z[m], u[m], v[m]
        pc = unproject_pixels(np.stack([u, v], 1).astype(np.float64), z.astype(np.float64), np.asarray(K, np.float64))
        pw = (pc - E[:3, 3]) @ E[:3, :3]
        if bounds is not None:
            pw = pw[np.all((pw >= bounds[0]) & (pw <= bounds[1]), 1)]
        return pw

    def seen_by(p, d, K, E):
        H, W = d.shape
        uv, z = project_points(p, np.asarray(K, np.float64), np.asarray(E, np.float64))
        ok = z > 0.05
        u = np.where(ok, uv[:, 0], -1)
        v = np.where(ok, uv[:, 1], -1)
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        ok &= (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        ok[ok] &= d[vi[ok], ui[ok]] > 0
        # and not hidden behind what the other camera sees
        ok[ok] &= z[ok] <= d[vi[ok], ui[ok]] + 0.05
        return p[ok]

    A = seen_by(cloud(depth_a, K_a, E_a), depth_b, K_b, E_b)
    B = seen_by(cloud(depth_b, K_b, E_b), depth_a, K_a, E_a)
    out: dict = {"points_a": int(len(A)), "points_b": int(len(B))}
    if len(A) == 0 or len(B) == 0:
        for t in thresholds:
            out[f"f1@{t * 1000:g}mm"] = float("nan")
        return out
    def sub(p):  # query with at most max_points; the trees keep every point
        return p[rng.choice(len(p), max_points, replace=False)] if len(p) > max_points else p

    da, _ = cKDTree(B).query(sub(A))
    db, _ = cKDTree(A).query(sub(B))
    for t in thresholds:
        p = float(np.mean(da < t))
        r = float(np.mean(db < t))
        tag = f"{t * 1000:g}mm"
        out[f"precision@{tag}"] = p
        out[f"recall@{tag}"] = r
        out[f"f1@{tag}"] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return out


def depth_abs_rel(depth: np.ndarray, K: np.ndarray, gt_depth: np.ndarray, gt_K: np.ndarray, *,
                  depth_range=(0.3, 2.0)) -> dict:
    """Absolute relative depth error of ``depth`` (H, W) against ``gt_depth`` (h, w) of the same
    camera with intrinsics ``gt_K``: ours is read at each truth pixel (nearest), both valid and
    truth within ``depth_range``. Returns ``{"abs_rel", "median_abs_m", "coverage"}``."""
    h, w = gt_depth.shape
    H, W = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    uw = (u - gt_K[0, 2]) / gt_K[0, 0] * K[0, 0] + K[0, 2]
    vw = (v - gt_K[1, 2]) / gt_K[1, 1] * K[1, 1] + K[1, 2]
    ours = depth[np.clip(np.rint(vw).astype(int), 0, H - 1), np.clip(np.rint(uw).astype(int), 0, W - 1)]
    lo, hi = depth_range
    g_ok = (gt_depth >= lo) & (gt_depth <= hi)
    m = g_ok & (ours > 0)
    if not m.any():
        return {"abs_rel": float("nan"), "median_abs_m": float("nan"), "coverage": 0.0}
    err = np.abs(ours[m] - gt_depth[m])
    return {"abs_rel": float(np.mean(err / gt_depth[m])), "median_abs_m": float(np.median(err)),
            "coverage": float(m.sum() / max(1, g_ok.sum()))}


def track_errors_vs_truth(
    seeds: np.ndarray,
    flows: np.ndarray,
    visible: np.ndarray,
    depth_valid: np.ndarray,
    kept: np.ndarray,
    gt_points: np.ndarray,
    gt_visible: np.ndarray,
    K: np.ndarray,
    E_true: np.ndarray,
    *,
    match_px: float = 1.0,
    moving_m: float = 0.01,
    cover_m: float = 0.015,
) -> dict:
    """Endpoint error and moving-point recall of one clip and camera against simulator tracks.

    Args:
        seeds: (N, 2) our tracks' first-frame pixels (all seeds, before clean-up).
        flows: (T, N, 3) our lifted tracks. visible / depth_valid: (T, N). kept: (N,) bool, the
            tracks that survive clean-up.
        gt_points: (T, M, 3) true positions of the simulator's tracks at the clip frames.
        gt_visible: (T, M) true visibility.
        K, E_true: intrinsics at the seeds' resolution and the TRUE world-to-camera extrinsic.
        match_px: a truth track matches the seed within this pixel distance at the first frame.
        moving_m: truth tracks moving more than this over the clip count as moving.
        cover_m: a moving truth point is covered when a kept track starts within this of it, m.

    Returns:
        ``{"epe_last_median_m", "epe_last_mean_m", "epe_matched", "moving_points",
        "moving_recall"}``.
    """
    from scipy.spatial import cKDTree

    out: dict = {}
    g0 = gt_points[0]
    uv, _ = project_points(np.asarray(g0, np.float64), np.asarray(K, np.float64), np.asarray(E_true, np.float64))
    gv0 = gt_visible[0]
    # endpoint error on tracks visible (ours and truth) and depth-valid throughout
    ours_ok = kept & visible.all(0) & depth_valid.all(0)
    gt_ok = gt_visible.all(0)
    tree = cKDTree(seeds[ours_ok]) if ours_ok.any() else None
    errs = []
    if tree is not None and gt_ok.any():
        d, j = tree.query(uv[gt_ok], distance_upper_bound=match_px)
        hit = np.isfinite(d)
        oi = np.nonzero(ours_ok)[0][j[hit]]
        gi = np.nonzero(gt_ok)[0][hit]
        errs = np.linalg.norm(flows[-1, oi].astype(np.float64) - gt_points[-1, gi], axis=1)
    out["epe_matched"] = int(len(errs))
    out["epe_last_median_m"] = float(np.median(errs)) if len(errs) else float("nan")
    out["epe_last_mean_m"] = float(np.mean(errs)) if len(errs) else float("nan")
    # moving-point recall: truth points visible at the first frame that move
    disp = np.linalg.norm(gt_points - g0[None], axis=-1).max(0)
    moving = gv0 & (disp > moving_m)
    out["moving_points"] = int(moving.sum())
    k0 = flows[0][kept & depth_valid[0]].astype(np.float64)
    if moving.any() and len(k0):
        d, _ = cKDTree(k0).query(g0[moving], distance_upper_bound=cover_m)
        out["moving_recall"] = float(np.mean(np.isfinite(d)))
    else:
        out["moving_recall"] = float("nan")
    return out


__all__ = ["depth_abs_rel", "track_errors_vs_truth", "two_view_f1"]
