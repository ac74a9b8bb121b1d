"""Evaluation over a split with the official metric keys, plus two reference baselines.

Conventions:
- Results use the release's layout ``full_eval/<split>/<metric>`` (e.g.
  ``full_eval/test/l2_moved/mean``) with per-metric ``count/std/std_err/min/max`` and a
  ``_meta`` block; each baseline is reported with the same metric names under its own prefix
  (``baseline_zero/<split>/...``, ``baseline_rigid/<split>/...``).
- Baselines produce the model's output dict, so they go through the same loss and metrics:
  - zero motion: every scene point stays at its t = 0 position;
  - rigid: every scene point moves with the translation of its nearest existing robot (gripper)
    point at t = 0 (points farther than ``rigid_radius`` stay, when a radius is given).
  Their log-variance is 0 (variance 1), so their loss and confidence keys are not meaningful;
  compare the ``l2*`` keys.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence

import torch

from pwkit.data import keys as K
from pwkit.errors import ConfigError, UnknownNameError
from pwkit.train._losses import (
    LossConfig,
    domain_indices_for,
    normalize_flows,
    pointworld_loss,
    pred_exists_supervised_mask,
)
from pwkit.train._metrics import EvalAccumulator, confidence_from_log_var

__all__ = ["BASELINES", "evaluate", "rigid_follow_outputs", "zero_motion_outputs"]


def _outputs_from_relative(
    rel: torch.Tensor, batch: Mapping, norm_mean: torch.Tensor, norm_var: torch.Tensor, domains: Sequence[str]
) -> dict[str, torch.Tensor]:
    idx = domain_indices_for([str(d) for d in batch[K.DOMAIN]], domains, device=rel.device)
    pred = normalize_flows(rel, idx, norm_mean.to(rel.device), norm_var.to(rel.device))
    log_var = torch.zeros(rel.shape[:3] + (1,), dtype=rel.dtype, device=rel.device)
    return {
        "pred": pred,
        "log_var": log_var,
        "scene_relative_norm": pred,
        "scene_relative": rel,
        K.SCENE_FLOWS: batch[K.SCENE_FLOWS][:, :1] + rel,
        "confidence": confidence_from_log_var(log_var),
    }


def zero_motion_outputs(batch: Mapping, norm_mean: torch.Tensor, norm_var: torch.Tensor, domains: Sequence[str]) -> dict:
    """Outputs of the zero-motion baseline: scene_flows[:, t] = scene_flows[:, 0]."""
    rel = torch.zeros_like(batch[K.SCENE_FLOWS])
    return _outputs_from_relative(rel, batch, norm_mean, norm_var, domains)


def rigid_follow_outputs(
    batch: Mapping,
    norm_mean: torch.Tensor,
    norm_var: torch.Tensor,
    domains: Sequence[str],
    *,
    radius: float | None = None,
) -> dict:
    """Outputs of the rigid baseline: each scene point translates with its nearest gripper point.

    Args:
        batch: needs ``scene_flows`` (B, T, Ns, 3) and ``robot_flows`` (B, T, Nr, 3) m, and
            optionally ``robot_exists`` (B, T, Nr).
        radius: only scene points within this distance (m) of the gripper at t = 0 follow it.
    """
    if K.ROBOT_FLOWS not in batch:
        raise UnknownNameError("batch is missing 'robot_flows', needed by the rigid baseline")
    x0 = batch[K.SCENE_FLOWS][:, 0]  # (B, Ns, 3)
    robot = batch[K.ROBOT_FLOWS].to(x0.device)  # (B, T, Nr, 3)
    d = torch.cdist(x0, robot[:, 0])  # (B, Ns, Nr)
    if K.ROBOT_EXISTS in batch:
        ok = batch[K.ROBOT_EXISTS][:, 0].to(x0.device).bool()
        d = d.masked_fill(~ok[:, None, :], math.inf)
    dmin, j = d.min(dim=-1)  # (B, Ns)
    disp = robot - robot[:, :1]  # (B, T, Nr, 3)
    T = robot.shape[1]
    rel = torch.gather(disp, 2, j[:, None, :, None].expand(-1, T, -1, 3))  # (B, T, Ns, 3)
    follow = torch.isfinite(dmin)
    if radius is not None:
        follow &= dmin <= float(radius)
    rel = rel * follow[:, None, :, None].to(rel.dtype)
    return _outputs_from_relative(rel, batch, norm_mean, norm_var, domains)


BASELINES: dict[str, Callable] = {"baseline_zero": zero_motion_outputs, "baseline_rigid": rigid_follow_outputs}


@torch.no_grad()
def evaluate(
    predict: Callable[[Mapping], Mapping] | None,
    batches: Iterable[Mapping],
    *,
    split: str,
    domains: Sequence[str],
    norm_mean: torch.Tensor,
    norm_var: torch.Tensor,
    device: str | torch.device = "cpu",
    loss_config: LossConfig | None = None,
    baselines: bool = True,
    rigid_radius: float | None = None,
    confidence_file=None,
    seed: int | None = None,
    max_batches: int | None = None,
    progress: bool = False,
) -> dict[str, float | int]:
    """Evaluate a model (and the baselines) over a split.

    Args:
        predict: batch -> outputs (e.g. ``lambda b: model(b, training=False)``); None to report
            only the baselines.
        batches: collated batches.
        split: the split name used in the keys.
        domains, norm_mean, norm_var: the model's domains and (D, T, 3) statistics.
        confidence_file: an :class:`pwkit.train._confidence.ExpertConfidenceFile` (or a mapping
            domain -> file); when given, ``scene_filter_mask`` is injected and the filtered
            metrics are reported.
        seed: the evaluation seed the confidence file must carry.
        max_batches: stop after this many batches.

    Returns:
        The merged result dict. Per-batch metric values that are NaN/inf are left out of the
        means (as the official evaluator does) and counted under ``<metric>/nonfinite`` and
        ``<prefix>/<split>/_meta/nonfinite_values``.

    Raises:
        ConfigError: no batch at all (an empty split, ``max_batches`` < 1, or no model and no
            baselines).
    """
    from pwkit.train._trainer import batch_to_device

    if max_batches is not None and max_batches < 1:
        raise ConfigError(f"evaluate: max_batches must be >= 1 (or None), got {max_batches!r}")
    dev = torch.device(device)
    cfg = loss_config or LossConfig()
    accs: dict[str, EvalAccumulator] = {}
    if predict is not None:
        accs["full_eval"] = EvalAccumulator(split, domains, prefix="full_eval")
    if baselines:
        for name in BASELINES:
            accs[name] = EvalAccumulator(split, domains, prefix=name)
    it: Iterable = batches
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(batches, desc=f"eval [{split}]", leave=False)
    for i, batch in enumerate(it):
        if max_batches is not None and i >= max_batches:
            break
        batch = batch_to_device(batch, dev)
        if confidence_file is not None:
            from pwkit.train._confidence import scene_filter_mask

            batch["scene_filter_mask"] = scene_filter_mask(batch, confidence_file, grid_size=0.015)
            batch["confidence_seed"] = torch.full((len(batch[K.DOMAIN]),), int(seed if seed is not None else 42))
        doms = [str(d) for d in batch[K.DOMAIN]]
        T = int(batch[K.SCENE_FLOWS].shape[1])
        kept = total = None
        if confidence_file is not None:
            pes = pred_exists_supervised_mask(batch)
            kept = int((batch["scene_filter_mask"] & pes).sum())
            total = int(pes.sum())
        for name, acc in accs.items():
            if name == "full_eval":
                outputs = predict(batch)
            elif name == "baseline_rigid":
                outputs = rigid_follow_outputs(batch, norm_mean, norm_var, domains, radius=rigid_radius)
            else:
                outputs = BASELINES[name](batch, norm_mean, norm_var, domains)
            outputs = {k: (v.float() if isinstance(v, torch.Tensor) and v.is_floating_point() else v) for k, v in outputs.items()}
            res = pointworld_loss(
                outputs, batch, norm_mean, norm_var, domains=domains, training=False, config=cfg, seed=seed
            )
            acc.update(res.log_dict, doms, num_frames=T, kept_predictions=kept, total_predictions=total)
    n_batches = max((acc.total_batches for acc in accs.values()), default=0)
    if n_batches == 0:
        raise ConfigError(f"evaluate: split {split!r} gave no batches (no clips in it, or max_batches=0); "
                          "metrics of zero clips would be meaningless")
    out: dict[str, float | int] = {}
    for acc in accs.values():
        out.update(acc.result())
    return out
