"""Parity of `prepare_sample` (eval path) with the official pipeline (golden pipeline.pt)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pwkit.data import PipelineConfig, prepare_sample

VARIANTS = ["default_max_scene_points_12000", "max_scene_points_600"]


def _run(golden_pipeline, golden_raw, variant, *, replay_voxels: bool = False, ties: str = "official",
         inject_robot: bool = False):
    """The eval pipeline on the golden sample. By default with pwkit's own robot points (the
    shipped DROID description and the released sampling rule); ``inject_robot`` passes the
    recorded official points instead, isolating the data-side steps."""
    var = golden_pipeline["variants"][variant]
    rec = var["record"]
    surface = None
    if inject_robot:
        surface = (rec["robot_flows_presampled"].numpy(), rec["robot_normals_presampled"].numpy())
    vox = None
    if replay_voxels:
        vox = (rec["grid_sample_scene_indices"].numpy(), rec["grid_sample_robot_indices"].numpy())
    out = prepare_sample(
        golden_raw, train=False, seed=golden_pipeline["seed"], domains=["droid"], robot_surface=surface,
        config=PipelineConfig(max_scene_points=var["max_scene_points"], voxel_ties=ties), return_record=True,
        voxel_indices=vox,
    )  # fmt: skip
    return out, out.pop("__record__"), var


@pytest.mark.parametrize("inject", [False, True], ids=["own-robot", "injected-robot"])
@pytest.mark.parametrize("replay", [False, True], ids=["own-voxels", "replayed-voxels"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_eval_pipeline_matches_official(golden_pipeline, golden_raw, variant, replay, inject):
    """Every output field to 1e-5, robot fields included: with pwkit's own robot points and
    voxelisation (official tie order), and with the recorded official robot points and voxel
    picks replayed (isolates the later steps)."""
    out, rec, var = _run(golden_pipeline, golden_raw, variant, replay_voxels=replay, inject_robot=inject)
    if not replay:
        for k in ("grid_sample_scene_indices", "grid_sample_robot_indices"):
            np.testing.assert_array_equal(rec[k], var["record"][k].numpy(), err_msg=k)
    exp = var["output"]
    assert set(out) == set(exp)
    assert rec["camera_selection"] == list(var["record"]["camera_selection_expected"])
    np.testing.assert_allclose(rec["shift_1"], var["record"]["shift_1"].numpy(), atol=1e-6)
    np.testing.assert_allclose(rec["shift_2"], var["record"]["shift_2"].numpy(), atol=1e-6)
    assert rec["n_after_bounds"] == var["record"]["n_after_bounds"]
    if rec["enforce_max_indices"] is not None:
        np.testing.assert_array_equal(rec["enforce_max_indices"], var["record"]["enforce_max_indices"].numpy())
    for k, b in exp.items():
        a = out[k]
        if not isinstance(b, torch.Tensor):
            assert a == b, k
            continue
        assert a.shape == b.shape and a.dtype == b.dtype, (k, a.shape, b.shape, a.dtype, b.dtype)
        if b.dtype in (torch.bool, torch.uint8):
            assert torch.equal(a, b), k
        else:
            diff = (a - b).abs()
            assert diff.max() <= 1e-5, f"{k}: max diff {diff.max():.3g} at {np.unravel_index(int(diff.argmax()), diff.shape)}"


@pytest.mark.parametrize("variant", VARIANTS[:1])
def test_eval_voxel_grid_stable_ties_same_voxels(golden_pipeline, golden_raw, variant):
    """With ``voxel_ties="stable"`` the same voxels are kept in the same order; only the point
    chosen inside a voxel may differ (the lowest input index)."""
    from pwkit.data import decode_sample

    out, rec, var = _run(golden_pipeline, golden_raw, variant, ties="stable")
    gold = var["record"]
    s = decode_sample(golden_raw)
    cams = list(gold["camera_selection_expected"])
    scene0 = np.concatenate([s[f"{c}_scene_flows"][0] for c in cams]) - rec["shift_1"]
    robot0 = gold["robot_flows_presampled"][0].numpy() - rec["shift_1"]
    for name, pts, ours, theirs in [
        ("scene", scene0, rec["grid_sample_scene_indices"], gold["grid_sample_scene_indices"].numpy()),
        ("robot", robot0, rec["grid_sample_robot_indices"], gold["grid_sample_robot_indices"].numpy()),
    ]:
        vox = np.floor(pts / np.float32(0.015)).astype(np.int64)
        np.testing.assert_array_equal(vox[ours], vox[theirs], err_msg=name)
    assert out["scene_features"].shape == var["output"]["scene_features"].shape
    assert out["robot_features"].shape == var["output"]["robot_features"].shape


def test_eval_is_deterministic(golden_pipeline, golden_raw):
    a, _, _ = _run(golden_pipeline, golden_raw, VARIANTS[1])
    b, _, _ = _run(golden_pipeline, golden_raw, VARIANTS[1])
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert torch.equal(a[k], b[k]), k
