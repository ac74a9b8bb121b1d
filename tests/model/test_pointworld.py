"""Full PointWorld model parity (golden pointworld_tiny.pt) and release manifests."""

from __future__ import annotations

import json

import pytest
import torch
from _model_testutil import assert_close

from pwkit.model._pointworld import PointWorldModel, build_model

MANIFESTS = ["small-droid", "base-droid", "large-droid", "large-droid+behavior"]


@pytest.fixture(scope="module")
def golden(load_golden):
    return load_golden("pointworld_tiny.pt"), load_golden("dinov3_tiny.pt")


def tiny_model(golden, shuffle_orders=False) -> PointWorldModel:
    pw, dino = golden
    c = pw["config"]
    m = PointWorldModel(
        c["predictor_dim"], c["ptv3_arch"], c["domains"],
        scene_features_dim=c["scene_features_dim"], robot_features_dim=c["robot_features_dim"],
        ptv3_patch_size=c["ptv3_patch_size"], dinov3_config=dino["config"],
        norm_stats=pw["norm_stats_json"], shuffle_orders=shuffle_orders,
    ).eval()
    return m



def test_norm_buffers_from_json(golden):
    m = tiny_model(golden)
    for name, ref in golden[0]["norm_buffers"].items():
        assert_close(getattr(m, name), ref, 0.0, name)


def test_tiny_forward_parity(golden):
    pw, _ = golden
    m = tiny_model(golden)
    assert list(m.state_dict()) == list(pw["state_dict"])
    m.load_state_dict(pw["state_dict"], strict=True)
    with torch.no_grad():
        out = m(pw["batch"], training=False)
        enc, inter = m.encode_scene(pw["batch"], return_intermediates=True)
    for key, ref in pw["outputs"].items():
        assert_close(out[key], ref, 1e-4, key)
    ref = pw["intermediates"]
    assert_close(enc, ref["encoded_scene_features"], 1e-4, "encoded_scene_features")
    assert_close(inter["depth_grid"], ref["featurizer_depth_grid"], 1e-5, "depth_grid")
    assert_close(inter["depth_sampled"], ref["featurizer_depth_sampled"], 1e-5, "depth_sampled")
    assert_close(inter["feature_grid"], ref["featurizer_feature_grid"], 1e-5, "feature_grid")
    assert torch.equal(inter["valid_sample"], ref["featurizer_valid_sample"])
    # the encoded scene can be passed in (MPPI: encode once, roll out many trajectories)
    with torch.no_grad():
        out2 = m(pw["batch"], encoded_scene_feat0=enc)
    assert_close(out2["pred"], out["pred"], 1e-6, "pred with encoded scene")


def test_unknown_domain_is_rejected(golden):
    from pwkit.errors import UnknownNameError

    pw, _ = golden
    m = tiny_model(golden)
    batch = dict(pw["batch"], __domain__=["droid", "mars"])
    with pytest.raises(UnknownNameError, match="mars"):
        m(batch)


@pytest.mark.parametrize("name", MANIFESTS)
def test_manifest_matches_meta_build(golden_dir, name):
    man = json.loads((golden_dir / "manifests" / f"{name}.json").read_text())
    b = man["build"]
    model = build_model(b["ptv3_size"], b["predictor_dim"], ",".join(b["domains"]), device="meta")
    sd = model.state_dict()
    mine = [[k, list(v.shape), str(v.dtype).removeprefix("torch.")] for k, v in sd.items()]
    assert mine == man["state_dict"]
    assert len(sd) == man["num_state_dict_tensors"]
    assert sum(v.numel() for v in sd.values()) == man["num_state_dict_elements"]
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    assert trainable == man["optimizer_param_order"]
    assert [n for n, p in model.named_parameters() if not p.requires_grad] == man["frozen_parameter_keys"]
    assert sum(p.numel() for p in model.parameters() if p.requires_grad) == man["num_trainable_parameter_elements"]
    assert sorted(n for n, _ in model.named_buffers() if n in sd) == sorted(man["buffer_keys_in_state_dict"])
    nonpersistent = [n for n, _ in model.named_buffers() if n not in sd]
    assert nonpersistent == man["non_persistent_buffers_not_in_state_dict"]


def test_heads_without_missing_points_and_without_log_var(golden):
    """With every point present the heads read the backbone rows as views (the planning path);
    padding the same sample with absent points (the masked path) must not change its outputs,
    and ``with_log_var=False`` leaves ``pred`` unchanged and drops log_var / confidence."""
    pw, _ = golden
    m = tiny_model(golden)
    m.load_state_dict(pw["state_dict"], strict=True)
    b = pw["batch"]
    s_keep = b["scene_exists"][0, 0]
    r_keep = b["robot_exists"][0].all(0)
    full = {k: v[:1] if v.ndim else v for k, v in b.items() if isinstance(v, torch.Tensor)}
    full["__domain__"] = b["__domain__"][:1]
    for k in ("scene_flows", "scene_features", "scene_exists"):
        full[k] = full[k][:, :, s_keep]
    for k in ("robot_flows", "robot_features", "robot_exists"):
        full[k] = full[k][:, :, r_keep]
    full["scene_exists"] = torch.ones_like(full["scene_exists"])
    full["robot_exists"] = torch.ones_like(full["robot_exists"])
    padded = dict(full)
    for k in ("scene_flows", "scene_features", "scene_exists", "robot_flows", "robot_features", "robot_exists"):
        v = full[k]
        pad = v[:, :, :3].clone() * 0 + (0.5 if v.dtype != torch.bool else 0)
        padded[k] = torch.cat([v, pad.to(v.dtype)], 2)  # three absent points of each kind
    ns = full["scene_flows"].shape[2]
    with torch.no_grad():
        a = m(full)
        p = m(padded)
        lean = m(full, with_log_var=False)
    assert torch.equal(a["pred"], p["pred"][:, :, :ns])
    assert torch.equal(a["log_var"], p["log_var"][:, :, :ns])
    assert torch.equal(lean["pred"], a["pred"]) and torch.equal(lean["scene_flows"], a["scene_flows"])
    assert "log_var" not in lean and "confidence" not in lean
