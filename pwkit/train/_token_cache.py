"""Memoise the frozen DINOv3 patch tokens of camera images during training.

The scene encoder's ViT is frozen and deterministic, so the tokens of an image never change. When
the training images repeat (cached samples, several epochs), computing them once saves about a
third of a CPU training step of the tiny preset. The cache keys each image by a hash of its bytes,
so any change to the image (augmentation) is a miss, never a wrong hit. Bounded, least recently
used first out.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import torch

__all__ = ["PatchTokenCache", "cache_patch_tokens"]


class PatchTokenCache:
    """A drop-in for ``SceneEncoder2D.patch_tokens`` that remembers per-image results.

    Args:
        fn: the original ``patch_tokens`` bound method, ``(M, H, W, 3) uint8 -> ((M, L, F), (h, w))``.
        max_items: images kept (oldest dropped first).
    """

    def __init__(self, fn, *, max_items: int = 4096) -> None:
        self.fn = fn
        self.max_items = int(max_items)
        self._store: OrderedDict[bytes, torch.Tensor] = OrderedDict()
        self._hw: tuple[int, int] | None = None
        self.hits = 0
        self.misses = 0

    @staticmethod
    def _key(img: torch.Tensor) -> bytes:
        arr = img.detach().contiguous().cpu().numpy()
        return hashlib.blake2b(arr.tobytes(), digest_size=16, person=str(arr.shape).encode()[:16]).digest()

    def __call__(self, rgb: torch.Tensor):
        keys = [self._key(rgb[i]) for i in range(rgb.shape[0])]
        missing = [i for i, k in enumerate(keys) if k not in self._store]
        if missing:
            tokens, hw = self.fn(rgb[missing])
            self._hw = hw
            for j, i in enumerate(missing):
                self._store[keys[i]] = tokens[j].detach()
            self.misses += len(missing)
        self.hits += len(keys) - len(missing)
        out = torch.stack([self._store[k] for k in keys]).to(rgb.device)
        for k in keys:
            self._store.move_to_end(k)
        while len(self._store) > self.max_items:
            self._store.popitem(last=False)
        return out, self._hw


def cache_patch_tokens(model: torch.nn.Module, *, max_items: int = 4096) -> PatchTokenCache | None:
    """Install a :class:`PatchTokenCache` on every frozen scene encoder of ``model``.

    Returns the cache (of the first encoder found), or None when the model has no
    ``patch_tokens`` method to wrap (e.g. a stand-in model).
    """
    model = model.module if hasattr(model, "module") else model
    first = None
    for mod in model.modules():
        fn = getattr(type(mod), "patch_tokens", None)
        if fn is None or isinstance(mod.patch_tokens, PatchTokenCache):
            continue
        cache = PatchTokenCache(mod.patch_tokens, max_items=max_items)
        mod.patch_tokens = cache
        first = first or cache
    return first
