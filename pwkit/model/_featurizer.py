"""Scene featurizer: DINOv3 patch tokens sampled at projected 3D points, as the release does it.

Conventions:

- Cameras come as batch keys ``cam<k>_initial_rgb (B, H, W, 3) uint8``, ``cam<k>_initial_depth
  (B, H, W)`` float metres (0 = invalid), ``cam<k>_intrinsic (B, 3, 3)``, ``cam<k>_extrinsic
  (B, 4, 4)`` world -> camera (OpenCV axes) and optionally ``cam<k>_exists (B,)`` bool; cameras
  are used in sorted prefix order.
- Images are 320 x 180; the ViT sees them unresized (an 11 x 20 token grid for 16-px patches),
  ImageNet-normalised. Layers 4, 11, 17, 23 (0-based) pass through the final norm and are
  concatenated (4 x 1024 channels for ViT-L/16).
- A point is seen by a camera when it projects inside the image with ``z > 0``, its depth agrees
  with the bilinear depth map (``d - thr/2 <= z <= d + thr``, thr = 3 mm by default), the camera
  exists and the pixel lies in the token-covered band. Its feature is the bilinear token sample at
  the token-centre coordinate, averaged over the cameras that see it, zero if none does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pwkit.data import keys as K
from pwkit.errors import ShapeError
from pwkit.model._dinov3 import VITL16_CONFIG, DinoVisionTransformer, imagenet_normalize

SELECTED_LAYERS = (4, 11, 17, 23)


def camera_prefixes(batch: Mapping[str, Any]) -> list[str]:
    """Sorted ``cam<k>`` prefixes that have rgb, depth, intrinsic and extrinsic in ``batch``."""
    out = set()
    for key in batch:
        if key.endswith("_" + K.INITIAL_RGB) and key.startswith("cam"):
            p = key[: -len("_" + K.INITIAL_RGB)]
            if all(f"{p}_{s}" in batch for s in (K.INITIAL_DEPTH, K.INTRINSIC, K.EXTRINSIC)):
                out.add(p)
    return sorted(out)


def sample_point_features(
    tokens: torch.Tensor,
    token_hw: tuple[int, int],
    points: torch.Tensor,
    depth: torch.Tensor,
    intrinsic: torch.Tensor,
    extrinsic: torch.Tensor,
    cam_exists: torch.Tensor,
    *,
    patch_size: int = 16,
    depth_threshold: float = 0.003,
    return_intermediates: bool = False,
):
    """Average the ViT features of each point over the cameras that see it.

    Args:
        tokens: (B*C, h*w, F) patch tokens, camera-minor (row ``b * C + c``).
        token_hw: (h, w) token grid.
        points: (B, N, 3) float, m, world frame.
        depth: (B, C, H, W) float, m, 0 = invalid.
        intrinsic: (B, C, 3, 3). extrinsic: (B, C, 4, 4) world -> camera.
        cam_exists: (B, C) bool.
        patch_size: ViT patch size in pixels.
        depth_threshold: allowed depth excess behind the surface (m); half of it in front.
        return_intermediates: also return the sampling grids and masks.

    Returns:
        (B, N, F) features, and with ``return_intermediates`` a dict of ``depth_grid``,
        ``depth_sampled``, ``feature_grid``, ``valid_sample`` (rows ``b * C + c``).
    """
    b, c, hh, ww = depth.shape
    n = points.shape[1]
    ph, pw = token_hw
    pts = torch.cat([points.float(), points.new_ones(b, n, 1).float()], -1)  # (B, N, 4)
    cam = torch.matmul(extrinsic.float(), pts.unsqueeze(1).transpose(-2, -1)).transpose(-2, -1)[..., :3]
    pix = torch.matmul(intrinsic.float(), cam.transpose(-2, -1)).transpose(-2, -1)  # (B, C, N, 3)
    z = pix[..., 2:3]
    valid_z = torch.isfinite(z) & (z.abs() > 1e-6)
    uv = pix[..., :2] / torch.where(valid_z, z, torch.ones_like(z))
    zd = torch.where(valid_z, z, torch.zeros_like(z)).squeeze(-1)
    u, v = uv[..., 0], uv[..., 1]
    in_img = (u >= 0) & (u < ww) & (v >= 0) & (v < hh) & (zd > 0) & valid_z.squeeze(-1)
    dgrid = torch.stack([2 * u / (ww - 1) - 1, 2 * v / (hh - 1) - 1], -1).view(b * c, n, 1, 2)
    dsamp = F.grid_sample(depth.reshape(b * c, 1, hh, ww).float(), dgrid, mode="bilinear",
                          padding_mode="zeros", align_corners=True).view(b, c, n)
    ok = (zd <= dsamp + depth_threshold) & (zd >= dsamp - 0.5 * depth_threshold)
    visible = in_img & ok & cam_exists.bool().unsqueeze(-1)
    w_eff, h_eff = float(pw * patch_size), float(ph * patch_size)
    tu = (u.clamp(0.0, max(w_eff - 1.0, 0.0)) / patch_size - 0.5).clamp(0.0, max(pw - 1.0, 0.0))
    tv = (v.clamp(0.0, max(h_eff - 1.0, 0.0)) / patch_size - 0.5).clamp(0.0, max(ph - 1.0, 0.0))
    fgrid = torch.stack([2.0 * tu / max(pw - 1, 1) - 1.0, 2.0 * tv / max(ph - 1, 1) - 1.0], -1)
    fgrid = torch.nan_to_num(fgrid.view(b * c, n, 1, 2).float(), nan=2.0, posinf=2.0, neginf=-2.0)
    in_feat = (u >= 0.0) & (u < w_eff) & (v >= 0.0) & (v < h_eff)
    valid = visible & in_feat  # (B, C, N)
    vflat = valid.view(b * c, n)
    fgrid = torch.where(vflat.view(b * c, n, 1, 1), fgrid, torch.full_like(fgrid, 2.0))
    fmap = tokens.view(b * c, ph, pw, -1).permute(0, 3, 1, 2)
    feats = F.grid_sample(fmap, fgrid.to(fmap.dtype), mode="bilinear", padding_mode="zeros",
                          align_corners=True).squeeze(-1).permute(0, 2, 1)  # (B*C, N, F)
    feats = feats * vflat.unsqueeze(-1)
    agg = feats.view(b, c, n, -1).sum(1) / valid.sum(1).clamp(min=1).unsqueeze(-1)
    if not return_intermediates:
        return agg
    return agg, {
        "depth_grid": dgrid, "depth_sampled": dsamp.view(b * c, n),
        "feature_grid": fgrid, "valid_sample": vflat,
    }


class SceneEncoder2D(nn.Module):
    """DINOv3 backbone (frozen) and the ``feat_proj`` head: multi-layer tokens -> ``channels``."""

    def __init__(self, channels: int, *, dinov3_config: Mapping[str, Any] | None = None,
                 selected_layers: Sequence[int] = SELECTED_LAYERS, depth_threshold: float = 0.003,
                 device=None):
        super().__init__()
        cfg = dict(VITL16_CONFIG if dinov3_config is None else dinov3_config)
        self.dinov3 = DinoVisionTransformer(**cfg, device=device)
        self.selected_layers = [int(i) for i in selected_layers]
        self.patch_size = int(cfg.get("patch_size", 16))
        self.depth_threshold = float(depth_threshold)
        feat_dim = int(cfg["embed_dim"]) * len(self.selected_layers)
        self.feat_proj = nn.Linear(feat_dim, channels, device=device)
        for p in self.dinov3.parameters():
            p.requires_grad_(False)
        self.dinov3.eval()

    def train(self, mode: bool = True):
        super().train(mode)
        self.dinov3.eval()  # frozen, always eval (RoPE augmentation off)
        return self

    @torch.no_grad()
    def patch_tokens(self, rgb: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """``(M, H, W, 3)`` uint8 -> concatenated layer tokens ``(M, h*w, 4*D)`` and ``(h, w)``."""
        x = imagenet_normalize(rgb)
        h, w = x.shape[-2] // self.patch_size, x.shape[-1] // self.patch_size
        feats = self.dinov3.get_intermediate_layers(x, n=self.selected_layers, norm=True)
        return torch.cat(feats, -1), (h, w)

    def forward(self, scene_coord: torch.Tensor, scene_exists: torch.Tensor,
                cameras: Mapping[str, Mapping[str, torch.Tensor]], *,
                return_intermediates: bool = False):
        """Args: scene_coord (B, N, 3) m; scene_exists (B, N) bool; cameras prefix -> dict of
        ``rgb``, ``depth``, ``intrinsic``, ``extrinsic`` and optionally ``exists``.

        Returns (B, N, channels) (and the sampling intermediates when asked)."""
        names = sorted(cameras)
        if not names:
            raise ShapeError("the scene featurizer needs at least one camera (cam0_initial_rgb, ...)")
        b = scene_coord.shape[0]
        rgb = torch.stack([cameras[k]["rgb"] for k in names], 1)
        if rgb.ndim != 5 or rgb.shape[-1] != 3:
            raise ShapeError(f"camera rgb must be (B, H, W, 3) uint8; got {tuple(rgb.shape[:1] + rgb.shape[2:])}")
        depth = torch.stack([cameras[k]["depth"] for k in names], 1)
        intr = torch.stack([cameras[k]["intrinsic"] for k in names], 1)
        extr = torch.stack([cameras[k]["extrinsic"] for k in names], 1)
        if all("exists" in cameras[k] for k in names):
            exists = torch.stack([cameras[k]["exists"] for k in names], 1).bool()
        else:
            exists = torch.ones(b, len(names), dtype=torch.bool, device=scene_coord.device)
        c = len(names)
        tokens, hw = self.patch_tokens(rgb.reshape(b * c, *rgb.shape[2:]))
        res = sample_point_features(tokens, hw, scene_coord, depth, intr, extr, exists,
                                    patch_size=self.patch_size, depth_threshold=self.depth_threshold,
                                    return_intermediates=return_intermediates)
        agg, inter = res if return_intermediates else (res, None)
        feat = self.feat_proj(agg.to(self.feat_proj.weight.dtype))
        feat = feat.masked_fill(~scene_exists.bool().unsqueeze(-1), 0.0)
        return (feat, inter) if return_intermediates else feat


class SceneFeatureEncoder(nn.Module):
    """The scene token: ``scene_proj(cat(LN(DINO part), LN(scene_raw_feat_proj(z-scored raw))))``."""

    def __init__(self, channels: int, scene_features_dim: int, *,
                 dinov3_config: Mapping[str, Any] | None = None, depth_threshold: float = 0.003,
                 device=None):
        super().__init__()
        self.scene_encoder = SceneEncoder2D(channels, dinov3_config=dinov3_config,
                                            depth_threshold=depth_threshold, device=device)
        self.scene_raw_feat_proj = nn.Linear(scene_features_dim, channels, device=device)
        self.scene_encoder_norm = nn.LayerNorm(channels, device=device)
        self.scene_raw_norm = nn.LayerNorm(channels, device=device)
        self.scene_proj = nn.Linear(channels * 2, channels, device=device)

    def camera_features(self, batch: Mapping[str, Any], *, return_intermediates: bool = False):
        """The projected DINO part ``(B, N, C)`` (``feat_proj`` output, 0 for absent points)."""
        coord0 = batch[K.SCENE_FLOWS][:, 0]
        exists0 = batch[K.SCENE_EXISTS][:, 0]
        cams = {
            p: {
                "rgb": batch[f"{p}_{K.INITIAL_RGB}"], "depth": batch[f"{p}_{K.INITIAL_DEPTH}"],
                "intrinsic": batch[f"{p}_{K.INTRINSIC}"], "extrinsic": batch[f"{p}_{K.EXTRINSIC}"],
                **({"exists": batch[f"{p}_exists"]} if f"{p}_exists" in batch else {}),
            }
            for p in camera_prefixes(batch)
        }
        return self.scene_encoder(coord0, exists0, cams, return_intermediates=return_intermediates)

    def combine(self, camera_feat: torch.Tensor, normalized_scene_feat0: torch.Tensor) -> torch.Tensor:
        """Scene token from the DINO part ``(B, N, C)`` and z-scored raw features ``(B, N, Ds)``."""
        camera_feat = camera_feat.to(normalized_scene_feat0.dtype)
        return self.scene_proj(torch.cat([
            self.scene_encoder_norm(camera_feat),
            self.scene_raw_norm(self.scene_raw_feat_proj(normalized_scene_feat0)),
        ], -1))

    def forward(self, batch: Mapping[str, Any], normalized_scene_feat0: torch.Tensor, *,
                return_intermediates: bool = False):
        """Args: batch (the collated dict with scene and camera keys); normalized_scene_feat0
        (B, N, Ds) z-scored raw scene features at t = 0. Returns (B, N, C)."""
        res = self.camera_features(batch, return_intermediates=return_intermediates)
        dino, inter = res if return_intermediates else (res, None)
        out = self.combine(dino, normalized_scene_feat0)
        return (out, inter) if return_intermediates else out


__all__ = [
    "SELECTED_LAYERS",
    "SceneEncoder2D",
    "SceneFeatureEncoder",
    "camera_prefixes",
    "sample_point_features",
]
