"""Ground-truth tracks: reprojection at frame 0, rigid transport, depth-test visibility."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def lift_recording(env, simple_scene):
    from pwkit.sim import make_skill_plan, record_episode

    env.reset(scene=simple_scene)
    plan = make_skill_plan(env, "grasp_lift", 0, target="box")
    return record_episode(env, plan.q_targets, rgb_frames=[0, 36])


def test_tracks_reproject_onto_their_pixels(lift_recording):
    from pwkit.sim import compute_tracks

    rec = lift_recording
    frames = np.arange(0, 21, 2)
    gt = compute_tracks(rec, "ext1_left", frames, voxel=0.0, max_points=None, rng=0)
    K, E = rec.K["ext1_left"], rec.T_cam_world["ext1_left"][0]
    pc = gt.points[0] @ E[:3, :3].T + E[:3, 3]
    # The ray through each pixel centre, scaled to the rendered depth, is the track point.
    u, v = gt.pixels[:, 0].astype(float), gt.pixels[:, 1].astype(float)
    z = rec.depth["ext1_left"][0][gt.pixels[:, 1], gt.pixels[:, 0]].astype(np.float64)
    ray = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    err = np.linalg.norm(pc - ray, axis=1)
    assert err.max() < 1e-5, f"max reprojection error {err.max():.2e} m"
    uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
    assert np.abs(uv - gt.pixels).max() < 1e-6
    assert gt.visibility[0].all() and gt.depth_valid[0].all()
    assert len(gt.body) > 10000  # every valid non-robot pixel
    assert not np.isin(gt.body, rec.robot_bodies).any()


def test_rendered_depth_matches_geometry(lift_recording, env):
    from pwkit.sim import compute_tracks

    rec = lift_recording
    gt = compute_tracks(rec, "ext2_left", [0], voxel=0.0, max_points=None, rng=0)
    table = env.model.body("table").id
    z = gt.points[0][gt.body == table][:, 2]
    assert np.abs(z).max() < 2e-3, "table-top points must lie on z = 0"


def test_tracks_follow_the_lifted_box(lift_recording, env):
    from pwkit.sim import compute_tracks

    rec = lift_recording
    frames = np.arange(36, 57, 2)  # grasped at ~38, lifted by ~53
    gt = compute_tracks(rec, "ext1_left", frames, voxel=0.01, rng=0)
    box = env.info.object_bodies["box"]
    on_box = gt.body == box
    assert on_box.sum() > 5
    T0 = rec.body_poses[frames[0]][box]
    T1 = rec.body_poses[frames[-1]][box]
    p0 = gt.points[0][on_box]
    expect = (T1 @ np.linalg.inv(T0) @ np.c_[p0, np.ones(len(p0))].T).T[:, :3]
    assert np.abs(gt.points[-1][on_box] - expect).max() < 1e-9
    rise = gt.points[-1][on_box, 2].mean() - p0[:, 2].mean()
    assert rise > 0.03
    static = gt.body == env.model.body("table").id
    assert np.abs(gt.points[-1][static] - gt.points[0][static]).max() == 0.0


def test_visibility_flips_under_occlusion(fresh_env):
    """An occluder teleported between camera and box hides the box's tracks, then reveals them."""
    from pwkit.sim import compute_tracks, record_episode

    env = fresh_env
    hold = np.tile(env.joint_positions(), (4, 1))
    box = env.object_pose("box")[:3]
    cam = np.linalg.inv(env.extrinsic("ext1_left"))[:3, 3]
    qadr = env.info.object_qpos["can"]
    home = env.data.qpos[qadr:qadr + 7].copy()
    mid = cam + 0.35 * (box - cam)

    def move(env, t):
        import mujoco

        if t in (1, 2):
            env.data.qpos[qadr:qadr + 3] = mid
        elif t == 3:
            env.data.qpos[qadr:qadr + 7] = home
        env.data.qvel[:] = 0
        mujoco.mj_forward(env.model, env.data)

    rec = record_episode(env, hold, rgb_frames=[0], before_frame=move)
    gt = compute_tracks(rec, "ext1_left", [0, 1, 2, 3], voxel=0.005, rng=0)
    on_box = gt.body == env.info.object_bodies["box"]
    table = gt.body == env.model.body("table").id
    assert on_box.sum() > 5
    assert gt.visibility[0, on_box].all()
    assert gt.visibility[1, on_box].mean() < 0.05, "occluded box tracks must be invisible"
    assert gt.visibility[3, on_box].mean() > 0.9, "visible again once the occluder is gone"
    assert gt.visibility[1, table].mean() > 0.7  # most of the table stays visible
    assert gt.depth_valid[1, on_box].all()  # depth exists there (of the occluder)


def test_clip_matches_released_schema(lift_recording):
    from pwkit.sim import build_clips

    rec = lift_recording
    (clip,) = build_clips(rec, [0], uuid="00000000-0000-4000-8000-000000000000", rng=0,
                          max_points=500)
    assert clip["__key__"] == "00000000-0000-4000-8000-000000000000-0:20"
    want = {
        "scene_flows": (np.float16, (11, 500, 3)), "scene_colors": (np.uint8, (11, 500, 3)),
        "scene_normals": (np.int8, (11, 500, 3)), "scene_visibility": (np.bool_, (11, 500)),
        "scene_depth_valid_mask": (np.bool_, (11, 500)), "initial_rgb": (np.uint8, (180, 320, 3)),
        "initial_depth": (np.uint16, (180, 320)), "intrinsic": (np.float32, (3, 3)),
        "extrinsic": (np.float32, (4, 4)),
    }
    for i in (0, 1):
        for k, (dt, shape) in want.items():
            a = clip[f"camera_{i}_{k}"]
            assert a.dtype == dt and a.shape == shape, (i, k, a.dtype, a.shape)
    assert clip["joint_positions"].shape == (11, 7) and clip["joint_positions"].dtype == np.float32
    assert clip["gripper_positions"].shape == (11,)
    assert clip["gripper_open"].dtype == np.bool_ and clip["gripper_open"].shape == (11, 1)
    np.testing.assert_array_equal(clip["gripper_open"][:, 0], clip["gripper_positions"] < 0.1)
    assert clip["gripper_pose"].shape == (11, 7)
    n = np.linalg.norm(clip["camera_0_scene_normals"].astype(float) / 127, axis=-1)
    assert np.abs(n - 1).max() < 0.02
    pytest.importorskip("pwkit.data")
    from pwkit.data import validate_sample

    assert validate_sample(clip) == "droid"
