"""Cloth objects: building, rest stability, dragging with the closed gripper, segmentation of
flex pixels, the cloth centroid as its pose, and ground-truth flows that follow the cloth."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.errors import ConfigError
from pwkit.sim import CLOTH_PRESS_Z as PRESS_Z  # the tool-frame height that presses the cloth


def _topdown(u) -> np.ndarray:
    z = np.array([0.0, 0.0, -1.0])
    x = np.array([u[0], u[1], 0.0]) / np.hypot(u[0], u[1])
    return np.stack([x, np.cross(z, x), z], 1)


def _tcp(xy, z, u) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _topdown(u)
    T[:3, 3] = [xy[0], xy[1], z]
    return T


@pytest.fixture(scope="module")
def cloth_scene():
    from pwkit.sim import ObjectSpec, SceneSpec
    from pwkit.sim._scene import default_cameras

    cloth = ObjectSpec(
        "cloth", "cloth", (0.1, 0.1), (0.55, 0.0), 0.2, (0.2, 0.5, 0.8, 1.0), mass=0.05
    )
    return SceneSpec(objects=(cloth,), cameras=default_cameras(0))


@pytest.fixture(scope="module")
def cloth_env(cloth_scene):
    from pwkit.sim import TabletopEnv

    env = TabletopEnv(scene=cloth_scene)
    yield env
    env.close()


def _drag_targets(env, start, u, dist=0.10, frames=20, hold=6) -> np.ndarray:
    """Joint targets (T, 8): press at ``start`` and drag ``dist`` m along ``u`` at PRESS_Z."""
    u = np.asarray(u, dtype=np.float64) / np.linalg.norm(u)
    q, _ = env.solve_ik(_tcp(start, PRESS_Z, u))
    out = []
    for k in range(1, frames + 1):
        q, _ = env.solve_ik(_tcp(np.asarray(start) + u * dist * k / frames, PRESS_Z, u), q_init=q)
        out.append(np.r_[q, 0.8])
    return np.array(out + [out[-1]] * hold)


def _press(env, scene, start, u) -> None:
    """Reset and put the closed gripper on the cloth at ``start`` (as a task's setup does)."""
    env.reset(scene=scene)
    q, err = env.solve_ik(_tcp(start, PRESS_Z, u))
    assert err < 1e-3
    env.set_joint_positions(np.r_[q, 0.8])
    env.step(np.r_[q, 0.8], n_frames=8)


def test_cloth_builds(cloth_env, cloth_scene):
    from pwkit.sim._cloth import CLOTH_RADIUS, cloth_grid_shape, cloth_triangles

    env = cloth_env
    env.reset(scene=cloth_scene)
    nx, ny = cloth_grid_shape((0.1, 0.1))
    assert (nx, ny) == (6, 6)
    vb = env.info.cloth_vertex_bodies["cloth"]
    assert vb.shape == (36,) and len(set(vb.tolist())) == 36
    tris = cloth_triangles(env.model, "cloth")
    assert tris.shape == (2 * 5 * 5, 3) and tris.min() == 0 and tris.max() == 35
    V = env.cloth_vertices("cloth")
    assert np.allclose(V[:, 2], CLOTH_RADIUS, atol=1e-3)  # resting on the table
    # a 20 cm square, centred at xy and turned by the yaw
    c = V.mean(0)
    assert np.allclose(c[:2], (0.55, 0.0), atol=1e-4)
    d = (V[:, :2] - c[:2]) @ np.array([[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]])
    assert np.allclose(np.abs(d).max(0), 0.1, atol=1e-4)
    # object_pose: centroid, identity rotation; success works on it
    p = env.object_pose("cloth")
    assert np.allclose(p[:3], c) and np.allclose(p[3:], [0, 0, 0, 1])
    assert env.success("cloth", c + [0.02, 0, 0]) and not env.success("cloth", c + [0.05, 0, 0])
    assert env.info.object_bodies["cloth"] >= 0  # the static parent body


def test_cloth_spec_errors():
    from pwkit.sim import ObjectSpec

    with pytest.raises(ConfigError, match="cloth"):
        ObjectSpec("c", "cloth", (0.1, 0.1, 0.01), (0.5, 0.0))
    assert ObjectSpec("c", "cloth", (0.1, 0.05), (0.5, 0.0)).height < 0.01


@pytest.mark.parametrize("timestep", [1 / 600, 1 / 150])  # the scene's step; the oracle's
def test_cloth_is_stable_at_rest(cloth_env, cloth_scene, timestep):
    from pwkit.sim import import_mujoco

    mujoco = import_mujoco()
    env = cloth_env
    env.reset(scene=cloth_scene)
    env.model.opt.timestep = timestep
    V0 = env.cloth_vertices("cloth")
    for _ in range(int(round(2.0 / env.model.opt.timestep))):
        mujoco.mj_step(env.model, env.data)
    V1 = env.cloth_vertices("cloth")
    assert np.abs(V1 - V0).max() < 1e-4  # no drift over 2 s
    assert (
        np.abs(
            env.data.qvel[
                env.model.jnt_dofadr[env.model.body_jntadr[env.info.cloth_vertex_bodies["cloth"]]]
            ]
        ).max()
        < 1e-3
    )


@pytest.mark.parametrize("u", [(1.0, 0.0), (0.0, 1.0), (-0.6, 0.8)])
def test_pressed_gripper_drags_cloth(cloth_env, cloth_scene, u):
    env = cloth_env
    start = (0.55 - 0.05 * u[0], 0.0 - 0.05 * u[1])  # 5 cm behind the centre
    _press(env, cloth_scene, start, u)
    c0 = env.object_pose("cloth")[:3]
    env.apply_joint_targets(_drag_targets(env, start, u))
    c1 = env.object_pose("cloth")[:3]
    move = (c1 - c0)[:2]
    along = move @ np.asarray(u)
    assert along > 0.075, f"cloth moved only {along * 100:.1f} cm of a 10 cm drag"
    assert abs(move @ np.array([-u[1], u[0]])) < 0.02  # little sideways
    V = env.cloth_vertices("cloth")
    assert V[:, 2].max() < 0.04 and np.isfinite(V).all()


def test_flex_pixels_get_nearest_vertex_body(cloth_env, cloth_scene):
    from pwkit.geometry import project_points

    env = cloth_env
    env.reset(scene=cloth_scene)
    o = env.render("ext1_left", segmentation=True)
    vb = env.info.cloth_vertex_bodies["cloth"]
    on_cloth = np.isin(o.segmentation, vb)
    assert on_cloth.sum() > 500  # the cloth is seen and labelled by vertex bodies
    assert len(np.unique(o.segmentation[on_cloth])) > 25
    # the pixel at each inner vertex's projection carries that vertex's body (a border vertex's
    # pixel can fall on the table beside the cloth's edge)
    nx, ny = 6, 6
    ix, iy = np.divmod(np.arange(nx * ny), ny)
    inner = (ix > 0) & (ix < nx - 1) & (iy > 0) & (iy < ny - 1)
    V = env.cloth_vertices("cloth")[inner] + [0, 0, 0.003]  # top surface
    uv, _ = project_points(V, o.K, o.T_cam_world)
    ui, vi = np.rint(uv).astype(int).T
    assert (o.segmentation[vi, ui] == vb[inner]).mean() > 0.9


def test_observe_points_label_cloth_points(cloth_env, cloth_scene):
    from pwkit.tasks import observe_points

    env = cloth_env
    env.reset(scene=cloth_scene)
    pts, ids, _ = observe_points(env)
    vb = env.info.cloth_vertex_bodies["cloth"]
    cloth = np.isin(ids, vb)
    assert cloth.sum() > 100
    # each cloth point's body is (within a grid cell) its nearest vertex
    V = env.cloth_vertices("cloth")
    near = vb[np.argmin(((pts[cloth, None, :] - V[None]) ** 2).sum(-1), axis=1)]
    assert (near == ids[cloth]).mean() > 0.95


def test_mesh_binding_round_trip():
    from pwkit.sim._cloth import barycentric_on_mesh, mesh_points

    rng = np.random.default_rng(0)
    g = np.stack(
        np.meshgrid(np.linspace(0, 0.2, 5), np.linspace(0, 0.2, 5), indexing="ij"), -1
    ).reshape(-1, 2)
    V = np.c_[g, np.zeros(len(g))]
    tris = np.array([[i * 5 + j, (i + 1) * 5 + j, (i + 1) * 5 + j + 1] for i in range(4) for j in range(4)]
                    + [[i * 5 + j, (i + 1) * 5 + j + 1, i * 5 + j + 1] for i in range(4) for j in range(4)])  # fmt: skip
    P = np.c_[rng.uniform(0.01, 0.19, (50, 2)), rng.uniform(-0.003, 0.003, 50)]
    tri, w, h = barycentric_on_mesh(P, V, tris)
    p0, _ = mesh_points(V, tris, tri, w, h)
    assert np.abs(p0 - P).max() < 1e-9
    # a rigid motion of the mesh moves the points rigidly (normals included)
    a = 0.7
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([0.1, -0.2, 0.05])
    p1, n1 = mesh_points(V @ R.T + t, tris, tri, w, h)
    assert np.abs(p1 - (P @ R.T + t)).max() < 1e-9
    assert np.allclose(np.abs(n1 @ (R @ [0, 0, 1.0])), 1.0)


def test_gt_flow_follows_dragged_cloth(cloth_env, cloth_scene):
    """Tracks of cloth points at the last frame lie on the re-rendered cloth surface."""
    from pwkit.geometry import project_points
    from pwkit.sim import compute_tracks, record_episode

    env = cloth_env
    u = (1.0, 0.3)
    start = (0.50, -0.015)
    _press(env, cloth_scene, start, u)
    q_targets = _drag_targets(env, start, u, frames=16, hold=3)
    rec = record_episode(env, q_targets, cameras=("ext1_left",), rgb_frames=[0])
    T = rec.n_frames
    gt = compute_tracks(rec, "ext1_left", np.arange(T), voxel=0.005, max_points=None, rng=0)
    vb = env.info.cloth_vertex_bodies["cloth"]
    cloth = np.isin(gt.body, vb)
    assert cloth.sum() > 100
    disp = np.linalg.norm(gt.points[-1, cloth] - gt.points[0, cloth], axis=-1)
    assert np.median(disp) > 0.07  # the cloth really moved
    # project the last frame's cloth points into the last frame's depth
    uv, z = project_points(
        gt.points[-1, cloth], rec.K["ext1_left"], rec.T_cam_world["ext1_left"][-1]
    )
    H, W = rec.depth["ext1_left"].shape[1:]
    ui, vi = np.rint(uv).astype(int).T
    ok = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    d = rec.depth["ext1_left"][-1][vi[ok], ui[ok]]
    err = np.abs(d - z[ok])
    seen = err < 0.01  # not hidden by the gripper
    assert seen.mean() > 0.8
    # measured 1.3 mm; carrying each point rigidly with its nearest vertex body instead: 6.3 mm
    assert np.median(err[seen]) < 0.002, f"median depth error {np.median(err[seen]) * 1000:.1f} mm"
    assert gt.visibility[-1, cloth].mean() > 0.8
    # normals stay unit and point up-ish (the cloth lies flat)
    n = gt.normals[-1, cloth]
    assert (
        np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-6) and np.median(np.abs(n[:, 2])) > 0.9
    )


def test_cloth_drag_skill_moves_cloth_to_its_goal(cloth_env):
    from pwkit.sim import sample_scene, scene_with_cloth
    from pwkit.sim._skills import make_skill_plan

    env = cloth_env
    for seed in range(20):  # one cloth, clear of the loose objects kept; no drawer
        sc = scene_with_cloth(sample_scene(seed), rng=seed)
        cloth = sc.objects[-1]
        assert cloth.kind == "cloth" and all(o.kind in ("box", "cylinder") for o in sc.objects[:-1])
        assert all(
            np.linalg.norm(np.subtract(o.xy, cloth.xy)) > np.hypot(*cloth.size)
            for o in sc.objects[:-1]
        )
    scene = scene_with_cloth(sample_scene(5), rng=0)
    env.reset(scene=scene)
    plan = make_skill_plan(env, "cloth_drag", rng=1)
    assert plan.target == "cloth" and plan.ik_error < 0.01
    c0 = env.object_pose("cloth")[:3]
    env.apply_joint_targets(plan.q_targets)
    c1 = env.object_pose("cloth")[:3]
    assert np.linalg.norm(c1 - c0) > 0.05
    assert np.linalg.norm(c1 - plan.goal_xyz) < 0.025
    for o in scene.objects:  # the other objects were kept clear of the cloth: none moved much
        if o.kind not in ("cloth", "drawer"):
            assert np.linalg.norm(env.object_pose(o.name)[:2] - o.xy) < 0.01


def test_cloth_drag_clips_have_moving_cloth_points():
    from pwkit.data import keys as K
    from pwkit.sim import SampleConfig, generate_clips

    cfg = SampleConfig(
        clips=1, clips_per_scene=1, max_points=400, skill_weights=(("cloth_drag", 1.0),)
    )
    split, s = next(generate_clips(1, seed=0, config=cfg))
    flows = s[f"camera_0_{K.SCENE_FLOWS}"].astype(np.float32)  # (T, N, 3)
    moved = np.linalg.norm(flows[-1] - flows[0], axis=-1)
    assert (moved > 0.02).sum() > 20  # cloth points dragged along
    assert (moved < 0.002).mean() > 0.4  # the table stays
    assert np.isfinite(flows).all()
