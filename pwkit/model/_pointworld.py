"""The PointWorld model: scene and robot embeddings, PTv3 dynamics predictor, heads, norm buffers.

Conventions: the input is a collated batch (see the data layer) with ``scene_flows (B, T, Ns, 3)``
(only ``t = 0`` is read), ``scene_features (B, 1, Ns, Ds)``, ``scene_exists (B, T, Ns)``,
``robot_flows (B, T, Nr, 3)``, ``robot_features (B, T, Nr, Fr)``, ``robot_exists (B, T, Nr)``,
camera keys ``cam<k>_*`` and ``__domain__`` (list of B domain names). T = 11.

Outputs: ``pred`` (B, T, Ns, 3) normalised displacement from t = 0 (``pred[:, 0] = 0``),
``log_var`` (B, T, Ns, 1), ``scene_relative_norm`` (= pred), ``scene_relative`` (metres),
``scene_flows`` (B, T, Ns, 3) absolute positions in metres and ``confidence`` (B, T, Ns) in
[0, 1] (1 - normalised variance). Module names and state-dict keys are those of the release's
``BaseModel``, so its checkpoints load unchanged.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import nn

from pwkit.data import CONTEXT_HORIZON, FEATURE_DIMS, NUM_STEPS, PRED_HORIZON  # re-exported
from pwkit.data import keys as K
from pwkit.errors import ConfigError, ShapeError, UnknownNameError
from pwkit.model._featurizer import SceneFeatureEncoder
from pwkit.model._fused import fusable, linear, linear_gelu
from pwkit.model._ptv3 import MLP, PointTransformerV3, resolve_ptv3_config

VAR_FLOOR = 1e-6
VAR_CEILING = 1e2
SIM_VAR_CONST = 1e-3
SIM_DOMAIN_KEYWORDS = ("behavior",)



def posemb_sincos(pos: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """Sin/cos embedding ``(..., dim)`` of scalar positions with log-spaced periods."""
    if dim % 2:
        raise ConfigError(f"embedding dim must be even; got {dim}")
    frac = torch.linspace(0, 1, dim // 2, device=pos.device)
    period = min_period * (max_period / min_period) ** frac
    x = pos.unsqueeze(-1) / period * 2 * math.pi
    return torch.cat([torch.sin(x), torch.cos(x)], -1)


class TemporalEmbedding(nn.Module):
    def __init__(self, embed_dim: int, device=None):
        super().__init__()
        self.embed_dim = embed_dim
        self.mlp = nn.Sequential(nn.Linear(embed_dim, embed_dim, device=device), nn.SiLU(),
                                 nn.Linear(embed_dim, embed_dim, device=device))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(posemb_sincos(t, self.embed_dim))


class DynamicsPredictor(nn.Module):
    """PTv3 over [scene t=0 ; robot all steps] points, FiLM skips, dynamics and log-variance heads."""

    def __init__(self, ptv3_config: Mapping[str, Any], in_channels: int, num_steps: int = NUM_STEPS,
                 *, grid_size: float = 0.015, dynamics_head_init_scale: float = 1.0):
        super().__init__()
        self.in_c, self.T = in_channels, num_steps
        self.predictor_model = PointTransformerV3(**ptv3_config)
        self.dynamics_head = nn.Sequential(MLP(in_channels, 128, 128), nn.Linear(128, 3 * (num_steps - 1)))
        self.u_dim = 1
        self.log_var_head = nn.Sequential(MLP(in_channels, 128, 128), nn.Linear(128, self.u_dim * (num_steps - 1)))
        self.skip_film_gamma = nn.Parameter(torch.ones(1, 1, in_channels))
        self.skip_film_beta = nn.Parameter(torch.zeros(1, 1, in_channels))
        self.robot_film_gamma = nn.Parameter(torch.ones(1, 1, in_channels))
        self.robot_film_beta = nn.Parameter(torch.zeros(1, 1, in_channels))
        self.register_buffer("_grid_size", torch.tensor([float(grid_size)]), persistent=False)
        if not self.skip_film_gamma.is_meta:
            with torch.no_grad():
                nn.init.kaiming_normal_(self.dynamics_head[-1].weight)
                self.dynamics_head[-1].weight.mul_(dynamics_head_init_scale)
                self.dynamics_head[-1].bias.zero_()
                self.log_var_head[-1].bias.fill_(math.log(0.005**2))

    def forward(self, scene_coord0: torch.Tensor, scene_feat0: torch.Tensor, scene_exists0: torch.Tensor,
                robot_coord: torch.Tensor, robot_feat: torch.Tensor, robot_exists: torch.Tensor,
                *, generator: torch.Generator | None = None, grid_frame=None,
                with_log_var: bool = True) -> dict[str, torch.Tensor]:
        """``grid_frame``: optional ``(origin (3,), largest grid coordinate)`` of a larger batch
        this one is a part of, so that its samples are voxelized and serialized as in that batch.
        ``with_log_var=False`` skips the log-variance head (the output has no ``log_var``)."""
        b, ns, _ = scene_coord0.shape
        t, nr = robot_coord.shape[1:3]
        dev = scene_coord0.device
        coord = torch.cat([scene_coord0, robot_coord.reshape(b, t * nr, 3)], 1)
        feat = torch.cat([scene_feat0, robot_feat.reshape(b, t * nr, -1)], 1)
        exists = torch.cat([scene_exists0, robot_exists.reshape(b, t * nr)], 1).bool()
        is_robot = torch.zeros(b, ns + t * nr, dtype=torch.bool, device=dev)
        is_robot[:, ns:] = True
        batch = torch.arange(b, device=dev).repeat_interleave(ns + t * nr)
        ex = exists.flatten()
        every = bool(ex.all())
        if every:  # every point exists (planning): the packed batch is a reshape
            coord, feat, robot_mask = coord.reshape(-1, 3), feat.reshape(-1, feat.shape[-1]), is_robot.flatten()
        else:
            coord, feat, batch, robot_mask = coord[exists], feat[exists], batch[ex], is_robot.flatten()[ex]
        data = {"coord": coord, "feat": feat, "batch": batch, "grid_size": self._grid_size}
        if grid_frame is not None:
            data["grid_origin"], data["grid_max"] = grid_frame
        point = self.predictor_model(data, generator=generator)
        if not bool(robot_mask.any()):
            raise ShapeError("the dynamics predictor needs robot points (robot_exists is all False)")
        # the heads run in float32 even under autocast, as in the release
        with torch.autocast(dev.type, enabled=False):
            return self._heads(point.feat.float(), scene_feat0.float(), None if every else ex, robot_mask,
                               b, ns, t, nr, with_log_var)

    def _heads(self, pf, scene_feat0, exists, robot_mask, b, ns, t, nr, with_log_var=True):
        """FiLM-modulated scene features and the robot summary -> the heads, from the backbone's
        point features ``pf``: the rows of the points ``exists`` (B * (Ns + T Nr),) marks, or of
        every point when ``exists`` is None."""
        if exists is None:  # every point exists (planning): views, no masked copies
            rows = pf.view(b, ns + t * nr, self.in_c)
            scene_out = rows[:, :ns]
            summary = rows[:, ns:].amax(1, keepdim=True)  # (B, 1, C)
        else:
            exists = exists.view(b, ns + t * nr)
            scene_out = pf.new_zeros(b, ns, self.in_c)
            scene_out[exists[:, :ns]] = pf[~robot_mask]
            robot_out = pf.new_full((b, t * nr, self.in_c), float("-inf"))
            rex = exists[:, ns:]
            robot_out[rex] = pf[robot_mask]
            summary = robot_out.amax(1, keepdim=True)
            summary = torch.where(rex.any(1).view(b, 1, 1), summary, torch.zeros_like(summary))
        h = (scene_out + scene_feat0 * self.skip_film_gamma + self.skip_film_beta
             + summary.expand(-1, ns, -1) * self.robot_film_gamma + self.robot_film_beta)
        dyn = _head(self.dynamics_head, h).view(b, ns, self.T - 1, 3).permute(0, 2, 1, 3)
        out = {"pred": torch.cat([dyn.new_zeros(b, 1, ns, 3), dyn], 1)}
        if with_log_var:
            lv = _head(self.log_var_head, h).view(b, ns, self.T - 1, self.u_dim).permute(0, 2, 1, 3)
            out["log_var"] = torch.cat([lv.new_zeros(b, 1, ns, self.u_dim), lv], 1)
        return out


def _head(head: nn.Sequential, h: torch.Tensor) -> torch.Tensor:
    """``head(h)`` for an ``MLP -> Linear`` head; in CPU inference its fc1 + GELU is one fused call."""
    mlp, last = head[0], head[1]
    if head.training or not (fusable(h) and isinstance(mlp.act, nn.GELU) and mlp.act.approximate == "none"):
        return head(h)
    x = linear_gelu(h.reshape(-1, h.shape[-1]), mlp.fc1)
    return linear(linear(x, mlp.fc2), last).view(*h.shape[:-1], -1)


def prepare_log_var_for_confidence(log_var: torch.Tensor, domains: Sequence[str]) -> torch.Tensor:
    """Clamp log-variance to [log 1e-6, log 1e2]; simulated domains get a substitute constant."""
    b = log_var.shape[0]
    if len(domains) != b:
        raise ShapeError(f"__domain__ has {len(domains)} entries; expected batch size {b}")
    sim = torch.tensor([any(k in d for k in SIM_DOMAIN_KEYWORDS) for d in domains], device=log_var.device)
    lo, hi = math.log(VAR_FLOOR), math.log(VAR_CEILING)
    if bool(sim.any()):
        if bool((~sim).any()):
            real = log_var.detach().clamp(lo, hi)[~sim]
            const = float(real.exp().mean().clamp(VAR_FLOOR, VAR_CEILING).log())
        else:
            const = math.log(SIM_VAR_CONST)
        log_var = torch.where(sim.view(b, 1, 1, 1).expand_as(log_var), torch.full_like(log_var, const), log_var)
    return log_var.clamp(lo, hi)


def confidence_from_log_var(log_var: torch.Tensor, domains: Sequence[str]) -> torch.Tensor:
    """``1 - (var - 1e-6) / (1e2 - 1e-6)`` with the clamped variance -> (B, T, Ns)."""
    var = prepare_log_var_for_confidence(log_var, domains).exp()
    var = var.squeeze(-1) if var.shape[-1] == 1 else var.mean(-1)
    return 1.0 - (var - VAR_FLOOR) / max(1e-12, VAR_CEILING - VAR_FLOOR)


class PointWorldModel(nn.Module):
    """The released ``BaseModel`` (same module tree and state-dict keys).

    Args:
        predictor_dim: C, the point-feature width.
        ptv3: PTv3 size ("small" | "base" | "large") or a ``ptv3_arch`` blueprint mapping.
        domains: training domains; their order is the domain index of the norm buffers.
        scene_features_dim / robot_features_dim: Ds / Fr (defaults from :data:`FEATURE_DIMS`).
        ptv3_patch_size: attention patch size (256 in the release).
        grid_size: stage-0 voxel size in metres. depth_threshold: featurizer depth test (m).
        dinov3_config: ViT kwargs (default ViT-L/16).
        norm_stats: the ``norm_stats.json`` content to fill the norm buffers (else mean 0 / var 1
            placeholders, to be overwritten by a checkpoint).
        shuffle_orders: PTv3 order shuffling (the release has it on, also at inference).
        device: e.g. "meta" to build without allocating.
    """

    def __init__(self, predictor_dim: int, ptv3: str | Mapping[str, Any], domains: Sequence[str], *,
                 scene_features_dim: int | None = None, robot_features_dim: int | None = None,
                 ptv3_patch_size: int = 256, grid_size: float = 0.015, depth_threshold: float = 0.003,
                 dinov3_config: Mapping[str, Any] | None = None,
                 norm_stats: Mapping[str, Any] | None = None, shuffle_orders: bool = True,
                 device: str | torch.device | None = None):
        super().__init__()
        domains = [str(d) for d in domains]
        if not domains:
            raise ConfigError("domains must name at least one domain, e.g. ['droid']")
        ds, fr = scene_features_dim, robot_features_dim
        if ds is None or fr is None:
            if norm_stats is not None:
                st = norm_stats["statistics"][domains[0]]
                ds = ds or len(st[K.SCENE_FEATURES]["mean"])
                fr = fr or len(st[K.ROBOT_FEATURES]["mean"])
            elif tuple(domains) in FEATURE_DIMS:
                d0, d1 = FEATURE_DIMS[tuple(domains)]
                ds, fr = ds or d0, fr or d1
            else:
                raise ConfigError(
                    f"feature dims for domains {domains!r} are unknown; pass scene_features_dim and "
                    f"robot_features_dim (known sets: {[list(k) for k in FEATURE_DIMS]})")
        self.T = NUM_STEPS
        self.channels = int(predictor_dim)
        self.domains = domains
        self.domain_to_index = {d: i for i, d in enumerate(domains)}
        self.config = dict(predictor_dim=self.channels, ptv3=ptv3 if isinstance(ptv3, str) else dict(ptv3),
                           domains=list(domains), scene_features_dim=int(ds), robot_features_dim=int(fr),
                           ptv3_patch_size=int(ptv3_patch_size), grid_size=float(grid_size),
                           depth_threshold=float(depth_threshold),
                           dinov3_config=None if dinov3_config is None else dict(dinov3_config))
        ptv3_cfg = resolve_ptv3_config(ptv3, self.channels, patch_size=ptv3_patch_size,
                                       shuffle_orders=shuffle_orders)
        ctx = torch.device(device) if device is not None else None
        with ctx if ctx is not None else contextlib.nullcontext():
            self.scene_feature_encoder = SceneFeatureEncoder(
                self.channels, int(ds), dinov3_config=dinov3_config, depth_threshold=depth_threshold)
            self.robot_proj = MLP(int(fr), self.channels, self.channels)
            self.time_embed = TemporalEmbedding(self.channels)
            self.robot_type_emb = nn.Parameter(torch.zeros(1, self.channels))
            self.register_buffer("time_steps", torch.linspace(0, 1, self.T))
            self.dynamics_predictor = DynamicsPredictor(
                ptv3_cfg, self.channels, self.T, grid_size=grid_size,
                dynamics_head_init_scale=1.0 if any(d.startswith("droid") for d in domains) else 0.0)
            nd = len(domains)
            self.register_buffer("norm_stats_per_step_mean", torch.zeros(nd, self.T, 3))
            self.register_buffer("norm_stats_per_step_var", torch.ones(nd, self.T, 3))
            self.register_buffer("robot_norm_mean", torch.zeros(nd, int(fr)))
            self.register_buffer("robot_norm_var", torch.ones(nd, int(fr)))
            self.register_buffer("scene_norm_mean", torch.zeros(nd, int(ds)))
            self.register_buffer("scene_norm_var", torch.ones(nd, int(ds)))
        if not self.robot_type_emb.is_meta:
            with torch.no_grad():
                nn.init.kaiming_normal_(self.robot_type_emb)
            if norm_stats is not None:
                self.set_norm_stats(norm_stats)

    def compile_backbone(self, enabled: bool = True, **compile_kwargs: Any) -> PointWorldModel:
        """Opt-in ``torch.compile`` of the PTv3 blocks' dense parts (see
        :meth:`PointTransformerV3.compile_blocks`); ``enabled=False`` restores eager. Returns ``self``."""
        self.dynamics_predictor.predictor_model.compile_blocks(enabled, **compile_kwargs)
        return self

    def load_dinov3_weights(self, path: str | os.PathLike) -> None:
        """Load official DINOv3 weights (``dinov3_vitl16_pretrain_*.pth``) into the scene encoder.

        Not needed for PointWorld checkpoints, whose state dict already holds them.
        """
        from pwkit.model._dinov3 import load_dinov3_weights

        load_dinov3_weights(self.scene_feature_encoder.scene_encoder.dinov3, path)

    # ------------------------------------------------------------------ normalisation
    def set_norm_stats(self, stats: Mapping[str, Any]) -> None:
        """Fill the norm buffers from a ``norm_stats.json`` mapping (variances floored at 1e-6)."""
        try:
            s, p = stats["statistics"], stats["per_timestep_statistics"]
        except (KeyError, TypeError):
            raise ConfigError("norm stats need 'statistics' and 'per_timestep_statistics'") from None
        vals: dict[str, list] = {k: [] for k in ("m", "v", "rm", "rv", "sm", "sv")}
        for d in self.domains:
            if d not in s or d not in p:
                raise UnknownNameError(f"norm stats have no domain {d!r}; found {sorted(s)}")
            flow = p[d][K.GT_SCENE_FLOWS_RELATIVE]
            vals["m"].append([flow[f"timestep_{t}"]["mean"] for t in range(self.T)])
            vals["v"].append([flow[f"timestep_{t}"]["variance"] for t in range(self.T)])
            vals["rm"].append(s[d][K.ROBOT_FEATURES]["mean"])
            vals["rv"].append(s[d][K.ROBOT_FEATURES]["variance"])
            vals["sm"].append(s[d][K.SCENE_FEATURES]["mean"])
            vals["sv"].append(s[d][K.SCENE_FEATURES]["variance"])

        def t(x, floor=False):
            out = torch.tensor(x, dtype=torch.float64).float()
            return out.clamp(min=VAR_FLOOR) if floor else out

        with torch.no_grad():
            for name, key, floor in [("norm_stats_per_step_mean", "m", False), ("norm_stats_per_step_var", "v", True),
                                     ("robot_norm_mean", "rm", False), ("robot_norm_var", "rv", True),
                                     ("scene_norm_mean", "sm", False), ("scene_norm_var", "sv", True)]:
                buf = getattr(self, name)
                val = t(vals[key], floor)
                if val.shape != buf.shape:
                    raise ShapeError(f"norm stats {name}: shape {tuple(val.shape)}; expected {tuple(buf.shape)}")
                buf.copy_(val)

    def domain_indices(self, domains: Sequence[str], device=None) -> torch.Tensor:
        for d in domains:
            if d not in self.domain_to_index:
                raise UnknownNameError(f"unknown domain {d!r}; this model knows {self.domains}")
        return torch.tensor([self.domain_to_index[d] for d in domains], dtype=torch.long, device=device)

    def unnormalize(self, pred_norm: torch.Tensor, dom: torch.Tensor) -> torch.Tensor:
        mean = self.norm_stats_per_step_mean[dom][:, :, None]
        return pred_norm * self.norm_stats_per_step_var[dom].sqrt()[:, :, None] + mean

    def normalize(self, flows: torch.Tensor, dom: torch.Tensor) -> torch.Tensor:
        mean = self.norm_stats_per_step_mean[dom][:, :, None]
        return (flows - mean) / self.norm_stats_per_step_var[dom].sqrt()[:, :, None]

    @staticmethod
    def _zscore(x: torch.Tensor, mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        m, s = mean, var.sqrt()
        while m.dim() < x.dim():
            m, s = m.unsqueeze(1), s.unsqueeze(1)
        return (x - m) / s

    # ------------------------------------------------------------------ forward
    def normalized_scene_features(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """z-scored raw scene features at t = 0, ``(B, Ns, Ds)``, with each sample's domain stats."""
        dom = self.domain_indices(_domains(batch), batch[K.SCENE_FEATURES].device)
        return self._zscore(batch[K.SCENE_FEATURES][:, 0], self.scene_norm_mean[dom], self.scene_norm_var[dom])

    def encode_scene(self, batch: Mapping[str, Any], *, camera_features: torch.Tensor | None = None,
                     return_intermediates: bool = False):
        """The scene token ``(B, Ns, C)`` (DINO part + raw features) of a collated batch.

        ``camera_features`` (B or 1, Ns, C), the cached DINO part, skips the ViT.
        """
        raw = self.normalized_scene_features(batch)
        if camera_features is not None:
            if camera_features.shape[0] == 1 and raw.shape[0] > 1:
                camera_features = camera_features.expand(raw.shape[0], -1, -1)
            return self.scene_feature_encoder.combine(camera_features, raw)
        return self.scene_feature_encoder(batch, raw, return_intermediates=return_intermediates)

    def forward(self, batch: Mapping[str, Any], training: bool = False, encoded_scene_feat0: torch.Tensor | None = None,
                *, generator: torch.Generator | None = None, grid_frame=None,
                with_log_var: bool = True) -> dict[str, torch.Tensor]:
        """The outputs listed in the module docstring; ``with_log_var=False`` (flows only, e.g.
        for a planner) skips the log-variance head, so ``log_var`` and ``confidence`` are absent."""
        for key in (K.SCENE_FLOWS, K.SCENE_EXISTS, K.ROBOT_FLOWS, K.ROBOT_FEATURES, K.ROBOT_EXISTS):
            if key not in batch:
                raise ShapeError(f"model input is missing {key!r}")
        scene_coord0 = batch[K.SCENE_FLOWS][:, 0]
        scene_exists0 = batch[K.SCENE_EXISTS][:, 0]
        robot_coord = batch[K.ROBOT_FLOWS]
        if robot_coord.ndim != 4 or robot_coord.shape[1] != self.T:
            raise ShapeError(f"robot_flows must be (B, {self.T}, Nr, 3); got {tuple(robot_coord.shape)}")
        domains = _domains(batch)
        dom = self.domain_indices(domains, scene_coord0.device)
        b = scene_coord0.shape[0]
        if encoded_scene_feat0 is None:
            encoded_scene_feat0 = self.encode_scene(batch)
        elif encoded_scene_feat0.shape[0] == 1 and b > 1:
            encoded_scene_feat0 = encoded_scene_feat0.expand(b, -1, -1)
        rf = self._zscore(batch[K.ROBOT_FEATURES], self.robot_norm_mean[dom], self.robot_norm_var[dom])
        t = robot_coord.shape[1]
        with torch.autocast(scene_coord0.device.type, enabled=False):  # float32, as in the release
            robot_feat = (self.robot_proj(rf.float()) + self.time_embed(self.time_steps.view(1, t)).unsqueeze(2)
                          + self.robot_type_emb.view(1, 1, 1, -1))
        out = self.dynamics_predictor(scene_coord0, encoded_scene_feat0, scene_exists0, robot_coord,
                                      robot_feat, batch[K.ROBOT_EXISTS], generator=generator,
                                      grid_frame=grid_frame, with_log_var=with_log_var)
        pred = out["pred"]
        rel = self.unnormalize(pred, dom)
        out["scene_relative_norm"] = pred
        out["scene_relative"] = rel
        out[K.SCENE_FLOWS] = scene_coord0.unsqueeze(1) + rel
        if with_log_var:
            out["confidence"] = confidence_from_log_var(out["log_var"], domains)
        return out


def _domains(batch: Mapping[str, Any]) -> list[str]:
    doms = batch.get(K.DOMAIN)
    if isinstance(doms, str):
        doms = [doms]
    if not isinstance(doms, (list, tuple)):
        raise ShapeError("batch['__domain__'] must be a list of domain names, one per sample")
    b = batch[K.SCENE_FLOWS].shape[0]
    if len(doms) != b:
        raise ShapeError(f"batch['__domain__'] has {len(doms)} entries; expected batch size {b}")
    return [str(d) for d in doms]


def build_model(size: str | Mapping[str, Any], predictor_dim: int, domains: Sequence[str] | str, *,
                device: str | torch.device | None = None, **kwargs: Any) -> PointWorldModel:
    """Build the released model architecture (``size`` small / base / large or a blueprint).

    ``size="tiny"`` is pwkit's CPU smoke-test model: the tiny PTv3 blueprint and a 64-wide
    24-block DINOv3 (the golden fixtures' architecture), unless ``dinov3_config`` is given.

    ``domains`` may be a list or a comma-separated string ("droid,behavior"). Extra keyword
    arguments go to :class:`PointWorldModel`. ``device="meta"`` allocates nothing.
    """
    if isinstance(domains, str):
        domains = [d.strip() for d in domains.split(",") if d.strip()]
    if size == "tiny":
        from pwkit.model._dinov3 import VITL16_CONFIG

        kwargs.setdefault("dinov3_config", dict(VITL16_CONFIG, embed_dim=64, num_heads=4))
    return PointWorldModel(predictor_dim, size, domains, device=device, **kwargs)


__all__ = [
    "FEATURE_DIMS",
    "CONTEXT_HORIZON",
    "NUM_STEPS",
    "PRED_HORIZON",
    "DynamicsPredictor",
    "PointWorldModel",
    "TemporalEmbedding",
    "build_model",
    "confidence_from_log_var",
    "posemb_sincos",
]
