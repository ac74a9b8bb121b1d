"""Collate (exists masks, camera padding, point weights) and norm-stats layout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pwkit.data import NormStats, collate, compute_norm_stats, load_norm_stats, save_norm_stats
from pwkit.errors import ShapeError


def _uncollate(batch: dict) -> list[dict]:
    B = batch["scene_exists"].shape[0]
    out = []
    for b in range(B):
        ns = int(batch["scene_exists"][b, 0].sum())
        nr = int(batch["robot_exists"][b, 0].sum())
        s = {}
        for k, v in batch.items():
            if k in ("scene_exists", "robot_exists", "point_weights", "weights_norm") or k.endswith("_exists"):
                continue
            v = v[b]
            if isinstance(v, torch.Tensor) and v.ndim >= 2 and "scene" in k and v.shape[1] == batch["scene_exists"].shape[2]:
                v = v[:, :ns]
            elif isinstance(v, torch.Tensor) and v.ndim >= 2 and "robot" in k and v.shape[1] == batch["robot_exists"].shape[2]:
                v = v[:, :nr]
            s[k] = v
        out.append(s)
    return out


def test_collate_reproduces_official_batch(load_golden):
    ref = load_golden("pointworld_tiny.pt")["batch"]
    got = collate(_uncollate(ref))
    assert set(got) == set(ref)
    for k, v in ref.items():
        if isinstance(v, torch.Tensor):
            assert got[k].shape == v.shape and got[k].dtype == v.dtype, k
            assert torch.allclose(got[k].float(), v.float(), atol=1e-7, rtol=1e-6), k
        else:
            assert got[k] == v, k


def test_collate_pipeline_sample(golden_pipeline, golden_raw):
    from pwkit.data import PipelineConfig, prepare_sample

    var = golden_pipeline["variants"]["default_max_scene_points_12000"]
    rec = var["record"]
    out = prepare_sample(
        golden_raw, train=False, seed=42, domains=["droid"],
        robot_surface=(rec["robot_flows_presampled"].numpy(), rec["robot_normals_presampled"].numpy()),
        voxel_indices=(rec["grid_sample_scene_indices"].numpy(), rec["grid_sample_robot_indices"].numpy()),
        config=PipelineConfig(),
    )  # fmt: skip
    got = collate([out])
    for k, v in var["collated"].items():
        assert got[k].shape == v.shape and got[k].dtype == v.dtype, k
        assert torch.allclose(got[k].float(), v.float(), atol=1e-7, rtol=1e-5), k


def test_collate_mixed_cameras_and_sizes():
    def fake(ns, ncam):
        T = 11
        s = {
            "scene_flows": torch.randn(T, ns, 3), "scene_features": torch.randn(1, ns, 31),
            "robot_flows": torch.randn(T, 5, 3), "robot_features": torch.randn(T, 5, 16),
            "scene_selector_gt": torch.rand(T, ns), "scene_context_mask": torch.zeros(T, ns, 1),
            "scene_supervised_mask": torch.ones(T, ns, dtype=torch.bool), "__key__": f"k{ns}",
        }  # fmt: skip
        for c in range(ncam):
            s[f"cam{c}_initial_rgb"] = torch.ones(180, 320, 3, dtype=torch.uint8)
            s[f"cam{c}_initial_depth"] = torch.ones(180, 320)
            s[f"cam{c}_intrinsic"] = torch.eye(3)
            s[f"cam{c}_extrinsic"] = torch.eye(4)
        return s

    b = collate([fake(7, 1), fake(4, 3)])
    assert b["scene_flows"].shape == (2, 11, 7, 3) and b["scene_features"].shape == (2, 1, 7, 31)
    assert b["scene_exists"][1, :, 4:].sum() == 0 and b["scene_exists"][1, :, :4].all()
    assert b["cam2_exists"].tolist() == [False, True] and b["cam0_exists"].tolist() == [True, True]
    assert b["cam2_initial_rgb"][0].sum() == 0
    assert torch.isclose(b["point_weights"].sum(), torch.tensor(1.0))
    assert b["point_weights"][1, :, 4:].sum() == 0
    assert b["__key__"] == ["k7", "k4"]
    bad = fake(4, 1)
    bad["robot_features"] = torch.randn(11, 5, 17)
    with pytest.raises(ShapeError, match="robot_features"):
        collate([fake(7, 1), bad])


def test_norm_stats_official_layout_roundtrip(load_golden, tmp_path):
    tiny = load_golden("pointworld_tiny.pt")
    ns = NormStats.from_json(tiny["norm_stats_json"])
    assert ns.domains == ["droid"]
    assert ns.robot_mean["droid"].shape == (16,) and ns.scene_mean["droid"].shape == (31,)
    assert ns.step_mean["droid"].shape == (11, 3)
    bufs = ns.buffers(["droid"])
    ref = tiny["norm_buffers"]
    names = ["norm_stats_per_step_mean", "norm_stats_per_step_var", "robot_norm_mean", "robot_norm_var",
             "scene_norm_mean", "scene_norm_var"]  # fmt: skip
    for name, t in zip(names, bufs, strict=True):
        assert torch.allclose(t, ref[name], rtol=1e-6, atol=0), name
    p = save_norm_stats(ns, tmp_path / "stats")
    assert p.name == "norm_stats.json"
    assert json.loads(p.read_text()) == json.loads(json.dumps(tiny["norm_stats_json"]))
    back = load_norm_stats(tmp_path / "stats")
    np.testing.assert_array_equal(back.scene_var["droid"], ns.scene_var["droid"])


def test_compute_norm_stats_on_batch(load_golden):
    batch = load_golden("pointworld_tiny.pt")["batch"]
    ns = compute_norm_stats([batch])
    rf = batch["robot_features"][batch["robot_exists"]].double().numpy()
    np.testing.assert_allclose(ns.robot_mean["droid"], rf.mean(0), atol=1e-9)
    np.testing.assert_allclose(ns.robot_var["droid"], rf.var(0), atol=1e-9)
    np.testing.assert_allclose(ns.step_mean["droid"][0], 0.0)
    assert ns.to_json()["per_timestep_statistics"]["droid"]["gt_scene_flows_relative"]["timestep_10"]["variance"][1] > 0
