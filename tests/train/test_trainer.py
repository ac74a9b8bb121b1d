"""Trainer behaviour on a stand-in model: gradients, descent, resume, skipping, logging, DDP."""

from __future__ import annotations

import json
import math
import os
import socket
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _tiny import TinyWorldModel, make_batch, slice_batch  # noqa: E402

from pwkit.train._losses import pointworld_loss  # noqa: E402
from pwkit.train._trainer import TrainConfig, Trainer, TrainingDivergedError  # noqa: E402


def _cfg(**kw) -> TrainConfig:
    base = dict(lr=3e-3, max_steps=10, log_every=5, progress=False, seed=0)
    base.update(kw)
    return TrainConfig(**base)


def _params(model) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()])


def test_gradients_are_finite_and_nonzero_on_moving_points():
    model = TinyWorldModel()
    batch = make_batch()
    out = model(batch, training=True)
    pred = out["scene_relative_norm"].detach().requires_grad_(True)
    outputs = dict(out, scene_relative_norm=pred)
    res = pointworld_loss(outputs, batch, model.norm_stats_per_step_mean, model.norm_stats_per_step_var, domains=model.domains)
    res.total_loss.backward()
    g = pred.grad.norm(dim=-1)  # (B, T, N)
    moving = batch["scene_moved_mask"] & (batch["point_weights"] > 0)
    assert moving.sum() > 10
    assert torch.isfinite(pred.grad).all()
    assert (g[moving] > 0).all(), "every weighted moving point must receive gradient"
    assert (g[batch["point_weights"] == 0] == 0).all(), "unweighted points (context, padding) get none"
    model.zero_grad()
    model(batch, training=True)
    res = pointworld_loss(model(batch), batch, model.norm_stats_per_step_mean, model.norm_stats_per_step_var, domains=model.domains)
    res.total_loss.backward()
    for name, p in model.named_parameters():
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_a_few_steps_reduce_the_loss_on_a_fixed_batch():
    batch = make_batch()
    tr = Trainer(TinyWorldModel(), _cfg(max_steps=30, log_every=1))
    rows = tr.fit([batch])
    losses = [r["loss"] for r in rows]
    assert len(losses) == 30 and tr.step == 30
    assert losses[-1] < losses[0] - 1.0
    assert rows[-1]["train/l2_moved/mean"] < rows[0]["train/l2_moved/mean"]


def test_save_resume_gives_identical_next_steps(tmp_path):
    batches = [make_batch(seed=s) for s in range(3)]
    full = Trainer(TinyWorldModel(), _cfg(max_steps=7, log_every=1, out_dir=str(tmp_path / "a")))
    full_rows = full.fit(batches)

    first = Trainer(TinyWorldModel(), _cfg(max_steps=4, log_every=1, out_dir=str(tmp_path / "b")))
    first.fit(batches)
    ck = tmp_path / "b" / "model-last.pt"
    raw = torch.load(ck, weights_only=False)
    for key in ("model", "optimizer", "args", "exp_name", "wandb_id", "batch_count", "epoch_count", "sample_count",
                "checkpoint_schema_version", "model_contract", "data_contract"):
        assert key in raw, key
    assert raw["batch_count"] == 4 and raw["epoch_count"] == 1 and raw["data_contract"] == {"domains": ["droid"]}

    resumed = Trainer(TinyWorldModel(seed=123), _cfg(max_steps=7, log_every=1, seed=99, out_dir=str(tmp_path / "c")))
    resumed.load(ck)
    rows = resumed.fit(batches)
    assert [r["loss"] for r in rows] == [r["loss"] for r in full_rows[4:]]
    assert torch.equal(_params(resumed.model), _params(full.model))
    lines = (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 7 and json.loads(lines[-1])["batch_count"] == 7
    header = (tmp_path / "a" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"batch_count", "loss", "grad_norm", "samples_per_s", "train/l2_moved/mean"} <= set(header)


def test_non_finite_batches_are_skipped_with_a_bound():
    good = make_batch()
    bad = dict(good, gt_scene_flows_relative=torch.full_like(good["gt_scene_flows_relative"], float("nan")))
    tr = Trainer(TinyWorldModel(), _cfg(max_steps=4, max_consecutive_nonfinite=3))
    before = _params(tr.model)
    out = tr.train_step(bad)
    assert out["skipped"] and tr.skipped_total == 1 and tr.step == 0
    assert torch.equal(_params(tr.model), before)
    assert not tr.train_step(good)["skipped"] and tr.consecutive_nonfinite == 0
    tr.train_step(bad)
    tr.train_step(bad)
    with pytest.raises(TrainingDivergedError, match="max_consecutive_nonfinite"):
        tr.train_step(bad)


def test_bf16_autocast_only_on_cuda():
    tr = Trainer(TinyWorldModel(), _cfg(amp="auto"), device="cpu")
    assert tr.use_bf16 is False
    with pytest.raises(ValueError, match="amp"):
        TrainConfig(amp="fp8")


def test_deterministic_mode_repeats_exactly():
    batch = make_batch()
    a = Trainer(TinyWorldModel(), _cfg(max_steps=5, deterministic=True))
    a.fit([batch])
    b = Trainer(TinyWorldModel(), _cfg(max_steps=5, deterministic=True))
    b.fit([batch])
    torch.use_deterministic_algorithms(False)
    assert torch.equal(_params(a.model), _params(b.model))


# ---------------------------------------------------------------- DDP (2 CPU processes, gloo)
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    from pwkit.train import ddp

    ddp.init_from_env("cpu")
    try:
        full = [make_batch(B=4, seed=s) for s in range(3)]
        local = [slice_batch(b, slice(2 * rank, 2 * rank + 2)) for b in full]
        tr = Trainer(TinyWorldModel(), _cfg(max_steps=3, log_every=1, seed=0), device="cpu")
        rows = tr.fit(local)
        if rank == 0:
            torch.save({"params": _params(tr.model), "samples": tr.sample_count, "l2": rows[-1]["train/l2/mean"]}, out)
    finally:
        torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_two_cpu_processes_match_single_process(tmp_path):
    import torch.multiprocessing as mp

    out = str(tmp_path / "ddp.pt")
    mp.spawn(_ddp_worker, args=(2, _free_port(), out), nprocs=2, join=True)
    got = torch.load(out, weights_only=True)

    single = Trainer(TinyWorldModel(), _cfg(max_steps=3, seed=0), device="cpu")
    single.fit([make_batch(B=4, seed=s) for s in range(3)])
    want = _params(single.model)
    assert got["samples"] == single.sample_count == 12
    diff = (got["params"] - want).abs().max().item()
    assert diff < 1e-6, f"DDP vs single process: max param diff {diff:.3g}"
    assert math.isfinite(got["l2"])


def test_loss_accepts_bf16_outputs_and_runs_in_fp32():
    model = TinyWorldModel()
    batch = make_batch()
    out = model(batch)
    args = (batch, model.norm_stats_per_step_mean, model.norm_stats_per_step_var)
    ref = pointworld_loss(out, *args, domains=model.domains)
    low = {k: v.to(torch.bfloat16) for k, v in out.items()}
    res = pointworld_loss(low, *args, domains=model.domains)
    assert res.total_loss.dtype == torch.float32
    assert res.total_loss.item() == pytest.approx(ref.total_loss.item(), rel=0.05)


def test_best_checkpoint_follows_the_eval_metric(tmp_path):
    values = iter([0.5, 0.3, 0.4])
    seen = []

    def eval_fn(trainer):
        v = next(values)
        seen.append((trainer.batch_count, v))
        return {"full_eval/test/l2_moved/mean": v, "full_eval/test/l2/mean": 1.0}

    tr = Trainer(TinyWorldModel(), _cfg(max_steps=6, eval_every=2, out_dir=str(tmp_path)), eval_fn=eval_fn)
    tr.fit([make_batch()])
    assert [b for b, _ in seen] == [2, 4, 6]
    best = torch.load(tmp_path / "model-best.pt", weights_only=False)
    assert best["batch_count"] == 4 and tr.best_value == 0.3
    assert best["pwkit_trainer"]["log_dict"]["full_eval/test/l2_moved/mean"] == 0.3
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert any("full_eval/test/l2_moved/mean" in r for r in rows)


def test_cosine_schedule_warms_up_decays_and_is_applied():
    tr = Trainer(TinyWorldModel(), _cfg(lr=1e-3, max_steps=110, lr_schedule="cosine", warmup_steps=10, min_lr_ratio=0.1))
    lrs = [tr.lr_at(s) for s in range(110)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)  # linear warm-up
    assert all(a >= b for a, b in zip(lrs[9:-1], lrs[10:], strict=True))  # then monotone decay
    assert lrs[60] == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))  # half-way down the cosine
    assert tr.lr_at(110) == pytest.approx(1e-4) and tr.lr_at(500) == pytest.approx(1e-4)
    tr.train_step(make_batch())
    assert tr.optimizer.param_groups[0]["lr"] == pytest.approx(lrs[0])
    assert Trainer(TinyWorldModel(), _cfg(lr=2e-3)).lr_at(7) == 2e-3  # constant: the release's default
    with pytest.raises(Exception, match="lr_schedule"):
        _cfg(lr_schedule="step")
