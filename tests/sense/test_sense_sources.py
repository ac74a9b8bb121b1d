"""Camera sources: simulated cameras, RGB-D folders and RealSense SDK recordings round-trip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pwkit.errors import ConfigError, FormatError, ShapeError, UnknownNameError


def test_frame_checks_shapes():
    from pwkit.sense import RGBDFrame

    rgb = np.zeros((4, 5, 3), np.uint8)
    with pytest.raises(ShapeError, match="depth"):
        RGBDFrame(rgb, np.zeros((4, 4)), np.eye(3), np.eye(4))
    with pytest.raises(ShapeError, match="joints"):
        RGBDFrame(rgb, np.zeros((4, 5)), np.eye(3), np.eye(4), joints=np.zeros(7))


def test_sim_source_gives_calibrated_frames(sim_env):
    from pwkit.sense import SimCameraSource

    with pytest.raises(UnknownNameError, match="ext1"):
        SimCameraSource(sim_env, "ext9")
    src = SimCameraSource(sim_env, "ext1")
    f = src.read()
    assert f.rgb.shape == (180, 320, 3) and f.depth.dtype == np.float32
    np.testing.assert_allclose(f.T_cam_world, sim_env.extrinsic("ext1_left"))
    np.testing.assert_allclose(f.joints, sim_env.joint_positions())
    assert f.serial == str(sim_env.scene.cameras[0].serial) and f.name == "ext1"
    # back-projected depth lands on the table top (z = 0) for most pixels
    P, _ = f.points_world()
    assert np.mean(np.abs(P[:, 2]) < 0.01) > 0.5
    # stereo depth (SGBM on the left/right pair) agrees with the rendered depth on most pixels
    st = SimCameraSource(sim_env, "ext1", depth="stereo").read()
    ok = (st.depth > 0) & (f.depth > 0)
    assert ok.mean() > 0.5 and np.median(np.abs(st.depth[ok] - f.depth[ok])) < 0.01


def test_folder_round_trip_and_errors(sim_env, tmp_path):
    from pwkit.sense import RGBDFolderSource, SimCameraSource, write_rgbd_folder

    src = SimCameraSource(sim_env, "ext2")
    frames = [src.read() for _ in range(2)]
    out = write_rgbd_folder(frames, tmp_path / "f")
    assert sorted(p.name for p in out.iterdir())[:2] == ["000000_depth.png", "000000_rgb.png"]
    with pytest.raises(ConfigError, match="exists"):
        write_rgbd_folder(frames, out)
    back = list(RGBDFolderSource(out))
    assert len(back) == 2
    assert np.array_equal(back[1].rgb, frames[1].rgb)
    assert np.abs(back[1].depth - frames[1].depth).max() <= 0.0005 + 1e-6  # millimetres on disk
    np.testing.assert_allclose(back[0].K, frames[0].K)
    np.testing.assert_allclose(back[0].T_cam_world, frames[0].T_cam_world)
    np.testing.assert_allclose(back[0].joints, frames[0].joints)
    cam = json.loads((out / "camera.json").read_text())
    cam["T_cam_world"] = [[1, 0], [0, 1]]
    (out / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(FormatError, match="T_cam_world"):
        RGBDFolderSource(out)


def test_realsense_recording_plays_back_through_the_sdk(recording):
    from pwkit.sense import RealSenseSource, sidecar_paths

    path, frames = recording
    assert path.stat().st_size > 10000 and all(p.exists() for p in sidecar_paths(path))
    with RealSenseSource(path) as s:
        back = list(s.frames())
    assert len(back) == len(frames)  # every frame, none dropped or repeated
    for a, b in zip(frames, back, strict=True):
        assert np.array_equal(a.rgb, b.rgb)
        np.testing.assert_allclose(b.K, a.K, atol=1e-4)
        np.testing.assert_allclose(b.T_cam_world, a.T_cam_world)
        np.testing.assert_allclose(b.joints, a.joints)
        assert b.timestamp == pytest.approx(a.timestamp, abs=1e-6)
        assert np.abs(a.depth - b.depth).max() <= 0.0005 + 1e-6  # Z16 millimetres
    # depth from the recorded infrared pair through the stereo stage (SGBM)
    with RealSenseSource(path, depth="stereo") as s:
        st = s.read()
    assert s.baseline == pytest.approx(frames[0].extras["baseline"], abs=1e-6)
    np.testing.assert_allclose(
        st.depth, frames[0].depth, atol=1e-6
    )  # the same SGBM on the same pair


def test_realsense_errors(recording, tmp_path):
    from pwkit.sense import RealSenseSource, record_realsense

    path, frames = recording
    with pytest.raises(ConfigError, match=r"\.db3"):
        record_realsense(frames, tmp_path / "x.bag")
    with pytest.raises(ConfigError, match="extras"):
        record_realsense([f.__class__(f.rgb, f.depth, f.K, f.T_cam_world) for f in frames], tmp_path / "y.db3",
                         infrared=True)  # fmt: skip
    assert not (tmp_path / "y.db3").exists()
    with pytest.raises(FileNotFoundError):
        RealSenseSource(tmp_path / "missing.db3")
    bare = tmp_path / "bare.db3"
    bare.write_bytes(path.read_bytes())
    with pytest.raises(ConfigError, match="no calibration"):
        RealSenseSource(bare)
