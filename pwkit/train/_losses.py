"""The PointWorld training loss: heteroscedastic Huber on normalised scene displacements.

Conventions:
- Batches are collated dicts with the released key names: ``gt_scene_flows`` (B, T, Ns, 3) m,
  ``gt_scene_flows_relative`` (B, T, Ns, 3) m (displacement from t = 0, clipped to +-0.5 m),
  ``point_weights`` (B, T, Ns) (non-negative, summing to 1 over the batch), boolean masks
  ``scene_exists``, ``scene_supervised_mask``, ``scene_moved_mask``, ``scene_static_mask``
  (B, T, Ns) and ``scene_context_mask`` (B, T, Ns, 1), and ``__domain__`` (a list of B names).
- Model outputs: ``pred`` and ``scene_relative_norm`` (B, T, Ns, 3), normalised displacements;
  ``log_var`` (B, T, Ns, 1); ``scene_flows`` (B, T, Ns, 3) m.
- Normalisation statistics are per domain and per step: ``norm_mean`` / ``norm_var`` (D, T, 3),
  indexed by the sample's position in the model's domain list.
- Loss per point: mean over xyz of 0.5 * (Huber_delta(pred, gt) / exp(s) + w * s), with s the
  log-variance clamped to [log 1e-6, log 1e2]; the total is the ``point_weights``-weighted sum.
- Simulation domains (name contains a keyword such as ``behavior``) get one constant s per batch:
  log of the mean clamped variance over the real samples, or log(1e-3) if all are simulated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import torch

from pwkit.data import keys as K
from pwkit.errors import ConfigError, ShapeError, UnknownNameError

__all__ = [
    "LossConfig",
    "LossOutput",
    "domain_indices_for",
    "is_sim_domain",
    "normalize_flows",
    "pointworld_loss",
    "prepare_log_var",
    "pred_exists_supervised_mask",
    "unnormalize_flows",
]


@dataclass(frozen=True)
class LossConfig:
    """Constants of the official loss (defaults are the release's)."""

    huber_delta: float = 5.0
    """Huber transition point, in normalised units."""
    var_floor: float = 1e-6
    """Smallest variance the log-variance is clamped to."""
    var_ceiling: float = 1e2
    """Largest variance the log-variance is clamped to."""
    sim_var_const: float = 1e-3
    """Variance used for simulation samples when the batch holds no real sample."""
    uncertainty_logvar_weight: float = 1.0
    """Weight of the log-variance term of the Gaussian-style NLL."""
    sim_domain_keywords: tuple[str, ...] = ("behavior",)
    """A domain whose name contains one of these is a simulation domain."""
    confidence_keep_frac: float = 0.8
    """Fraction of valid predictions kept by the ``*_conf`` metrics (top confidences)."""

    def __post_init__(self) -> None:
        if not self.huber_delta > 0:
            raise ConfigError(f"LossConfig.huber_delta must be > 0, got {self.huber_delta!r}")
        if not 0 < self.var_floor < self.var_ceiling:
            raise ConfigError(
                f"LossConfig needs 0 < var_floor < var_ceiling, got {self.var_floor!r}, {self.var_ceiling!r}"
            )
        if not self.sim_var_const > 0:
            raise ConfigError(f"LossConfig.sim_var_const must be > 0, got {self.sim_var_const!r}")
        if not 0.0 <= self.confidence_keep_frac <= 1.0:
            raise ConfigError(
                f"LossConfig.confidence_keep_frac must be in [0, 1], got {self.confidence_keep_frac!r}"
            )

    @property
    def log_var_min(self) -> float:
        return math.log(self.var_floor)

    @property
    def log_var_max(self) -> float:
        return math.log(self.var_ceiling)


@dataclass
class LossOutput:
    """What :func:`pointworld_loss` returns.

    Attributes:
        total_loss: () float32, differentiable.
        per_point_loss: (B, T, Ns) float32, differentiable, before the point weights.
        log_dict: metric name -> float (empty when ``with_metrics=False``).
        terms: intermediate tensors, detached: ``gt_target_norm`` (B, T, Ns, 3),
            ``log_var_prepared`` (B, T, Ns, 1), ``pred_exists_supervised`` (B, T, Ns) bool,
            ``huber_elementwise`` (B, T, Ns, 3), ``l2`` (B, T, Ns) m.
        sim_logvar_constant: the log-variance used for simulation samples, or None.
    """

    total_loss: torch.Tensor
    per_point_loss: torch.Tensor
    log_dict: dict[str, float] = field(default_factory=dict)
    terms: dict[str, torch.Tensor] = field(default_factory=dict)
    sim_logvar_constant: float | None = None


def is_sim_domain(domain: str, keywords: Sequence[str] = ("behavior",)) -> bool:
    """Whether ``domain`` (or its part before a ``+``) names a simulation domain."""
    candidates = {str(domain), str(domain).split("+", 1)[0]}
    return any(kw and kw in cand for cand in candidates for kw in keywords)


def domain_indices_for(batch_domains: Sequence[str], domains: Sequence[str], *, device=None) -> torch.Tensor:
    """Index of each sample's domain in the model's domain list.

    Args:
        batch_domains: (B,) domain name of each sample (``batch["__domain__"]``).
        domains: the model's domains, in the order of its normalisation buffers.

    Returns:
        (B,) int64.

    Raises:
        UnknownNameError: a sample's domain is not among ``domains``.
    """
    lookup = {d: i for i, d in enumerate(domains)}
    out = []
    for d in batch_domains:
        if d not in lookup:
            raise UnknownNameError(f"batch domain {d!r} is not a model domain; choose from {list(domains)!r}")
        out.append(lookup[d])
    return torch.tensor(out, dtype=torch.long, device=device)


def _check_stats(x: torch.Tensor, dom_idx: torch.Tensor, mean: torch.Tensor, var: torch.Tensor) -> None:
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ShapeError(f"flows must be (B, T, Ns, 3), got {tuple(x.shape)}")
    if dom_idx.ndim != 1 or dom_idx.shape[0] != x.shape[0]:
        raise ShapeError(f"domain_indices must be ({x.shape[0]},), got {tuple(dom_idx.shape)}")
    if mean.ndim != 3 or mean.shape[1:] != (x.shape[1], 3) or var.shape != mean.shape:
        raise ShapeError(
            f"norm_mean / norm_var must be (D, {x.shape[1]}, 3), got {tuple(mean.shape)} / {tuple(var.shape)}"
        )


def normalize_flows(
    x: torch.Tensor, domain_indices: torch.Tensor, norm_mean: torch.Tensor, norm_var: torch.Tensor
) -> torch.Tensor:
    """(x - mean_t) / sqrt(var_t) with each sample's domain statistics.

    Args:
        x: (B, T, Ns, 3) displacements from t = 0, m.
        domain_indices: (B,) int64 rows of the statistics.
        norm_mean: (D, T, 3) per-step mean, m.
        norm_var: (D, T, 3) per-step variance, m^2.
    """
    _check_stats(x, domain_indices, norm_mean, norm_var)
    idx = domain_indices.to(norm_mean.device)
    mean = norm_mean[idx].unsqueeze(2)
    sigma = norm_var[idx].sqrt().unsqueeze(2)
    return (x - mean) / sigma


def unnormalize_flows(
    x: torch.Tensor, domain_indices: torch.Tensor, norm_mean: torch.Tensor, norm_var: torch.Tensor
) -> torch.Tensor:
    """Inverse of :func:`normalize_flows`: x * sqrt(var_t) + mean_t, in m."""
    _check_stats(x, domain_indices, norm_mean, norm_var)
    idx = domain_indices.to(norm_mean.device)
    return x * norm_var[idx].sqrt().unsqueeze(2) + norm_mean[idx].unsqueeze(2)


def _mask(batch: Mapping, key: str) -> torch.Tensor:
    if key not in batch:
        raise UnknownNameError(f"batch is missing {key!r} (a (B, T, Ns) bool mask)")
    m = batch[key]
    if not isinstance(m, torch.Tensor):
        raise ShapeError(f"batch[{key!r}] must be a tensor, got {type(m).__name__}")
    if m.ndim == 4 and m.shape[-1] == 1:
        m = m.squeeze(-1)
    return m.bool()


def pred_exists_supervised_mask(batch: Mapping) -> torch.Tensor:
    """(B, T, Ns) bool: predicted step (not context), existing point, supervised."""
    context = _mask(batch, K.SCENE_CONTEXT_MASK)
    return (~context) & _mask(batch, K.SCENE_EXISTS) & _mask(batch, K.SCENE_SUPERVISED_MASK)


def prepare_log_var(
    log_var: torch.Tensor,
    batch_domains: Sequence[str],
    config: LossConfig | None = None,
) -> tuple[torch.Tensor, float | None]:
    """Substitute the constant log-variance of simulation samples, then clamp.

    Args:
        log_var: (B, T, Ns, 1) predicted log-variance.
        batch_domains: (B,) domain of each sample.
        config: loss constants.

    Returns:
        The prepared (B, T, Ns, 1) log-variance, and the constant used for simulation samples
        (None when the batch has none). The constant is computed without gradient from the real
        samples' clamped values, over every entry (t = 0 and padding included).
    """
    cfg = config or LossConfig()
    if log_var.ndim != 4:
        raise ShapeError(f"log_var must be (B, T, Ns, 1|3), got {tuple(log_var.shape)}")
    B = log_var.shape[0]
    if len(batch_domains) != B:
        raise ShapeError(f"batch['__domain__'] has {len(batch_domains)} entries, expected B = {B}")
    lo, hi = cfg.log_var_min, cfg.log_var_max
    sim = [is_sim_domain(d, cfg.sim_domain_keywords) for d in batch_domains]
    const: float | None = None
    if any(sim):
        sim_b = torch.tensor(sim, dtype=torch.bool, device=log_var.device)
        real_b = ~sim_b
        if bool(real_b.any()):
            real = log_var.detach().clamp(min=lo, max=hi)[real_b]
            mean_var = real.exp().mean().clamp(min=float(cfg.var_floor), max=float(cfg.var_ceiling))
            const = float(mean_var.log().item())
        else:
            const = math.log(cfg.sim_var_const)
        sim_mask = sim_b.view(B, 1, 1, 1).expand_as(log_var)
        log_var = torch.where(sim_mask, torch.full_like(log_var, const), log_var)
    return log_var.clamp(min=lo, max=hi), const


def pointworld_loss(
    outputs: Mapping[str, torch.Tensor],
    batch: Mapping,
    norm_mean: torch.Tensor,
    norm_var: torch.Tensor,
    *,
    domains: Sequence[str],
    domain_indices: torch.Tensor | None = None,
    training: bool = False,
    config: LossConfig | None = None,
    with_metrics: bool = True,
    seed: int | None = None,
) -> LossOutput:
    """The official PointWorld loss and, optionally, its metrics dict.

    Args:
        outputs: model outputs (``scene_relative_norm``, ``log_var``, and for the metrics
            ``pred`` and ``scene_flows``).
        batch: collated batch (see the module docstring).
        norm_mean: (D, T, 3) per-step displacement mean, m, of the model's domains.
        norm_var: (D, T, 3) per-step displacement variance (already floored), m^2.
        domains: the model's domains, in the order of the statistics rows.
        domain_indices: (B,) rows of the statistics; derived from ``batch["__domain__"]`` if None.
        training: when False and the batch has ``scene_filter_mask``, the filtered metrics are added.
        config: loss constants.
        with_metrics: compute the metrics dict (no gradient) as well.
        seed: when given, ``batch["confidence_seed"]`` must equal it (the file's seed).

    Returns:
        A :class:`LossOutput`.

    Raises:
        UnknownNameError: a required key is missing or a domain is unknown.
        ShapeError: shapes disagree.
        ConfigError: negative point weights, or a confidence seed mismatch.
    """
    from pwkit.train import _metrics

    cfg = config or LossConfig()
    for key in ("scene_relative_norm", "log_var") + (("pred", K.SCENE_FLOWS) if with_metrics else ()):
        if key not in outputs:
            raise UnknownNameError(f"model outputs are missing {key!r}")
    for key in (K.GT_SCENE_FLOWS_RELATIVE, K.POINT_WEIGHTS, K.DOMAIN) + (
        (K.GT_SCENE_FLOWS,) if with_metrics else ()
    ):
        if key not in batch:
            raise UnknownNameError(f"batch is missing {key!r}")

    batch_domains = [str(d) for d in batch[K.DOMAIN]]
    out_norm = outputs["scene_relative_norm"].float()  # bf16 under autocast: the loss runs in fp32
    device = out_norm.device
    if domain_indices is None:
        domain_indices = domain_indices_for(batch_domains, domains, device=device)
    domain_indices = torch.as_tensor(domain_indices, dtype=torch.long, device=device)

    weights = batch[K.POINT_WEIGHTS].to(device)
    if bool((weights < 0).any()):
        raise ConfigError("batch['point_weights'] must be non-negative")
    if weights.shape != out_norm.shape[:3]:
        raise ShapeError(
            f"batch['point_weights'] must be {tuple(out_norm.shape[:3])}, got {tuple(weights.shape)}"
        )

    gt_norm = normalize_flows(
        batch[K.GT_SCENE_FLOWS_RELATIVE].to(device), domain_indices, norm_mean.to(device), norm_var.to(device)
    )
    pes = pred_exists_supervised_mask(batch).to(device)
    log_var, const = prepare_log_var(outputs["log_var"].float(), batch_domains, cfg)

    huber = torch.nn.functional.huber_loss(out_norm, gt_norm, reduction="none", delta=cfg.huber_delta)
    with torch.autocast(device_type=device.type, enabled=False):
        huber32 = huber.float()
        s = log_var.float()
        if s.shape[-1] == 1:
            s = s.expand_as(huber32)
        per_dim = 0.5 * (huber32 / torch.exp(s) + cfg.uncertainty_logvar_weight * s)
        per_point = per_dim.mean(dim=-1)
    total = (per_point * weights).sum()

    result = LossOutput(total_loss=total, per_point_loss=per_point, sim_logvar_constant=const)
    result.terms = {
        "gt_target_norm": gt_norm.detach(),
        "log_var_prepared": log_var.detach(),
        "pred_exists_supervised": pes,
        "huber_elementwise": huber.detach(),
    }
    if with_metrics:
        with torch.no_grad():
            flows = outputs[K.SCENE_FLOWS].detach().float()
            gt = batch[K.GT_SCENE_FLOWS].to(device)
            l2 = torch.linalg.vector_norm(flows - gt, dim=-1)
            result.terms["l2"] = l2
            moved = _mask(batch, K.SCENE_MOVED_MASK).to(device)
            static = _mask(batch, K.SCENE_STATIC_MASK).to(device)
            args = dict(
                per_point_loss=per_point.detach(),
                weights=weights,
                moved=moved,
                static=static,
                pred_exists_supervised=pes,
                l2=l2,
                log_var=log_var.detach(),
                pred_norm=outputs["pred"].detach().float(),
            )
            log = _metrics.collect_metrics(**args, config=cfg)
            keys = list(log)
            for d in domains:
                sel = [i for i, bd in enumerate(batch_domains) if bd == d]
                if sel:
                    idx = torch.tensor(sel, dtype=torch.long, device=device)
                    dm = _metrics.collect_metrics(**{k: v[idx] for k, v in args.items()}, config=cfg)
                else:
                    dm = {k: float("nan") for k in keys}
                log.update({f"{d}/{k}": v for k, v in dm.items()})
            if not training and "scene_filter_mask" in batch:
                if seed is not None and "confidence_seed" in batch:
                    _metrics.check_confidence_seed(batch["confidence_seed"], seed)
                filt = batch["scene_filter_mask"].to(device).bool() & pes
                log.update(_metrics.filtered_metrics(l2, filt, moved, static))
            result.log_dict = log
    return result
