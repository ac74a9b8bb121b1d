"""Evaluation key names, baselines, and filtered metrics driven by a synthetic voxel file."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _tiny import TinyWorldModel, make_batch  # noqa: E402

from pwkit.train import evaluate, rigid_follow_outputs  # noqa: E402
from pwkit.train._confidence import (  # noqa: E402
    ConfidenceRecord,
    ExpertConfidenceFile,
    annotate_batches,
    scene_filter_mask,
    voxelize_world_points,
    write_expert_confidence,
)
from pwkit.train._losses import pointworld_loss, pred_exists_supervised_mask  # noqa: E402

PER_BATCH_KEYS = [
    "dynamics_loss", "total_loss", "l2/mean", "l2_moved/mean", "l2_static/mean",
    *[f"pred{s}/{a}" for s in ("", "_moved", "_static") for a in ("mean", "max", "min")],
    "uncertainty/mean", *[f"confidence/{a}" for a in ("mean", "std", "max", "min")],
    "l2_conf/mean", "l2_moved_conf/mean", "l2_static_conf/mean", "weights/mean", "weights/sum",
    "moved_percentage", "static_percentage", "supervised_percentage",
]


def _eval(model, batches, **kw):
    return evaluate(
        lambda b: model(b, training=False), batches, split="test", domains=model.domains,
        norm_mean=model.norm_stats_per_step_mean, norm_var=model.norm_stats_per_step_var, **kw,
    )


def test_eval_keys_follow_the_official_names(load_golden):
    golden_keys = set(load_golden("loss.pt")["case_a"]["log_dict"])
    assert golden_keys == set(PER_BATCH_KEYS) | {f"droid/{k}" for k in PER_BATCH_KEYS}
    model = TinyWorldModel()
    res = _eval(model, [make_batch(seed=s) for s in range(2)])
    for prefix in ("full_eval", "baseline_zero", "baseline_rigid"):
        for k in golden_keys:
            assert f"{prefix}/test/{k}" in res, f"{prefix}/test/{k}"
        for d in ("count", "std", "std_err", "min", "max"):
            assert f"{prefix}/test/l2_moved/{d}" in res
        assert res[f"{prefix}/test/l2_moved/count"] == 4
        assert res[f"{prefix}/test/_meta/total_sequences"] == 4
    assert "full_eval/test/pred/max/count" not in res  # no details for max/min metrics


def test_baselines_have_the_expected_errors():
    model = TinyWorldModel()
    batch = make_batch()
    res = _eval(model, [batch])
    pes = pred_exists_supervised_mask(batch)
    moved = batch["scene_moved_mask"] & pes
    zero_l2 = (batch["gt_scene_flows"] - batch["scene_flows"][:, :1]).norm(dim=-1)
    assert res["baseline_zero/test/l2_moved/mean"] == pytest.approx(zero_l2[moved].mean().item(), rel=1e-5)
    # pushed points follow the gripper 3 steps late: at the last step rigid beats zero motion
    rigid = rigid_follow_outputs(batch, model.norm_stats_per_step_mean, model.norm_stats_per_step_var, model.domains)
    rigid_l2 = (rigid["scene_flows"] - batch["gt_scene_flows"]).norm(dim=-1)
    last = moved[:, -1]
    assert rigid_l2[:, -1][last].mean() < 0.5 * zero_l2[:, -1][last].mean()
    assert res["baseline_rigid/test/l2_moved/mean"] == pytest.approx(rigid_l2[moved].mean().item(), rel=1e-5)
    near = rigid_follow_outputs(batch, model.norm_stats_per_step_mean, model.norm_stats_per_step_var, model.domains, radius=0.0)
    assert torch.count_nonzero(near["scene_relative"]) == 0


def test_filtered_metrics_honour_a_synthetic_voxel_file(tmp_path):
    batch = make_batch(B=2, N=48)
    B, T, N, _ = batch["scene_flows"].shape
    shift = torch.tensor([[0.1, -0.2, 0.3], [0.0, 0.05, -0.1]])
    batch["__shift_amount__"] = shift
    world = (batch["scene_flows"][:, 0] - shift[:, None]).numpy()
    drop = {0: [1, 2, 3, 30], 1: [0, 7]}  # sample -> points dropped at step 4 (and 0 at step 6)
    records = {}
    for b in range(B):
        vox = [np.empty((0, 3), np.int32) for _ in range(T)]
        vox[4] = voxelize_world_points(world[b, drop[b]], 0.015).astype(np.int32)
        if b == 0:
            vox[6] = voxelize_world_points(world[b, [0]], 0.015).astype(np.int32)
        records[batch["__key__"][b]] = ConfidenceRecord(vox, num_scene_points=N)
    path = write_expert_confidence(tmp_path / "test" / "expert_confidence-seed=42.h5", records, seed=42, split="test")

    with ExpertConfidenceFile(path, seed=42) as f:
        mask = scene_filter_mask(batch, f, duplicates="exact")
        assert torch.equal(mask, scene_filter_mask(batch, f))  # sets are small: same as the release rule
    want = batch["scene_exists"].clone()
    for b, pts in drop.items():
        same_voxel = np.isin(
            np.floor(world[b] / 0.015).astype(np.int64).view([("", np.int64)] * 3).ravel(),
            np.floor(world[b, pts] / 0.015).astype(np.int64).view([("", np.int64)] * 3).ravel(),
        )
        want[b, 4, torch.from_numpy(same_voxel)] = False
    want[0, 6, 0] = False
    assert torch.equal(mask, want)

    model = TinyWorldModel()
    out = model(batch, training=False)
    filtered = dict(batch, scene_filter_mask=mask, confidence_seed=torch.full((B,), 42))
    res = pointworld_loss(out, filtered, model.norm_stats_per_step_mean, model.norm_stats_per_step_var, domains=["droid"], seed=42)
    l2 = (out["scene_flows"] - batch["gt_scene_flows"]).norm(dim=-1)
    keep = mask & pred_exists_supervised_mask(batch)
    assert res.log_dict["filtered_l2/mean"] == pytest.approx(l2[keep].mean().item(), rel=1e-6)
    assert res.log_dict["filtered_l2/mean"] != pytest.approx(res.log_dict["l2/mean"], rel=1e-9)

    with ExpertConfidenceFile(path, seed=42) as f:
        ev = _eval(model, [batch], confidence_file=f, seed=42)
    assert ev["full_eval/test/filtered_l2/mean"] == pytest.approx(l2[keep].mean().item(), rel=1e-6)
    assert ev["full_eval/test/_meta/confidence/kept_predictions"] == int(keep.sum())
    with pytest.raises(ValueError, match="seed"):
        ExpertConfidenceFile(path, seed=7)
    with ExpertConfidenceFile(path) as f, pytest.raises(KeyError, match="no low-confidence voxels"):
        scene_filter_mask(dict(batch, __key__=["nope", "nope2"]), f)


def test_annotation_from_an_uncertainty_model_roundtrips(tmp_path):
    model = TinyWorldModel()
    batches = [make_batch(seed=s) for s in range(2)]
    recs = annotate_batches(lambda b: model(b, training=False), batches)
    assert len(recs) == 4
    path = write_expert_confidence(tmp_path / "c.h5", recs, seed=42, split="test")
    with ExpertConfidenceFile(path) as f:
        for key, rec in recs.items():
            got = f.record(key)
            assert got.num_low_voxels == rec.num_low_voxels
            for a, b in zip(got.voxels, rec.voxels, strict=True):
                np.testing.assert_array_equal(a, b)
        m = scene_filter_mask(batches[0], f)
    keep = m & pred_exists_supervised_mask(batches[0])
    frac = keep.sum() / pred_exists_supervised_mask(batches[0]).sum()
    assert 0.3 < float(frac) < 1.0
