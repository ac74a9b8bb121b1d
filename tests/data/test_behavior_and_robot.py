"""BEHAVIOR-layout clips (per-mesh local points + pose trajectories) and the embodiment path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.data import (
    decode_sample,
    iter_wds_samples,
    prepare_sample,
    validate_sample,
    write_wds_shards,
)


def behavior_clip(T: int = 11) -> dict:
    from pwkit.data import synthetic_clip

    base = synthetic_clip(num_cameras=1, points_per_camera=10)
    rng = np.random.default_rng(0)
    s = {"__key__": "task-0001_episode_00000001-0:11"}
    for k in ("initial_rgb", "initial_depth", "intrinsic", "extrinsic"):
        s[f"camera_0_{k}"] = base[f"camera_0_{k}"]
    pts = {"table": rng.uniform(-0.3, 0.3, (200, 3)).astype(np.float32) * [1, 1, 0],
           "cup": rng.uniform(-0.03, 0.03, (60, 3)).astype(np.float32)}  # fmt: skip
    s["camera_0_local_scene_points"] = pts
    s["camera_0_local_scene_colors"] = {m: np.full((len(p), 3), 100 + 50 * i, np.uint8) for i, (m, p) in enumerate(pts.items())}
    s["camera_0_local_scene_normals"] = {m: np.tile(np.array([0, 0, 127], np.int8), (len(p), 1)) for m, p in pts.items()}
    still = np.tile(np.array([0.5, 0, 0, 0, 0, 0, 1], np.float32), (T, 1))
    moving = still.copy()
    moving[:, 0] += 0.02 * np.arange(T)
    moving[:, 2] = 0.05
    s["camera_0_scene_mesh_trajectories"] = {"table": still, "cup": moving}
    s["joint_positions"] = np.zeros((T, 22), np.float32)
    s["joint_names"] = [f"j{i}" for i in range(22)]
    s["base_pose"] = np.tile(np.array([0, 0, 0, 0, 0, 0, 1], np.float32), (T, 1))
    for side in ("left", "right"):
        s[f"{side}_gripper_open"] = np.ones((T, 1), bool) if side == "right" else np.zeros((T, 1), bool)
        s[f"{side}_gripper_pose"] = moving.copy()
    return s


def test_behavior_roundtrip_and_decode(tmp_path):
    s = behavior_clip()
    assert validate_sample(s) == "behavior"
    write_wds_shards([s], tmp_path)
    (back,) = list(iter_wds_samples(tmp_path))
    assert back["joint_names"] == s["joint_names"]
    np.testing.assert_array_equal(back["camera_0_local_scene_normals"]["cup"], s["camera_0_local_scene_normals"]["cup"])
    d = decode_sample(back)
    f = d["camera_0_scene_flows"]
    assert f.shape == (11, 260, 3) and d["camera_0_scene_normals"].shape == (11, 260, 3)
    np.testing.assert_allclose(f[10, 200:] - f[0, 200:], np.tile([0.2, 0, 0], (60, 1)), atol=1e-5)
    np.testing.assert_allclose(d["camera_0_scene_normals"][0, 0], [0, 0, 1], atol=1e-6)
    # the OpenGL -> OpenCV gripper convention flips x and y of the gripper frame
    from pwkit.data._transforms import pose7_to_mat

    R = pose7_to_mat(d["right_gripper_pose"])[0, :3, :3]
    np.testing.assert_allclose(R, np.diag([-1.0, -1.0, 1.0]), atol=1e-6)


def test_behavior_bimanual_features():
    s = behavior_clip()
    T = 11
    rp = np.tile(np.array([[0.5, 0.2, 0.3]], np.float32), (T, 40, 1)) + np.random.default_rng(1).normal(0, 0.02, (T, 40, 3)).astype(np.float32)
    rn = np.tile(np.array([0, 0, 1], np.float32), (T, 40, 1))
    out = prepare_sample(s, train=False, seed=0, domains=["droid", "behavior"], robot_surface=(rp, rn))
    assert out["__domain__"] == "behavior"
    sf, rf = out["scene_features"][0], out["robot_features"]
    assert sf.shape[-1] == 42 and rf.shape[-1] == 17
    assert torch.all(sf[:, 9:31:2] == 1) and torch.all(sf[:, 10:31:2] == 0)  # right open, left closed
    assert torch.all(rf[..., 9] == 1) and torch.all(rf[..., 10] == 0)
    assert out["scene_supervised_mask"].all()
    assert out["scene_moved_mask"][1:].any()


def test_behavior_without_robot_surface_is_an_error():
    from pwkit.errors import ConfigError

    with pytest.raises(ConfigError, match="robot_surface"):
        prepare_sample(behavior_clip(), train=False, seed=0, domains=["droid", "behavior"])


def test_embodiment_robot_points(golden_pipeline, golden_raw):
    """robot_surface=None samples 500 points on pwkit.robot's Franka + Robotiq model; they lie on
    the same gripper surfaces as the official samples (nearest-neighbour distances of mm)."""
    from scipy.spatial import cKDTree

    try:
        from pwkit.robot import franka_robotiq_2f85

        franka_robotiq_2f85()
    except Exception as exc:  # noqa: BLE001 - assets are an optional install
        pytest.skip(f"robot model unavailable: {exc}")
    from pwkit.data._pipeline import robot_points_from_embodiment

    pts, nrm = robot_points_from_embodiment(decode_sample(golden_raw), n=500, seed=42)
    gold = golden_pipeline["robot_surface_samples"]["robot_flows_presampled"].numpy()
    assert pts.shape == (11, 500, 3) and np.allclose(np.linalg.norm(nrm, axis=-1), 1, atol=1e-4)
    for t in (0, 10):
        d, _ = cKDTree(gold[t]).query(pts[t])
        assert np.median(d) < 0.01 and d.max() < 0.03, (t, np.median(d), d.max())
    out = prepare_sample(golden_raw, train=False, seed=42, domains=["droid"])
    assert 100 < out["robot_flows"].shape[1] <= 500 and out["robot_features"].shape[-1] == 16


def test_behavior_gripper_filter():
    from pwkit.data._pipeline import behavior_gripper_filter

    s = behavior_clip()
    far = {"has_left_gripper_finger_collision": False, "left_min_distance_to_all_objects": 0.5,
           "has_right_gripper_finger_collision": True, "right_min_distance_to_all_objects": 0.01}  # fmt: skip
    s["clip_attributes"] = far
    assert behavior_gripper_filter(s, seed=0, rng=None) == "right"
    seen = []

    def surface(raw, gripper_filter):
        seen.append(gripper_filter)
        T = 11
        return np.full((T, 10, 3), 0.5, np.float32) + np.arange(10, dtype=np.float32)[None, :, None] * 0.02, np.ones((T, 10, 3), np.float32)

    out = prepare_sample(s, train=False, seed=0, domains=["droid", "behavior"], robot_surface=surface, return_record=True)
    assert seen == ["right"] and out["__record__"]["gripper_filter"] == "right"
    # the dropped left gripper reads as closed (0) with an identity pose
    assert torch.all(out["robot_features"][..., 10] == 0) and torch.all(out["robot_features"][..., 9] == 1)
    np.testing.assert_array_equal(out["left_gripper_pose"][:, 3:].numpy(), np.tile([0, 0, 0, 1], (11, 1)))
    s["clip_attributes"] = {**far, "has_right_gripper_finger_collision": False, "right_min_distance_to_all_objects": 0.5}
    picks = {behavior_gripper_filter({**s, "__key__": f"k{i}"}, seed=0, rng=None) for i in range(20)}
    assert picks == {"left", "right"}  # both far: the coin decides which one is dropped


def test_behavior_h5_roundtrip_with_clip_attributes(tmp_path):
    from pwkit.data import read_clip_h5, write_clip_h5

    s = behavior_clip()
    s["clip_attributes"] = {"has_left_gripper_finger_collision": False, "left_min_distance_to_all_objects": 0.5,
                            "has_right_gripper_finger_collision": True, "right_min_distance_to_all_objects": 0.01}  # fmt: skip
    p = write_clip_h5(s, tmp_path / "task-0001_episode_00000001.h5")
    back = read_clip_h5(p)
    assert back["__key__"] == s["__key__"]
    assert back["clip_attributes"]["has_right_gripper_finger_collision"] is True or back["clip_attributes"]["has_right_gripper_finger_collision"] == 1
    assert back["clip_attributes"]["left_min_distance_to_all_objects"] == pytest.approx(0.5)
    np.testing.assert_array_equal(back["camera_0_local_scene_points"]["cup"], s["camera_0_local_scene_points"]["cup"])
    assert back["joint_names"] == s["joint_names"]
    import h5py

    with h5py.File(p) as f:
        assert "has_left_gripper_finger_collision" in f["0:11"].attrs
