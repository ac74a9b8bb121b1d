"""`pwkit train` / `pwkit eval` end to end on a few synthetic clips (tiny preset, CPU)."""

from __future__ import annotations

import json

import pytest
import torch


@pytest.fixture(scope="module")
def wds_root(tmp_path_factory):
    data = pytest.importorskip("pwkit.data")
    if not all(hasattr(data, n) for n in ("synthetic_clip", "write_wds_shards", "prepare_sample", "collate")):
        pytest.skip("pwkit.data does not provide synthetic_clip / prepare_sample / collate yet")
    pytest.importorskip("pwkit.model._pointworld")
    root = tmp_path_factory.mktemp("wds")
    key = "00000000-0000-4000-8000-0000000000{:02d}-0:11"
    data.write_wds_shards([data.synthetic_clip(key=key.format(i), rng=i, points_per_camera=300) for i in range(2)],
                          root, split="train")
    data.write_wds_shards([data.synthetic_clip(key=key.format(10 + i), rng=10 + i, points_per_camera=300)
                           for i in range(2)], root, split="test")
    return root


@pytest.mark.slow
def test_train_then_eval_writes_official_keys(wds_root, tmp_path):
    from pwkit.cli import main

    torch.set_num_threads(1)
    run = tmp_path / "run"
    common = ["train", "--data", str(wds_root), "--preset", "tiny", "--out", str(run), "--batch-size", "2",
              "--log-every", "1", "--cache", "--no-progress", "--max-scene-points", "512"]
    assert main([*common, "--steps", "2", "--sim-domains", "droid", "--lr-schedule", "cosine", "--warmup", "1"]) == 0
    ck = torch.load(run / "model-last.pt", weights_only=False)
    assert ck["args"].sim_domain_keywords == ["droid"]  # simulated clips: the release's constant log-variance
    assert ck["batch_count"] == 2 and ck["data_contract"] == {"domains": ["droid"]}
    assert ck["checkpoint_schema_version"] == 1 and ck["model_contract"]["predictor_dim"] == 32
    assert (run / "norm_stats.json").exists()
    assert main([*common, "--steps", "3", "--resume", "auto"]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["batch_count"] for r in rows] == [1, 2, 3]

    out = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(run / "model-last.pt"), "--data", str(wds_root), "--split", "test",
                 "--out", str(out), "--annotate-confidence"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for prefix in ("full_eval", "baseline_zero", "baseline_rigid"):
        for name in ("l2_moved/mean", "l2_static/mean", "l2/mean", "l2_moved_conf/mean", "filtered_l2_moved/mean",
                     "l2_moved/count", "droid/l2_moved/mean", "_meta/total_sequences"):
            assert f"{prefix}/test/{name}" in metrics, f"{prefix}/test/{name}"
    assert metrics["full_eval/test/_meta/total_sequences"] == 2
    assert (wds_root / "test" / "expert_confidence-seed=42.h5").exists()
