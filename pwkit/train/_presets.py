"""Named model + training presets for ``pwkit train`` (tiny for CPU; small/base/large as released).

A preset is a frozen :class:`Preset`; ``PRESETS[name]`` is overridden with ``dataclasses.replace``
or by CLI flags. ``make_model(preset, domains, norm_stats)`` builds the model lazily through
``pwkit.model.build_model``. The released sizes use the release's PTv3 blueprints and
predictor widths (small 128, base 256, large 256) with a DINOv3 ViT-L/16 scene encoder; ``tiny``
uses a 5-stage PTv3 with widths 32-128, patch size 32, and a 32-wide, 24-block random DINOv3
(frozen, as the release freezes its ViT), which trains on a CPU.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pwkit.errors import UnknownNameError
from pwkit.model._ptv3 import PTV3_SIZES

__all__ = ["PRESETS", "Preset", "get_preset", "make_model"]

# The model's tiny blueprint (pwkit.model._ptv3.PTV3_SIZES["tiny"]) with the release's automatic
# strides and patch sizes spelled out, as a checkpoint's pwkit_arch stores them.
TINY_PTV3 = {
    **PTV3_SIZES["tiny"],
    "stride": "auto",
    "enc_patch_size": "auto",
    "dec_patch_size": "auto",
}

TINY_DINOV3 = {
    "img_size": 224,
    "patch_size": 16,
    "in_chans": 3,
    "pos_embed_rope_base": 100,
    "pos_embed_rope_min_period": None,
    "pos_embed_rope_max_period": None,
    "pos_embed_rope_normalize_coords": "separate",
    "pos_embed_rope_shift_coords": None,
    "pos_embed_rope_jitter_coords": None,
    "pos_embed_rope_rescale_coords": 2,
    "pos_embed_rope_dtype": "fp32",
    "embed_dim": 32,
    "depth": 24,
    "num_heads": 2,
    "ffn_ratio": 4,
    "qkv_bias": True,
    "drop_path_rate": 0.0,
    "layerscale_init": 1e-05,
    "norm_layer": "layernormbf16",
    "ffn_layer": "mlp",
    "ffn_bias": True,
    "proj_bias": True,
    "n_storage_tokens": 4,
    "mask_k_bias": True,
    "untie_cls_and_patch_norms": False,
    "untie_global_and_local_cls_norm": False,
}


@dataclass(frozen=True)
class Preset:
    """A model size plus the training defaults that go with it."""

    name: str
    ptv3: str | Mapping[str, Any]
    """PTv3 size name or blueprint."""
    predictor_dim: int
    """Point-feature width C."""
    ptv3_patch_size: int = 256
    dinov3_config: Mapping[str, Any] | None = None
    """None: the released ViT-L/16."""
    batch_size: int = 22
    lr: float = 1e-4
    max_steps: int = 100_000
    max_scene_points: int = 12000
    extra: Mapping[str, Any] = field(default_factory=dict)

    def model_kwargs(self) -> dict[str, Any]:
        kw: dict[str, Any] = {"ptv3_patch_size": self.ptv3_patch_size, **dict(self.extra)}
        if self.dinov3_config is not None:
            kw["dinov3_config"] = dict(self.dinov3_config)
        return kw


PRESETS: dict[str, Preset] = {
    "tiny": Preset("tiny", TINY_PTV3, 32, ptv3_patch_size=32, dinov3_config=TINY_DINOV3, batch_size=4,
                   lr=1e-3, max_steps=600, max_scene_points=2048),
    "small": Preset("small", "small", 128),
    "base": Preset("base", "base", 256),
    "large": Preset("large", "large", 256),
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise UnknownNameError(f"unknown preset {name!r}; choose from {sorted(PRESETS)!r}")
    return PRESETS[name]


def make_model(preset: Preset | str, domains: Sequence[str], *, norm_stats: Mapping | None = None,
               device: str | None = None, shuffle_orders: bool = True):
    """Build the preset's PointWorld model (``pwkit.model.build_model``)."""
    from pwkit.model._pointworld import build_model

    p = get_preset(preset) if isinstance(preset, str) else preset
    return build_model(p.ptv3, p.predictor_dim, list(domains), device=device, norm_stats=norm_stats,
                       shuffle_orders=shuffle_orders, **p.model_kwargs())
