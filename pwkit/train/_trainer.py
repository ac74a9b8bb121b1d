"""The PointWorld trainer: AdamW, grad-norm clipping, bf16 on CUDA, non-finite skipping, resume, DDP.

Conventions:
- A model is an ``nn.Module`` called as ``model(batch, training=bool)`` that returns the output dict
  of the release (``pred``, ``log_var``, ``scene_relative_norm``, ``scene_relative``,
  ``scene_flows``, ``confidence``) and carries the per-domain buffers
  ``norm_stats_per_step_mean`` / ``norm_stats_per_step_var`` (D, T, 3) and its domain list
  (``model.domains``, or the order of ``model.domain_to_index``). Both can be passed explicitly.
- One *step* is one batch. ``batch_count`` counts batches seen (skipped ones too), ``step`` counts
  optimizer updates, ``sample_count`` counts samples over all processes.
- Under ``torchrun`` (a process group initialised, see :mod:`pwkit.train._ddp`) the model is wrapped
  in DistributedDataParallel and, by default, point weights are renormalised over the global batch
  so that N processes with local batches equal one process on their concatenation.
- Checkpoints are written only by rank 0, as ``<out_dir>/model-last.pt`` and, when an evaluation
  improves ``best_metric``, ``<out_dir>/model-best.pt``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from pwkit.data import keys as K
from pwkit.errors import ConfigError, PwkitError, ShapeError
from pwkit.train import _checkpoint as ckpt_io
from pwkit.train import _ddp as ddp
from pwkit.train._losses import LossConfig, pointworld_loss

__all__ = [
    "TrainConfig",
    "Trainer",
    "TrainingDivergedError",
    "batch_to_device",
    "loss_context",
    "seed_everything",
]


class TrainingDivergedError(PwkitError, RuntimeError):
    """Too many consecutive batches had a non-finite loss or gradient norm."""


@dataclass(frozen=True)
class TrainConfig:
    """Trainer settings (defaults are the release's optimiser settings)."""

    lr: float = 1e-4
    """AdamW learning rate."""
    weight_decay: float = 1e-2
    """AdamW weight decay."""
    grad_clip: float = 5.0
    """Global gradient-norm clip (<= 0 disables clipping; the norm is still measured)."""
    max_steps: int = 1000
    """Stop after this many batches (``batch_count``)."""
    lr_schedule: Literal["constant", "cosine"] = "constant"
    """"constant" (the release's default) or "cosine": linear warm-up over ``warmup_steps``, then
    cosine decay to ``lr * min_lr_ratio`` at ``max_steps``. The rate is a function of the
    optimiser step only, so a resumed run follows the same schedule."""
    warmup_steps: int = 0
    """Linear warm-up steps of the cosine schedule."""
    min_lr_ratio: float = 0.05
    """Final rate of the cosine schedule as a fraction of ``lr``."""
    amp: Literal["auto", "bf16", "off"] = "auto"
    """bf16 autocast: "auto" and "bf16" use it on CUDA only; CPU always runs fp32."""
    max_consecutive_nonfinite: int = 100
    """Raise TrainingDivergedError after this many consecutive skipped batches."""
    seed: int = 0
    """Seeds torch, numpy and random at the start (each rank adds its rank)."""
    deterministic: bool = False
    """Deterministic algorithms (warn-only), no cuDNN benchmark, fixed cuBLAS workspace."""
    log_every: int = 10
    """Write a metrics row every N batches (and at the last one)."""
    save_every: int = 0
    """Save model-last.pt every N batches (0: only at the end)."""
    eval_every: int = 0
    """Run the evaluation callback every N batches (0: only at the end, if one is given)."""
    best_metric: str = "l2_moved/mean"
    """Evaluation key (or key suffix) that decides model-best.pt; lower is better."""
    out_dir: str | None = None
    """Run directory for checkpoints and metrics.jsonl / metrics.csv (None: nothing written)."""
    exp_name: str = "pwkit"
    """Stored in the checkpoint as exp_name."""
    progress: bool = True
    """tqdm progress bar on rank 0."""
    ddp_weighting: Literal["global", "per_rank"] = "global"
    """"global": renormalise point weights over all processes (equals one process on the
    concatenated batch); "per_rank": keep each rank's own normalisation (the release's behaviour)."""
    find_unused_parameters: bool = False
    """Passed to DistributedDataParallel."""
    tensorboard: bool = False
    """Also log to TensorBoard under out_dir/tb when tensorboard is installed."""

    def __post_init__(self) -> None:
        for name in ("lr", "weight_decay", "grad_clip", "min_lr_ratio"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"TrainConfig.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("lr", "max_steps", "max_consecutive_nonfinite", "log_every"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"TrainConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("save_every", "eval_every"):
            if getattr(self, name) < 0:
                raise ConfigError(f"TrainConfig.{name} must be >= 0 (0: only at the end), got {getattr(self, name)!r}")
        if self.weight_decay < 0:
            raise ConfigError(f"TrainConfig.weight_decay must be >= 0, got {self.weight_decay!r}")
        if self.amp not in ("auto", "bf16", "off"):
            raise ConfigError(f"TrainConfig.amp must be one of ['auto', 'bf16', 'off'], got {self.amp!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError(f"TrainConfig.lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if self.warmup_steps < 0 or not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ConfigError(f"TrainConfig: warmup_steps must be >= 0 and min_lr_ratio in [0, 1], got "
                              f"{self.warmup_steps!r} / {self.min_lr_ratio!r}")
        if self.ddp_weighting not in ("global", "per_rank"):
            raise ConfigError(f"TrainConfig.ddp_weighting must be 'global' or 'per_rank', got {self.ddp_weighting!r}")


def seed_everything(seed: int, *, deterministic: bool = False) -> None:
    """Seed python, numpy and torch; optionally switch torch to deterministic algorithms."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True


def batch_to_device(batch: Mapping, device: torch.device) -> dict:
    """Move every tensor of a batch to ``device`` (lists and strings stay as they are)."""
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def loss_context(model: torch.nn.Module) -> tuple[list[str], torch.Tensor, torch.Tensor]:
    """(domains, norm_mean (D, T, 3), norm_var (D, T, 3)) of a PointWorld-style model.

    Raises:
        ConfigError: the model exposes neither the buffers nor a domain list.
    """
    m = _unwrap(model)
    mean = getattr(m, "norm_stats_per_step_mean", None)
    var = getattr(m, "norm_stats_per_step_var", None)
    if not isinstance(mean, torch.Tensor) or not isinstance(var, torch.Tensor):
        raise ConfigError(
            "model has no norm_stats_per_step_mean / norm_stats_per_step_var buffers; "
            "pass norm_mean= and norm_var= to Trainer"
        )
    domains = getattr(m, "domains", None)
    if domains is None:
        d2i = getattr(m, "domain_to_index", None) or getattr(m, "_domain_to_index", None)
        if d2i:
            domains = [d for d, _ in sorted(d2i.items(), key=lambda kv: kv[1])]
    if not domains:
        raise ConfigError("model has no domain list (model.domains or model.domain_to_index); pass domains=")
    return [str(d) for d in domains], mean, var


class _MetricsWriter:
    """metrics.jsonl (one object per row) and metrics.csv (columns of the first row)."""

    def __init__(self, out_dir: Path | None, tensorboard: bool) -> None:
        self.out_dir = out_dir
        self._csv_fields: list[str] | None = None
        self._tb = None
        if out_dir is not None and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(str(out_dir / "tb"))
            except ImportError:
                self._tb = None

    def write(self, row: Mapping[str, float]) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with open(self.out_dir / "metrics.jsonl", "a") as f:
            f.write(json.dumps({k: _jsonable(v) for k, v in row.items()}) + "\n")
        path = self.out_dir / "metrics.csv"
        new = self._csv_fields is None and not path.exists()
        if self._csv_fields is None:
            if path.exists():
                with open(path) as f:
                    self._csv_fields = next(csv.reader(f), list(row))
            else:
                self._csv_fields = list(row)
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self._csv_fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow({k: row.get(k, "") for k in self._csv_fields})
        if self._tb is not None:
            step = int(row.get("batch_count", 0))
            for k, v in row.items():
                if isinstance(v, (int, float)) and math.isfinite(float(v)):
                    self._tb.add_scalar(k, float(v), step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class Trainer:
    """Train a PointWorld-style model with the official loss.

    Args:
        model: the model (moved to ``device``; wrapped in DDP when a process group is active).
        config: trainer settings.
        device: torch device (default: CUDA when available, else CPU).
        domains, norm_mean, norm_var: override what :func:`loss_context` reads from the model.
        loss_config: loss constants.
        eval_fn: optional callable ``trainer -> dict`` of evaluation metrics (run on every rank;
            only rank 0's result decides model-best.pt).
        args: extra settings stored in the checkpoint's ``args`` namespace (model contract fields).
        data_domains: domains of the training data, stored as the checkpoint's data contract
            (default: the model's domains).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        config: TrainConfig | None = None,
        *,
        device: str | torch.device | None = None,
        domains: Sequence[str] | None = None,
        norm_mean: torch.Tensor | None = None,
        norm_var: torch.Tensor | None = None,
        loss_config: LossConfig | None = None,
        eval_fn: Callable[[Trainer], Mapping[str, float]] | None = None,
        args: Mapping | None = None,
        data_domains: Sequence[str] | None = None,
    ) -> None:
        self.config = config or TrainConfig()
        cfg = self.config
        seed_everything(cfg.seed + ddp.rank(), deterministic=cfg.deterministic)
        self.device = torch.device(device) if device is not None else (
            torch.device("cuda", torch.cuda.current_device()) if torch.cuda.is_available() else torch.device("cpu")
        )
        model = model.to(self.device)
        if domains is None or norm_mean is None or norm_var is None:
            d, m, v = loss_context(model)
            domains = d if domains is None else domains
            norm_mean = m if norm_mean is None else norm_mean
            norm_var = v if norm_var is None else norm_var
        self.domains = [str(d) for d in domains]
        self.norm_mean = norm_mean.to(self.device)
        self.norm_var = norm_var.to(self.device)
        self.loss_config = loss_config or LossConfig()
        self.eval_fn = eval_fn
        self.extra_args = dict(args or {})
        self.data_domains = list(data_domains) if data_domains is not None else list(self.domains)
        if ddp.is_distributed():
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            model = DistributedDataParallel(model, device_ids=ids, find_unused_parameters=cfg.find_unused_parameters)
        self.model = model
        params = [p for p in _unwrap(model).parameters() if p.requires_grad]
        if not params:
            raise ConfigError("model has no trainable parameters")
        self.optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.use_bf16 = cfg.amp != "off" and self.device.type == "cuda"
        self.out_dir = Path(cfg.out_dir) if cfg.out_dir else None
        self.batch_count = 0
        self.step = 0
        self.sample_count = 0
        self.epoch_count = 0
        self.batch_in_epoch = 0
        self.skipped_total = 0
        self.consecutive_nonfinite = 0
        self.best_value = math.inf
        self.history: list[dict] = []
        self._writer = _MetricsWriter(self.out_dir if ddp.is_main_process() else None, cfg.tensorboard)

    # ------------------------------------------------------------------ steps
    @property
    def core_model(self) -> torch.nn.Module:
        """The model without its DDP wrapper."""
        return _unwrap(self.model)

    def _autocast(self):
        return torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=self.use_bf16)

    def compute_loss(self, outputs: Mapping, batch: Mapping, *, training: bool, with_metrics: bool):
        """The official loss on one batch (weights renormalised globally under DDP if configured)."""
        if training and ddp.is_distributed() and self.config.ddp_weighting == "global":
            batch = dict(batch, point_weights=ddp.global_point_weights(batch, self.device))
        return pointworld_loss(
            outputs,
            batch,
            self.norm_mean,
            self.norm_var,
            domains=self.domains,
            training=training,
            config=self.loss_config,
            with_metrics=with_metrics,
        )

    def _all_finite(self, flag: bool) -> bool:
        if not ddp.is_distributed():
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=self.device)
        torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MIN)
        return bool(t.item() > 0)

    def _note_nonfinite(self, what: str) -> None:
        self.skipped_total += 1
        self.consecutive_nonfinite += 1
        if self.consecutive_nonfinite >= self.config.max_consecutive_nonfinite:
            raise TrainingDivergedError(
                f"{self.consecutive_nonfinite} consecutive batches had a non-finite {what} "
                f"(limit TrainConfig.max_consecutive_nonfinite = {self.config.max_consecutive_nonfinite}); "
                f"last at batch_count {self.batch_count}"
            )

    def lr_at(self, step: int) -> float:
        """Learning rate of optimiser step ``step`` (0-based) under ``config.lr_schedule``."""
        cfg = self.config
        if cfg.lr_schedule == "constant":
            return cfg.lr
        if step < cfg.warmup_steps:
            return cfg.lr * (step + 1) / cfg.warmup_steps
        span = max(cfg.max_steps - cfg.warmup_steps, 1)
        progress = min((step - cfg.warmup_steps) / span, 1.0)
        return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))

    def train_step(self, batch: Mapping, *, with_metrics: bool = False) -> dict:
        """One optimisation step on ``batch``.

        Returns:
            ``loss``, ``grad_norm`` (NaN when skipped), ``skipped`` (bool) and, with
            ``with_metrics``, the metrics dict under ``metrics``.
        """
        self.model.train()
        batch = batch_to_device(batch, self.device)
        if K.DOMAIN not in batch or K.SCENE_FLOWS not in batch:
            raise ShapeError("a training batch needs '__domain__' and 'scene_flows' (a collated batch)")
        B = int(batch[K.SCENE_FLOWS].shape[0])
        self.optimizer.zero_grad(set_to_none=True)
        with self._autocast():
            outputs = self.model(batch, training=True)
        res = self.compute_loss(outputs, batch, training=True, with_metrics=with_metrics)
        loss = res.total_loss
        bad_outputs = bool(outputs.get("_has_nan_outputs", False)) if isinstance(outputs, Mapping) else False
        finite = self._all_finite(bool(torch.isfinite(loss).item()) and not bad_outputs)
        out = {"loss": float(loss.detach().item()), "grad_norm": float("nan"), "skipped": False}
        self.batch_count += 1
        self.batch_in_epoch += 1
        self.sample_count += B * ddp.world_size()
        if not finite:
            out["skipped"] = True
            self._note_nonfinite("loss")
            return out
        loss.backward()
        params = [p for p in self.core_model.parameters() if p.requires_grad]
        max_norm = self.config.grad_clip if self.config.grad_clip > 0 else float("inf")
        grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm=max_norm)
        out["grad_norm"] = float(grad_norm.item())
        if not math.isfinite(out["grad_norm"]):
            self.optimizer.zero_grad(set_to_none=True)
            out["skipped"] = True
            self._note_nonfinite("gradient norm")
            return out
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr_at(self.step)
        self.optimizer.step()
        self.step += 1
        self.consecutive_nonfinite = 0
        if with_metrics:
            out["metrics"] = res.log_dict
        return out

    # ------------------------------------------------------------------ loop
    def fit(
        self,
        batches: Iterable[Mapping] | Callable[[int], Iterable[Mapping]],
        *,
        max_steps: int | None = None,
    ) -> list[dict]:
        """Train until ``batch_count`` reaches ``max_steps`` (default: ``config.max_steps``).

        Args:
            batches: a re-iterable source of collated batches (one pass = one epoch), or a
                callable ``epoch -> iterable``. After a resume the first ``batch_in_epoch``
                batches of the current epoch are skipped, so a deterministic source continues
                exactly where the saved run stopped.

        Returns:
            The metric rows written during this call.
        """
        cfg = self.config
        target = int(max_steps if max_steps is not None else cfg.max_steps)
        rows: list[dict] = []
        bar = None
        if cfg.progress and ddp.is_main_process() and self.batch_count < target:
            from tqdm.auto import tqdm

            bar = tqdm(total=target, initial=self.batch_count, desc="train", dynamic_ncols=True, leave=False)
        t0 = time.perf_counter()
        samples0 = self.sample_count
        last_save = self.batch_count
        last_eval = self.batch_count
        try:
            while self.batch_count < target:
                source = batches(self.epoch_count) if callable(batches) else batches
                it = iter(source)
                for _ in range(self.batch_in_epoch):  # resume inside an epoch
                    next(it, None)
                progressed = False
                for batch in it:
                    progressed = True
                    log_now = (self.batch_count + 1) % cfg.log_every == 0 or self.batch_count + 1 == target
                    out = self.train_step(batch, with_metrics=log_now)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(loss=f"{out['loss']:.4g}", skipped=self.skipped_total)
                    if log_now:
                        row = self._log_row(out, t0, samples0)
                        rows.append(row)
                    if cfg.save_every and self.batch_count - last_save >= cfg.save_every:
                        self.save()
                        last_save = self.batch_count
                    if self.eval_fn is not None and cfg.eval_every and self.batch_count - last_eval >= cfg.eval_every:
                        self.run_eval()
                        last_eval = self.batch_count
                    if self.batch_count >= target:
                        break
                if self.batch_count >= target:
                    break
                if not progressed and self.batch_in_epoch == 0:
                    break  # the source is empty (or an exhausted generator)
                self.epoch_count += 1
                self.batch_in_epoch = 0
        finally:
            if bar is not None:
                bar.close()
        if self.eval_fn is not None and self.batch_count != last_eval:
            self.run_eval()
        if self.out_dir is not None:
            self.save()
        return rows

    def _log_row(self, out: Mapping, t0: float, samples0: int) -> dict:
        metrics = out.get("metrics", {})
        metrics = ddp.all_reduce_mean(metrics, self.device) if ddp.is_distributed() else dict(metrics)
        dt = max(time.perf_counter() - t0, 1e-9)
        row = {
            "batch_count": self.batch_count,
            "step": self.step,
            "epoch": self.epoch_count,
            "sample_count": self.sample_count,
            "lr": self.optimizer.param_groups[0]["lr"],
            "loss": out["loss"],
            "grad_norm": out["grad_norm"],
            "skipped_total": self.skipped_total,
            "samples_per_s": (self.sample_count - samples0) / dt,
            "time_s": dt,
        }
        row.update({f"train/{k}": v for k, v in metrics.items()})
        self.history.append(row)
        if ddp.is_main_process():
            self._writer.write(row)
        return row

    def run_eval(self) -> dict:
        """Call ``eval_fn``, log its result, and save model-best.pt when ``best_metric`` improves."""
        if self.eval_fn is None:
            return {}
        result = dict(self.eval_fn(self))
        self.model.train()
        key = next((k for k in result if k == self.config.best_metric or k.endswith("/" + self.config.best_metric)), None)
        row = {"batch_count": self.batch_count, **{f"eval/{k}" if not k.startswith(("full_eval", "baseline")) else k: v for k, v in result.items()}}
        if ddp.is_main_process():
            self._writer.write(row)
        if key is not None and math.isfinite(float(result[key])) and float(result[key]) < self.best_value:
            self.best_value = float(result[key])
            if self.out_dir is not None:
                self.save(self.out_dir / "model-best.pt", log_dict=result)
        return result

    # ------------------------------------------------------------------ checkpoints
    def _args_namespace(self) -> argparse.Namespace:
        cfg = asdict(self.config)
        ns = {**{k: v for k, v in cfg.items()}, "base_lr": self.config.lr, "grad_clip_max_norm": self.config.grad_clip}
        ns.update(self.extra_args)
        ns.update(self._contract())
        arch = ckpt_io.arch_of(self.core_model)
        if arch:
            ns["pwkit_arch"] = arch
        ns["domains"] = list(self.data_domains)
        return argparse.Namespace(**ns)

    def _contract(self) -> dict:
        over = {k: self.extra_args[k] for k in ("max_scene_points", "max_robot_points") if k in self.extra_args}
        return ckpt_io.model_contract_of(self.core_model, **over)

    def checkpoint_payload(self, log_dict: Mapping | None = None) -> dict:
        """The checkpoint dict (official top-level keys plus ``pwkit_trainer``)."""
        contract = self._contract()
        return {
            "model": self.core_model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "args": self._args_namespace(),
            "exp_name": self.config.exp_name,
            "wandb_id": None,
            "batch_count": self.batch_count,
            "epoch_count": self.epoch_count,
            "sample_count": self.sample_count,
            "checkpoint_schema_version": ckpt_io.SCHEMA_VERSION,
            "model_contract": contract,
            "data_contract": {"domains": list(self.data_domains)},
            "pwkit_trainer": {
                "version": ckpt_io.TRAINER_STATE_VERSION,
                "step": self.step,
                "batch_in_epoch": self.batch_in_epoch,
                "skipped_total": self.skipped_total,
                "consecutive_nonfinite": self.consecutive_nonfinite,
                "best_value": self.best_value,
                "rng": ckpt_io.rng_state(),
                "log_dict": {k: float(v) for k, v in (log_dict or {}).items() if isinstance(v, (int, float))},
            },
        }

    def save(self, path: str | os.PathLike | None = None, *, log_dict: Mapping | None = None) -> Path | None:
        """Save on rank 0 (default ``<out_dir>/model-last.pt``); every rank waits for it."""
        if path is None:
            if self.out_dir is None:
                raise ConfigError("Trainer.save needs a path when TrainConfig.out_dir is None")
            path = self.out_dir / "model-last.pt"
        ddp.barrier()
        saved = None
        if ddp.is_main_process():
            saved = ckpt_io.save_checkpoint(path, self.checkpoint_payload(log_dict))
        ddp.barrier()
        return saved

    def load(self, path: str | os.PathLike, *, load_optimizer: bool = True, restore_rng: bool = True) -> None:
        """Restore model, optimizer, counters and RNG state from a checkpoint (exact resume)."""
        ck = ckpt_io.load_checkpoint(path, map_location="cpu")
        state = ck["model"]
        expected = set(self.core_model.state_dict())
        got = set(state)
        if got != expected:
            missing, extra = sorted(expected - got), sorted(got - expected)
            raise ckpt_io.FormatError(
                f"{str(path)!r}: model keys differ from this model; missing {missing[:10]}, extra {extra[:10]}"
            )
        self.core_model.load_state_dict(state)
        if load_optimizer:
            if "optimizer" not in ck:
                raise ckpt_io.FormatError(f"{str(path)!r} has no optimizer state; use load_optimizer=False")
            self.optimizer.load_state_dict(ck["optimizer"])
        self.batch_count = int(ck.get("batch_count", 0))
        self.epoch_count = int(ck.get("epoch_count", 0))
        self.sample_count = int(ck.get("sample_count", 0))
        tr = ck.get("pwkit_trainer", {})
        self.step = int(tr.get("step", self.batch_count))
        self.batch_in_epoch = int(tr.get("batch_in_epoch", 0))
        self.skipped_total = int(tr.get("skipped_total", 0))
        self.consecutive_nonfinite = int(tr.get("consecutive_nonfinite", 0))
        self.best_value = float(tr.get("best_value", math.inf))
        if restore_rng and "rng" in tr:
            ckpt_io.set_rng_state(tr["rng"])

    def with_config(self, **changes) -> TrainConfig:
        """A copy of the config with ``changes`` (for callers that re-create a Trainer)."""
        return replace(self.config, **changes)

    def close(self) -> None:
        self._writer.close()
