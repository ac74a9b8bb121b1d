"""Calibration on simulated rigs (through ``pwkit calibrate`` on an RGB-D folder) and the model scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

from .conftest import assert_pose_close


@pytest.mark.slow
@pytest.mark.parametrize("seed", [201, 202])
def test_pwkit_calibrate_recovers_the_camera_pose(seed, tmp_path, capsys):
    import pwkit.sim as S
    from pwkit.annotate import perturb_extrinsic, pose_error
    from pwkit.cli import main
    from pwkit.sense import (
        RGBDFolderSource,
        calibration_poses,
        sim_calibration_frames,
        write_rgbd_folder,
    )

    env = S.TabletopEnv(seed=seed)
    try:
        rng = np.random.default_rng(seed)
        truth = env.extrinsic("ext1_left")
        guess = perturb_extrinsic(truth, translation_m=0.03, rotation_deg=3.0, rng=rng)
        frames = sim_calibration_frames(
            env, "ext1", calibration_poses(6, rng=rng), T_cam_world=guess
        )
    finally:
        env.close()
    folder = write_rgbd_folder(frames, tmp_path / "rig")
    assert main(["calibrate", str(folder), "--frames", "6"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["final_loss_m"] < out["initial_loss_m"]
    written = RGBDFolderSource(folder)  # the source reads the calibration from camera.json
    assert_pose_close(written.read().T_cam_world, truth)
    assert pose_error(guess, truth)[0] == pytest.approx(0.03)
    cal = json.loads((folder / "camera.json").read_text())["calibration"]
    np.testing.assert_allclose(cal["initial_T_cam_world"], guess)


def test_calibrate_needs_joints(tmp_path):
    from pwkit.errors import ConfigError
    from pwkit.sense import RGBDFrame, calibrate_camera

    f = RGBDFrame(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8)), np.eye(3), np.eye(4))
    with pytest.raises(ConfigError, match="no robot joints"):
        calibrate_camera([f])
    with pytest.raises(ConfigError, match="no frames"):
        calibrate_camera([])


def test_scene_points_remove_the_robot_and_keep_the_clicked_object(sim_env):
    from pwkit.sense import SimCameraSource, calibration_poses, scene_points

    q = calibration_poses(1, rng=5)[0]
    sim_env.set_joint_positions(q)
    frames = [SimCameraSource(sim_env, c).read() for c in ("ext1", "ext2")]
    seg = {
        c: sim_env.render(f"{c}_left", segmentation=True).segmentation.reshape(-1)
        for c in ("ext1", "ext2")
    }
    robot = list(sim_env.info.robot_bodies)
    raw = scene_points(frames, remove_robot=False)
    sp = scene_points(frames)
    on_robot = lambda s: np.array([np.isin(seg[c][s.pixel[s.camera == i]], robot).sum()  # noqa: E731
                                   for i, c in enumerate(("ext1", "ext2"))]).sum()  # fmt: skip
    assert on_robot(raw) > 100  # the arm is in view
    assert on_robot(sp) <= 0.05 * on_robot(raw), (on_robot(sp), on_robot(raw))  # measured 11 of 315
    assert all(n > 0 for n in sp.robot_pixels)
    # workspace crop and voxels: inside the box, at most one point per 1.5 cm voxel
    assert (sp.points[:, 2] >= -0.01).all() and (sp.points[:, 0] >= 0.15).all()
    vox = np.floor(sp.points / 0.015).astype(np.int64)
    assert len(np.unique(vox, axis=0)) == len(sp)
    # under a small budget the clicked object's neighbourhood is kept whole
    centres = np.stack([sim_env.object_pose(n)[:3] for n in sim_env.object_names()])
    near_all = np.linalg.norm(sp.points[:, None] - centres[None], axis=-1) < 0.05
    near = near_all[:, near_all.sum(0).argmax()]  # the best-seen object: the one a user clicks
    assert near.sum() > 5
    small = scene_points(frames, max_points=300, keep_near=sp.points[near], keep_radius=0.05)
    assert len(small) == 300 and small.kept_near.sum() >= near.sum()
    d = np.linalg.norm(small.points[:, None] - sp.points[near][None], axis=-1).min(0)
    assert (d < 1e-6).all()  # every clicked point is still there


@pytest.mark.slow
def test_pwkit_calibrate_a_realsense_recording(sim_env, tmp_path, capsys):
    pytest.importorskip(
        "pyrealsense2", reason="pyrealsense2 is not installed (pip install 'pwkit[realsense]')"
    )
    from pwkit.annotate import perturb_extrinsic
    from pwkit.cli import main
    from pwkit.sense import (
        RealSenseSource,
        calibration_poses,
        read_camera_file,
        record_realsense,
        sidecar_paths,
        sim_calibration_frames,
        write_camera_file,
    )

    truth = sim_env.extrinsic("ext2_left")
    guess = perturb_extrinsic(truth, translation_m=0.03, rotation_deg=3.0, rng=7)
    frames = sim_calibration_frames(sim_env, "ext2", calibration_poses(8, rng=7), T_cam_world=guess)
    for k, f in enumerate(frames):
        f.timestamp = 0.1 * k  # a recording needs distinct times
    rec = record_realsense(frames, tmp_path / "cal.db3")
    cam_file = sidecar_paths(rec)[0]
    np.testing.assert_allclose(read_camera_file(cam_file)["T_cam_world"], guess)  # the rough guess
    assert main(["calibrate", str(rec)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["written"] == str(cam_file) and len(out["frames_used"]) == 8
    with RealSenseSource(rec) as cam:  # the recording's source reads the new calibration
        assert_pose_close(cam.read().T_cam_world, truth)
    # --dry-run writes nothing; a bad source is one clear error
    write_camera_file(cam_file, T_cam_world=guess)
    assert main(["calibrate", str(rec), "--dry-run", "--iterations", "0"]) in (0, 1)
    np.testing.assert_allclose(read_camera_file(cam_file)["T_cam_world"], guess)
    capsys.readouterr()
    assert main(["calibrate", str(tmp_path / "nothing.db3")]) == 1
    assert "nothing.db3" in capsys.readouterr().err


@pytest.mark.slow
def test_model_observation_hides_the_robot_from_the_shipped_model(sim_env):
    from pathlib import Path

    from scipy.spatial import cKDTree

    import pwkit
    from pwkit.annotate import robot_points_world
    from pwkit.sense import SimCameraSource, calibration_poses, model_observation

    ckpt = (
        Path(__file__).resolve().parents[2]
        / "data/samples/checkpoints/tiny-droid-sim/model-last.pt"
    )
    if not ckpt.exists():
        pytest.skip(f"sample model {ckpt} missing")
    q = calibration_poses(1, rng=5)[0]
    sim_env.set_joint_positions(q)
    frames = [SimCameraSource(sim_env, c).read() for c in ("ext1", "ext2")]
    model = pwkit.load_model(str(ckpt))
    robot = cKDTree(robot_points_world(q[None], n=20000)[0])

    def near_robot(obs):
        """Fraction of the model's scene points within 1 cm of the robot surface."""
        return float(
            np.mean(robot.query(model.scene_from_observation(obs).points.numpy())[0] < 0.01)
        )

    raw = [
        {"rgb": f.rgb, "depth": f.depth, "intrinsic": f.K, "extrinsic": f.T_cam_world}
        for f in frames
    ]
    obs = model_observation(frames)
    assert near_robot(raw) > 0.02  # without removal the arm is part of the model's scene
    assert near_robot(obs) < 0.2 * near_robot(raw), (near_robot(obs), near_robot(raw))
    assert all(
        o["depth"].dtype == np.float32 and o["depth"].shape == f.depth.shape
        for o, f in zip(obs, frames, strict=True)
    )
