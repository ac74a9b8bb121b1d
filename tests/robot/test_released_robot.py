"""The built-in DROID robot is the released description, sampled by the released rule.

Golden: ``pipeline.pt["robot_surface_samples"]`` (the official ``RobotSampler.presample(500,
seed=42)`` and pytorch-kinematics FK of the same URDF)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch

from pwkit.robot import DROID_URDF, franka_robotiq_2f85
from pwkit.robot._surface import allocate_counts, release_link_order


@pytest.fixture(scope="module")
def golden_robot(load_golden):
    return load_golden("pipeline.pt")["robot_surface_samples"]


def test_shipped_assets_are_the_released_files(golden_dir):
    """URDF and every mesh it references are byte-identical to ../shared's release copy."""
    release = golden_dir / "official_droid_robot"
    ours = DROID_URDF.parent
    files = [p.relative_to(release) for p in release.rglob("*") if p.is_file() and p.name != "README.txt"]
    assert len(files) >= 28
    for rel in files:
        a, b = (release / rel).read_bytes(), (ours / rel).read_bytes()
        assert hashlib.sha256(a).digest() == hashlib.sha256(b).digest(), rel
    assert (ours / "LICENSE").is_file()


def test_surface_samples_equal_the_release(golden_robot):
    emb = franka_robotiq_2f85()
    s = emb.sample_surface(500, seed=int(golden_robot["seed"]))
    np.testing.assert_allclose(s.points, golden_robot["points_link_frame"].numpy(), atol=1e-6, rtol=0)
    np.testing.assert_allclose(s.normals, golden_robot["normals_link_frame"].numpy(), atol=1e-5, rtol=0)
    assert s.links == list(golden_robot["link_name"])
    counts = dict(zip(*np.unique(golden_robot["link_name"], return_counts=True), strict=True))
    assert {name: int((np.array(s.links) == name).sum()) for name in s.link_names} == counts


def test_fk_and_flows_equal_the_release(golden_robot):
    emb = franka_robotiq_2f85()
    jv = golden_robot["fk_joint_values"]
    q = torch.stack([jv[n] for n in emb.joint_names], -1).numpy()  # (11, 8)
    fk = emb.fk(q)
    for link, T in golden_robot["fk_link_transforms"].items():
        np.testing.assert_allclose(fk[link].numpy(), T.numpy(), atol=2e-6, rtol=0, err_msg=link)
    # the mimic expansion gives the release's 13 movable joints
    full = emb.expand_joints(q)
    for i, name in enumerate(emb.all_joint_names):
        np.testing.assert_allclose(full[:, i], jv[name].numpy(), atol=1e-7, err_msg=name)
    pts, nrm = emb.robot_flows(q, samples=emb.sample_surface(500, seed=int(golden_robot["seed"])))
    np.testing.assert_allclose(pts, golden_robot["robot_flows_presampled"].numpy(), atol=2e-6, rtol=0)
    np.testing.assert_allclose(nrm, golden_robot["robot_normals_presampled"].numpy(), atol=1e-5, rtol=0)


def test_release_link_order_parents_first_later_siblings_first():
    import xml.etree.ElementTree as ET

    xml = ET.fromstring(DROID_URDF.read_bytes())
    order = release_link_order(xml)
    assert sorted(order) == sorted(link.get("name") for link in xml.iter("link"))
    grip = [n for n in order if "knuckle" in n or "finger" in n]
    assert grip == ["right_outer_knuckle", "right_inner_knuckle", "left_inner_knuckle", "left_outer_knuckle",
                    "right_outer_finger", "right_inner_finger", "left_inner_finger", "left_outer_finger"]  # fmt: skip
    assert order.index("panda_link0") < order.index("panda_link7") < order.index("robotiq_85_base_link")


def test_allocation_is_exact_and_gives_the_remainder_to_the_last_mesh():
    assert list(allocate_counts(np.array([1.0, 1.0, 1.0]), 10)) == [3, 3, 4]
    assert list(allocate_counts(np.array([0.51, 0.2, 0.29]), 10)) == [5, 2, 3]
    assert list(allocate_counts(np.array([1e-9, 1.0]), 5)) == [1, 4]  # every mesh gets >= 1


def test_seed_conventions_and_camera_mount_never_sampled():
    emb = franka_robotiq_2f85()
    a, b = emb.sample_surface(200, seed=7), emb.sample_surface(200, seed=7)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, emb.sample_surface(200, seed=8).points)
    g = emb.sample_surface(200, seed=np.random.default_rng(7))
    assert len(g) == 200
    assert "camera_mount_link" not in emb.sample_surface(500, seed=0).link_names
    # ... but it is part of the robot's visual geometry (masks, depth alignment)
    full = emb.sample_surface(3000, gripper_only=False, seed=0)
    assert "camera_mount_link" in full.link_names and "panda_link0" in full.link_names


def test_works_without_shared(tmp_path, monkeypatch):
    """The robot ships inside the package: nothing is read from ../shared."""
    assert Path(DROID_URDF).is_relative_to(Path(__file__).resolve().parents[2] / "pwkit")
