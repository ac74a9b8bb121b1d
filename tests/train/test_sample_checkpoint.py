"""The shipped sample model (data/samples/checkpoints/tiny-droid-sim) loads and beats zero motion.

Settings as `pwkit eval` (batch 2, seed 42), so the numbers are those of its metrics.json.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2] / "data" / "samples"
CKPT = ROOT / "checkpoints" / "tiny-droid-sim" / "model-last.pt"


@pytest.mark.slow
@pytest.mark.skipif(not CKPT.is_file() or not (ROOT / "wds" / "test").is_dir(), reason="sample checkpoint or clips absent")
def test_shipped_model_beats_zero_motion_on_held_out_clips():
    from pwkit import data
    from pwkit.model import checkpoint
    from pwkit.train import evaluate
    from pwkit.train._data import WdsBatches

    torch.set_num_threads(1)
    ck = checkpoint.load(CKPT)
    assert ck.model_contract["max_scene_points"] == 1024 and ck.data_contract["domains"] == ["droid"]
    model = ck.build_model().eval()
    assert all(p.dtype == torch.float32 for p in model.parameters())  # stored as bf16, loaded as fp32
    cfg = data.PipelineConfig(max_scene_points=int(ck.model_contract["max_scene_points"]),
                              max_robot_points=int(ck.model_contract["max_robot_points"]))
    batches = WdsBatches([ROOT / "wds"], "test", model.domains, batch_size=2, train=False, seed=42, pipeline_config=cfg)
    with torch.no_grad():
        res = evaluate(lambda b: model(b, training=False), batches, split="test", domains=model.domains,
                       norm_mean=model.norm_stats_per_step_mean, norm_var=model.norm_stats_per_step_var, seed=42)
    ours, zero = res["full_eval/test/l2_moved/mean"], res["baseline_zero/test/l2_moved/mean"]
    print(f"l2_moved: model {ours:.4f} m, zero motion {zero:.4f} m")
    assert ours < 0.7 * zero, (ours, zero)  # the target: at least 30 % below zero motion
