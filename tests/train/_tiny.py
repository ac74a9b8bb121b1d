"""A stand-in PointWorld model and synthetic collated batches for trainer tests.

The batch has the keys and shapes of the golden pointworld_tiny batch (scene_flows, masks, weights,
robot_flows, __domain__, __key__, __shift_amount__) at a small size. The model returns the official
output keys and carries the per-domain normalisation buffers, so it stands in for
``pwkit.model`` without depending on it.
"""

from __future__ import annotations

import math

import torch
from torch import nn

T = 11


class TinyWorldModel(nn.Module):
    """Per-point MLP on (t=0 position, distance to the gripper, gripper displacement at t, time)."""

    def __init__(self, domains=("droid",), hidden: int = 32, seed: int = 0) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.domains = list(domains)
        D = len(self.domains)
        self.register_buffer("norm_stats_per_step_mean", torch.zeros(D, T, 3))
        var = (0.01 * torch.arange(T, dtype=torch.float32)).clamp(min=1e-3) ** 2
        self.register_buffer("norm_stats_per_step_var", var.view(1, T, 1).expand(D, T, 3).clone())
        self.net = nn.Sequential(nn.Linear(3 + 1 + 3 + T, hidden), nn.GELU(), nn.Linear(hidden, 4))
        with torch.no_grad():
            for p in self.net.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * (0.3 if p.ndim > 1 else 0.05))
        self.model_contract = {"predictor_dim": hidden, "domains": self.domains}

    def forward(self, batch, training: bool = True):
        x0 = batch["scene_flows"][:, 0]  # (B, N, 3)
        robot = batch["robot_flows"]  # (B, T, Nr, 3)
        B, N, _ = x0.shape
        rd = (robot - robot[:, :1]).mean(dim=2)  # (B, T, 3)
        rc = robot[:, 0].mean(dim=1, keepdim=True)  # (B, 1, 3)
        dist = (x0 - rc).norm(dim=-1, keepdim=True)  # (B, N, 1)
        onehot = torch.eye(T, device=x0.device)
        feat = torch.cat(
            [
                x0[:, None].expand(B, T, N, 3),
                dist[:, None].expand(B, T, N, 1),
                (rd * 10)[:, :, None].expand(B, T, N, 3),
                onehot[None, :, None].expand(B, T, N, T),
            ],
            dim=-1,
        )
        o = self.net(feat)
        keep = torch.ones(1, T, 1, 1, device=x0.device)
        keep[:, 0] = 0
        pred = o[..., :3] * keep
        log_var = (o[..., 3:] - 4.0) * keep
        idx = torch.tensor([self.domains.index(d) for d in batch["__domain__"]], device=x0.device)
        mean = self.norm_stats_per_step_mean[idx].unsqueeze(2)
        sig = self.norm_stats_per_step_var[idx].sqrt().unsqueeze(2)
        rel = pred * sig + mean
        flows = batch["scene_flows"][:, :1] + rel
        var = log_var.clamp(math.log(1e-6), math.log(1e2)).exp()
        conf = 1 - (var.squeeze(-1) - 1e-6) / (1e2 - 1e-6)
        return {
            "pred": pred,
            "log_var": log_var,
            "scene_relative_norm": pred,
            "scene_relative": rel,
            "scene_flows": flows,
            "confidence": conf,
        }


def make_batch(B: int = 2, N: int = 48, Nr: int = 6, seed: int = 0, domains=None) -> dict:
    """A collated batch: a gripper translating in x pushes the points near it."""
    g = torch.Generator().manual_seed(seed)
    x0 = torch.rand(B, N, 3, generator=g) * torch.tensor([0.4, 0.4, 0.1])
    robot0 = torch.rand(B, 1, Nr, 3, generator=g) * 0.04 + torch.tensor([0.1, 0.2, 0.05])
    step = torch.tensor([0.01, 0.0, 0.0])
    t = torch.arange(T, dtype=torch.float32).view(1, T, 1, 1)
    robot = robot0 + t * step
    near = ((x0 - robot0[:, 0].mean(dim=1, keepdim=True)).norm(dim=-1) < 0.12).float()  # (B, N)
    start = 3
    move = (t - start).clamp(min=0) * step  # (1, T, 1, 3)
    gt = x0[:, None] + near[:, None, :, None] * move + 0.0005 * torch.randn(B, T, N, 3, generator=g)
    gt[:, 0] = x0
    rel = (gt - gt[:, :1]).clamp(-0.5, 0.5)
    delta = torch.zeros_like(gt)
    delta[:, 1:] = gt[:, 1:] - gt[:, :-1]
    dn = delta.norm(dim=-1)
    selector = torch.sigmoid(1000.0 * (dn - 0.005))
    moved = selector > 0.5
    exists = torch.ones(B, T, N, dtype=torch.bool)
    if B > 1:
        exists[-1, :, N - 5 :] = False  # padding in the last sample
    context = torch.zeros(B, T, N, 1)
    context[:, 0] = 1
    supervised = exists & (torch.rand(B, T, N, generator=g) > 0.1)
    pes = (~context.squeeze(-1).bool()) & exists & supervised
    w = selector.clone()
    w[~pes] = 0
    norm = w.sum().clamp(min=1.0)
    scene_flows = x0[:, None].expand(B, T, N, 3).clone() * exists[..., None]
    doms = list(domains) if domains is not None else ["droid"] * B
    return {
        "scene_flows": scene_flows,
        "robot_flows": robot.expand(B, T, Nr, 3).clone(),
        "robot_exists": torch.ones(B, T, Nr, dtype=torch.bool),
        "gt_scene_flows": gt,
        "gt_scene_flows_relative": rel,
        "point_weights": w / norm,
        "weights_norm": norm,
        "scene_moved_mask": moved,
        "scene_static_mask": ~moved,
        "scene_context_mask": context,
        "scene_exists": exists,
        "scene_supervised_mask": supervised,
        "scene_selector_gt": selector,
        "__domain__": doms,
        "__key__": [f"synth-{seed}-{b}" for b in range(B)],
        "__shift_amount__": torch.zeros(B, 3),
    }


def slice_batch(batch: dict, sl: slice) -> dict:
    """Samples ``sl`` of a collated batch, with point weights renormalised over them."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, torch.Tensor) and v.ndim > 0:
            out[k] = v[sl]
        elif isinstance(v, list):
            out[k] = v[sl]
        else:
            out[k] = v
    raw = out["point_weights"] * batch["weights_norm"]
    norm = raw.sum().clamp(min=1.0)
    out["point_weights"] = raw / norm
    out["weights_norm"] = norm
    return out
