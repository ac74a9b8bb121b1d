"""`pwkit train --init` (#19 item 8): finetune a small released-format checkpoint on shards that
`pwkit annotate --shards` wrote: its weights, a fresh optimizer, 5 % of its steps, its norm
statistics unless --recompute-stats."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

NORM = ("norm_stats_per_step_mean", "norm_stats_per_step_var", "robot_norm_mean", "robot_norm_var",
        "scene_norm_mean", "scene_norm_var")  # fmt: skip


def _write_synthetic_episode():
    path = Path(__file__).resolve().parents[1] / "annotate" / "conftest.py"
    spec = importlib.util.spec_from_file_location("_annotate_fixtures", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_synthetic_episode


@pytest.fixture(scope="module")
def annotated_shards(tmp_path_factory) -> Path:
    """Two simulated DROID episodes annotated by `pwkit annotate --shards` (one clip each)."""
    from pwkit.cli import main

    root = tmp_path_factory.mktemp("finetune")
    write = _write_synthetic_episode()
    for seed in (41, 42):
        write(root / "droid" / "TEST" / "success" / "2026-12-01", seed=seed, T=22, moving=True)
    shards = root / "wds"
    assert main(["annotate", str(root / "droid"), "--out", str(root / "annotated"), "--shards", str(shards),
                 "--no-refine", "--max-clips", "1", "--keep-all-clips", "--work-width", "320", "--quiet"]) == 0  # fmt: skip
    assert json.loads((shards / "wds_manifest.json").read_text())["pwkit"]["clips"]["train"] == 2
    return shards


@pytest.fixture(scope="module")
def released_checkpoint(tmp_path_factory) -> Path:
    """A tiny model in the official checkpoint layout, 40 steps into a run: recognisable norm
    statistics and an optimizer state that has taken steps."""
    from pwkit.model import checkpoint
    from pwkit.train import make_model

    torch.manual_seed(123)  # not the finetune's seed: its own initialisation would differ
    model = make_model("tiny", ["droid"], shuffle_orders=False)
    with torch.no_grad():
        model.norm_stats_per_step_mean.copy_(0.01 * torch.arange(model.norm_stats_per_step_mean.numel()).view_as(
            model.norm_stats_per_step_mean))  # fmt: skip
        model.norm_stats_per_step_var.fill_(4e-4)
        model.scene_norm_var.fill_(2.0)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-3)
    for p in params:
        p.grad = torch.zeros_like(p)
    opt.step()
    sd = opt.state_dict()
    for st in sd["state"].values():
        st["step"] = torch.tensor(40.0)
    path = tmp_path_factory.mktemp("released") / "model-best.pt"
    checkpoint.save(path, model, optimizer=sd, batch_count=40, epoch_count=3, sample_count=160)
    return path


def _train(shards: Path, out: Path, ckpt: Path, *extra: str) -> int:
    from pwkit.cli import main

    torch.set_num_threads(1)
    return main(
        [
            "train",
            "--data",
            str(shards),
            "--init",
            str(ckpt),
            "--out",
            str(out),
            "--batch-size",
            "2",
            "--log-every",
            "1",
            "--no-progress",
            "--max-scene-points",
            "512",
            "--sim-domains",
            "droid",
            *extra,
        ]
    )


@pytest.mark.slow
def test_init_keeps_weights_and_stats_with_a_fresh_optimizer(
    annotated_shards, released_checkpoint, tmp_path
):
    run = tmp_path / "run"
    assert _train(annotated_shards, run, released_checkpoint, "--lr", "1e-12") == 0
    src = torch.load(released_checkpoint, weights_only=False)
    ck = torch.load(run / "model-last.pt", weights_only=False)
    assert ck["batch_count"] == 2  # 5 % of the checkpoint's 40 steps
    assert (
        ck["args"].init_checkpoint == str(released_checkpoint)
        and ck["args"].init_original_steps == 40
    )
    steps = {float(s["step"]) for s in ck["optimizer"]["state"].values()}
    assert steps == {2.0}  # a fresh AdamW, not the checkpoint's (at 40)
    for k in NORM:
        assert torch.equal(ck["model"][k], src["model"][k]), k  # the checkpoint's statistics
    assert not (run / "norm_stats.json").exists()
    moved = max(float((ck["model"][k].float() - v.float()).abs().max()) for k, v in src["model"].items()
                if v.is_floating_point() and k not in NORM)  # fmt: skip
    assert moved < 1e-6  # started from the checkpoint's weights (lr 1e-12: they barely move)
    torch.manual_seed(0)
    from pwkit.train import make_model

    fresh = make_model("tiny", ["droid"]).state_dict()
    k = next(
        k for k, v in src["model"].items() if v.is_floating_point() and v.ndim == 2 and k in fresh
    )
    assert not torch.allclose(fresh[k], ck["model"][k])  # not a fresh initialisation
    from pwkit.model import checkpoint

    reloaded = checkpoint.load(run / "model-last.pt")  # the finetuned file is released-format too
    want = {
        **checkpoint.load(released_checkpoint).model_contract,
        "max_scene_points": 512,
    }  # as --max-scene-points
    assert reloaded.domains == ["droid"] and reloaded.model_contract == want


@pytest.mark.slow
def test_recompute_stats_replaces_them_from_the_annotated_shards(
    annotated_shards, released_checkpoint, tmp_path
):
    run = tmp_path / "run"
    assert (
        _train(annotated_shards, run, released_checkpoint, "--steps", "1", "--recompute-stats") == 0
    )
    src = torch.load(released_checkpoint, weights_only=False)
    ck = torch.load(run / "model-last.pt", weights_only=False)
    assert ck["batch_count"] == 1 and ck["args"].init_norm_stats == "replaced"
    stats = json.loads((run / "norm_stats.json").read_text())
    from pwkit.model import checkpoint

    expect = checkpoint.load(released_checkpoint).build_model()
    expect.set_norm_stats(stats)
    for k in NORM:
        assert torch.equal(ck["model"][k], getattr(expect, k)), k
    assert not torch.equal(
        ck["model"]["norm_stats_per_step_var"], src["model"]["norm_stats_per_step_var"]
    )


def test_init_errors_name_the_flag(released_checkpoint, tmp_path, capsys):
    from pwkit.cli import main

    base = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "o")]
    cases = ((["--recompute-stats"], "--recompute-stats"),
             (["--init", str(tmp_path / "nope.pt")], "nope.pt"),
             (["--init", str(released_checkpoint), "--domains", "behavior"], "behavior"),
             (["--init", str(released_checkpoint), "--norm-stats", "x.json"], "--recompute-stats"))  # fmt: skip
    for extra, needle in cases:
        assert main([*base, *extra]) == 1
        err = capsys.readouterr().err
        assert err.startswith("pwkit train: error: ") and needle in err, err
