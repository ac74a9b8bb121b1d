"""Property tests of pwkit.geometry: group axioms, round trips, batch shapes, dtypes, near pi.

Every property is checked for numpy and torch (``kind``), float64 and float32 where the
function is meant to keep the dtype.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pwkit import geometry as G

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KINDS = ["numpy", "torch"]
finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False, width=64)
batch_shapes = st.sampled_from([(), (1,), (3,), (2, 3)])


def _as(kind, x, dtype=np.float64):
    x = np.asarray(x, dtype=dtype)
    return torch.from_numpy(x.copy()) if kind == "torch" else x


def _np(x):
    return x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


@st.composite
def quats(draw, shape=()):
    """Unit quaternions (shape..., 4), away from the zero vector."""
    q = draw(arrays(np.float64, (*shape, 4), elements=finite))
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(n < 1e-3, np.array([0.0, 0.0, 0.0, 1.0]), q / np.maximum(n, 1e-3))
    return q


@st.composite
def rotvecs(draw, shape=(), max_angle=math.pi):
    """Rotation vectors with angle in [0, max_angle]."""
    axis = draw(arrays(np.float64, (*shape, 3), elements=finite))
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = np.where(n < 1e-3, np.array([1.0, 0.0, 0.0]), axis / np.maximum(n, 1e-3))
    ang = draw(arrays(np.float64, (*shape, 1), elements=st.floats(0.0, max_angle, width=64)))
    return axis * ang


@st.composite
def transforms(draw, shape=()):
    R = G.quat_to_matrix(draw(quats(shape)))
    t = draw(arrays(np.float64, (*shape, 3), elements=st.floats(-2, 2, width=64)))
    return G.make_transform(R, t)


# ------------------------------------------------------------------------------ group axioms
@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_se3_group_axioms(kind, data, shape):
    A, B, C = (_as(kind, data.draw(transforms(shape))) for _ in range(3))
    eye = np.broadcast_to(np.eye(4), (*shape, 4, 4))
    # identity
    np.testing.assert_allclose(_np(G.make_transform(_as(kind, np.eye(3)), _as(kind, np.zeros(3))) @ A), _np(A), atol=1e-12)
    # inverse, both sides
    np.testing.assert_allclose(_np(A @ G.invert_transform(A)), eye, atol=1e-12)
    np.testing.assert_allclose(_np(G.invert_transform(A) @ A), eye, atol=1e-12)
    # associativity of composition, applied to points
    p = _as(kind, data.draw(arrays(np.float64, (*shape, 5, 3), elements=finite)))
    left = G.transform_points((A @ B) @ C, p)
    right = G.transform_points(A, G.transform_points(B, G.transform_points(C, p)))
    np.testing.assert_allclose(_np(left), _np(right), atol=1e-12)
    # (AB)^-1 = B^-1 A^-1
    np.testing.assert_allclose(_np(G.invert_transform(A @ B)), _np(G.invert_transform(B) @ G.invert_transform(A)), atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_quaternion_group_axioms(kind, data, shape):
    a, b, c = (_as(kind, data.draw(quats(shape))) for _ in range(3))
    ident = _as(kind, np.array(np.broadcast_to([0.0, 0.0, 0.0, 1.0], (*shape, 4))))
    np.testing.assert_allclose(_np(G.quat_multiply(ident, a)), _np(a), atol=1e-12)
    inv = G.quat_multiply(a, G.quat_conjugate(a))
    np.testing.assert_allclose(np.abs(_np(inv)), np.abs(_np(ident)), atol=1e-12)
    ab_c = G.quat_multiply(G.quat_multiply(a, b), c)
    a_bc = G.quat_multiply(a, G.quat_multiply(b, c))
    np.testing.assert_allclose(_np(ab_c), _np(a_bc), atol=1e-12)
    # the product is the matrix product
    np.testing.assert_allclose(_np(G.quat_to_matrix(G.quat_multiply(a, b))),
                               _np(G.quat_to_matrix(a) @ G.quat_to_matrix(b)), atol=1e-12)  # fmt: skip


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("method", ["shepperd", "release"])
@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_quat_matrix_round_trip(kind, method, data, shape):
    q = _as(kind, data.draw(quats(shape)))
    R = G.quat_to_matrix(q)
    q2 = G.matrix_to_quat(R, method=method)
    assert type(q2) is type(q) and tuple(q2.shape) == (*shape, 4)
    np.testing.assert_allclose(np.abs((_np(q) * _np(q2)).sum(-1)), 1.0, atol=1e-9)  # q ~ -q
    if method == "shepperd":
        assert np.all(_np(q2)[..., 3] >= 0)
    np.testing.assert_allclose(_np(G.quat_to_matrix(q2)), _np(R), atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_euler_and_droid6_round_trip(kind, data, shape):
    e = data.draw(arrays(np.float64, (*shape, 3), elements=st.floats(-3.1, 3.1, width=64)))
    e[..., 1] = np.clip(e[..., 1], -1.5, 1.5)  # away from gimbal lock: the angles are unique
    R = G.euler_xyz_to_matrix(_as(kind, e))
    np.testing.assert_allclose(_np(G.matrix_to_euler_xyz(R)), e, atol=1e-8)
    x = np.concatenate([e, e], -1)
    T = G.droid6_to_matrix(_as(kind, x))
    np.testing.assert_allclose(_np(G.matrix_to_droid6(T)), x, atol=1e-8)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_pose7_round_trip(kind, data, shape):
    T = _as(kind, data.draw(transforms(shape)))
    pose = G.matrix_to_pose7(T)
    assert type(pose) is type(T) and tuple(pose.shape) == (*shape, 7)
    np.testing.assert_allclose(_np(G.pose7_to_matrix(pose)), _np(T), atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_so3_exp_log_round_trip(kind, data, shape):
    w = data.draw(rotvecs(shape, max_angle=math.pi - 1e-6))
    R = G.so3_exp(_as(kind, w))
    np.testing.assert_allclose(_np(R) @ np.swapaxes(_np(R), -1, -2), np.broadcast_to(np.eye(3), (*shape, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(_np(G.so3_log(R)), w, atol=1e-8)
    np.testing.assert_allclose(_np(G.rotation_angle(R)), np.linalg.norm(w, axis=-1), atol=1e-7)
    # exp(log(R)) = R for any rotation, the near-pi ones included
    R2 = G.quat_to_matrix(_as(kind, data.draw(quats(shape))))
    np.testing.assert_allclose(_np(G.so3_exp(G.so3_log(R2))), _np(R2), atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=batch_shapes)
def test_rotation_error_takes_R_to_target(kind, data, shape):
    R = G.quat_to_matrix(_as(kind, data.draw(quats(shape))))
    Rt = G.quat_to_matrix(_as(kind, data.draw(quats(shape))))
    w = G.rotation_error(Rt, R)
    np.testing.assert_allclose(_np(G.so3_exp(w) @ R), _np(Rt), atol=1e-9)
    assert np.all(np.linalg.norm(_np(w), axis=-1) <= math.pi + 1e-12)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data(), shape=st.sampled_from([(1,), (2, 3)]))
def test_project_unproject_round_trip(kind, data, shape):
    T_wc = data.draw(transforms(shape))
    K = np.array([[300.0, 0.0, 160.0], [0.0, 310.0, 90.0], [0.0, 0.0, 1.0]])
    uv = data.draw(arrays(np.float64, (*shape, 7, 2), elements=st.floats(0, 320, width=64)))
    z = data.draw(arrays(np.float64, (*shape, 7), elements=st.floats(0.1, 5, width=64)))
    p = G.unproject_pixels(_as(kind, uv), _as(kind, z), _as(kind, K), _as(kind, T_wc))
    assert type(p) is type(_as(kind, uv)) and tuple(p.shape) == (*shape, 7, 3)
    uv2, z2 = G.project_points(p, _as(kind, K), G.invert_transform(_as(kind, T_wc)))
    np.testing.assert_allclose(_np(uv2), uv, atol=1e-7)
    np.testing.assert_allclose(_np(z2), z, atol=1e-9)
    # a whole depth image: pixel (u, v) comes back at (u, v)
    depth = data.draw(arrays(np.float64, (*shape, 4, 5), elements=st.floats(0.1, 5, width=64)))
    P = G.backproject_depth(_as(kind, depth), _as(kind, K), _as(kind, T_wc))
    uvb, zb = G.project_points(P.reshape(*shape, 20, 3), _as(kind, K), G.invert_transform(_as(kind, T_wc)))
    grid = np.stack(np.meshgrid(np.arange(5.0), np.arange(4.0)), -1).reshape(20, 2)
    np.testing.assert_allclose(_np(uvb), np.broadcast_to(grid, (*shape, 20, 2)), atol=1e-7)
    np.testing.assert_allclose(_np(zb), depth.reshape(*shape, 20), atol=1e-9)


def test_look_at_points_the_camera_at_the_target():
    eye, target = np.array([1.0, -0.5, 0.8]), np.array([0.3, 0.2, 0.1])
    R = G.look_at(eye, target)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    E = G.invert_transform(G.make_transform(R, eye))
    K = G.intrinsics_from_fov(math.radians(60), 320, 180)
    uv, z = G.project_points(target[None], K, E)
    np.testing.assert_allclose(uv[0], [160, 90], atol=1e-9)  # the target is at the image centre
    assert z[0] == pytest.approx(np.linalg.norm(target - eye))
    assert (R[:, 1] @ [0, 0, 1]) < 0  # image "down" points down in the world
    R_top = G.look_at([0, 0, 1.0], [0, 0, 0])  # looking along -up: the fallback axis
    np.testing.assert_allclose(R_top[:, 2], [0, 0, -1], atol=1e-12)


# ------------------------------------------------------------------------------ batch shapes, dtypes
BATCHED = [
    ("quat_to_matrix", lambda x: G.quat_to_matrix(x), 4, (3, 3)),
    ("matrix_to_quat", lambda x: G.matrix_to_quat(G.quat_to_matrix(x)), 4, (4,)),
    ("so3_exp", lambda x: G.so3_exp(x[..., :3]), 4, (3, 3)),
    ("so3_log", lambda x: G.so3_log(G.quat_to_matrix(x)), 4, (3,)),
    ("rotation_angle", lambda x: G.rotation_angle(G.quat_to_matrix(x)), 4, ()),
    ("euler", lambda x: G.matrix_to_euler_xyz(G.euler_xyz_to_matrix(x[..., :3])), 4, (3,)),
    ("pose7", lambda x: G.matrix_to_pose7(G.pose7_to_matrix(G.quat_normalize(x)[..., [0, 1, 2, 0, 1, 2, 3]])), 4, (7,)),
    ("droid6", lambda x: G.matrix_to_droid6(G.droid6_to_matrix(x[..., [0, 1, 2, 0, 1, 2]])), 4, (6,)),
    ("axis_angle", lambda x: G.axis_angle_to_matrix(x[..., :3] + 2.0, x[..., 3]), 4, (3, 3)),
    ("rotation_z", lambda x: G.rotation_z(x[..., 0]), 4, (3, 3)),
]


@pytest.mark.parametrize("name,fn,k,out", BATCHED, ids=[b[0] for b in BATCHED])
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_batch_shapes_kind_and_dtype(name, fn, k, out, kind, dtype, shape):
    x = np.random.default_rng(0).uniform(0.1, 1.0, size=(*shape, k))
    y = fn(_as(kind, x, dtype))
    assert tuple(y.shape) == (*shape, *out)
    assert isinstance(y, torch.Tensor) == (kind == "torch")
    if not (name == "rotation_z" and kind == "numpy"):  # numpy rotation_z is float64 by contract
        assert str(y.dtype).removeprefix("torch.") == np.dtype(dtype).name


def test_numpy_and_torch_agree_bit_for_bit():
    x = np.random.default_rng(1).normal(size=(50, 4))
    for fn in (G.quat_to_matrix, lambda q: G.so3_log(G.quat_to_matrix(q)), lambda q: G.so3_exp(q[:, :3])):
        assert np.array_equal(fn(x), fn(torch.from_numpy(x)).numpy())


# ------------------------------------------------------------------------------ near pi
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("angle", [math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9, math.pi])
def test_so3_log_near_pi(kind, angle):
    """Random axes at and near pi: the log has the right angle and axis (up to the sign that is
    ambiguous at exactly pi), and exp(log R) = R."""
    axes = np.random.default_rng(2).normal(size=(200, 3))
    axes = np.concatenate([axes, np.eye(3), -np.eye(3), [[1.0, 1.0, 0.0], [0.0, -1.0, 1.0]]])
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    w = axes * angle
    R = G.so3_exp(_as(kind, w))
    w2 = _np(G.so3_log(R))
    np.testing.assert_allclose(np.linalg.norm(w2, axis=-1), angle, atol=1e-12)
    if angle < math.pi:  # the sign follows the antisymmetric part: the same vector comes back
        np.testing.assert_allclose(w2, w, atol=1e-12)
    else:
        np.testing.assert_allclose(np.abs((w2 * w).sum(-1)), angle**2, atol=1e-9)
    np.testing.assert_allclose(_np(G.so3_exp(_as(kind, w2))), _np(R), atol=1e-12)
    # rotation_error uses the same rule
    np.testing.assert_allclose(_np(G.rotation_error(R, _as(kind, np.array(np.broadcast_to(np.eye(3), R.shape))))), w2, atol=0)


def test_so3_log_exact_half_turns_and_identity():
    for R, w in [(np.diag([1.0, -1.0, -1.0]), [math.pi, 0, 0]), (np.diag([-1.0, 1.0, -1.0]), [0, math.pi, 0]),
                 (np.diag([-1.0, -1.0, 1.0]), [0, 0, math.pi]), (np.eye(3), [0, 0, 0])]:  # fmt: skip
        np.testing.assert_allclose(G.so3_log(R), w, atol=1e-15)


# ------------------------------------------------------------------------------ voxels
@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(pts=arrays(np.float64, (60, 3), elements=st.floats(-0.1, 0.1, width=64)))
def test_voxel_first_is_the_lowest_index_per_voxel(kind, pts):
    pts[::3] = np.round(pts[::3], 2)  # many points on voxel boundaries
    keep = _np(G.voxel_first(_as(kind, pts), 0.015))
    vox = np.floor(pts / 0.015).astype(np.int64)
    _, ref = np.unique(vox, axis=0, return_index=True)
    np.testing.assert_array_equal(keep, np.sort(ref))
    lex = _np(G.voxel_select(_as(kind, pts), 0.015))  # voxel order: np.unique's lexicographic one
    np.testing.assert_array_equal(lex, ref)


def test_voxel_select_fnv_orders_voxels_by_hash_and_random_pick_stays_in_voxel():
    pts = np.random.default_rng(3).uniform(-0.1, 0.1, size=(500, 3)).astype(np.float32)
    idx = G.voxel_select(pts, 0.015, key="fnv")
    grid = G.voxel_coords(pts, 0.015)
    grid -= grid.min(0)
    h = G.fnv_hash_rows(grid)
    assert np.all(h[idx][1:] > h[idx][:-1]) and len(idx) == len(np.unique(h))
    r = G.voxel_select(pts, 0.015, key="fnv", rng=np.random.default_rng(0))
    np.testing.assert_array_equal(h[r], h[idx])
    assert G.voxel_select(np.zeros((0, 3)), 0.015).shape == (0,)
