"""Point Transformer V3 in plain PyTorch, with the released PointWorld module tree and key names.

Conventions:

- A packed batch: ``coord (N, 3)`` float metres, ``feat (N, C)``, ``batch (N,)`` int64 sorted
  sample index (or ``offset (B,)`` cumulative counts), ``grid_size`` float or ``(1,)`` tensor.
- Stage-0 voxels: ``trunc((coord - coord.min over the packed batch) / grid_size)`` in float32.
- Serialization orders ``z``, ``z-trans``, ``hilbert``, ``hilbert-trans`` (batch in the high bits);
  block ``i`` of a stage uses order ``i mod len(order)``. With ``shuffle_orders`` the orders are
  permuted at every serialization (the input and after each pooling), as in the reference.
- Serialized patch attention: each sample's serialized sequence is cut into patches of
  ``patch_size`` points; the tail patch of a sample is filled with copies of the points one patch
  earlier; a sample with at most ``patch_size`` points is a single, shorter patch. All patches of
  all samples go through one ``scaled_dot_product_attention`` call.
- xCPE is a 3x3x3 submanifold sparse conv (weight ``(C_out, 3, 3, 3, C_in)``), pure PyTorch.
- Grid pooling: ``grid // stride``, segment max of ``Linear(feat)``, then LayerNorm and GELU;
  unpooling adds ``proj(coarse)[inverse]`` to ``proj_skip(fine)``.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pwkit.errors import ConfigError, ShapeError
from pwkit.model._fused import fusable, linear, linear_add, linear_gelu
from pwkit.model._options import runtime_options
from pwkit.model._serialization import MAX_DEPTH, ORDERS, encode
from pwkit.model._sparse_conv import Rulebook, SubMConv3d


def _take(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[index]`` for an integer ``index`` of any shape, through ``index_select`` (2-3.5x
    faster than advanced indexing on the CPU for these row gathers; the same values)."""
    return torch.index_select(x, 0, index.reshape(-1)).view(*index.shape, *x.shape[1:])


class Point(dict):
    """A packed point batch: a dict with attribute access (``point.feat`` is ``point["feat"]``)."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: Any) -> None:
        self[name] = value


def serialization_order(code: torch.Tensor) -> torch.Tensor:
    """Sort each row of serialization codes ``(orders, N)``; ties keep input order.

    Ties are points sharing a voxel, and their order decides the patches they attend in. The
    release calls ``torch.argsort(code)``: on CUDA that sort is stable for more than 32 points
    (merge and radix sorts), on the CPU it is not. Stable ties therefore follow the reference as
    it is run (on GPUs) and keep a sample's result independent of what it is batched with. The
    official code run on the CPU orders ties differently: there, with 178 duplicate voxels in
    14090 points, outputs differ by 0.04-0.05, and by 1.2e-5 once this function is replaced by the
    unstable sort (``benchmarks/bench_vs_official.py`` reports both).
    """
    return torch.argsort(code, dim=1, stable=True)


class _Stage:
    """Weight-independent structure of one resolution level, shared by encoder and decoder."""

    def __init__(self, grid_coord: torch.Tensor, batch: torch.Tensor, num_samples: int,
                 order: Sequence[str], perm: torch.Tensor | None, grid_max: int | None = None):
        self.grid_coord = grid_coord
        self.batch = batch
        self.counts = torch.bincount(batch, minlength=num_samples)
        self.offset = torch.cumsum(self.counts, 0)
        self.num_samples = num_samples
        n = grid_coord.shape[0]
        # the serialization depth follows the largest grid coordinate of the whole batch; a part
        # of a batch (grid_max given) keeps the whole batch's depth, hence its orders
        self.grid_max = int(grid_coord.max()) if grid_max is None and n else (grid_max or 0)
        depth = int(self.grid_max + 1).bit_length() if n else 1
        if depth > MAX_DEPTH:
            raise ShapeError(
                f"point cloud spans {int(grid_coord.max()) + 1} voxels on an axis; at most "
                f"2**{MAX_DEPTH} are supported (raise grid_size)"
            )
        self.depth = depth
        code = torch.stack([encode(grid_coord, batch, depth, o) for o in order])
        ordr = serialization_order(code)
        inverse = torch.empty_like(ordr)
        inverse.scatter_(1, ordr, torch.arange(n, device=ordr.device).expand(len(order), n))
        if perm is not None:
            code, ordr, inverse = code[perm], ordr[perm], inverse[perm]
        self.order_names = [order[i] for i in perm.tolist()] if perm is not None else list(order)
        self.code, self.order, self.inverse = code, ordr, inverse
        self._rulebook: Rulebook | None = None
        self._patches: dict[int, tuple] = {}
        self.pooling_inverse: torch.Tensor | None = None

    @property
    def rulebook(self) -> Rulebook:
        if self._rulebook is None:
            idx = torch.cat([self.batch[:, None], self.grid_coord.long()], 1)
            self._rulebook = Rulebook(idx)
        return self._rulebook

    def varlen(self, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The reference's flash-attn varlen layout for patch size ``k``.

        Returns:
            pad: (sum n_pad,) serialized positions of the padded sequence;
            unpad: (N,) index into the padded sequence of each serialized position;
            cu_seqlens: (P + 1,) int32 patch boundaries.
        """
        key = ("varlen", k)
        if key not in self._patches:
            seq, slot, key_mask = self.patches(k)
            valid = torch.ones_like(seq, dtype=torch.bool) if key_mask is None else key_mask[:, 0, 0]
            flat = torch.cumsum(valid.flatten().long(), 0) - 1
            cu = torch.nn.functional.pad(torch.cumsum(valid.sum(1), 0), (1, 0)).to(torch.int32)
            self._patches[key] = (seq[valid], flat[slot], cu)
        return self._patches[key]

    def patches(self, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Patch gather indices for patch size ``k``.

        The patch width ``w`` is ``k``, or the largest sample's size when every sample has at
        most ``k`` points (each such sample is one shorter patch; the width only sets how much
        masked padding those patches carry, not the result).

        Returns:
            seq: (P, w) int64 positions in the serialized sequence;
            slot: (N,) int64 flat slot (``patch * w + s``) of each serialized position;
            key_mask: (P, 1, 1, w) bool, True where a slot holds a point, or None if all do.
        """
        if k in self._patches:
            return self._patches[k]
        dev = self.counts.device
        n_i = self.counts
        start = self.offset - n_i
        big = n_i > k
        patch_k = k
        if not bool(big.any()):
            k = max(int(n_i.max()) if n_i.numel() else 1, 1)
        n_patch = torch.where(big, (n_i + k - 1) // k, (n_i > 0).long())
        first_patch = torch.cumsum(n_patch, 0) - n_patch
        p_total = int(n_patch.sum())
        sample = torch.repeat_interleave(torch.arange(self.num_samples, device=dev), n_patch)
        local = torch.arange(p_total, device=dev) - first_patch[sample]
        pos = local[:, None] * k + torch.arange(k, device=dev)[None, :]
        ns = n_i[sample][:, None]
        beyond = pos >= ns
        wrap = beyond & big[sample][:, None]
        invalid = beyond & ~big[sample][:, None]
        pos = torch.where(wrap, pos - k, pos)
        pos = torch.where(invalid, torch.zeros_like(pos), pos)
        seq = start[sample][:, None] + pos
        n = self.grid_coord.shape[0]
        q = torch.arange(n, device=dev)
        qs = self.batch[self.order[0]] if n else q  # sample of each serialized position
        slot = first_patch[qs] * k + (q - start[qs])
        key_mask = (~invalid)[:, None, None, :] if bool(invalid.any()) else None
        self._patches[patch_k] = (seq, slot, key_mask)
        return self._patches[patch_k]


class MLP(nn.Module):
    """``fc1 -> act -> fc2`` (the reference MLP; ``act`` defaults to exact GELU)."""

    def __init__(self, in_channels: int, hidden_channels: int | None = None,
                 out_channels: int | None = None, act_layer: type[nn.Module] = nn.GELU,
                 drop: float = 0.0):
        super().__init__()
        out_channels = out_channels or in_channels
        hidden_channels = hidden_channels or in_channels
        self.fc1 = nn.Linear(in_channels, hidden_channels)
        self.act = act_layer()
        self.fc2 = nn.Linear(hidden_channels, out_channels)
        self.drop = nn.Dropout(drop)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init_values: float = 1e-5):
        super().__init__()
        self.gamma = nn.Parameter(init_values * torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class DropPath(nn.Module):
    """Stochastic depth per sample of the packed batch (identity in eval mode)."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor, batch: torch.Tensor | None = None) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        # the reference applies timm DropPath to the packed (N, C) tensor: one draw per row
        mask = x.new_empty(x.shape[0], 1).bernoulli_(keep)
        return x * mask / keep


class SerializedAttention(nn.Module):
    """Multi-head self-attention inside serialized patches (one SDPA call for all patches)."""

    def __init__(self, channels: int, num_heads: int, patch_size: int, qkv_bias: bool = True,
                 qk_scale: float | None = None, attn_drop: float = 0.0, proj_drop: float = 0.0,
                 order_index: int = 0):
        super().__init__()
        if channels % num_heads:
            raise ConfigError(f"channels={channels} is not divisible by num_heads={num_heads}")
        self.channels = channels
        self.num_heads = num_heads
        self.scale = qk_scale or (channels // num_heads) ** -0.5
        self.order_index = order_index
        self.patch_size = patch_size
        self.attn_drop = attn_drop
        self.qkv = nn.Linear(channels, channels * 3, bias=qkv_bias)
        self.proj = nn.Linear(channels, channels)
        self.proj_drop = nn.Dropout(proj_drop)
        self.use_flash_attn = False  # opt-in: PointTransformerV3.set_flash_attn(True)

    def forward(self, feat: torch.Tensor, stage: _Stage, project: bool = True) -> torch.Tensor:
        """Attention of ``feat`` (N, C) within the stage's patches; ``project=False`` returns the
        output before ``proj`` (the block then fuses ``proj`` with its residual add)."""
        if runtime_options.reference_attention:
            out = self._forward_per_patch(feat, stage)
        elif self.use_flash_attn and feat.is_cuda:
            out = self._forward_varlen(feat, stage)
        else:
            out = self._forward_sdpa(feat, stage)
        return self.proj_drop(self.proj(out)) if project else out

    def _forward_sdpa(self, feat: torch.Tensor, stage: _Stage) -> torch.Tensor:
        h, c = self.num_heads, self.channels
        seq, slot, key_mask = stage.patches(self.patch_size)
        order = stage.order[self.order_index]
        p, k = seq.shape
        idx = _take(order, seq)
        # all patches in one SDPA call; only in inference and when the (P, K, 3C) qkv would be
        # large (big batches), in groups of patches that keep it a few tens of MB
        group = p
        if not (torch.is_grad_enabled() and feat.requires_grad):
            group = max(1, min(p, ATTN_CHUNK_ELEMENTS // (k * 3 * c)))
        out = None
        for s in range(0, p, group):
            e = min(p, s + group)
            # gather the C-wide input into patch layout, then project (3x less gather traffic
            # than gathering the 3C-wide qkv; padded tail slots cost a few % of a GEMM)
            qkv = linear(_take(feat, idx[s:e]), self.qkv).view(e - s, k, 3, h, c // h).permute(2, 0, 3, 1, 4)
            q, kk, v = qkv.unbind(0)  # (P, H, K, D) each
            o = F.scaled_dot_product_attention(
                q, kk, v, attn_mask=None if key_mask is None else key_mask[s:e],
                dropout_p=self.attn_drop if self.training else 0.0, scale=self.scale,
            ).transpose(1, 2).reshape((e - s) * k, c)
            if group == p:
                out = o
            else:
                if out is None:
                    out = o.new_empty(p * k, c)
                out[s * k : e * k] = o
        return _take(out, _take(slot, stage.inverse[self.order_index]))

    def _forward_varlen(self, feat: torch.Tensor, stage: _Stage) -> torch.Tensor:
        """flash-attn varlen over the reference's padded sequence (half precision, CUDA)."""
        h, c = self.num_heads, self.channels
        pad, unpad, cu = stage.varlen(self.patch_size)
        order = stage.order[self.order_index]
        qkv = self.qkv(feat[order[pad]]).view(-1, 3, h, c // h)
        dt = qkv.dtype if qkv.dtype in (torch.float16, torch.bfloat16) else torch.bfloat16
        out = _flash_varlen()(qkv.to(dt), cu.to(qkv.device), max_seqlen=self.patch_size,
                              dropout_p=self.attn_drop if self.training else 0.0, softmax_scale=self.scale)
        out = out.reshape(-1, c).to(qkv.dtype)
        return out[unpad[stage.inverse[self.order_index]]]

    def _forward_per_patch(self, feat: torch.Tensor, stage: _Stage) -> torch.Tensor:
        """Reference-style path (a Python loop over patches, as the CPU stand-in for flash-attn
        varlen does); used only as the benchmark baseline and in tests."""
        h, c = self.num_heads, self.channels
        seq, slot, key_mask = stage.patches(self.patch_size)
        k = seq.shape[1]
        order = stage.order[self.order_index]
        qkv = self.qkv(feat)[order[seq]]  # (P, K, 3C)
        out = qkv.new_zeros(seq.shape[0], k, c)
        valid = None if key_mask is None else key_mask[:, 0, 0]
        for p in range(seq.shape[0]):
            n = k if valid is None else int(valid[p].sum())
            q, kk, v = qkv[p, :n].view(n, 3, h, c // h).permute(1, 2, 0, 3).unbind(0)
            a = torch.softmax((q * self.scale) @ kk.transpose(-1, -2), -1) @ v  # (H, n, D)
            out[p, :n] = a.transpose(0, 1).reshape(n, c)
        return out.reshape(-1, c)[slot[stage.inverse[self.order_index]]]


def _flash_varlen():
    """``flash_attn_varlen_qkvpacked_func`` (optional dependency)."""
    try:
        from flash_attn import flash_attn_varlen_qkvpacked_func
    except ImportError as e:
        from pwkit.errors import OptionalDependencyError

        raise OptionalDependencyError(
            "use_flash_attn=True needs the flash-attn package on CUDA: pip install flash-attn "
            "(or call PointTransformerV3.set_flash_attn(False) to use torch SDPA)") from e
    return flash_attn_varlen_qkvpacked_func


class Block(nn.Module):
    """PTv3 block: xCPE (SubMConv -> Linear -> LN), serialized attention, MLP; pre-norm by default."""

    def __init__(self, channels: int, num_heads: int, patch_size: int = 48, mlp_ratio: float = 4.0,
                 qkv_bias: bool = True, qk_scale: float | None = None, attn_drop: float = 0.0,
                 proj_drop: float = 0.0, drop_path: float = 0.0, layer_scale: float | None = None,
                 pre_norm: bool = True, order_index: int = 0):
        super().__init__()
        self.pre_norm = pre_norm
        self.cpe = nn.Sequential(SubMConv3d(channels, channels, 3, bias=True),
                                 nn.Linear(channels, channels), nn.LayerNorm(channels))
        self.norm1 = nn.Sequential(nn.LayerNorm(channels))
        self.ls1 = nn.Sequential(LayerScale(channels, layer_scale) if layer_scale is not None else nn.Identity())
        self.attn = SerializedAttention(channels, num_heads, patch_size, qkv_bias, qk_scale,
                                        attn_drop, proj_drop, order_index)
        self.norm2 = nn.Sequential(nn.LayerNorm(channels))
        self.ls2 = nn.Sequential(LayerScale(channels, layer_scale) if layer_scale is not None else nn.Identity())
        self.mlp = nn.Sequential(MLP(channels, int(channels * mlp_ratio), channels, nn.GELU, proj_drop))
        self.drop_path = nn.Sequential(DropPath(drop_path) if drop_path > 0.0 else nn.Identity())

    #: Compiled versions of the dense parts (set by ``PointTransformerV3.compile_blocks``).
    _compiled: tuple | None = None

    def forward(self, feat: torch.Tensor, stage: _Stage) -> torch.Tensor:
        fused = self._compiled is None and self._fused_ok(feat)
        cpe_part, mlp_part = self._compiled or (self._cpe_part, self._mlp_part_fused if fused else self._mlp_part)
        conv = self.cpe[0](feat, stage.rulebook)
        width = self.mlp[0].fc1.out_features
        feat, x = _by_rows(cpe_part, feat, conv, width=width)
        return _by_rows(mlp_part, feat, self.attn(x, stage, project=not fused), width=width)

    def _fused_ok(self, feat: torch.Tensor) -> bool:
        """Inference with the default block layout: the fused CPU kernels give the same result."""
        mlp = self.mlp[0]
        return (not self.training and self.pre_norm and not runtime_options.reference_path
                and isinstance(self.ls1[0], nn.Identity) and isinstance(self.ls2[0], nn.Identity)
                and isinstance(mlp.act, nn.GELU) and mlp.act.approximate == "none" and fusable(feat))

    # the dense (shape-static, fusible) parts around the sparse conv and the patch attention
    def _cpe_part(self, feat: torch.Tensor, conv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feat = feat + self.cpe[2](self.cpe[1](conv))
        return feat, (self.norm1(feat) if self.pre_norm else feat)

    def _mlp_part_fused(self, feat: torch.Tensor, attn: torch.Tensor) -> torch.Tensor:
        """:meth:`_mlp_part` (pre-norm, eval) from attention's pre-projection output, with the
        projection + residual, fc1 + GELU and fc2 + residual each one oneDNN call."""
        mlp = self.mlp[0]
        feat = linear_add(attn, self.attn.proj, feat)
        return linear_add(linear_gelu(self.norm2(feat), mlp.fc1), mlp.fc2, feat)

    def _mlp_part(self, feat: torch.Tensor, attn: torch.Tensor) -> torch.Tensor:
        feat = feat + self.drop_path(self.ls1(attn))
        if not self.pre_norm:
            feat = self.norm1(feat)
        x = self.norm2(feat) if self.pre_norm else feat
        feat = feat + self.drop_path(self.ls2(self.mlp(x)))
        if not self.pre_norm:
            feat = self.norm2(feat)
        return feat


#: Largest (P, K, 3C) qkv of one SDPA call in inference (more patches go in groups).
ATTN_CHUNK_ELEMENTS = 1 << 24

#: Largest MLP hidden activation (rows x 4C elements) of one row chunk of the row-wise block
#: parts in inference: wide models on large inputs go in row chunks instead of materialising
#: (N, 4C) at once. Measured (tiny sample model, C = 32, a 32400-point planning group, one
#: thread): chunks of 2048 rows made the group 7-10 % slower than none (176 small ops and an
#: output copy per stage-0 block instead of 11), so chunks stay off below 16 MB of hidden.
ROW_CHUNK_ELEMENTS = 1 << 22


def _by_rows(fn, *args: torch.Tensor, width: int):
    """``fn(*args)`` of row-wise ops whose widest intermediate has ``width`` columns, in row
    chunks of at most ``ROW_CHUNK_ELEMENTS`` elements of it when no gradient is needed."""
    n = args[0].shape[0]
    rows = max(1, ROW_CHUNK_ELEMENTS // max(1, width))
    if n <= rows or (torch.is_grad_enabled() and any(a.requires_grad for a in args)):
        return fn(*args)
    outs: list[torch.Tensor] = []
    single = False
    for s in range(0, n, rows):
        r = fn(*(a[s : s + rows] for a in args))
        single = isinstance(r, torch.Tensor)
        r = (r,) if single else r
        if not outs:
            outs = [t.new_empty((n, *t.shape[1:])) for t in r]
        for o, t in zip(outs, r, strict=True):
            o[s : s + rows] = t
    return outs[0] if single else tuple(outs)


class GridPooling(nn.Module):
    """Stride-``s`` voxel pooling: ``Linear``, segment max, LayerNorm, GELU."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 2,
                 shuffle_orders: bool = True):
        super().__init__()
        self.stride = stride
        self.shuffle_orders = shuffle_orders
        self.proj = nn.Linear(in_channels, out_channels)
        self.norm = nn.Sequential(nn.LayerNorm(out_channels))
        self.act = nn.Sequential(nn.GELU())

    def pool(self, feat: torch.Tensor, coord: torch.Tensor, stage: _Stage):
        """Returns coarse (feat, coord, grid_coord, batch, inverse)."""
        g = torch.div(stage.grid_coord.long(), self.stride, rounding_mode="trunc")
        span = int(g.max()) + 1 if g.numel() else 1
        bits = max(span.bit_length(), 1)
        key = (stage.batch << (3 * bits)) | (g[:, 0] << (2 * bits)) | (g[:, 1] << bits) | g[:, 2]
        ukey, inverse, counts = torch.unique(key, sorted=True, return_inverse=True, return_counts=True)
        mask = (1 << bits) - 1
        grid = torch.stack([(ukey >> (2 * bits)) & mask, (ukey >> bits) & mask, ukey & mask], 1)
        batch = ukey >> (3 * bits)
        m = ukey.shape[0]
        f = linear(feat, self.proj)
        out = f.new_zeros(m, f.shape[1]).scatter_reduce_(
            0, inverse[:, None].expand_as(f), f, reduce="amax", include_self=False)
        csum = coord.new_zeros(m, 3).index_add_(0, inverse, coord)
        ccoord = csum / counts[:, None].to(coord.dtype)
        out = self.act(self.norm(out))
        return out, ccoord, grid.to(stage.grid_coord.dtype), batch, inverse


class GridUnpooling(nn.Module):
    """``proj_skip(fine) + proj(coarse)[inverse]``, each Linear -> LN -> GELU."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int):
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(in_channels, out_channels), nn.LayerNorm(out_channels), nn.GELU())
        self.proj_skip = nn.Sequential(nn.Linear(skip_channels, out_channels), nn.LayerNorm(out_channels), nn.GELU())

    def forward(self, coarse: torch.Tensor, skip: torch.Tensor, inverse: torch.Tensor) -> torch.Tensor:
        return self.proj_skip(skip) + _take(self.proj(coarse), inverse)


class Embedding(nn.Module):
    def __init__(self, in_channels: int, embed_channels: int, mask_token: bool = False):
        super().__init__()
        self.stem = nn.Sequential(OrderedDict(
            linear=nn.Linear(in_channels, embed_channels),
            norm=nn.LayerNorm(embed_channels),
            act=nn.GELU(),
        ))
        self.mask_token = nn.Parameter(torch.zeros(1, embed_channels)) if mask_token else None

    def forward(self, feat: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        feat = self.stem(feat)
        if mask is not None and self.mask_token is not None:
            feat = torch.where(mask.unsqueeze(-1), self.mask_token.to(feat.dtype), feat)
        return feat


def _tuple(value, name: str, n: int | None = None) -> tuple:
    if isinstance(value, int):
        value = (value,) * (n or 1)
    value = tuple(value)
    if n is not None and len(value) != n:
        raise ConfigError(f"PointTransformerV3: {name} has {len(value)} entries; expected {n}")
    return value


class PointTransformerV3(nn.Module):
    """Point Transformer V3 (encoder-decoder), keyword-compatible with the reference class.

    ``forward(data)`` takes a point dict ``{coord, feat, batch | offset, grid_size}`` and returns
    a :class:`Point` whose ``feat`` is the decoder output ``(N, dec_channels[0])`` in input order
    (encoder output in ``enc_mode``). With ``return_stages=True`` the point also carries
    ``stage_feat`` ({"enc0".., "dec3".."dec0"} -> features) and ``stages`` (the structures).
    """

    def __init__(
        self,
        in_channels: int = 9,
        order: Sequence[str] | str = ORDERS,
        stride: Sequence[int] = (2, 2, 2, 2),
        enc_depths: Sequence[int] = (3, 3, 3, 12, 3),
        enc_channels: Sequence[int] = (48, 96, 192, 384, 512),
        enc_num_head: Sequence[int] = (3, 6, 12, 24, 32),
        enc_patch_size: Sequence[int] = (1024, 1024, 1024, 1024, 1024),
        dec_depths: Sequence[int] = (2, 2, 2, 2),
        dec_channels: Sequence[int] = (64, 64, 128, 256),
        dec_num_head: Sequence[int] = (4, 4, 8, 16),
        dec_patch_size: Sequence[int] = (48, 48, 48, 48),
        mlp_ratio: float = 4,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        drop_path: float = 0.3,
        layer_scale: float | None = None,
        pre_norm: bool = True,
        shuffle_orders: bool = True,
        enable_rpe: bool = False,
        traceable: bool = True,
        mask_token: bool = True,
        enc_mode: bool = True,
        freeze_encoder: bool = False,
        **unused: Any,
    ):
        super().__init__()
        known_unused = {"enc_checkpoint_attn", "dec_checkpoint_attn", "no_embedding",
                        "attention_cls", "attention_kwargs"}
        bad = sorted(set(unused) - known_unused)
        if bad:
            raise ConfigError(f"PointTransformerV3: unknown arguments {bad}")
        if enable_rpe:
            raise ConfigError("PointTransformerV3: enable_rpe=True is not supported (the release uses False)")
        self.order = [order] if isinstance(order, str) else list(order)
        for o in self.order:
            if o not in ORDERS:
                raise ConfigError(f"PointTransformerV3: unknown order {o!r}; choose from {list(ORDERS)}")
        s = len(enc_depths)
        self.num_stages = s
        stride = _tuple(stride, "stride", s - 1)
        enc_channels = _tuple(enc_channels, "enc_channels", s)
        enc_num_head = _tuple(enc_num_head, "enc_num_head", s)
        enc_patch_size = _tuple(enc_patch_size, "enc_patch_size", s)
        self.enc_mode = enc_mode
        self.shuffle_orders = shuffle_orders
        self.enc_channels = enc_channels
        self.embedding = Embedding(in_channels, enc_channels[0], mask_token)
        dp = torch.linspace(0, drop_path, sum(enc_depths), device="cpu").tolist()
        self.enc = nn.ModuleDict()
        for i in range(s):
            stage = nn.ModuleDict()
            if i > 0:
                stage["down"] = GridPooling(enc_channels[i - 1], enc_channels[i], stride[i - 1], shuffle_orders)
            dpi = dp[sum(enc_depths[:i]): sum(enc_depths[: i + 1])]
            for b in range(enc_depths[i]):
                stage[f"block{b}"] = Block(
                    enc_channels[i], enc_num_head[i], enc_patch_size[i], mlp_ratio, qkv_bias, qk_scale,
                    attn_drop, proj_drop, dpi[b], layer_scale, pre_norm, b % len(self.order))
            if len(stage):
                self.enc[f"enc{i}"] = stage
        if not enc_mode:
            dec_depths = _tuple(dec_depths, "dec_depths", s - 1)
            dec_num_head = _tuple(dec_num_head, "dec_num_head", s - 1)
            dec_patch_size = _tuple(dec_patch_size, "dec_patch_size", s - 1)
            dch = list(_tuple(dec_channels, "dec_channels", s - 1)) + [enc_channels[-1]]
            dp = torch.linspace(0, drop_path, sum(dec_depths), device="cpu").tolist()
            self.dec = nn.ModuleDict()
            for i in reversed(range(s - 1)):
                dpi = dp[sum(dec_depths[:i]): sum(dec_depths[: i + 1])][::-1]
                stage = nn.ModuleDict()
                stage["up"] = GridUnpooling(dch[i + 1], enc_channels[i], dch[i])
                for b in range(dec_depths[i]):
                    stage[f"block{b}"] = Block(
                        dch[i], dec_num_head[i], dec_patch_size[i], mlp_ratio, qkv_bias, qk_scale,
                        attn_drop, proj_drop, dpi[b], layer_scale, pre_norm, b % len(self.order))
                self.dec[f"dec{i}"] = stage
        if freeze_encoder:
            for p in list(self.embedding.parameters()) + list(self.enc.parameters()):
                p.requires_grad = False
        if not any(p.is_meta for p in self.parameters()):
            self.apply(self._init_weights)

    def set_flash_attn(self, enabled: bool = True) -> None:
        """Use flash-attn varlen (bf16/fp16, as the release does on CUDA) for CUDA inputs.

        Off by default: torch SDPA in the input dtype is exact in float32 (the parity setting)
        and also fast on GPUs. Needs the optional ``flash-attn`` package.
        """
        if enabled:
            _flash_varlen()
        for m in self.modules():
            if isinstance(m, SerializedAttention):
                m.use_flash_attn = bool(enabled)

    def compile_blocks(self, enabled: bool = True, **compile_kwargs: Any) -> PointTransformerV3:
        """Opt-in ``torch.compile`` of every block's dense parts (norms, linears, MLP, residuals).

        The structure (serialization, rulebooks, patches, pooling), the sparse conv and the
        attention gathers stay eager: their shapes depend on the data. The compiled parts use
        ``dynamic=True`` so a new point count does not recompile. The first forward pays the
        compilation (tens of seconds on CPU); outputs equal eager up to float rounding.
        ``enabled=False`` goes back to eager. Returns ``self``.
        """
        kw = {"dynamic": True, **compile_kwargs}
        for m in self.modules():
            if isinstance(m, Block):
                if enabled:
                    m._compiled = (torch.compile(m._cpe_part, **kw), torch.compile(m._mlp_part, **kw))
                else:
                    m.__dict__.pop("_compiled", None)
        return self

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, (nn.Linear, SubMConv3d)):
            nn.init.trunc_normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    # ------------------------------------------------------------------ structure
    def _perm(self, generator: torch.Generator | None) -> torch.Tensor | None:
        if not self.shuffle_orders:
            return None
        return torch.randperm(len(self.order), generator=generator)

    @staticmethod
    def _unpack(data: Mapping[str, Any]):
        for key in ("coord", "feat"):
            if key not in data:
                raise ShapeError(f"PointTransformerV3 input is missing {key!r}")
        coord, feat = data["coord"], data["feat"]
        if coord.ndim != 2 or coord.shape[1] != 3:
            raise ShapeError(f"coord must be (N, 3); got {tuple(coord.shape)}")
        if feat.ndim != 2 or feat.shape[0] != coord.shape[0]:
            raise ShapeError(f"feat must be (N, C) with N={coord.shape[0]}; got {tuple(feat.shape)}")
        if "batch" in data:
            batch = data["batch"].long()
        elif "offset" in data:
            off = data["offset"].long()
            batch = torch.repeat_interleave(torch.arange(off.numel(), device=off.device),
                                            torch.diff(off, prepend=off.new_zeros(1)))
        else:
            batch = torch.zeros(coord.shape[0], dtype=torch.long, device=coord.device)
        if batch.numel() > 1 and bool((batch[1:] < batch[:-1]).any()):
            raise ShapeError("batch must be sorted (points of one sample contiguous)")
        if "offset" in data:
            num_samples = int(data["offset"].numel())
        else:
            num_samples = int(batch.max()) + 1 if batch.numel() else 1
        return coord, feat, batch, num_samples

    def forward(self, data: Mapping[str, Any], *, return_stages: bool = False,
                generator: torch.Generator | None = None) -> Point:
        coord, feat, batch, num_samples = self._unpack(data)
        if "grid_coord" in data:
            grid = data["grid_coord"].int()
        else:
            if "grid_size" not in data:
                raise ShapeError("PointTransformerV3 input needs 'grid_coord' or 'grid_size'")
            gs = data["grid_size"]
            gs = gs if isinstance(gs, torch.Tensor) else torch.tensor([float(gs)], dtype=coord.dtype)
            gs = gs.to(coord.device, coord.dtype)
            # "grid_origin": the coordinate minimum of the whole batch this call is a part of
            origin = data.get("grid_origin")
            origin = coord.min(0)[0] if origin is None else origin.to(coord.device, coord.dtype)
            grid = torch.div(coord - origin, gs, rounding_mode="trunc").int()
        feat = self.embedding(feat, data.get("mask"))
        grid_max = data.get("grid_max")  # the whole batch's largest grid coordinate
        stage = _Stage(grid, batch, num_samples, self.order, self._perm(generator),
                       None if grid_max is None else int(grid_max))
        stages = [stage]
        skips = []
        coords = [coord]
        stage_feat: dict[str, torch.Tensor] = {}
        for i, (name, mods) in enumerate(self.enc.items()):
            if i > 0:
                skips.append(feat)
                feat, c, g, b, inv = mods["down"].pool(feat, coords[-1], stage)
                coarse_max = None if grid_max is None else stage.grid_max // mods["down"].stride
                stage = _Stage(g, b, num_samples, self.order, self._perm(generator), coarse_max)
                stage.pooling_inverse = inv
                stages.append(stage)
                coords.append(c)
            for key, blk in mods.items():
                if key != "down":
                    feat = blk(feat, stage)
            if return_stages:
                stage_feat[name] = feat
        if not self.enc_mode:
            for name, mods in self.dec.items():
                i = int(name[3:])
                coarse = stages[i + 1]
                feat = mods["up"](feat, skips[i], coarse.pooling_inverse)
                stage = stages[i]
                for key, blk in mods.items():
                    if key != "up":
                        feat = blk(feat, stage)
                if return_stages:
                    stage_feat[name] = feat
        out_stage = stages[0] if not self.enc_mode else stages[-1]
        out = Point(
            feat=feat,
            coord=coords[0] if not self.enc_mode else coords[-1],
            grid_coord=out_stage.grid_coord,
            batch=out_stage.batch,
            offset=out_stage.offset,
        )
        if return_stages:
            out["stage_feat"] = stage_feat
            out["stages"] = stages
        return out


# ---------------------------------------------------------------------- presets
#: The released PTv3 blueprints of PointWorld (``ptv3_arch.yaml``); "channels" is the predictor dim.
PTV3_SIZES: dict[str, dict[str, Any]] = {
    "small": {
        "channels_max": 128,
        "enc_depths": [2, 2, 2, 6, 2],
        "enc_channels": ["channels", "channels", 128, 256, 512],
        "enc_num_head": [2, 4, 8, 16, 32],
        "dec_depths": [2, 2, 2, 2],
        "dec_channels": ["channels", "channels", 128, 256],
        "dec_num_head": [4, 4, 8, 16],
    },
    "base": {
        "channels_max": 256,
        "enc_depths": [4, 4, 4, 8, 8, 12, 4],
        "enc_channels": ["channels", "channels", "channels", 384, 384, 512, 768],
        "enc_num_head": [4, 4, 4, 8, 8, 16, 24],
        "dec_depths": [2, 2, 2, 2, 2, 2],
        "dec_channels": ["channels", "channels", 256, 384, 384, 512],
        "dec_num_head": [4, 4, 4, 8, 8, 16],
    },
    "large": {
        "channels_eq": 256,
        "enc_depths": [4, 4, 8, 8, 12, 12, 4],
        "enc_channels": [256, 384, 384, 512, 512, 768, 1024],
        "enc_num_head": [8, 12, 12, 16, 16, 24, 32],
        "dec_depths": [4, 4, 4, 4, 4, 4],
        "dec_channels": [256, 384, 384, 512, 512, 768],
        "dec_num_head": [8, 12, 12, 16, 16, 24],
    },
}

#: A small blueprint for tests, notebooks and CPU smoke runs (the golden fixtures' tiny PTv3;
#: not a released size).
PTV3_SIZES["tiny"] = {
    "channels_max": 128,
    "enc_depths": [2, 1, 1, 4, 1],
    "enc_channels": ["channels", "channels", 64, 64, 128],
    "enc_num_head": [2, 2, 4, 4, 8],
    "dec_depths": [2, 1, 1, 1],
    "dec_channels": ["channels", "channels", 64, 64],
    "dec_num_head": [2, 2, 4, 4],
}

#: Drop-path rate of the released model's PTv3.
PTV3_DROP_PATH = 0.3


def resolve_ptv3_config(arch: str | Mapping[str, Any], channels: int, *, patch_size: int = 256,
                        shuffle_orders: bool = True) -> dict[str, Any]:
    """``PointTransformerV3`` kwargs of a blueprint (a preset name or a ``ptv3_arch`` mapping).

    Args:
        arch: "small" | "base" | "large", or a mapping in the ``ptv3_arch.yaml`` sizes format.
        channels: the predictor dim, substituted for "channels" entries.
        patch_size: attention patch size for "auto" patch sizes.
        shuffle_orders: order shuffling (the release trains and evaluates with it on).

    Raises:
        UnknownNameError: unknown preset name.
        ConfigError: malformed blueprint or channels outside the preset's range.
    """
    from pwkit.errors import UnknownNameError

    if isinstance(arch, str):
        if arch not in PTV3_SIZES:
            raise UnknownNameError(f"unknown PTv3 size {arch!r}; choose from {sorted(PTV3_SIZES)}")
        cfg = PTV3_SIZES[arch]
    else:
        cfg = dict(arch)
    if "channels_max" in cfg and channels > int(cfg["channels_max"]):
        raise ConfigError(f"predictor_dim={channels} exceeds channels_max={cfg['channels_max']} of this size")
    if "channels_eq" in cfg and channels != int(cfg["channels_eq"]):
        raise ConfigError(f"predictor_dim={channels} must equal {cfg['channels_eq']} for this size")

    def chans(items):
        out = []
        for it in items:
            if isinstance(it, str):
                if it != "channels":
                    raise ConfigError(f"unsupported placeholder {it!r} in PTv3 blueprint")
                out.append(int(channels))
            else:
                out.append(int(it))
        return out

    for key in ("enc_depths", "dec_depths", "enc_channels", "dec_channels", "enc_num_head", "dec_num_head"):
        if not isinstance(cfg.get(key), (list, tuple)):
            raise ConfigError(f"PTv3 blueprint field {key!r} must be a list")
    enc_depths = [int(v) for v in cfg["enc_depths"]]
    dec_depths = [int(v) for v in cfg["dec_depths"]]

    def patches(value, n):
        if value is None or value == "auto":
            return [int(patch_size)] * n
        if isinstance(value, (list, tuple)) and len(value) == n:
            return [int(v) for v in value]
        raise ConfigError(f"PTv3 patch size must be 'auto' or a list of {n} ints; got {value!r}")

    stride = cfg.get("stride", "auto")
    stride = [2] * (len(enc_depths) - 1) if stride in (None, "auto") else [int(v) for v in stride]
    return dict(
        in_channels=int(channels),
        order=list(ORDERS),
        stride=stride,
        enc_depths=enc_depths,
        enc_channels=chans(cfg["enc_channels"]),
        enc_num_head=[int(v) for v in cfg["enc_num_head"]],
        enc_patch_size=patches(cfg.get("enc_patch_size", "auto"), len(enc_depths)),
        dec_depths=dec_depths,
        dec_channels=chans(cfg["dec_channels"]),
        dec_num_head=[int(v) for v in cfg["dec_num_head"]],
        dec_patch_size=patches(cfg.get("dec_patch_size", "auto"), len(dec_depths)),
        mlp_ratio=4,
        qkv_bias=True,
        qk_scale=None,
        attn_drop=0.0,
        proj_drop=0.0,
        drop_path=PTV3_DROP_PATH,
        layer_scale=None,
        pre_norm=True,
        shuffle_orders=shuffle_orders,
        enable_rpe=False,
        traceable=True,
        mask_token=False,
        enc_mode=False,
        freeze_encoder=False,
    )


__all__ = [
    "MLP",
    "PTV3_SIZES",
    "Point",
    "PointTransformerV3",
    "SubMConv3d",
    "resolve_ptv3_config",
]
