"""DROID raw layout: what the writer writes, the reader reads back; ZED .conf handling."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from pwkit.data import droid
from pwkit.errors import FormatError, ShapeError


def _episode(T=6, W=64, H=36, seed=0):
    rng = np.random.default_rng(seed)
    cams = {}
    for role, serial, base in (("ext1", "24400334", 0.12), ("ext2", "26405488", 0.12), ("wrist", "13062452", 0.063)):
        K = np.array([[50.0, 0, (W - 1) / 2], [0, 50.0, (H - 1) / 2], [0, 0, 1]])
        # Smooth frames (so lossy MPEG-4 stays close) that differ per frame and eye.
        yy, xx = np.mgrid[0:H, 0:W]
        left = np.stack([np.stack([(xx * 3 + t * 10) % 256, (yy * 5) % 256, np.full_like(xx, 128)], -1)
                         for t in range(T)]).astype(np.uint8)
        right = np.roll(left, -4, axis=2)
        ext = np.c_[rng.uniform(-1, 1, (T, 3)), rng.uniform(-3, 3, (T, 3))]
        if role != "wrist":
            ext[:] = ext[0]
        cams[serial] = droid.DroidCamera(serial=serial, role=role, extrinsics_left=ext,
                                         extrinsics_right=ext + [base, 0, 0, 0, 0, 0],
                                         K_left=K, K_right=K, baseline=base, left=left, right=right,
                                         video_size=(W, H))
    return droid.DroidEpisode(
        uuid="0c6a3b1e-9d2f-4a5b-8c7d-6e5f4a3b2c1d",
        joint_positions=rng.uniform(-1, 1, (T, 7)),
        gripper_position=rng.uniform(0, 1, T),
        cartesian_position=rng.uniform(-1, 1, (T, 6)),
        timestamps_ms=1_700_000_000_000 + np.arange(T) * 67,
        cameras=cams,
        metadata={"lab": "TEST", "current_task": "nothing"},
    )


def test_round_trip(tmp_path):
    ep = _episode()
    gt = {"cameras": {s: {"extrinsic": np.eye(4).tolist(), "intrinsic": c.K_left.tolist()} for s, c in ep.cameras.items()}}
    meta_path = droid.write_droid_episode(tmp_path / "ep", ep, ground_truth=gt,
                                          ground_truth_arrays={"x": np.arange(3)})
    assert meta_path.name == f"metadata_{ep.uuid}.json"
    back = droid.read_droid_episode(tmp_path / "ep")
    assert back.uuid == ep.uuid and back.n_frames == ep.n_frames
    np.testing.assert_array_equal(back.joint_positions, ep.joint_positions)
    np.testing.assert_array_equal(back.gripper_position, ep.gripper_position)
    np.testing.assert_array_equal(back.cartesian_position, ep.cartesian_position)
    np.testing.assert_array_equal(back.timestamps_ms, ep.timestamps_ms)
    for s, c in ep.cameras.items():
        b = back.cameras[s]
        assert b.role == c.role
        np.testing.assert_array_equal(b.extrinsics_left, c.extrinsics_left)
        np.testing.assert_array_equal(b.extrinsics_right, c.extrinsics_right)
        np.testing.assert_allclose(b.K_left, c.K_left, atol=1e-5)
        assert b.baseline == pytest.approx(c.baseline)
        assert b.left.shape == c.left.shape and b.right.shape == c.right.shape
        assert np.abs(b.left.astype(int) - c.left).mean() < 6
        assert np.abs(b.right.astype(int) - c.right).mean() < 6
    meta = json.loads(meta_path.read_text())
    for role in ("ext1", "ext2", "wrist"):
        assert len(meta[f"{role}_cam_extrinsics"]) == 6
        assert meta[f"{role}_mp4_path"].endswith(".mp4")
    with h5py.File(tmp_path / "ep" / "trajectory.h5") as f:
        for k in ("observation/robot_state/joint_positions", "observation/robot_state/cartesian_position",
                  "observation/robot_state/gripper_position", "observation/timestamp/robot_state/read_end",
                  "observation/camera_extrinsics/24400334_left", "action/joint_position"):
            assert k in f, k
    assert (tmp_path / "ep/recordings/MP4/24400334-stereo.mp4").exists()
    gt_back, arrays = droid.read_droid_ground_truth(tmp_path / "ep")
    assert gt_back == gt and arrays["x"].tolist() == [0, 1, 2]
    assert droid.find_droid_episodes(tmp_path) == [tmp_path / "ep"]
    assert not list((tmp_path / "ep").rglob("*.tmp"))


def test_reader_without_video_uses_given_size(tmp_path):
    ep = _episode()
    droid.write_droid_episode(tmp_path / "ep", ep)
    back = droid.read_droid_episode(tmp_path / "ep", load_video=False, video_size=(128, 72))
    c = back.cameras["24400334"]
    assert c.left is None
    np.testing.assert_allclose(c.K_left[0, 0], 100.0, atol=1e-5)  # twice the 64x36 focal


def test_zed_conf_real_style(tmp_path):
    conf = tmp_path / "SN24400334.conf"
    conf.write_text("[LEFT_CAM_HD]\nfx=530.1\nfy=529.8\ncx=641.2\ncy=351.9\nk1=-0.05\n\n"
                    "[RIGHT_CAM_HD]\nfx=531.0\nfy=530.5\ncx=639.0\ncy=350.1\n\n[STEREO]\nBaseline=119.93\n")
    KL, KR, b = droid.read_zed_conf(conf, (1280, 720), rectified=False)
    assert KL[0, 0] == pytest.approx(530.1) and KR[0, 2] == pytest.approx(639.0)
    assert b == pytest.approx(0.11993)
    KLr, KRr, br = droid.read_zed_conf(conf, (1280, 720))  # the SDK's rectified pair: one pinhole
    np.testing.assert_array_equal(KLr, KRr)
    assert br == pytest.approx(0.11993) and KLr[0, 0] == KLr[1, 1]
    KL2, _, _ = droid.read_zed_conf(conf, (640, 360), rectified=False)
    assert KL2[0, 0] == pytest.approx(265.05)
    assert KL2[0, 2] == pytest.approx((641.2 + 0.5) / 2 - 0.5)
    with pytest.raises(FormatError, match="800x800"):
        droid.read_zed_conf(conf, (800, 800))


def test_errors_name_the_file_and_key(tmp_path):
    with pytest.raises(FormatError, match="metadata_<uuid>.json"):
        droid.read_droid_episode(tmp_path)
    ep = _episode()
    ep.joint_positions = ep.joint_positions[:, :6]
    with pytest.raises(ShapeError, match="joint_positions"):
        droid.write_droid_episode(tmp_path / "bad", ep)
    ep = _episode()
    droid.write_droid_episode(tmp_path / "ep", ep, video=False)
    with h5py.File(tmp_path / "ep" / "trajectory.h5", "a") as f:
        del f["observation/robot_state/gripper_position"]
    with pytest.raises(FormatError, match="gripper_position"):
        droid.read_droid_episode(tmp_path / "ep", load_video=False)
    with pytest.raises(FormatError, match="ground_truth.json"):
        droid.read_droid_ground_truth(tmp_path / "ep")
