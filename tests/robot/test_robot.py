"""pwkit.robot: FK against yourdfpy, mimic expansion, surface sampling, robot flows, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.errors import AssetError, ConfigError, ShapeError, UnknownNameError
from pwkit.robot import (
    ARM_JOINTS,
    PANDA_HOME,
    Embodiment,
    Mimic,
    franka_robotiq_2f85,
    render_point_depth,
    robot_mask,
)


@pytest.fixture(scope="module")
def emb():
    return franka_robotiq_2f85()


def random_q(emb, n, seed=0):
    lo, hi = emb.joint_limits
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, emb.num_joints))


def test_builtin_interface(emb):
    assert emb.joint_names == (*ARM_JOINTS, "finger_joint")
    assert emb.urdf_path.is_file()
    assert emb is franka_robotiq_2f85()  # cached
    assert emb.from_droid_gripper(1.0) == pytest.approx(0.725)
    assert emb.to_droid_gripper(emb.from_droid_gripper(0.4)) == pytest.approx(0.4)


def test_fk_matches_yourdfpy_on_every_link(emb):
    yourdfpy = pytest.importorskip("yourdfpy")
    urdf = yourdfpy.URDF.load(str(emb.urdf_path), load_meshes=False, build_scene_graph=True)
    assert tuple(urdf.actuated_joint_names) == emb.joint_names  # yourdfpy expands mimics itself
    qs = random_q(emb, 8, seed=1)
    ours = emb.fk(qs.astype(np.float64))
    worst = 0.0
    for i, q in enumerate(qs):
        urdf.update_cfg(q)
        for link in emb.link_names:
            ref = urdf.get_transform(frame_to=link, frame_from=urdf.base_link)
            worst = max(worst, float(np.abs(ours[link][i].numpy() - ref).max()))
    assert worst < 1e-5, f"max |T_ours - T_yourdfpy| = {worst:.2e}"


def test_tree_fk_matches_pytorch_kinematics(emb):
    q = torch.as_tensor(random_q(emb, 64, seed=2), dtype=torch.float32)
    a = emb.fk(q)
    b = emb.fk(q, backend="pytorch_kinematics")
    for link in emb.link_names:
        torch.testing.assert_close(a[link], b[link], atol=2e-6, rtol=0)


def test_fk_batched_shapes_and_devices(emb):
    q = torch.zeros(3, 5, 8)
    T = emb.fk(q, ["panda_link8"])
    assert T["panda_link8"].shape == (3, 5, 4, 4)
    T8 = emb.link_pose(np.array([*PANDA_HOME, 0.0]), "panda_link8")
    assert isinstance(T8, np.ndarray) and T8.shape == (4, 4)
    # DROID home: the flange sits ~0.31 m forward and ~0.59 m up
    np.testing.assert_allclose(T8[:3, 3], [0.307, 0.0, 0.590], atol=2e-3)


def test_mimic_expansion_follows_urdf_tags(emb):
    # the released URDF's own mimic tags (they agree with the release's expansion of finger_joint)
    expected = {
        "left_inner_knuckle_joint": 1.0,
        "left_inner_finger_joint": -1.0,
        "right_outer_knuckle_joint": -1.0,
        "right_inner_knuckle_joint": -1.0,
        "right_inner_finger_joint": 1.0,
    }
    assert {k: m.multiplier for k, m in emb.mimic.items()} == expected
    assert all(m.driver == "finger_joint" for m in emb.mimic.values())
    q = np.array([*PANDA_HOME, 0.5])
    full = emb.expand_joints(q)
    by_name = dict(zip(emb.all_joint_names, full, strict=True))
    for joint, mult in expected.items():
        assert by_name[joint] == pytest.approx(0.5 * mult)
    assert by_name["panda_joint4"] == pytest.approx(PANDA_HOME[3])


def test_gripper_closes_symmetrically_left_finger_at_plus_y(emb):
    def pads(g):
        q = np.array([*PANDA_HOME, g])
        T = emb.fk(q)
        T8inv = np.linalg.inv(T["panda_link8"].numpy())
        return [(T8inv @ T[f"{s}_inner_finger"].numpy())[:3, 3] for s in ("left", "right")]

    (l0, r0), (l1, r1) = pads(0.0), pads(0.725)
    assert l0[1] > 0.03 and r0[1] < -0.03  # open: ~4.5 cm each side, left at +y
    # mirror images in y to within a millimetre: the released URDF's left and right joint
    # origins differ by ~0.5 mm, and its mount turns the gripper 1.57 rad, not exactly pi/2
    np.testing.assert_allclose(l0 * [1, -1, 1], r0, atol=1e-3)
    np.testing.assert_allclose(l1 * [1, -1, 1], r1, atol=1e-3)
    assert 0 < l1[1] < l0[1] - 0.02  # closing brings the fingers together


def test_sample_surface_counts_links_and_normals(emb):
    s = emb.sample_surface(500, seed=3)
    assert len(s) == 500 and s.points.shape == (500, 3) and s.normals.shape == (500, 3)
    assert s.points.dtype == np.float32
    assert set(s.link_names) <= set(emb.gripper_links)
    assert not any(n.startswith("panda_") for n in s.link_names)  # no arm points
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=-1), 1.0, atol=1e-5)
    assert np.all(np.diff(s.link_index) >= 0)  # grouped by link
    # the base housing is by far the largest surface
    counts = np.bincount(s.link_index)
    assert s.link_names[int(np.argmax(counts))] == "robotiq_85_base_link"


def test_sample_surface_seed_reproducible(emb):
    a, b, c = emb.sample_surface(200, seed=7), emb.sample_surface(200, seed=7), emb.sample_surface(200, seed=8)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)
    g = emb.sample_surface(200, seed=np.random.default_rng(7))
    np.testing.assert_array_equal(g.points, emb.sample_surface(200, seed=np.random.default_rng(7)).points)


BOX_URDF = """\
<?xml version="1.0"?>
<robot name="box_bot">
  <link name="base"/>
  <link name="slider"><visual><geometry><box size="0.1 0.2 0.4"/></geometry></visual></link>
  <link name="paddle"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link>
  <link name="follower"/>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="slider"/><axis xyz="1 0 0"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="hinge" type="revolute">
    <parent link="slider"/><child link="paddle"/><axis xyz="0 0 1"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="copy" type="revolute">
    <parent link="paddle"/><child link="follower"/><axis xyz="0 1 0"/>
    <origin xyz="0.1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="hinge" multiplier="2" offset="0.1"/>
  </joint>
</robot>
"""


@pytest.fixture()
def box_bot(tmp_path):
    path = tmp_path / "box_bot.urdf"
    path.write_text(BOX_URDF)
    return Embodiment.from_urdf(path, gripper_links=["slider"])


def test_area_weighting_on_a_box(box_bot):
    s = box_bot.sample_surface(30000, seed=0)
    assert s.link_names == ("slider",)
    ax = np.abs(s.normals).argmax(-1)  # which face pair each point is on
    dims = np.array([0.1, 0.2, 0.4])
    face_area = np.array([dims[1] * dims[2], dims[0] * dims[2], dims[0] * dims[1]])
    frac = np.bincount(ax, minlength=3) / len(ax)
    np.testing.assert_allclose(frac, face_area / face_area.sum(), atol=0.01)
    # every point lies on the surface: one coordinate at the half extent
    on_face = np.abs(np.abs(s.points[np.arange(len(ax)), ax]) - dims[ax] / 2)
    assert on_face.max() < 1e-6
    # outward normals
    assert np.all(np.sign(s.points[np.arange(len(ax)), ax]) == np.sign(s.normals[np.arange(len(ax)), ax]))


def test_generic_urdf_prismatic_revolute_and_mimic(box_bot):
    assert box_bot.joint_names == ("slide", "hinge")
    assert box_bot.mimic["copy"] == Mimic("hinge", 2.0, 0.1)
    q = np.array([0.25, np.pi / 2])
    T = box_bot.fk(q)
    np.testing.assert_allclose(T["slider"][:3, 3].numpy(), [0.25, 0, 0.5], atol=1e-7)
    np.testing.assert_allclose(T["paddle"][:3, 3].numpy(), [0.55, 0, 0.5], atol=1e-7)
    np.testing.assert_allclose(T["paddle"][:3, 0].numpy(), [0, 1, 0], atol=1e-7)
    # the follower turns about y by 2 * hinge + 0.1
    R_rel = T["paddle"][:3, :3].numpy().T @ T["follower"][:3, :3].numpy()
    ang = 2 * np.pi / 2 + 0.1
    np.testing.assert_allclose(R_rel[[0, 2]][:, [0, 2]], [[np.cos(ang), np.sin(ang)], [-np.sin(ang), np.cos(ang)]], atol=1e-6)
    # an explicit mimic table overrides the URDF's
    emb2 = Embodiment.from_urdf(box_bot.urdf_path, mimic={})
    assert emb2.joint_names == ("slide", "hinge", "copy")


def test_robot_flows_match_a_naive_loop(emb):
    s = emb.sample_surface(300, seed=4)
    q = random_q(emb, 6, seed=5).reshape(2, 3, 8).astype(np.float32)
    pts, nrm = emb.robot_flows(q, samples=s)
    assert isinstance(pts, np.ndarray) and pts.shape == (2, 3, 300, 3) and nrm.shape == (2, 3, 300, 3)
    for b in range(2):
        for t in range(3):
            T = emb.fk(q[b, t])
            for i in range(0, 300, 17):
                Ti = T[s.link_names[s.link_index[i]]].numpy()
                np.testing.assert_allclose(pts[b, t, i], Ti[:3, :3] @ s.points[i] + Ti[:3, 3], atol=1e-6)
                np.testing.assert_allclose(nrm[b, t, i], Ti[:3, :3] @ s.normals[i], atol=1e-6)


def test_robot_flows_torch_float64_out_buffers_and_ungrouped_samples(emb):
    from pwkit.robot import SurfaceSamples

    s = emb.sample_surface(100, seed=6)
    q = torch.as_tensor(random_q(emb, 4, seed=7)).reshape(1, 4, 8)  # float64
    pts, nrm = emb.robot_flows(q, samples=s)
    assert pts.dtype == torch.float64
    buf = (torch.empty_like(pts), torch.empty_like(nrm))
    pts2, _ = emb.robot_flows(q, samples=s, out=buf)
    assert pts2 is buf[0]
    torch.testing.assert_close(pts2, pts)
    perm = np.random.default_rng(0).permutation(100)
    shuffled = SurfaceSamples(s.points[perm], s.normals[perm], s.link_index[perm], s.link_names)
    pts3, _ = emb.robot_flows(q, samples=shuffled)
    torch.testing.assert_close(pts3, pts[..., perm, :])


def test_bad_inputs_raise_clear_errors(emb, tmp_path):
    with pytest.raises(ShapeError, match=r"expected shape \(\.\.\., 8\)"):
        emb.fk(np.zeros(7))
    with pytest.raises(ShapeError):
        emb.robot_flows(np.zeros((2, 3, 9)))
    with pytest.raises(UnknownNameError, match="unknown link 'panda_link9'"):
        emb.fk(np.zeros(8), ["panda_link9"])
    with pytest.raises(UnknownNameError, match="mimic joint"):
        emb.joint_vector({"right_inner_finger_joint": 0.1})
    with pytest.raises(UnknownNameError, match="unknown joint 'elbow'"):
        emb.joint_vector({"elbow": 0.1})
    with pytest.raises(ConfigError, match="positive int"):
        emb.sample_surface(0)
    with pytest.raises(AssetError, match="URDF not found"):
        Embodiment.from_urdf(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'/>")
    with pytest.raises(AssetError, match="not valid XML"):
        Embodiment.from_urdf(bad)
    arm_only = tmp_path / "arm.urdf"
    arm_only.write_text(BOX_URDF)
    with pytest.raises(ConfigError, match="gripper_links"):
        Embodiment.from_urdf(arm_only).sample_surface(10)
    with pytest.raises(UnknownNameError, match="not a movable joint"):
        Embodiment.from_urdf(arm_only, mimic={"copy": Mimic("nope")})


def test_render_point_depth_and_mask():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    T = np.eye(4)
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 40), np.linspace(-0.05, 0.05, 40)), -1).reshape(-1, 2)
    near = np.concatenate([g, np.full((len(g), 1), 1.0)], 1)
    far = near.copy()
    far[:, 2] = 2.0
    far[:, :2] *= 2.0
    depth = render_point_depth(np.concatenate([far, near]), K, T, (48, 64))
    assert depth.shape == (48, 64)
    assert depth[23, 31] == pytest.approx(1.0)  # nearest point wins
    assert depth[0, 0] == 0.0
    mask = robot_mask(near, K, T, (48, 64), dilate_px=1)
    assert mask[23, 31] and not mask[0, 0]
    assert 90 < mask.sum() < 200  # ~10 x 10 pixels, plus the dilation ring
    occluder = np.zeros((48, 64))
    occluder[20:27, 28:35] = 0.5  # something in front of the robot
    m2 = robot_mask(near, K, T, (48, 64), dilate_px=1, scene_depth=occluder)
    assert not m2[23, 31] and m2.sum() < mask.sum()


def test_composed_gripper_against_official_droid_geometry(emb, load_golden):
    """The official implementation's gripper samples (golden pipeline.pt) lie on our surface.

    Measured: the arm FK matches to 1e-7 m; the gripper surfaces differ by a median 2 mm, the
    official fingertips reaching ~1 cm further (different Robotiq mesh set).
    """
    from scipy.spatial import cKDTree

    g = load_golden("pipeline.pt")
    raw, ref = g["raw_sample"], g["robot_surface_samples"]
    q = np.concatenate([raw["joint_positions"].numpy(), raw["gripper_positions"].numpy()[:, None]], 1)
    T8 = emb.link_pose(q.astype(np.float64), "panda_link8")
    np.testing.assert_allclose(T8[:, :3, 3], raw["gripper_pose"].numpy()[:, :3], atol=1e-6)
    pts, _ = emb.robot_flows(q.astype(np.float32), samples=emb.sample_surface(20000, seed=0))
    d = cKDTree(pts[0]).query(ref["robot_flows_presampled"][0].numpy())[0]
    assert np.median(d) < 0.004 and np.percentile(d, 95) < 0.012
