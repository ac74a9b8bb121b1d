"""The data-model contract (`pwkit.data._contract`) and the train pipeline's frozen outputs."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pwkit.data import (
    CONTEXT_HORIZON,
    FEATURE_DIMS,
    NUM_STEPS,
    FeatureLayout,
    feature_layout,
    flow_derivatives,
    prepare_sample,
    robot_distances,
    robot_features,
    scene_features,
    synthetic_clip,
    synthetic_robot_surface,
)

DIGESTS = Path(__file__).with_name("pipeline_train_digests.json")


def test_layouts_are_the_released_ones():
    assert (CONTEXT_HORIZON, NUM_STEPS) == (1, 11)
    assert FEATURE_DIMS == {("droid",): (31, 16), ("droid", "behavior"): (42, 17)}
    lay = feature_layout(["droid", "behavior"])
    assert (lay.num_grippers, lay.scene_dim, lay.robot_dim) == (2, 42, 17)
    sc, rc = FeatureLayout(1).scene_columns(), FeatureLayout(1).robot_columns()
    assert sc["gripper_open"] == slice(9, 20) and sc["dist2robot"] == slice(20, 31)
    assert rc["gripper_open"] == slice(9, 10) and rc["acceleration"] == slice(13, 16)
    from pwkit.model import _pointworld as pointworld

    assert pointworld.NUM_STEPS == NUM_STEPS and pointworld.FEATURE_DIMS is FEATURE_DIMS


@pytest.mark.parametrize("T", [1, 2, 3, 4, 11])
def test_flow_derivatives_numpy_torch_identical(T):
    x = np.random.default_rng(T).normal(size=(T, 5, 3)).astype(np.float32)
    vn, an = flow_derivatives(x)
    vt, at = flow_derivatives(torch.from_numpy(x))
    assert isinstance(vn, np.ndarray) and isinstance(vt, torch.Tensor)
    np.testing.assert_array_equal(vn, vt.numpy())
    np.testing.assert_array_equal(an, at.numpy())
    if T == 11:
        np.testing.assert_array_equal(vn[0], x[1] - x[0])
        np.testing.assert_array_equal(vn[5], (x[6] - x[4]) / np.float32(2))
        np.testing.assert_array_equal(vn[-1], x[-1] - x[-2])
    # batched torch along another axis equals the unbatched result
    vb, _ = flow_derivatives(torch.from_numpy(x)[None], 1)
    np.testing.assert_array_equal(vb[0].numpy(), vn)


@pytest.mark.parametrize("G", [1, 2])
def test_features_numpy_torch_identical(G):
    rng = np.random.default_rng(G)
    rp = rng.normal(size=(11, 20, 3)).astype(np.float32)
    rn = rng.normal(size=(11, 20, 3)).astype(np.float32)
    g = (rng.random((11, G)) > 0.5).astype(np.float32)
    p0, c, n = (rng.normal(size=(50, 3)).astype(np.float32) for _ in range(3))
    fr = robot_features(rp, rn, g)
    frt = robot_features(torch.from_numpy(rp)[None], torch.from_numpy(rn)[None], torch.from_numpy(g)[None])
    assert fr.shape == (11, 20, FeatureLayout(G).robot_dim)
    np.testing.assert_array_equal(fr, frt[0].numpy())
    dn = robot_distances(p0, rp)
    dt = robot_distances(torch.from_numpy(p0)[None], torch.from_numpy(rp)[None])
    assert dn.shape == (50, 11)
    np.testing.assert_allclose(dn, dt[0].numpy(), atol=1e-5)
    fs = scene_features(p0, c, n, g, dn)
    fst = scene_features(torch.from_numpy(p0)[None], torch.from_numpy(c), torch.from_numpy(n),
                         torch.from_numpy(g)[None], torch.from_numpy(dn)[None])
    assert fs.shape == (1, 50, FeatureLayout(G).scene_dim)
    np.testing.assert_array_equal(fs, fst[0].numpy())
    cols = FeatureLayout(G).scene_columns()
    np.testing.assert_array_equal(fs[0, 7, cols["gripper_open"]], g.reshape(-1))  # t-major, side-minor


# ----------------------------------------------------------------------------- frozen train outputs
def _digest(v):
    if isinstance(v, torch.Tensor):
        a = v.numpy()
        return f"{a.dtype}{a.shape}:" + hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]
    return repr(v)


def _behavior_case():
    from test_behavior_and_robot import behavior_clip

    b = behavior_clip()
    b["clip_attributes"] = {"has_left_gripper_finger_collision": False, "left_min_distance_to_all_objects": 0.5,
                            "has_right_gripper_finger_collision": False, "right_min_distance_to_all_objects": 0.5}
    rp = np.tile(np.array([[0.5, 0, 0.2]], np.float32), (11, 30, 1)) + np.linspace(0, 0.05, 30, dtype=np.float32)[None, :, None]
    rn = np.tile(np.array([0, 0, 1], np.float32), (11, 30, 1))
    return b, (rp, rn)


def _cases(golden_pipeline, golden_raw):
    rec = golden_pipeline["variants"]["default_max_scene_points_12000"]["record"]
    surf = (rec["robot_flows_presampled"].numpy(), rec["robot_normals_presampled"].numpy())
    c3 = synthetic_clip(num_cameras=3, points_per_camera=200)
    b, bsurf = _behavior_case()
    return {
        **{f"golden_train_s{s}": lambda s=s: prepare_sample(golden_raw, train=True, seed=s, domains=["droid"], robot_surface=surf)
           for s in (0, 3, 7)},
        "golden_train_bim_s1": lambda: prepare_sample(golden_raw, train=True, seed=1, domains=["droid", "behavior"], robot_surface=surf),
        "golden_eval_s42": lambda: prepare_sample(golden_raw, train=False, seed=42, domains=["droid"], robot_surface=surf),
        "synth3_train_s2": lambda: prepare_sample(c3, train=True, seed=2, robot_surface=synthetic_robot_surface),
        "synth3_train_emb_s4": lambda: prepare_sample(c3, train=True, seed=4),
        **{f"behavior_train_s{s}": lambda s=s: prepare_sample(b, train=True, seed=s, domains=["droid", "behavior"], robot_surface=bsurf)
           for s in (0, 5)},
    }  # fmt: skip


def test_train_outputs_unchanged_by_refactor(golden_pipeline, golden_raw):
    """Train-mode (and one eval) outputs of the staged `prepare_sample`, per field, equal the
    sha256 digests computed once with the earlier single-function implementation (issue #16):
    same seed, same augmentation draws, bit-identical arrays."""
    want = json.loads(DIGESTS.read_text())
    cases = _cases(golden_pipeline, golden_raw)
    assert set(cases) == set(want)
    for name, run in cases.items():
        got = {k: _digest(v) for k, v in run().items()}
        assert set(got) == set(want[name]), (name, set(got) ^ set(want[name]))
        diff = [k for k in got if got[k] != want[name][k]]
        assert not diff, f"{name}: fields changed: {diff}"


# ----------------------------------------------------------------------------- stages alone
def test_sample_random_eval_is_per_tag_and_train_is_one_generator():
    from pwkit.data import _pipeline as P
    from pwkit.data import _transforms as X

    a = P.SampleRandom(7, "k", train=False)
    assert a.generator is None and a.surface_seed() == 7
    a.scene_cap().choice(10, size=3, replace=False)  # an earlier draw does not shift the others
    ref = np.random.RandomState(X.stable_seed(7, "k", "cam"))
    assert a.cameras().randint(1, 4) == ref.randint(1, 4)
    assert a.left_gripper_first() == ((X.stable_seed(7, "k") & 1) == 0)
    t1, t2 = P.SampleRandom(7, "k", train=True), P.SampleRandom(7, "k", train=True)
    assert t1.surface_seed() == t2.surface_seed()
    assert t1.cameras().randint(0, 1000) == t2.generator.integers(0, 1000)  # the same stream
    assert t1.surface_seed() != P.SampleRandom(8, "k", train=True).surface_seed()


def test_stage_merge_gt_context_targets(synth):
    from pwkit.data import _pipeline as P
    from pwkit.data import decode_sample
    from pwkit.data import keys as K

    s = decode_sample(synth)
    rp, rn = synthetic_robot_surface(synth)
    ws = P._stage_merge(s, ["camera_1", "camera_0"], rp, rn)
    n1 = s["camera_1_scene_flows"].shape[1]
    np.testing.assert_array_equal(ws[K.SCENE_FLOWS][:, :n1], s["camera_1_scene_flows"])
    np.testing.assert_array_equal(ws[K.model_camera_key(0, K.INTRINSIC)], s["camera_1_intrinsic"])
    assert ws[K.LEFT_GRIPPER_OPEN].shape == (11, 1) and not ws[K.LEFT_GRIPPER_OPEN].any()
    P._stage_colors(ws, P.PipelineConfig(), P.SampleRandom(0, "k", train=False))
    assert ws[K.SCENE_COLORS].dtype == np.float32 and ws[K.SCENE_COLORS].max() <= 1
    before = ws[K.SCENE_FLOWS].copy()
    P._stage_gt_and_context(ws)
    np.testing.assert_array_equal(ws[K.GT_SCENE_FLOWS], before)
    np.testing.assert_array_equal(ws[K.SCENE_FLOWS][5], before[0])
    assert ws[K.SCENE_CONTEXT_MASK][:1].all() and not ws[K.SCENE_CONTEXT_MASK][1:].any()
    ws[K.DOMAIN] = "droid"
    t = P._stage_targets(ws)
    np.testing.assert_allclose(t[K.GT_SCENE_FLOWS_DELTA][3], before[3] - before[2])
    assert np.array_equal(t[K.SCENE_MOVED_MASK], ~t[K.SCENE_STATIC_MASK])
    P._stage_features(ws, bimanual=False)
    assert ws[K.SCENE_FEATURES].shape == (1, before.shape[1], 31) and ws[K.ROBOT_FEATURES].shape[-1] == 16
