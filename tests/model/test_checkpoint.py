"""Official checkpoint format: save / load round trip, safety, contracts, slim conversion."""

from __future__ import annotations

import argparse
import json
import pathlib

import pytest
import torch
from _model_testutil import assert_close

from pwkit.errors import FormatError
from pwkit.model import checkpoint as ckpt
from pwkit.model._pointworld import PointWorldModel


@pytest.fixture(scope="module")
def golden(load_golden):
    return load_golden("pointworld_tiny.pt"), load_golden("dinov3_tiny.pt")


@pytest.fixture(scope="module")
def model(golden):
    pw, dino = golden
    c = pw["config"]
    m = PointWorldModel(c["predictor_dim"], c["ptv3_arch"], c["domains"], ptv3_patch_size=32,
                        dinov3_config=dino["config"], shuffle_orders=False).eval()
    m.load_state_dict(pw["state_dict"])
    return m


@pytest.fixture(scope="module")
def saved(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("ck") / "model-best.pt"
    ckpt.save(path, model, batch_count=7, epoch_count=1, sample_count=14, exp_name="tiny")
    return path


def test_saved_file_follows_official_layout(saved, golden_dir):
    man = json.loads((golden_dir / "manifests" / "small-droid.json").read_text())
    raw = torch.load(saved, weights_only=False)
    assert list(raw) == man["checkpoint_top_level_keys"]
    assert raw["checkpoint_schema_version"] == man["checkpoint_schema_version"] == 1
    assert list(raw["model_contract"]) == list(man["model_contract"])
    for key, ref in man["model_contract"].items():
        assert type(raw["model_contract"][key]) is type(ref), key
    assert raw["data_contract"] == {"domains": ["droid"]}
    assert isinstance(raw["args"], argparse.Namespace)
    assert raw["args"].domains == ["droid"] and raw["args"].predictor_dim == 32
    assert set(raw["optimizer"]) == {"state", "param_groups"}
    n_trainable = sum(1 for p in raw["model"] if not p.startswith("scene_feature_encoder.scene_encoder.dinov3")
                      and p not in man["buffer_keys_in_state_dict"])
    assert len(raw["optimizer"]["param_groups"][0]["params"]) == n_trainable


def test_round_trip_is_exact(saved, model, golden):
    pw, _ = golden
    ck = ckpt.load(saved)
    assert ck.optimizer is None and ck.meta["batch_count"] == 7
    assert ckpt.load(saved, training=True).optimizer is not None
    m2 = ck.build_model()
    assert not m2.training
    with torch.no_grad():
        a, b = model(pw["batch"]), m2(pw["batch"])
    assert_close(b["pred"], a["pred"], 0.0, "pred")
    assert_close(b["pred"], pw["outputs"]["pred"], 1e-4, "pred vs golden")


def test_bf16_parameter_storage_loads_back_rounded(model, tmp_path):
    path = ckpt.save(tmp_path / "half.pt", model, param_dtype=torch.bfloat16)
    raw = torch.load(path, weights_only=False)["model"]
    names = {n for n, _ in model.named_parameters()}
    assert all(raw[k].dtype == (torch.bfloat16 if k in names else v.dtype) for k, v in model.state_dict().items())
    back = ckpt.load(path).build_model()
    for (k, v), w in zip(back.state_dict().items(), model.state_dict().values(), strict=True):
        assert v.dtype == w.dtype, k
        assert torch.equal(v, w.to(torch.bfloat16).to(w.dtype) if k in names else w), k


def test_legacy_contract_gets_camera_defaults(saved, tmp_path):
    raw = torch.load(saved, weights_only=False)
    raw["model_contract"] = {k: raw["model_contract"][k] for k in list(raw["model_contract"])[:8]}
    # what the release's arguments.parse_args leaves in args: a nested copy and a set
    raw["args"].og_args = argparse.Namespace(**vars(raw["args"]))
    raw["args"]._explicit_cli_dests = {"ptv3_size", "domains"}
    p = tmp_path / "legacy.pt"
    torch.save(raw, p)
    ck = ckpt.load(p)
    assert ck.args["_explicit_cli_dests"] == {"ptv3_size", "domains"}
    mc = ck.model_contract
    assert (mc["train_min_num_cameras"], mc["train_max_num_cameras"]) == (1, 3)
    assert (mc["eval_min_num_cameras"], mc["eval_max_num_cameras"]) == (2, 2)


def test_unsafe_pickle_is_refused(saved, tmp_path):
    raw = torch.load(saved, weights_only=False)
    raw["args"].log_dir = pathlib.PurePosixPath("/x")
    p = tmp_path / "unsafe.pt"
    torch.save(raw, p)
    with pytest.raises(FormatError, match="PurePosixPath"):
        ckpt.load(p)
    assert ckpt.load(p, extra_safe_globals=[pathlib.PurePosixPath]).args["log_dir"] == pathlib.PurePosixPath("/x")


def test_schema_and_key_mismatch_errors(saved, tmp_path):
    raw = torch.load(saved, weights_only=False)
    raw["checkpoint_schema_version"] = 2
    p = tmp_path / "v2.pt"
    torch.save(raw, p)
    with pytest.raises(FormatError, match="schema_version"):
        ckpt.load(p)
    ck = ckpt.load(saved)
    ck.state_dict.pop("robot_type_emb")
    ck.state_dict["bogus.weight"] = torch.zeros(1)
    with pytest.raises(FormatError, match=r"missing \(1\): robot_type_emb[\s\S]*unexpected \(1\): bogus.weight"):
        ck.build_model()


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_convert_to_safetensors(saved, tmp_path, dtype):
    from pwkit.cli import main

    assert main(["convert", str(saved), str(tmp_path / "slim"), "--dtype", dtype]) == 0
    slim = ckpt.load(tmp_path / "slim.safetensors")
    src = ckpt.load(saved)
    contract = json.loads((tmp_path / "slim.json").read_text())
    assert contract["model_contract"] == src.model_contract
    assert set(slim.state_dict) == set(src.state_dict)
    for k, v in src.state_dict.items():
        w = slim.state_dict[k]
        if dtype == "float32":
            assert torch.equal(v, w), k
        elif k.endswith(("bias_mask", "periods")) or "norm_" in k or k == "time_steps":
            assert w.dtype == torch.float32 and torch.equal(v, w), k
        else:
            assert w.dtype == torch.bfloat16 and torch.equal(v.to(torch.bfloat16), w), k
    slim.build_model()  # loads back into a float32 model
