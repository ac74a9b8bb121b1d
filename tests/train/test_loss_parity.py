"""Loss, metrics and expert-confidence filtering against the official golden values (loss.pt)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pwkit.train._confidence import (
    ConfidenceRecord,
    ExpertConfidenceFile,
    annotate_sample,
    confidence_file_path,
    scene_filter_mask,
    write_expert_confidence,
)
from pwkit.train._losses import LossConfig, pointworld_loss, prepare_log_var


def _run(case, batch=None, **kw):
    nb = case["norm_buffers"]
    return pointworld_loss(
        case["outputs"],
        case["batch"] if batch is None else batch,
        nb["norm_stats_per_step_mean"],
        nb["norm_stats_per_step_var"],
        domains=case["args"]["domains"],
        domain_indices=torch.tensor(case["domain_indices"]),
        **kw,
    )


def _assert_close(a: torch.Tensor, b: torch.Tensor, atol: float, name: str) -> None:
    assert a.shape == b.shape, f"{name}: shape {tuple(a.shape)} != {tuple(b.shape)}"
    diff = (a.double() - b.double()).abs()
    worst = int(diff.argmax())
    assert diff.max() <= atol, f"{name}: max diff {diff.max().item():.3g} at flat index {worst}, shape {tuple(a.shape)}"


def _assert_dict_close(got: dict, want: dict, rtol: float = 1e-5) -> None:
    assert set(got) == set(want), f"keys differ: extra {set(got) - set(want)}, missing {set(want) - set(got)}"
    for k, v in want.items():
        g = got[k]
        if math.isnan(v):
            assert math.isnan(g), k
        else:
            assert abs(g - v) <= rtol * max(abs(v), 1e-6), f"{k}: {g} != {v}"


@pytest.mark.parametrize("name", ["case_a", "case_b"])
def test_loss_terms_and_metrics_match_golden(load_golden, name):
    case = load_golden("loss.pt")[name]
    res = _run(case)
    assert abs(res.total_loss.item() / case["total_loss"] - 1) < 1e-5
    for key, want in case["terms"].items():
        if key == "total_loss_recomputed":
            continue
        got = res.per_point_loss.detach() if key == "per_point_loss" else res.terms[key]
        if want.dtype == torch.bool:
            assert torch.equal(got, want), key
        else:
            _assert_close(got, want, 1e-5 * max(1.0, want.abs().max().item()) if key == "per_point_loss" else 1e-5, key)
    _assert_dict_close(res.log_dict, case["log_dict"])


def test_sim_domain_constant_log_variance(load_golden):
    case = load_golden("loss.pt")["case_b"]
    res = _run(case)
    assert res.sim_logvar_constant == pytest.approx(case["sim_logvar_constant"], rel=1e-6)
    lv_all_sim, const = prepare_log_var(case["outputs"]["log_var"], ["behavior"] * 3)
    assert const == pytest.approx(case["sim_logvar_constant_if_all_behavior"], rel=1e-9)
    _assert_close(lv_all_sim, case["log_var_prepared_if_all_behavior"], 1e-6, "all-behavior log_var")


def test_log_variance_clamps_are_hit(load_golden):
    case = load_golden("loss.pt")["case_b"]
    lv, _ = prepare_log_var(case["outputs"]["log_var"], case["batch"]["__domain__"])
    cfg = LossConfig()
    assert lv.min().item() == pytest.approx(cfg.log_var_min) and lv.max().item() == pytest.approx(cfg.log_var_max)


def _golden_records(case) -> dict[str, ConfidenceRecord]:
    out = {}
    for key, g in case["expert_confidence_file"]["groups"].items():
        a = g["attrs"]
        vox = [g["low_confidence_voxels"][f"t{t:03d}"].numpy() for t in range(a["num_timesteps"])]
        out[key] = ConfidenceRecord(vox, a["grid_size"], a["confidence_keep_frac"], a["confidence_threshold"], a["num_scene_points"])
    return out


def test_expert_confidence_file_roundtrip_and_filter_mask(load_golden, tmp_path):
    case = load_golden("loss.pt")["case_a"]
    path = write_expert_confidence(confidence_file_path(tmp_path, "test", 42), _golden_records(case), seed=42, split="test")
    assert path.name == "expert_confidence-seed=42.h5"
    with ExpertConfidenceFile(path, seed=42) as f:
        assert f.split == "test" and f.keys() == sorted(case["batch"]["__key__"])
        for key, g in case["expert_confidence_file"]["groups"].items():
            rec = f.record(key)
            assert rec.attrs["mask_version"] == 3 and rec.attrs["aggregation"] == "per_timestep"
            assert rec.num_low_voxels == g["attrs"]["num_low_voxels"]
        mask = scene_filter_mask(case["batch"], f)
    assert torch.equal(mask, case["scene_filter_mask"])

    batch = dict(case["batch"], scene_filter_mask=mask, confidence_seed=torch.full((2,), 42))
    res = _run(case, batch, seed=42)
    _assert_dict_close(res.log_dict, case["log_dict_with_filter"])
    assert res.total_loss.item() == pytest.approx(case["total_loss_with_filter"], rel=1e-6)
    with pytest.raises(ValueError, match="confidence_seed"):
        _run(case, batch, seed=7)
    assert "filtered_l2/mean" not in _run(case, batch, training=True).log_dict


def test_annotation_rule_reproduces_golden_voxels(load_golden):
    case = load_golden("loss.pt")["case_a"]
    b = case["batch"]
    for i, (key, g) in enumerate(case["expert_confidence_file"]["groups"].items()):
        rec = annotate_sample(
            case["outputs"]["confidence"][i].numpy(), b["scene_flows"][i].numpy(),
            b["__shift_amount__"][i].numpy(), b["scene_exists"][i].numpy(),
        )
        assert rec.num_scene_points == g["attrs"]["num_scene_points"]
        assert rec.confidence_threshold == pytest.approx(g["attrs"]["confidence_threshold"], abs=1e-6)
        for t in range(11):
            np.testing.assert_array_equal(rec.voxels[t], g["low_confidence_voxels"][f"t{t:03d}"].numpy(), err_msg=f"{key} t{t}")
