"""Train-mode preprocessing: invariants of the random augmentations, layouts, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.data import PipelineConfig, prepare_sample
from pwkit.data import _transforms as X


def _surface(raw_like_pipeline):
    rec = raw_like_pipeline["variants"]["default_max_scene_points_12000"]["record"]
    return rec["robot_flows_presampled"].numpy(), rec["robot_normals_presampled"].numpy()


def test_train_output_contract(golden_pipeline, golden_raw):
    out = prepare_sample(golden_raw, train=True, seed=3, domains=["droid"], robot_surface=_surface(golden_pipeline))
    ns, nr = out["scene_flows"].shape[1], out["robot_flows"].shape[1]
    assert 0 < ns <= 12000 and 0 < nr <= 500
    assert out["scene_features"].shape == (1, ns, 31) and out["robot_features"].shape == (11, nr, 16)
    f = out["scene_features"][0]
    assert torch.all((f[:, 3:6] >= 0) & (f[:, 3:6] <= 1))
    assert torch.allclose(out["robot_features"][..., 3:6], torch.tensor([1.0, 0.0, 1.0]))
    assert torch.equal(out["scene_flows"][1:], out["scene_flows"][:1].expand(10, -1, -1))
    assert out["scene_context_mask"][0].eq(1).all() and out["scene_context_mask"][1:].eq(0).all()
    assert out["gt_scene_flows_relative"].abs().max() <= 0.5
    assert "__shift_amount__" not in out
    # centred: the mean of [scene t0 ; robot t0] is ~0 after the last shift
    both = torch.cat([out["gt_scene_flows"][0], out["robot_flows"][0]])
    assert both.mean(0).abs().max() < 1e-4


def test_train_determinism(golden_pipeline, golden_raw):
    surf = _surface(golden_pipeline)
    a = prepare_sample(golden_raw, train=True, seed=5, domains=["droid"], robot_surface=surf)
    b = prepare_sample(golden_raw, train=True, seed=5, domains=["droid"], robot_surface=surf)
    c = prepare_sample(golden_raw, train=True, seed=6, domains=["droid"], robot_surface=surf)
    assert torch.equal(a["scene_features"], b["scene_features"])
    assert a["scene_features"].shape != c["scene_features"].shape or not torch.equal(a["scene_features"], c["scene_features"])


def _ws(golden_pipeline, golden_raw):
    from pwkit.data import decode_sample

    s = decode_sample(golden_raw)
    ws = {k: np.concatenate([s[f"camera_{i}_{k}"] for i in (0, 1)], 1) for k in ("scene_flows", "scene_normals")}
    ws["robot_flows"], ws["robot_normals"] = (a.copy() for a in _surface(golden_pipeline))
    ws["right_gripper_pose"] = s["gripper_pose"].copy()
    ws["cam0_extrinsic"] = s["camera_0_extrinsic"].copy()
    ws["cam0_intrinsic"] = s["camera_0_intrinsic"].copy()
    return ws


def _project(ws):
    E, K = ws["cam0_extrinsic"].astype(np.float64), ws["cam0_intrinsic"].astype(np.float64)
    p = ws["scene_flows"][0].astype(np.float64)
    c = p @ E[:3, :3].T + E[:3, 3]
    uv = c @ K.T
    return uv[:, :2] / uv[:, 2:]


def _in_gripper(ws):
    P = X.pose7_to_mat(ws["right_gripper_pose"].astype(np.float64))
    return np.einsum("tij,tnj->tni", np.linalg.inv(P)[:, :3, :3], ws["robot_flows"] - P[:, None, :3, 3])


@pytest.mark.parametrize("op", ["rotate", "scale", "reflect_x", "reflect_y", "shift"])
def test_world_transforms_keep_cameras_and_gripper_consistent(golden_pipeline, golden_raw, op):
    """Every augmentation moves points, poses and extrinsics together: pixels stay put, robot
    points stay fixed in the gripper frame (up to the scale), normals stay unit."""
    ws = _ws(golden_pipeline, golden_raw)
    uv0, g0 = _project(ws), _in_gripper(ws)
    p0 = ws["scene_flows"].copy()
    s = 1.0
    if op == "rotate":
        X.rotate_z(ws, 0.7)
    elif op == "scale":
        s = 1.07
        X.scale(ws, s)
    elif op.startswith("reflect"):
        X.reflect(ws, 0 if op.endswith("x") else 1)
    else:
        X.center_shift(ws)
    np.testing.assert_allclose(_project(ws), uv0, atol=2e-3)
    g1 = _in_gripper(ws)
    if op.startswith("reflect"):  # a mirrored gripper: the frame is proper, the points mirror
        g1 = g1 * np.where(np.arange(3) == (0 if op.endswith("x") else 1), -1, 1)
        np.testing.assert_allclose(np.linalg.norm(g1, axis=-1), np.linalg.norm(g0, axis=-1), atol=1e-5)
    else:
        np.testing.assert_allclose(g1, g0 * s, atol=1e-5)
    n0 = np.concatenate([golden_raw[f"camera_{i}_scene_normals"] for i in (0, 1)], 1).astype(np.float32) / 127
    np.testing.assert_allclose(np.linalg.norm(ws["scene_normals"], axis=-1), np.linalg.norm(n0, axis=-1), atol=1e-5)
    # pairwise distances are preserved (up to the scale)
    i, j = np.arange(0, 500), np.arange(500, 1000)
    d0 = np.linalg.norm(p0[:, i] - p0[:, j], axis=-1)
    d1 = np.linalg.norm(ws["scene_flows"][:, i] - ws["scene_flows"][:, j], axis=-1)
    np.testing.assert_allclose(d1, d0 * s, atol=1e-5)


def test_yawed_clip_gives_rotated_features(golden_pipeline, golden_raw):
    """Eval preprocessing of a clip rotated about z gives the same features, with positions,
    normals and velocities rotated (a sub-mm grid so that voxelisation keeps every point; the
    point order follows the voxel hashes, so points are matched by position)."""
    from scipy.spatial import cKDTree

    cfg = PipelineConfig(grid_size=1e-4)
    rp, rn = _surface(golden_pipeline)
    a = 0.6
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]], np.float32)
    raw2 = dict(golden_raw)
    for c in range(3):
        f = golden_raw[f"camera_{c}_scene_flows"].astype(np.float32)
        raw2[f"camera_{c}_scene_flows"] = (f @ R.T).astype(np.float16)
        n = golden_raw[f"camera_{c}_scene_normals"].astype(np.float32)
        raw2[f"camera_{c}_scene_normals"] = np.clip(np.rint(n @ R.T), -127, 127).astype(np.int8)
    out1 = prepare_sample(golden_raw, train=False, seed=42, domains=["droid"], robot_surface=(rp, rn), config=cfg)
    out2 = prepare_sample(raw2, train=False, seed=42, domains=["droid"], robot_surface=(rp @ R.T, rn @ R.T), config=cfg)
    f1, f2 = out1["scene_features"][0].numpy(), out2["scene_features"][0].numpy()
    assert f1.shape == f2.shape
    d, j = cKDTree(f2[:, :3]).query(f1[:, :3] @ R.T)
    assert np.median(d) < 1e-3
    ok = d < 1e-3
    g1, g2 = f1[ok], f2[j[ok]]
    np.testing.assert_allclose(g1[:, 6:9] @ R.T, g2[:, 6:9], atol=0.03)
    np.testing.assert_array_equal(g1[:, 9:20], g2[:, 9:20])
    np.testing.assert_allclose(g1[:, 20:31], g2[:, 20:31], atol=2e-3)
    r1, r2 = out1["robot_features"].numpy(), out2["robot_features"].numpy()
    d, j = cKDTree(r2[0, :, :3]).query(r1[0, :, :3] @ R.T)
    assert d.max() < 1e-4
    r2 = r2[:, j]
    for sl in (slice(0, 3), slice(6, 9), slice(10, 13), slice(13, 16)):
        np.testing.assert_allclose(r1[..., sl] @ R.T, r2[..., sl], atol=1e-4)
    np.testing.assert_array_equal(r1[..., 9], r2[..., 9])


def test_bimanual_layout(golden_pipeline, golden_raw):
    out = prepare_sample(golden_raw, train=False, seed=42, domains=["droid", "behavior"], robot_surface=_surface(golden_pipeline))
    sf, rf = out["scene_features"][0], out["robot_features"]
    assert sf.shape[-1] == 42 and rf.shape[-1] == 17
    g = torch.as_tensor(golden_raw["gripper_open"][:, 0], dtype=torch.float32)
    # gripper columns interleave (right, left) per step; left is absent (0) for DROID
    np.testing.assert_array_equal(sf[0, 9:31:2].numpy(), g.numpy())
    assert sf[:, 10:31:2].abs().sum() == 0
    assert torch.equal(rf[:, 0, 9], g) and rf[..., 10].abs().sum() == 0
    assert "left_gripper_pose" in out


def test_chromatic_transforms_keep_range():
    rng = np.random.default_rng(0)
    c = np.tile(rng.uniform(0, 255, (1, 50, 3)).astype(np.float32), (11, 1, 1))
    for fn in (X.chromatic_auto_contrast, X.chromatic_translation, X.chromatic_jitter):
        out = fn(c.copy(), rng, p=1.0)
        assert out.min() >= 0 and out.max() <= 255
        assert np.array_equal(out[0], out[5])  # the same change at every step
        assert not np.array_equal(out, c)
