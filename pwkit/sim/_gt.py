"""Ground-truth point tracks from a simulated recording.

Every pixel of a camera at frame ``t0`` with valid depth that shows a non-robot body becomes a
track: its 3D point (back-projected from the rendered depth) is carried by that body's rigid
motion, ``p_t = T_world_body(t) @ T_world_body(t0)^-1 @ p_t0``, except on a cloth: a cloth
point is bound at t0 to its closest triangle of the cloth's vertex mesh (barycentric weights and
an offset along the triangle's normal) and follows that triangle as the vertices move, its
normal the triangle's. Visibility at frame t is a depth
test against the depth rendered at t (within ``tol_abs + tol_rel * z`` over the 3x3 pixel
neighbourhood); the depth-valid flag says the projected pixel lies in the image and has a valid
rendered depth. Normals come from the depth image (central differences within one body) and
rotate with their body.

Conventions: world frame, metres; pixel centres at integer coordinates; K and T_cam_world as in
:class:`pwkit.sim.CameraObservation`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwkit.errors import ConfigError
from pwkit.geometry import backproject_depth, invert_transform, project_points, voxel_select
from pwkit.sim._scene import as_rng


@dataclass
class GroundTruthTracks:
    """Tracks of one camera. F frames, N points.

    points (F, N, 3) float64 world m; normals (F, N, 3) unit, world; colors (N, 3) uint8;
    visibility (F, N) bool; depth_valid (F, N) bool; pixels (N, 2) int (u, v) at t0;
    body (N,) int body ids; frames (F,) recording frame indices.
    """

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    visibility: np.ndarray
    depth_valid: np.ndarray
    pixels: np.ndarray
    body: np.ndarray
    frames: np.ndarray


def depth_normals(P: np.ndarray, valid: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Per-pixel unit normals (H, W, 3) in the camera frame, facing the camera."""
    H, W, _ = P.shape

    def diff(axis: int) -> np.ndarray:
        fwd = np.roll(P, -1, axis=axis)
        bwd = np.roll(P, 1, axis=axis)
        vf = np.roll(valid, -1, axis=axis) & (np.roll(seg, -1, axis=axis) == seg)
        vb = np.roll(valid, 1, axis=axis) & (np.roll(seg, 1, axis=axis) == seg)
        if axis == 0:
            vf[-1, :] = False
            vb[0, :] = False
        else:
            vf[:, -1] = False
            vb[:, 0] = False
        a = np.where(vf[..., None], fwd, P)
        b = np.where(vb[..., None], bwd, P)
        return a - b

    n = np.cross(diff(1), diff(0))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    bad = norm[..., 0] < 1e-12
    n = n / np.maximum(norm, 1e-12)
    n[bad] = -P[bad] / np.maximum(np.linalg.norm(P[bad], axis=-1, keepdims=True), 1e-12)
    flip = (n * P).sum(-1) > 0
    n[flip] *= -1
    return n


def _voxel_pick(points: np.ndarray, voxel: float, rng: np.random.Generator) -> np.ndarray:
    """Indices keeping one random point per voxel (sorted)."""
    if voxel <= 0:
        return np.arange(len(points))
    order = rng.permutation(len(points))
    return np.sort(order[voxel_select(points[order], voxel)])


def compute_tracks(
    rec,
    camera: str,
    frames,
    *,
    voxel: float = 0.01,
    max_points: int | None = 2000,
    rng=None,
    tol_abs: float = 0.004,
    tol_rel: float = 0.004,
    include_robot: bool = False,
    movable_share: float = 0.5,
) -> GroundTruthTracks:
    """Ground-truth tracks of ``camera`` over recording frames ``frames`` (first = t0).

    Args:
        rec: a :class:`pwkit.sim.Recording` with depth for ``camera`` at every frame and RGB +
            segmentation at ``frames[0]``.
        camera: camera eye name, e.g. ``"ext1_left"``.
        frames: (F,) recording frame indices.
        voxel: keep one pixel per voxel of this size (m) at t0; 0 keeps every pixel.
        max_points: cap on the number of tracks (random subset); None for no cap.
        rng: generator or seed for the subsampling.
        tol_abs, tol_rel: depth-test tolerance ``tol_abs + tol_rel * z`` (m).
        include_robot: also track robot pixels (off: PointWorld scene points exclude the robot).
        movable_share: with ``max_points``, up to this share of the budget goes to points on
            movable bodies (``rec.movable_bodies``, picked on a voxel half as large), the rest
            to static ones (table, cabinet, floor); unused budget passes to the other group.
    """
    frames = np.asarray(frames, dtype=np.int64)
    t0 = int(frames[0])
    if camera not in rec.depth:
        raise ConfigError(f"camera {camera!r} was not recorded; recorded: {rec.cameras}")
    if t0 not in rec.segmentation[camera]:
        raise ConfigError(
            f"frame {t0} of camera {camera!r} has no RGB/segmentation; recorded at "
            f"{sorted(rec.segmentation[camera])}"
        )
    if rec.depth_frames is not None:
        missing = sorted(set(frames.tolist()) - set(rec.depth_frames.tolist()))
        if missing:
            raise ConfigError(f"camera {camera!r}: no depth rendered at recording frames {missing}")
    rng = as_rng(rng)
    K = rec.K[camera]
    depth0 = rec.depth[camera][t0]
    seg0 = rec.segmentation[camera][t0]
    rgb0 = rec.rgb[camera][t0]
    valid = (depth0 > 0) & (seg0 >= 0)
    if not include_robot:
        valid &= ~np.isin(seg0, rec.robot_bodies)
    P = backproject_depth(np.asarray(depth0, np.float64), np.asarray(K, np.float64))  # (H, W, 3) camera frame
    N_cam = depth_normals(P, depth0 > 0, seg0)
    v_idx, u_idx = np.nonzero(valid)
    T_wc0 = invert_transform(rec.T_cam_world[camera][t0])
    p_cam = P[v_idx, u_idx]
    p_w = p_cam @ T_wc0[:3, :3].T + T_wc0[:3, 3]
    movable = np.isin(seg0[v_idx, u_idx], rec.movable_bodies if rec.movable_bodies is not None else [])
    i_mov = np.nonzero(movable)[0]
    i_sta = np.nonzero(~movable)[0]
    k_mov = i_mov[_voxel_pick(p_w[i_mov], voxel / 2, rng)]
    k_sta = i_sta[_voxel_pick(p_w[i_sta], voxel, rng)]
    if max_points is not None and len(k_mov) + len(k_sta) > max_points:
        n_mov = min(len(k_mov), max(int(round(max_points * movable_share)), max_points - len(k_sta)))
        n_sta = max_points - n_mov
        k_mov = rng.choice(k_mov, size=n_mov, replace=False)
        k_sta = rng.choice(k_sta, size=n_sta, replace=False)
    keep = np.sort(np.concatenate([k_mov, k_sta]).astype(np.int64))
    v_idx, u_idx, p_w = v_idx[keep], u_idx[keep], p_w[keep]
    n_w = N_cam[v_idx, u_idx] @ T_wc0[:3, :3].T
    body = seg0[v_idx, u_idx].astype(np.int64)
    colors = rgb0[v_idx, u_idx].astype(np.uint8)

    F, N = len(frames), len(p_w)
    pts = np.empty((F, N, 3))
    nrm = np.empty((F, N, 3))
    vis = np.zeros((F, N), dtype=bool)
    dval = np.zeros((F, N), dtype=bool)
    B0inv = invert_transform(rec.body_poses[t0][body])  # (N, 4, 4)
    cloth = _cloth_tracks(rec, frames, body, p_w, n_w)
    H, W = depth0.shape
    for i, t in enumerate(frames):
        rel = rec.body_poses[t][body] @ B0inv
        pts[i] = np.einsum("nij,nj->ni", rel[:, :3, :3], p_w) + rel[:, :3, 3]
        nrm[i] = np.einsum("nij,nj->ni", rel[:, :3, :3], n_w)
        for sel, cp, cn in cloth:
            pts[i, sel], nrm[i, sel] = cp[i], cn[i]
        if i == 0:
            pts[0] = p_w
            nrm[0] = n_w
        T_cw = rec.T_cam_world[camera][t]
        uv, z = project_points(pts[i], K, T_cw)
        ui = np.rint(np.clip(np.nan_to_num(uv[:, 0], nan=-1e9), -1e9, 1e9)).astype(np.int64)
        vi = np.rint(np.clip(np.nan_to_num(uv[:, 1], nan=-1e9), -1e9, 1e9)).astype(np.int64)
        inside = (z > 1e-6) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        d_t = rec.depth[camera][t]
        if i == 0:
            vis[0] = True
            dval[0] = True
            continue
        uc, vc = np.clip(ui, 0, W - 1), np.clip(vi, 0, H - 1)
        dv = d_t[vc, uc]
        dval[i] = inside & (dv > 0)
        tol = tol_abs + tol_rel * z
        best = np.full(N, np.inf)
        for dv_ in (-1, 0, 1):
            for du_ in (-1, 0, 1):
                dd = d_t[np.clip(vc + dv_, 0, H - 1), np.clip(uc + du_, 0, W - 1)]
                ok = dd > 0
                best = np.where(ok, np.minimum(best, np.abs(dd - z)), best)
        vis[i] = inside & (best <= tol)
    return GroundTruthTracks(
        points=pts, normals=nrm, colors=colors, visibility=vis, depth_valid=dval,
        pixels=np.stack([u_idx, v_idx], axis=1), body=body, frames=frames,
    )


def _cloth_tracks(rec, frames: np.ndarray, body: np.ndarray, p_w: np.ndarray, n_w: np.ndarray):
    """Cloth points' tracks: ``[(indices (n,), points (F, n, 3), normals (F, n, 3))]`` per cloth
    seen, each point following its closest triangle of the cloth's vertex mesh (bound at
    ``frames[0]``)."""
    from pwkit.sim._cloth import barycentric_on_mesh, mesh_points

    out = []
    for vb, tris in getattr(rec, "cloth_meshes", {}).values():
        sel = np.flatnonzero(np.isin(body, vb))
        if len(sel) == 0:
            continue
        V = rec.body_poses[frames][:, vb][..., :3, 3]  # (F, V, 3)
        tri, w, h = barycentric_on_mesh(p_w[sel], V[0], tris)
        pts, nrm = mesh_points(V, tris, tri, w, h)
        side = np.where((nrm[0] * n_w[sel]).sum(-1) < 0, -1.0, 1.0)  # face the camera at t0
        out.append((sel, pts, nrm * side[None, :, None]))
    return out

