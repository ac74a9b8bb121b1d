"""Training and evaluation metrics of PointWorld, with the official key names.

Conventions:
- Masks are (B, T, Ns) bool; ``pred_exists_supervised`` selects the predicted steps of existing,
  supervised points. Every mean is over that mask (and ``moved`` / ``static`` where named).
- ``l2`` is the per-point Euclidean error of the predicted flows, in metres.
- Confidence is 1 - (var - floor) / (ceiling - floor), clamped to [0, 1], with var the exp of the
  prepared (clamped) log-variance. ``*_conf`` metrics keep entries whose confidence is at least
  the (1 - keep_frac) quantile of the valid confidences.
- Missing subsets give NaN, never a silent zero.
- :class:`EvalAccumulator` averages per-batch metric dicts over a split into the official
  ``full_eval/<split>/<metric>`` layout (weights = samples of the metric's domain in the batch).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence

import torch

from pwkit.errors import ConfigError

__all__ = [
    "EvalAccumulator",
    "check_confidence_seed",
    "collect_metrics",
    "confidence_from_log_var",
    "filtered_metrics",
]


def confidence_from_log_var(log_var: torch.Tensor, *, var_floor: float = 1e-6, var_ceiling: float = 1e2) -> torch.Tensor:
    """Confidence in [0, 1] from a prepared log-variance.

    Args:
        log_var: (..., 1) or (..., 3) prepared log-variance; the variance is averaged over the
            last axis when it has 3 entries.

    Returns:
        (...) confidence.
    """
    var = torch.exp(log_var)
    var = var.mean(dim=-1) if var.shape[-1] > 1 else var.squeeze(-1)
    conf = 1.0 - (var - var_floor) / max(1e-12, var_ceiling - var_floor)
    return conf.clamp(0.0, 1.0)


def _stat(out: dict, name: str, x: torch.Tensor, mask: torch.Tensor, *, max_min: bool = False) -> None:
    if bool(mask.any()):
        sel = x[mask]
        out[f"{name}/mean"] = sel.mean().item()
        if max_min:
            out[f"{name}/max"] = sel.max().item()
            out[f"{name}/min"] = sel.min().item()
    else:
        out[f"{name}/mean"] = float("nan")
        if max_min:
            out[f"{name}/max"] = float("nan")
            out[f"{name}/min"] = float("nan")


@torch.no_grad()
def collect_metrics(
    *,
    per_point_loss: torch.Tensor,
    weights: torch.Tensor,
    moved: torch.Tensor,
    static: torch.Tensor,
    pred_exists_supervised: torch.Tensor,
    l2: torch.Tensor,
    log_var: torch.Tensor,
    pred_norm: torch.Tensor,
    config=None,
) -> dict[str, float]:
    """The official metrics dict of one batch (or one domain's samples of it).

    Args:
        per_point_loss: (B, T, Ns) loss before weights.
        weights: (B, T, Ns) point weights.
        moved, static, pred_exists_supervised: (B, T, Ns) bool.
        l2: (B, T, Ns) m.
        log_var: (B, T, Ns, 1|3) prepared log-variance.
        pred_norm: (B, T, Ns, 3) normalised predicted displacement.
        config: a :class:`pwkit.train._losses.LossConfig` (floor, ceiling, keep fraction).

    Returns:
        dynamics_loss, total_loss, l2{,_moved,_static}/mean, pred{,_moved,_static}/{mean,max,min},
        uncertainty/mean, confidence/{mean,std,max,min}, l2{,_moved,_static}_conf/mean,
        weights/{mean,sum}, moved_percentage, static_percentage, supervised_percentage.
    """
    from pwkit.train._losses import LossConfig

    cfg = config or LossConfig()
    pes = pred_exists_supervised
    m: dict[str, float] = {}
    n_valid = int(pes.sum().item())
    n_moved = int((moved & pes).sum().item())
    n_static = int((static & pes).sum().item())

    dyn = (per_point_loss * weights).sum().item()
    m["dynamics_loss"] = dyn
    m["total_loss"] = dyn

    _stat(m, "l2_moved", l2, moved & pes)
    _stat(m, "l2_static", l2, static & pes)
    _stat(m, "l2", l2, pes)
    _stat(m, "pred", pred_norm, pes, max_min=True)
    _stat(m, "pred_moved", pred_norm, pes & moved, max_min=True)
    _stat(m, "pred_static", pred_norm, pes & static, max_min=True)

    var = torch.exp(log_var)
    conf = confidence_from_log_var(log_var, var_floor=cfg.var_floor, var_ceiling=cfg.var_ceiling)
    if n_valid > 0:
        m["uncertainty/mean"] = var[pes].mean().item()
        vc = conf[pes]
        m["confidence/mean"] = vc.mean().item()
        m["confidence/std"] = vc.std(unbiased=False).item()
        m["confidence/max"] = vc.max().item()
        m["confidence/min"] = vc.min().item()
        thr = torch.quantile(vc, q=max(0.0, 1.0 - float(cfg.confidence_keep_frac)))
        conf_mask = conf >= thr
    else:
        for k in ("uncertainty/mean", "confidence/mean", "confidence/std", "confidence/max", "confidence/min"):
            m[k] = float("nan")
        conf_mask = torch.zeros_like(pes)

    _stat(m, "l2_moved_conf", l2, moved & pes & conf_mask)
    _stat(m, "l2_static_conf", l2, static & pes & conf_mask)
    _stat(m, "l2_conf", l2, pes & conf_mask)

    m["weights/mean"] = weights.mean().item()
    m["weights/sum"] = weights.sum().item()
    m["moved_percentage"] = n_moved / n_valid if n_valid else float("nan")
    m["static_percentage"] = n_static / n_valid if n_valid else float("nan")
    m["supervised_percentage"] = n_valid / l2.numel() if l2.numel() else float("nan")
    return m


@torch.no_grad()
def filtered_metrics(
    l2: torch.Tensor, keep: torch.Tensor, moved: torch.Tensor, static: torch.Tensor
) -> dict[str, float]:
    """filtered_l2{,_moved,_static}/mean: means of ``l2`` over ``keep`` (& moved / & static).

    Args:
        l2: (B, T, Ns) m.
        keep: (B, T, Ns) bool, the expert-confidence filter already ANDed with
            ``pred_exists_supervised``.
    """

    def mean(mask: torch.Tensor) -> float:
        return l2[mask].mean().item() if bool(mask.any()) else float("nan")

    return {
        "filtered_l2/mean": mean(keep),
        "filtered_l2_moved/mean": mean(keep & moved),
        "filtered_l2_static/mean": mean(keep & static),
    }


def check_confidence_seed(confidence_seed, seed: int) -> None:
    """Raise ConfigError unless every entry of ``confidence_seed`` equals ``seed``."""
    if isinstance(confidence_seed, torch.Tensor):
        vals = sorted({int(v) for v in confidence_seed.reshape(-1).tolist()})
    else:
        vals = [int(confidence_seed)]
    if vals != [int(seed)]:
        raise ConfigError(
            f"batch['confidence_seed'] is {vals!r} but the evaluation seed is {int(seed)!r}; "
            "the expert-confidence file was made with another seed"
        )


class _WeightedStat:
    __slots__ = ("w", "s", "ss", "lo", "hi")

    def __init__(self) -> None:
        self.w = 0.0
        self.s = 0.0
        self.ss = 0.0
        self.lo = math.inf
        self.hi = -math.inf

    def update(self, value: float, weight: float) -> None:
        if weight <= 0 or value is None or not math.isfinite(value):
            return
        self.w += weight
        self.s += value * weight
        self.ss += value * value * weight
        self.lo = min(self.lo, value)
        self.hi = max(self.hi, value)

    def summary(self) -> dict[str, float | int]:
        if self.w <= 0:
            return dict(mean=0.0, std=0.0, std_err=0.0, min=0.0, max=0.0, count=0)
        mean = self.s / self.w
        std = math.sqrt(max(self.ss / self.w - mean * mean, 0.0))
        return dict(
            mean=mean, std=std, std_err=std / math.sqrt(self.w), min=self.lo, max=self.hi, count=int(round(self.w))
        )


def _never_finite() -> dict[str, float | int]:
    nan = float("nan")
    return {"mean": nan, "count": 0, "std": nan, "std_err": nan, "min": nan, "max": nan}


class EvalAccumulator:
    """Average per-batch metric dicts over a split, as the official evaluator does.

    Each metric is weighted by the number of samples in the batch (or, for a metric whose name
    has a domain component, by that domain's samples). Non-finite values are skipped, as the
    official evaluator does, but counted: ``<name>/nonfinite`` (batches whose value was NaN/inf,
    written when > 0; a metric that was never finite gets ``count`` 0 and a NaN mean) and
    ``_meta/nonfinite_values`` (all of them). For every metric ``<name>/mean`` (or a metric
    without ``/mean``) the details ``count``, ``std``, ``std_err``, ``min`` and ``max`` over
    batches are written under ``<name>/``.

    Args:
        split: the split name used in the keys.
        domains: the model's domains.
    """

    def __init__(self, split: str, domains: Sequence[str], *, prefix: str = "full_eval") -> None:
        self.split = str(split)
        self.prefix = prefix
        self.domains = set(map(str, domains))
        self._stats: dict[str, _WeightedStat] = defaultdict(_WeightedStat)
        self._order: list[str] = []
        self.total_batches = 0
        self.total_sequences = 0
        self.total_frames = 0
        self.conf_kept = 0
        self.conf_total = 0
        self.nonfinite: dict[str, int] = defaultdict(int)

    def update(
        self,
        log_dict: Mapping[str, float],
        batch_domains: Sequence[str],
        *,
        num_frames: int = 11,
        kept_predictions: int | None = None,
        total_predictions: int | None = None,
    ) -> None:
        """Add one batch's metrics; ``kept``/``total`` predictions feed the confidence meta."""
        doms = [str(d) for d in batch_domains]
        counts = Counter(doms)
        self.total_batches += 1
        self.total_sequences += len(doms)
        self.total_frames += len(doms) * int(num_frames)
        if total_predictions is not None:
            self.conf_total += int(total_predictions)
            self.conf_kept += int(kept_predictions or 0)
        for k, v in log_dict.items():
            if isinstance(v, torch.Tensor):
                if v.numel() != 1:
                    continue
                v = float(v.item())
            if not isinstance(v, (int, float)):
                continue
            if not math.isfinite(float(v)):
                if k not in self._stats and k not in self.nonfinite:
                    self._order.append(k)
                self.nonfinite[k] += 1
                continue
            w = float(len(doms))
            for part in k.split("/"):
                if part in counts:
                    w = float(counts[part])
                    break
                if part in self.domains:
                    w = float(counts.get(part, len(doms)))
                    break
            if k not in self._stats:
                self._order.append(k)
            self._stats[k].update(float(v), w)

    def result(self) -> dict[str, float | int]:
        """The ``<prefix>/<split>/...`` dict."""
        base = f"{self.prefix}/{self.split}"
        out: dict[str, float | int] = {}
        done: set[str] = set()
        for name in self._order:
            summ = self._stats[name].summary() if name in self._stats else _never_finite()
            out[f"{base}/{name}"] = summ["mean"]
            stem = name.rsplit("/", 1)[0] if name.endswith("/mean") else name
            if name.rsplit("/", 1)[-1] not in {"max", "min"} and stem not in done:
                for key in ("count", "std", "std_err", "min", "max"):
                    out[f"{base}/{stem}/{key}"] = summ[key]
                done.add(stem)
            if self.nonfinite.get(name):
                out[f"{base}/{stem}/nonfinite" if name.endswith("/mean") else f"{base}/{name}/nonfinite"] = self.nonfinite[name]
        meta = f"{base}/_meta"
        out[f"{meta}/total_batches"] = self.total_batches
        out[f"{meta}/total_sequences"] = self.total_sequences
        out[f"{meta}/total_frames"] = self.total_frames
        out[f"{meta}/confidence/total_predictions"] = self.conf_total
        out[f"{meta}/confidence/kept_predictions"] = self.conf_kept
        out[f"{meta}/confidence/keep_fraction"] = self.conf_kept / self.conf_total if self.conf_total else 0.0
        out[f"{meta}/nonfinite_values"] = int(sum(self.nonfinite.values()))
        return out


def merge_results(parts: Iterable[Mapping[str, float | int]]) -> dict[str, float | int]:
    """Merge several ``result()`` dicts (different splits or prefixes) into one."""
    out: dict[str, float | int] = {}
    for p in parts:
        out.update(p)
    return out
