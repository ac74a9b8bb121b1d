"""Finetuning: start a training run from a released-format checkpoint's weights.

The paper finetunes a pretrained PointWorld model on new data with a fresh optimizer for about
5 % of the original run's steps. :func:`model_for_finetune` builds the checkpoint's architecture
with its weights (an official ``model-best.pt`` / ``model-last.pt`` or a slim ``.safetensors``,
read by `pwkit.model.checkpoint.load`), for training; the optimizer, step counters, learning-rate
schedule and RNG start fresh in the `Trainer` the caller builds. The normalisation statistics
(``norm_stats_per_step_*``, ``scene_norm_*``, ``robot_norm_*`` buffers) stay those of the
checkpoint, so predictions keep the scale the model was trained on, unless new statistics are
given (recomputed from the finetuning data, or a ``norm_stats.json``): then the domains they
cover are replaced and the others kept.

Conventions: domains are the checkpoint's (``data_contract``); finetuning data must come from
those domains (a new domain would need new rows in the per-domain buffers: not supported).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pwkit.errors import AssetError, ConfigError

FINETUNE_FRACTION = 0.05
"""Share of the original run's optimiser steps a finetune takes by default (the paper's 5 %)."""


@dataclass
class FinetuneInit:
    """What :func:`model_for_finetune` loaded.

    Attributes:
        model: the checkpoint's model with its weights, float32, in training mode.
        path: the checkpoint file.
        domains: the model's domains (the checkpoint's data contract).
        original_steps: the checkpoint's ``batch_count`` (None when it does not record one).
        model_contract: the checkpoint's 12-key model contract.
        norm_stats: ``"checkpoint"`` or ``"replaced"`` (with the domains replaced).
    """

    model: Any
    path: Path
    domains: list[str]
    original_steps: int | None
    model_contract: dict
    norm_stats: str = "checkpoint"
    replaced_domains: list[str] = field(default_factory=list)

    def replace_norm_stats(self, stats: Mapping) -> list[str]:
        """Replace the statistics of the domains ``stats`` (a ``norm_stats.json`` mapping) covers;
        the model's other domains keep the checkpoint's. Returns the domains replaced."""
        self.replaced_domains = _replace_norm_stats(self.model, stats, where=str(self.path))
        self.norm_stats = "replaced"
        return self.replaced_domains

    def default_steps(self, fallback: int, *, fraction: float = FINETUNE_FRACTION) -> int:
        """``fraction`` of the original run's steps (at least 1); ``fallback`` when unknown."""
        if not self.original_steps:
            return int(fallback)
        return max(1, round(fraction * self.original_steps))


def model_for_finetune(
    path: str | os.PathLike,
    *,
    data_domains: Sequence[str] | None = None,
    norm_stats: Mapping | None = None,
    device: str | None = None,
    shuffle_orders: bool = True,
) -> FinetuneInit:
    """Build a released-format checkpoint's model, with its weights, to finetune.

    Args:
        path: ``model-best.pt`` / ``model-last.pt`` (official layout) or a slim ``.safetensors``.
        data_domains: the domains of the finetuning data; each must be one of the checkpoint's.
        norm_stats: a ``norm_stats.json`` mapping whose domains replace the checkpoint's
            statistics (None: keep the checkpoint's).
        device: where the model goes (default CPU; the `Trainer` moves it anyway).
        shuffle_orders: PTv3 order shuffling (the release trains with it on).

    Returns:
        :class:`FinetuneInit`.

    Raises:
        AssetError: no such checkpoint (a FileNotFoundError).
        FormatError: not a PointWorld checkpoint (see `pwkit.model.checkpoint.load`).
        ConfigError: a data domain the checkpoint does not know.
    """
    from pwkit.model import checkpoint

    p = Path(path)
    if not p.is_file():
        raise AssetError(f"--init {str(p)!r}: no such checkpoint file")
    ck = checkpoint.load(p, mmap=False)
    domains = ck.domains
    unknown = [d for d in (data_domains or ()) if d not in domains]
    if unknown:
        raise ConfigError(f"--init {p}: the checkpoint's domains are {domains}; the data's {unknown} are not among "
                          "them (finetune on data of those domains, or pass --domains from them)")  # fmt: skip
    model = ck.build_model(device=device or "cpu", shuffle_orders=shuffle_orders)
    init = FinetuneInit(model=model, path=p, domains=list(domains), original_steps=ck.meta.get("batch_count") or None,
                        model_contract=dict(ck.model_contract))  # fmt: skip
    if norm_stats is not None:
        init.replace_norm_stats(norm_stats)
    model.train()
    for prm in model.scene_feature_encoder.scene_encoder.dinov3.parameters():
        prm.requires_grad_(False)  # frozen in the release too
    return init


def _replace_norm_stats(model, stats: Mapping, *, where: str) -> list[str]:
    """Fill the buffers of the domains ``stats`` has from it; the others keep theirs."""
    import torch

    s = stats.get("statistics") if isinstance(stats, Mapping) else None
    if not isinstance(s, Mapping) or not isinstance(stats.get("per_timestep_statistics"), Mapping):
        raise ConfigError(f"{where}: norm stats need 'statistics' and 'per_timestep_statistics'")
    doms = [d for d in model.domains if d in s and d in stats["per_timestep_statistics"]]
    if not doms:
        raise ConfigError(f"{where}: the new norm stats cover none of the model's domains {model.domains} "
                          f"(they have {sorted(s)})")  # fmt: skip
    names = ("norm_stats_per_step_mean", "norm_stats_per_step_var", "robot_norm_mean", "robot_norm_var",
             "scene_norm_mean", "scene_norm_var")  # fmt: skip
    keep = {n: getattr(model, n).detach().clone() for n in names}
    # set_norm_stats wants every domain: give it the new ones, and the old values elsewhere
    full = {
        "statistics": dict(s),
        "per_timestep_statistics": dict(stats["per_timestep_statistics"]),
    }
    for d in model.domains:
        if d not in doms:
            full["statistics"][d] = next(iter(s.values()))
            full["per_timestep_statistics"][d] = next(
                iter(stats["per_timestep_statistics"].values())
            )
    model.set_norm_stats(full)
    with torch.no_grad():
        for n in names:
            buf = getattr(model, n)
            for i, d in enumerate(model.domains):
                if d not in doms:
                    buf[i].copy_(keep[n][i])
    return doms


__all__ = ["FINETUNE_FRACTION", "FinetuneInit", "model_for_finetune"]
