"""The frozen-token cache returns exactly what the encoder computes, per image, bounded."""

from __future__ import annotations

import torch
from torch import nn

from pwkit.train._token_cache import PatchTokenCache, cache_patch_tokens


class _Enc(nn.Module):
    calls = 0

    def patch_tokens(self, rgb):
        type(self).calls += rgb.shape[0]
        x = rgb.float().mean(dim=(1, 2))  # (M, 3)
        return x[:, None, :].expand(-1, 4, 3) * torch.arange(4.0)[None, :, None], (2, 2)


class _Model(nn.Module):
    def __init__(self):
        super().__init__()
        self.enc = _Enc()


def test_cache_matches_and_counts_per_image():
    g = torch.Generator().manual_seed(0)
    imgs = torch.randint(0, 255, (5, 6, 8, 3), generator=g, dtype=torch.uint8)
    model = _Model()
    want, hw = model.enc.patch_tokens(imgs[[0, 1, 2]])
    cache = cache_patch_tokens(model, max_items=3)
    assert isinstance(model.enc.patch_tokens, PatchTokenCache) and cache_patch_tokens(model) is None
    _Enc.calls = 0
    got, hw2 = model.enc.patch_tokens(imgs[[0, 1, 2]])
    assert torch.equal(got, want) and hw2 == hw and _Enc.calls == 3
    got2, _ = model.enc.patch_tokens(imgs[[2, 0, 1]])  # other order, same images: all hits
    assert torch.equal(got2, want[[2, 0, 1]]) and _Enc.calls == 3 and cache.hits == 3
    changed = imgs[[0]].clone()
    changed[0, 0, 0, 0] ^= 1  # one byte differs: a miss, never a stale hit
    model.enc.patch_tokens(changed)
    assert _Enc.calls == 4 and len(cache._store) == 3  # bounded
