"""The closed-loop environment API: reset, observe, cameras, poses, success, errors."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.errors import ConfigError, ShapeError, UnknownNameError


def test_backend_reported():
    from pwkit.sim import render_backend

    assert render_backend() in ("egl", "osmesa", "glfw")


def test_sample_scene_is_seeded():
    from pwkit.sim import sample_scene

    a, b, c = sample_scene(7), sample_scene(7), sample_scene(8)
    assert a == b
    assert a != c
    assert all(o.xy[0] > 0.3 for o in a.objects)


def test_observe_shapes_and_camera_model(fresh_env):
    env = fresh_env
    obs = env.observe(["ext1_left", "ext2_left", "wrist_left"], segmentation=True)
    for o in obs.values():
        assert o.rgb.shape == (180, 320, 3) and o.rgb.dtype == np.uint8
        assert o.depth.shape == (180, 320) and o.depth.dtype == np.float32
        assert o.K.shape == (3, 3) and o.T_cam_world.shape == (4, 4)
        assert np.allclose(o.T_cam_world[:3, :3] @ o.T_cam_world[:3, :3].T, np.eye(3), atol=1e-9)
    # The box centre projects onto pixels segmented as the box, at the right depth.
    o = obs["ext1_left"]
    top = env.object_pose("box")[:3] + [0, 0, 0.03]
    pc = o.T_cam_world[:3, :3] @ top + o.T_cam_world[:3, 3]
    u, v = (o.K @ pc)[:2] / pc[2]
    ui, vi = int(round(u)), int(round(v + 1))  # a pixel just below the top edge centre
    assert o.segmentation[vi, ui] == env.info.object_bodies["box"]
    assert abs(o.depth[vi, ui] - pc[2]) < 0.03


def test_stereo_pair_is_rectified(fresh_env):
    env = fresh_env
    L, R = env.extrinsic("ext1_left"), env.extrinsic("ext1_right")
    assert np.allclose(L[:3, :3], R[:3, :3], atol=1e-9)
    T_l_r = L @ np.linalg.inv(R)
    assert np.allclose(T_l_r[:3, 3], [0.12, 0, 0], atol=1e-9)


def test_object_poses_and_success(fresh_env):
    env = fresh_env
    p = env.object_pose("box")
    assert p.shape == (7,) and abs(np.linalg.norm(p[3:]) - 1) < 1e-9
    assert env.success("box", p[:3] + [0.02, 0, 0])
    assert not env.success("box", p[:3] + [0.04, 0, 0])
    assert set(env.object_poses()) == {"box", "can"}


def test_errors_name_the_problem(fresh_env):
    env = fresh_env
    with pytest.raises(UnknownNameError, match="'nope'"):
        env.object_pose("nope")
    with pytest.raises(UnknownNameError, match="ext1_left"):
        env.render("ext9_left")
    with pytest.raises(ShapeError, match=r"\(8,\)"):
        env.step(np.zeros(7))
    with pytest.raises(ShapeError, match="goal_xyz"):
        env.success("box", [0, 0])
    from pwkit.sim import ObjectSpec

    with pytest.raises(ConfigError, match="cone"):
        ObjectSpec("x", "cone", (0.1,), (0.5, 0))


def test_ik_reaches_target(fresh_env):
    env = fresh_env
    T = env.tcp_pose()
    T[:3, 3] += [0.05, -0.08, -0.1]
    q, err = env.solve_ik(T)
    assert err < 1e-3
    env.step(np.r_[q, 0.0], n_frames=20)
    assert np.linalg.norm(env.tcp_pose()[:3, 3] - T[:3, 3]) < 0.005


def test_state_round_trip_branches_rollouts(fresh_env):
    env = fresh_env
    st = env.get_state()
    q = env.joint_positions()
    q_goal = q + np.r_[0.2, 0.1, 0, 0, 0, 0, 0, 0]
    env.step(q_goal, n_frames=5)
    a = env.joint_positions()
    env.set_state(st)
    np.testing.assert_array_equal(env.joint_positions(), q)
    env.step(q_goal, n_frames=5)
    np.testing.assert_allclose(env.joint_positions(), a, atol=1e-12)
    rs = env.robot_state()
    assert rs["joint_positions"].shape == (7,) and rs["T_world_link8"].shape == (4, 4)
    with pytest.raises(ShapeError, match="get_state"):
        env.set_state(st[:-1])


def test_make_env_presets():
    from pwkit.sim import PRESETS, make_env

    assert "tabletop" in PRESETS
    with pytest.raises(UnknownNameError, match="'nope'.*tabletop"):
        make_env("nope")
    with make_env("tabletop_drawer", seed=1) as e:
        assert e.drawer_opening() is not None
