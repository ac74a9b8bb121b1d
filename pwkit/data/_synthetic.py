"""A small synthetic DROID-style clip (table, a box pushed along +y, two or three cameras).

For tests, notebooks and benchmarks when no recorded data is at hand. Everything follows the
released contract: world = robot base, table at z = 0, extrinsics world-to-camera (OpenCV axes).
"""

from __future__ import annotations

import numpy as np

from . import _keys as K
from ._schema import depth_to_mm, quantize_normals


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera (4, 4) float32 for an OpenCV camera at ``eye`` looking at ``target`` (z up)."""
    from pwkit.geometry import invert_transform, look_at, make_transform

    return invert_transform(make_transform(look_at(eye, target), eye)).astype(np.float32)


def synthetic_clip(
    *,
    key: str = "00000000-0000-4000-8000-000000000000-0:11",
    num_cameras: int = 2,
    points_per_camera: int = 600,
    T: int = 11,
    rng: np.random.Generator | int | None = 0,
) -> dict:
    """A raw sample (flat dict, released dtypes) of a box sliding on a table.

    Args:
        key: the ``__key__``.
        num_cameras: cameras ``camera_0..``.
        points_per_camera: N per camera (a quarter on the box).
        T: frames.
        rng: seed or generator.

    Returns:
        The flat dict, exactly as `pwkit.data.write_wds_shards` takes it.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    s: dict = {K.KEY: key}
    K_cam = np.array([[260.0, 0, 159.5], [0, 260.0, 89.5], [0, 0, 1]], dtype=np.float32)
    box_c = np.array([0.55, 0.0, 0.035])
    shift_y = np.concatenate([np.zeros(min(T, 5)), 0.015 * np.arange(1, max(T - 5, 0) + 1)])[:T]
    for c in range(num_cameras):
        ang = -0.9 + 1.8 * c / max(num_cameras - 1, 1)
        eye = np.array([0.55 - 0.8 * np.cos(ang), 0.8 * np.sin(ang), 0.6])
        E = _look_at(eye, np.array([0.55, 0.0, 0.0]))
        n = points_per_camera
        nb = n // 4
        table = np.stack([rng.uniform(0.25, 0.85, n - nb), rng.uniform(-0.3, 0.3, n - nb), np.zeros(n - nb)], -1)
        face = rng.integers(0, 3, nb)
        u = rng.uniform(-0.03, 0.03, (nb, 2))
        box = np.zeros((nb, 3))
        box[:, 0] = np.where(face == 0, -0.03, u[:, 0])
        box[:, 1] = np.where(face == 1, -0.03, np.where(face == 0, u[:, 0], u[:, 1]))
        box[:, 2] = np.where(face == 2, 0.035, np.where(face == 0, u[:, 1], u[:, 1]) + 0.0)
        box = box + box_c
        pts0 = np.concatenate([table, box])
        nrm = np.zeros_like(pts0)
        nrm[: n - nb, 2] = 1.0
        nrm[n - nb :][face == 0, 0] = -1.0
        nrm[n - nb :][face == 1, 1] = -1.0
        nrm[n - nb :][face == 2, 2] = 1.0
        flows = np.repeat(pts0[None], T, 0)
        flows[:, n - nb :, 1] += shift_y[:, None]
        col = np.concatenate([np.tile([150, 120, 90], (n - nb, 1)), np.tile([30, 60, 200], (nb, 1))]).astype(np.uint8)
        col = np.clip(col.astype(int) + rng.integers(-10, 11, col.shape), 0, 255).astype(np.uint8)
        vis = np.ones((T, n), bool)
        vis[:, rng.random(n) < 0.05] = False
        cam = f"{K.CAMERA_PREFIX}{c}"
        s[f"{cam}_{K.SCENE_FLOWS}"] = flows.astype(np.float16)
        s[f"{cam}_{K.SCENE_COLORS}"] = np.repeat(col[None], T, 0)
        s[f"{cam}_{K.SCENE_NORMALS}"] = quantize_normals(np.repeat(nrm[None], T, 0))
        s[f"{cam}_{K.SCENE_VISIBILITY}"] = vis
        s[f"{cam}_{K.SCENE_DEPTH_VALID_MASK}"] = np.ones((T, n), bool)
        # image and depth of the table plane (and a flat stand-in box colour)
        vv, uu = np.mgrid[0:180, 0:320].astype(np.float64)
        rays = np.stack([(uu - 159.5) / 260.0, (vv - 89.5) / 260.0, np.ones_like(uu)], -1)
        R = E[:3, :3].astype(np.float64)
        rays_w = rays @ R  # R^T applied to each ray
        cam_pos = -R.T @ E[:3, 3]
        tt = -cam_pos[2] / np.where(np.abs(rays_w[..., 2]) > 1e-9, rays_w[..., 2], -1e-9)
        depth = np.where(tt > 0, tt * 1.0, 0.0)  # z-depth equals t since rays have z = 1
        rgb = np.zeros((180, 320, 3), np.uint8)
        rgb[...] = (150, 120, 90)
        hit = cam_pos + tt[..., None] * rays_w
        on_box = (np.abs(hit[..., 0] - box_c[0]) < 0.03) & (np.abs(hit[..., 1] - box_c[1]) < 0.03)
        rgb[on_box] = (30, 60, 200)
        s[f"{cam}_{K.INITIAL_RGB}"] = rgb
        s[f"{cam}_{K.INITIAL_DEPTH}"] = depth_to_mm(np.where(depth < 5, depth, 0))
        s[f"{cam}_{K.INTRINSIC}"] = K_cam.copy()
        s[f"{cam}_{K.EXTRINSIC}"] = E
    home = np.array([0, -0.785, 0, -2.356, 0, 1.571, 0.785])
    down = np.array([0.0, 0.25, 0, -2.2, 0, 2.45, 0.785])
    a = np.clip(np.arange(T) / max(T - 1, 1) * 1.6, 0, 1)[:, None]
    s[K.JOINT_POSITIONS] = (home + a * (down - home)).astype(np.float32)
    s[K.GRIPPER_POSITIONS] = np.linspace(0.0, 0.3, T).astype(np.float32)
    s[K.GRIPPER_OPEN] = (s[K.GRIPPER_POSITIONS] < 0.1)[:, None]
    pose = np.zeros((T, 7), np.float32)
    pose[:, 0] = 0.5
    pose[:, 1] = shift_y - 0.06
    pose[:, 2] = 0.3 - 0.15 * a[:, 0]
    pose[:, 3] = 1.0  # 180 deg about x: wrist z pointing down
    s[K.GRIPPER_POSE] = pose
    return s


def synthetic_robot_surface(sample: dict, *, n: int = 120, rng: np.random.Generator | int | None = 0) -> tuple[np.ndarray, np.ndarray]:
    """Stand-in robot points: a 4 x 8 x 6 cm box below the wrist pose of each step (world frame).

    Returns ``(points, normals)`` each (T, n, 3) float32, usable as ``robot_surface=`` of
    `pwkit.data.prepare_sample` when no robot model is installed.
    """
    from ._transforms import pose7_to_mat

    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    half = np.array([0.02, 0.04, 0.03])
    face = rng.integers(0, 6, n)
    local = rng.uniform(-1, 1, (n, 3)) * half
    axis, sign = face // 2, np.where(face % 2 == 0, -1.0, 1.0)
    local[np.arange(n), axis] = sign * half[axis]
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = sign
    local[:, 2] += 0.12  # below the wrist, along its z axis (towards the fingers)
    P = pose7_to_mat(np.asarray(sample[K.GRIPPER_POSE], np.float64))
    pts = np.einsum("tij,nj->tni", P[:, :3, :3], local) + P[:, None, :3, 3]
    nr = np.einsum("tij,nj->tni", P[:, :3, :3], nrm)
    return pts.astype(np.float32), nr.astype(np.float32)
