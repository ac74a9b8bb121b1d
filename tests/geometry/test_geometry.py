"""pwkit.geometry: conversions round-trip, agree with scipy, and handle numpy and torch alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pwkit import geometry as G
from pwkit.errors import ShapeError


def random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_quat_to_matrix_matches_scipy():
    q = random_quats(200)
    np.testing.assert_allclose(G.quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def test_matrix_to_quat_roundtrip_and_sign():
    q = random_quats(500, seed=1)
    q2 = G.matrix_to_quat(G.quat_to_matrix(q))
    assert np.all(q2[:, 3] >= 0)
    same = np.abs(np.sum(q * q2, axis=-1))  # q and -q are the same rotation
    np.testing.assert_allclose(same, 1.0, atol=1e-10)


def test_matrix_to_quat_near_180_degrees():
    # trace ~ -1: the branch that needs Shepperd's method
    R = Rotation.from_rotvec(np.array([[np.pi, 0, 0], [0, np.pi - 1e-9, 0], [0.3, 0.4, np.pi]])).as_matrix()
    np.testing.assert_allclose(G.quat_to_matrix(G.matrix_to_quat(R)), R, atol=1e-8)


def test_quat_multiply_and_rotate_match_matrices():
    a, b = random_quats(50, 2), random_quats(50, 3)
    Rab = G.quat_to_matrix(G.quat_multiply(a, b))
    np.testing.assert_allclose(Rab, G.quat_to_matrix(a) @ G.quat_to_matrix(b), atol=1e-12)
    v = np.random.default_rng(4).normal(size=(50, 3))
    np.testing.assert_allclose(G.quat_rotate(a, v), np.einsum("nij,nj->ni", G.quat_to_matrix(a), v), atol=1e-12)
    ident = G.quat_multiply(a, G.quat_conjugate(a))
    np.testing.assert_allclose(np.abs(ident[:, 3]), 1.0, atol=1e-12)


def test_pose7_roundtrip_batched():
    rng = np.random.default_rng(5)
    pose = np.concatenate([rng.normal(size=(4, 6, 3)), random_quats(24).reshape(4, 6, 4)], -1)
    T = G.pose7_to_matrix(pose)
    assert T.shape == (4, 6, 4, 4)
    back = G.matrix_to_pose7(T)
    np.testing.assert_allclose(back[..., :3], pose[..., :3])
    np.testing.assert_allclose(np.abs(np.sum(back[..., 3:] * pose[..., 3:], -1)), 1.0, atol=1e-10)


def test_euler_xyz_is_scipy_extrinsic_xyz():
    e = np.random.default_rng(6).uniform(-3, 3, size=(300, 3))
    e[:, 1] /= 2.1  # keep the middle angle in (-pi/2, pi/2) for a unique answer
    np.testing.assert_allclose(G.euler_xyz_to_matrix(e), Rotation.from_euler("xyz", e).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(G.matrix_to_euler_xyz(G.euler_xyz_to_matrix(e)), e, atol=1e-9)


def test_euler_gimbal_lock_still_reproduces_rotation():
    e = np.array([[0.3, np.pi / 2, -0.2], [1.0, -np.pi / 2, 0.5]])
    R = G.euler_xyz_to_matrix(e)
    np.testing.assert_allclose(G.euler_xyz_to_matrix(G.matrix_to_euler_xyz(R)), R, atol=1e-7)


def test_droid6_roundtrip():
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.normal(size=(20, 3)), rng.uniform(-1.4, 1.4, size=(20, 3))], -1)
    T = G.droid6_to_matrix(x)
    np.testing.assert_allclose(T[:, :3, :3], Rotation.from_euler("xyz", x[:, 3:]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(G.matrix_to_droid6(T), x, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=6, max_size=6))
def test_invert_transform_composes_to_identity(v):
    T = G.droid6_to_matrix(np.array(v))
    np.testing.assert_allclose(T @ G.invert_transform(T), np.eye(4), atol=1e-9)


def test_transform_points_and_normals():
    rng = np.random.default_rng(8)
    T = G.pose7_to_matrix(np.concatenate([rng.normal(size=3), random_quats(1)[0]]))
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(G.transform_points(T, p), p @ T[:3, :3].T + T[:3, 3])
    n = p / np.linalg.norm(p, axis=-1, keepdims=True)
    nt = G.transform_normals(T, n)
    np.testing.assert_allclose(np.linalg.norm(nt, axis=-1), 1.0, atol=1e-12)
    # batched transforms broadcast over point sets
    Tb = np.stack([T, np.eye(4)])
    out = G.transform_points(Tb, np.stack([p, p]))
    np.testing.assert_allclose(out[1], p)


def test_projection_backprojection_roundtrip():
    K = np.array([[260.0, 0, 159.5], [0, 260.0, 89.5], [0, 0, 1]])
    T_cam_world = G.droid6_to_matrix(np.array([0.1, -0.2, 0.9, 2.5, 0.1, -0.3]))
    rng = np.random.default_rng(9)
    uv = rng.uniform([0, 0], [320, 180], size=(100, 2))
    z = rng.uniform(0.3, 2.0, size=100)
    pw = G.unproject_pixels(uv, z, K, G.invert_transform(T_cam_world))
    uv2, z2 = G.project_points(pw, K, T_cam_world)
    np.testing.assert_allclose(uv2, uv, atol=1e-8)
    np.testing.assert_allclose(z2, z, atol=1e-12)


def test_backproject_depth_image_pixel_centres():
    K = np.array([[100.0, 0, 10], [0, 100.0, 5], [0, 0, 1]])
    depth = np.full((11, 21), 2.0)
    pts = G.backproject_depth(depth, K)
    assert pts.shape == (11, 21, 3)
    np.testing.assert_allclose(pts[5, 10], [0, 0, 2.0])  # the principal point lies on the axis
    np.testing.assert_allclose(pts[0, 0], [-0.2, -0.1, 2.0])


def test_torch_and_numpy_agree_and_keep_types():
    q = random_quats(10, 10)
    Rn = G.quat_to_matrix(q)
    Rt = G.quat_to_matrix(torch.from_numpy(q))
    assert isinstance(Rn, np.ndarray) and isinstance(Rt, torch.Tensor)
    assert Rt.dtype == torch.float64
    np.testing.assert_array_equal(Rn, Rt.numpy())
    R32 = G.quat_to_matrix(torch.from_numpy(q).float())
    assert R32.dtype == torch.float32


def test_bad_shapes_raise_clear_errors():
    with pytest.raises(ShapeError, match=r"pose: expected shape \(\.\.\., 7\), got \(6,\)"):
        G.pose7_to_matrix(np.zeros(6))
    with pytest.raises(ShapeError, match="R: expected shape"):
        G.matrix_to_quat(np.zeros((4, 4)))
    with pytest.raises(ValueError):  # ShapeError is a ValueError too
        G.project_points(np.zeros((5, 2)), np.eye(3))
