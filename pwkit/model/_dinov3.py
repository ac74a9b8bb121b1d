"""DINOv3 vision transformer (the ViT-L/16 scene encoder of PointWorld), in plain PyTorch.

Conventions: images are ``(B, 3, H, W)`` float32, ImageNet-normalised; the patch grid is
``(H // 16, W // 16)`` (bottom / right pixels that do not fill a patch are dropped); tokens are
``[cls, storage_0..storage_{S-1}, patches row-major]``. State-dict keys equal those of the
official ``dinov3`` ``DinoVisionTransformer`` (and of ``dinov3_vitl16_pretrain_*.pth``), e.g.
``blocks.0.attn.qkv.bias_mask``. Positional information is 2D RoPE on the patch tokens only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pwkit.errors import ConfigError, FormatError, ShapeError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: ``DinoVisionTransformer`` kwargs of hub ``dinov3_vitl16`` (LVD-1689M), as PointWorld uses it.
VITL16_CONFIG: dict[str, Any] = dict(
    img_size=224, patch_size=16, in_chans=3, pos_embed_rope_base=100,
    pos_embed_rope_min_period=None, pos_embed_rope_max_period=None,
    pos_embed_rope_normalize_coords="separate", pos_embed_rope_shift_coords=None,
    pos_embed_rope_jitter_coords=None, pos_embed_rope_rescale_coords=2,
    pos_embed_rope_dtype="fp32", embed_dim=1024, depth=24, num_heads=16, ffn_ratio=4,
    qkv_bias=True, drop_path_rate=0.0, layerscale_init=1e-5, norm_layer="layernormbf16",
    ffn_layer="mlp", ffn_bias=True, proj_bias=True, n_storage_tokens=4, mask_k_bias=True,
    untie_cls_and_patch_norms=False, untie_global_and_local_cls_norm=False,
)

_NORM_EPS = {"layernorm": 1e-6, "layernormbf16": 1e-5}
_DTYPES = {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}


def rope_rotate_half(x: torch.Tensor) -> torch.Tensor:
    """``[a, b] -> [-b, a]`` over the two halves of the last dim."""
    a, b = x.chunk(2, dim=-1)
    return torch.cat([-b, a], dim=-1)


def rope_apply(x: torch.Tensor, sin: torch.Tensor, cos: torch.Tensor) -> torch.Tensor:
    return x * cos + rope_rotate_half(x) * sin


class RopePositionEmbedding(nn.Module):
    """2D axial RoPE tables; ``periods`` (D_head // 4,) is a persistent buffer."""

    def __init__(self, embed_dim: int, *, num_heads: int, base: float | None = 100.0,
                 min_period: float | None = None, max_period: float | None = None,
                 normalize_coords: str = "separate", shift_coords: float | None = None,
                 jitter_coords: float | None = None, rescale_coords: float | None = None,
                 dtype: torch.dtype = torch.float32, device=None):
        super().__init__()
        if embed_dim % (4 * num_heads):
            raise ConfigError(f"embed_dim={embed_dim} must be a multiple of 4 * num_heads={4 * num_heads}")
        both = min_period is not None and max_period is not None
        if (base is None and not both) or (base is not None and both):
            raise ConfigError("RoPE needs either base or min_period + max_period")
        if normalize_coords not in ("min", "max", "separate"):
            raise ConfigError(f"unknown normalize_coords {normalize_coords!r}; choose from ['max', 'min', 'separate']")
        self.d_head = embed_dim // num_heads
        self.base, self.min_period, self.max_period = base, min_period, max_period
        self.normalize_coords = normalize_coords
        self.shift_coords, self.jitter_coords, self.rescale_coords = shift_coords, jitter_coords, rescale_coords
        self.dtype = dtype
        self.register_buffer("periods", torch.empty(self.d_head // 4, device=device, dtype=dtype))
        if self.periods.device.type != "meta":
            self.reset_periods()

    def reset_periods(self) -> None:
        n = self.d_head // 4
        if self.base is not None:
            p = self.base ** (2 * torch.arange(n, dtype=self.dtype) / (self.d_head // 2))
        else:
            ratio = self.max_period / self.min_period
            p = ratio ** torch.linspace(0, 1, n, dtype=self.dtype) / ratio * self.max_period
        self.periods.data.copy_(p.to(self.periods.device))

    def forward(self, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``(sin, cos)``, each ``(h * w, D_head)``."""
        dd = dict(device=self.periods.device, dtype=self.dtype)
        if self.normalize_coords == "max":
            dh = dw = max(h, w)
        elif self.normalize_coords == "min":
            dh = dw = min(h, w)
        else:
            dh, dw = h, w
        ch = torch.arange(0.5, h, **dd) / dh
        cw = torch.arange(0.5, w, **dd) / dw
        coords = torch.stack(torch.meshgrid(ch, cw, indexing="ij"), -1).flatten(0, 1) * 2.0 - 1.0
        if self.training:
            if self.shift_coords is not None:
                coords = coords + torch.empty(2, **dd).uniform_(-self.shift_coords, self.shift_coords)
            if self.jitter_coords is not None:
                j = math.log(self.jitter_coords)
                coords = coords * torch.empty(2, **dd).uniform_(-j, j).exp()
            if self.rescale_coords is not None:
                r = math.log(self.rescale_coords)
                coords = coords * torch.empty(1, **dd).uniform_(-r, r).exp()
        angles = (2 * math.pi * coords[:, :, None] / self.periods[None, None, :]).flatten(1, 2)
        angles = angles.tile(2)
        return torch.sin(angles), torch.cos(angles)


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, in_chans: int, embed_dim: int, device=None):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size, device=device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).permute(0, 2, 3, 1)  # (B, h, w, D)


class LinearKMaskedBias(nn.Linear):
    """qkv Linear whose bias is multiplied by the ``bias_mask`` buffer (K third zero)."""

    def __init__(self, in_features: int, out_features: int, bias: bool = True, device=None):
        super().__init__(in_features, out_features, bias=bias, device=device)
        if bias:
            mask = torch.ones(out_features, device=device)
            if mask.device.type != "meta":
                third = out_features // 3
                mask[third: 2 * third] = 0.0
            self.register_buffer("bias_mask", mask)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = self.bias * self.bias_mask.to(self.bias.dtype) if self.bias is not None else None
        return F.linear(x, self.weight, b)


class SelfAttention(nn.Module):
    def __init__(self, dim: int, num_heads: int, qkv_bias: bool, proj_bias: bool, mask_k_bias: bool, device=None):
        super().__init__()
        self.num_heads = num_heads
        if mask_k_bias:
            self.qkv = LinearKMaskedBias(dim, dim * 3, bias=qkv_bias, device=device)
        else:
            self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias, device=device)
        self.proj = nn.Linear(dim, dim, bias=proj_bias, device=device)

    def forward(self, x: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
        b, n, c = x.shape
        h = self.num_heads
        q, k, v = self.qkv(x).view(b, n, 3, h, c // h).permute(2, 0, 3, 1, 4).unbind(0)
        if rope is not None:
            sin, cos = rope
            pre = n - sin.shape[0]
            dt = q.dtype
            qr = rope_apply(q[:, :, pre:].to(sin.dtype), sin, cos).to(dt)
            kr = rope_apply(k[:, :, pre:].to(sin.dtype), sin, cos).to(dt)
            q = torch.cat([q[:, :, :pre], qr], 2)
            k = torch.cat([k[:, :, :pre], kr], 2)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init_values: float = 1e-5, device=None):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init_values), device=device))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int, bias: bool = True, device=None):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden, bias=bias, device=device)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim, bias=bias, device=device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class SelfAttentionBlock(nn.Module):
    def __init__(self, dim: int, num_heads: int, ffn_ratio: float, qkv_bias: bool, proj_bias: bool,
                 ffn_bias: bool, layerscale_init: float | None, eps: float, mask_k_bias: bool, device=None):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps, device=device)
        self.attn = SelfAttention(dim, num_heads, qkv_bias, proj_bias, mask_k_bias, device)
        self.ls1 = LayerScale(dim, layerscale_init, device) if layerscale_init else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=eps, device=device)
        self.mlp = Mlp(dim, int(dim * ffn_ratio), ffn_bias, device)
        self.ls2 = LayerScale(dim, layerscale_init, device) if layerscale_init else nn.Identity()

    def forward(self, x: torch.Tensor, rope) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), rope))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoVisionTransformer(nn.Module):
    """DINOv3 ViT, keyword-compatible with the official ``DinoVisionTransformer`` (eval use).

    Only the options the release uses are implemented (mlp FFN, LayerNorm, storage tokens,
    RoPE); others raise :class:`ConfigError`.
    """

    def __init__(self, *, img_size: int = 224, patch_size: int = 16, in_chans: int = 3,
                 pos_embed_rope_base: float | None = 100.0, pos_embed_rope_min_period: float | None = None,
                 pos_embed_rope_max_period: float | None = None,
                 pos_embed_rope_normalize_coords: str = "separate",
                 pos_embed_rope_shift_coords: float | None = None,
                 pos_embed_rope_jitter_coords: float | None = None,
                 pos_embed_rope_rescale_coords: float | None = None,
                 pos_embed_rope_dtype: str = "bf16", embed_dim: int = 768, depth: int = 12,
                 num_heads: int = 12, ffn_ratio: float = 4.0, qkv_bias: bool = True,
                 drop_path_rate: float = 0.0, layerscale_init: float | None = None,
                 norm_layer: str = "layernorm", ffn_layer: str = "mlp", ffn_bias: bool = True,
                 proj_bias: bool = True, n_storage_tokens: int = 0, mask_k_bias: bool = False,
                 untie_cls_and_patch_norms: bool = False, untie_global_and_local_cls_norm: bool = False,
                 device=None, **unused: Any):
        super().__init__()
        if unused:
            raise ConfigError(f"DinoVisionTransformer: unsupported arguments {sorted(unused)}")
        if ffn_layer != "mlp":
            raise ConfigError(f"ffn_layer={ffn_layer!r} is not supported; expected 'mlp'")
        if norm_layer not in _NORM_EPS:
            raise ConfigError(f"norm_layer={norm_layer!r} unknown; choose from {sorted(_NORM_EPS)}")
        if untie_cls_and_patch_norms or untie_global_and_local_cls_norm:
            raise ConfigError("untied cls/patch norms are not supported (the release ties them)")
        if pos_embed_rope_dtype not in _DTYPES:
            raise ConfigError(f"pos_embed_rope_dtype={pos_embed_rope_dtype!r}; choose from {sorted(_DTYPES)}")
        eps = _NORM_EPS[norm_layer]
        self.embed_dim = embed_dim
        self.patch_size = patch_size
        self.n_storage_tokens = n_storage_tokens
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim, device=device))
        self.storage_tokens = nn.Parameter(torch.zeros(1, n_storage_tokens, embed_dim, device=device))
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim, device=device))
        self.patch_embed = PatchEmbed(patch_size, in_chans, embed_dim, device)
        self.rope_embed = RopePositionEmbedding(
            embed_dim, num_heads=num_heads, base=pos_embed_rope_base,
            min_period=pos_embed_rope_min_period, max_period=pos_embed_rope_max_period,
            normalize_coords=pos_embed_rope_normalize_coords, shift_coords=pos_embed_rope_shift_coords,
            jitter_coords=pos_embed_rope_jitter_coords, rescale_coords=pos_embed_rope_rescale_coords,
            dtype=_DTYPES[pos_embed_rope_dtype], device=device)
        self.blocks = nn.ModuleList([
            SelfAttentionBlock(embed_dim, num_heads, ffn_ratio, qkv_bias, proj_bias, ffn_bias,
                               layerscale_init, eps, mask_k_bias, device)
            for _ in range(depth)
        ])
        self.norm = nn.LayerNorm(embed_dim, eps=eps, device=device)
        if self.cls_token.device.type != "meta":
            nn.init.normal_(self.cls_token, std=0.02)
            if n_storage_tokens:
                nn.init.normal_(self.storage_tokens, std=0.02)

    def prepare_tokens(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """Patch embedding with cls and storage tokens prepended -> ``(B, 1 + S + h*w, D)``."""
        if x.ndim != 4:
            raise ShapeError(f"images must be (B, 3, H, W); got {tuple(x.shape)}")
        p = self.patch_embed(x)
        b, h, w, _ = p.shape
        cls = self.cls_token + 0 * self.mask_token
        tokens = torch.cat([cls.expand(b, -1, -1), self.storage_tokens.expand(b, -1, -1), p.flatten(1, 2)], 1)
        return tokens, (h, w)

    def get_intermediate_layers(self, x: torch.Tensor, *, n: int | Sequence[int] = 1, reshape: bool = False,
                                return_class_token: bool = False, return_extra_tokens: bool = False,
                                norm: bool = True, return_prenorm: bool = False):
        """Outputs of the selected blocks (0-based indices, or the last ``n`` if an int).

        Returns a tuple of patch tokens ``(B, h*w, D)`` (``(B, D, h, w)`` with ``reshape``), as the
        official method; with ``return_class_token`` / ``return_extra_tokens`` tuples of tuples.
        ``return_prenorm=True`` returns the raw block outputs (all tokens) instead.
        """
        tokens, (h, w) = self.prepare_tokens(x)
        depth = len(self.blocks)
        take = list(range(depth - n, depth)) if isinstance(n, int) else [int(i) for i in n]
        for i in take:
            if not 0 <= i < depth:
                raise ConfigError(f"layer index {i} out of range for depth {depth}")
        rope = self.rope_embed(h, w)
        outputs = []
        last = max(take)
        for i, blk in enumerate(self.blocks):
            tokens = blk(tokens, rope)
            if i in take:
                outputs.append(tokens)
            if i == last:
                break
        if return_prenorm:
            return tuple(outputs)
        if norm:
            outputs = [self.norm(o) for o in outputs]
        s = self.n_storage_tokens
        cls = [o[:, 0] for o in outputs]
        extra = [o[:, 1: s + 1] for o in outputs]
        patches = [o[:, s + 1:] for o in outputs]
        if reshape:
            patches = [o.reshape(o.shape[0], h, w, -1).permute(0, 3, 1, 2).contiguous() for o in patches]
        if return_class_token and return_extra_tokens:
            return tuple(zip(patches, cls, extra, strict=True))
        if return_class_token:
            return tuple(zip(patches, cls, strict=True))
        if return_extra_tokens:
            return tuple(zip(patches, extra, strict=True))
        return tuple(patches)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Final-norm cls token ``(B, D)``."""
        tokens, (h, w) = self.prepare_tokens(x)
        rope = self.rope_embed(h, w)
        for blk in self.blocks:
            tokens = blk(tokens, rope)
        return self.norm(tokens)[:, 0]


def imagenet_normalize(rgb_uint8_hwc: torch.Tensor) -> torch.Tensor:
    """``(..., H, W, 3)`` uint8 RGB -> ``(..., 3, H, W)`` float32 ImageNet-normalised."""
    x = rgb_uint8_hwc.movedim(-1, -3).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN, device=x.device, dtype=x.dtype).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device, dtype=x.dtype).view(3, 1, 1)
    return (x - mean) / std


def load_dinov3_weights(model: DinoVisionTransformer, path: str | Path, *, strict: bool = True) -> None:
    """Load an official DINOv3 ``.pth`` (a plain state dict) into ``model`` (weights only).

    Raises:
        FormatError: the file is not a state dict or its keys do not match.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DINOv3 weights not found: {path}")
    sd = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    if isinstance(sd, dict) and "model" in sd and isinstance(sd["model"], dict):
        sd = sd["model"]
    if not isinstance(sd, dict):
        raise FormatError(f"{path}: expected a state dict, got {type(sd).__name__}")
    # a ViT-L .pth may also carry a classification head or omit the bias_mask buffers
    own = model.state_dict()
    sd = {k: v for k, v in sd.items() if k in own}
    for k, v in own.items():
        if k.endswith("bias_mask") and k not in sd:
            sd[k] = v
    missing = sorted(set(own) - set(sd))
    if strict and missing:
        raise FormatError(f"{path}: missing DINOv3 keys {missing[:10]}{'...' if len(missing) > 10 else ''}")
    model.load_state_dict(sd, strict=strict)


__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "VITL16_CONFIG",
    "DinoVisionTransformer",
    "imagenet_normalize",
    "load_dinov3_weights",
]
