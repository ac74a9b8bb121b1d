"""Submanifold sparse 3x3x3 convolution in plain PyTorch (spconv ``SubMConv3d`` compatible).

Conventions: voxels are given as ``indices`` ``(N, 4)`` int ``[batch, x, y, z]``; features are
``(N, C_in)``; the weight is stored ``(C_out, 3, 3, 3, C_in)`` ("KRSC", as spconv stores it).
The operation is a correlation:

    out[i] = bias + sum_{a,b,c in 0..2} W[:, a, b, c, :] @ feat[j(i, a, b, c)]

where ``j(i, a, b, c)`` is the point of the same sample at ``(x + a - 1, y + b - 1, z + c - 1)``.

Duplicate voxels (two points of a sample in one voxel) follow the measured spconv 2.3.8 CPU rule:
a voxel maps to its lowest point index; every point gets its own centre term; for each of the 13
upper-half offsets ``k`` (flat index ``a*9 + b*3 + c > 13``) a point ``j`` that finds ``i`` at
``voxel(j) + offset_k`` receives ``W_k feat[i]`` and gives ``W_{26-k} feat[j]`` to ``i``.
With unique voxels this equals the formula above (computed over the existing pairs only).
"""

from __future__ import annotations

import torch
from torch import nn

from pwkit.model._options import runtime_options

_OFFSETS = torch.tensor([[a - 1, b - 1, c - 1] for a in range(3) for b in range(3) for c in range(3)])
_CENTRE = 13
#: Elements per gather/product buffer of the inference conv (pairs per piece = this / C).
_PIECE_ELEMENTS = 1 << 20


class Rulebook:
    """Neighbour pairs for one voxel set, reusable by every conv on that set.

    Attributes:
        num_points: N.
        unique: whether no two points of a sample share a voxel.
        pairs: per upper-half offset ``k`` (14..26), ``(j, i)``: point ``j`` finds point ``i``
            (the lowest index in that voxel) at ``voxel(j) + offset_k``.
        neighbours: (N, 27) int64 point per offset, ``N`` where none (built on first use; the
            dense formula, meaningful for unique voxels only).
    """

    def __init__(self, indices: torch.Tensor):
        idx = indices.long()
        self.indices = idx
        self.spconv_cache: dict = {}  # spconv's indice pairs of these voxels (adapter path)
        n = idx.shape[0]
        self.num_points = n
        device = idx.device
        coords = idx[:, 1:]
        lo = coords.min(0).values if n else torch.zeros(3, dtype=torch.long, device=device)
        span = (coords.max(0).values - lo + 3) if n else torch.ones(3, dtype=torch.long, device=device)
        sx, sy, sz = (int(v) for v in span)
        if n and (int(idx[:, 0].max()) + 1) * sx * sy * sz >= 2**62:
            raise ValueError("sparse grid too large to index")
        strides = torch.tensor([sy * sz, sz, 1], device=device)
        c = coords - lo + 1
        self._keys = idx[:, 0] * (sx * sy * sz) + (c * strides).sum(1)
        self._sorted, self._perm = torch.sort(self._keys, stable=True)
        self.unique = bool(n < 2 or (self._sorted[1:] != self._sorted[:-1]).all())
        self._deltas = (_OFFSETS.to(device) * strides).sum(1)  # (27,)
        self._neighbours: torch.Tensor | None = None
        self.pairs: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        if n:
            self._find_pairs()

    def _find_pairs(self) -> None:
        """``pairs`` for the 13 upper-half offsets, in five runs of z-neighbours.

        Queries go in key order (point ``perm[s]`` asks for sorted key ``s + delta``), so the
        searches walk the sorted keys in order. Offsets ``(dx, dy, dz - 1 .. dz + 1)`` are
        consecutive keys: one binary search finds where the first lands, and the next key's
        position is one step on (past the run of equal keys, if it was found), which replaces
        8 of the 13 binary searches with two gathers each (the same pairs, in the same order).
        The gathers are ``index_select`` (2-3.5x faster than ``tensor[index]`` on the CPU).
        """
        n, srt, perm = self.num_points, self._sorted, self._perm
        # one past the end: a position ``n`` gathers a key no query equals, and point ``n``
        big = srt.new_full((1,), torch.iinfo(srt.dtype).max)
        srt_x, perm_x = torch.cat([srt, big]), torch.cat([perm, perm.new_full((1,), n)])
        _, counts = torch.unique_consecutive(srt, return_counts=True)
        run_end = torch.repeat_interleave(torch.cumsum(counts, 0), counts)  # end of each key's run
        run_end_x = torch.cat([run_end, run_end.new_full((1,), n)])
        for run in ((14,), (15, 16, 17), (18, 19, 20), (21, 22, 23), (24, 25, 26)):
            pos = torch.searchsorted(srt, srt + self._deltas[run[0]])
            found = None
            for k in run:
                if found is not None:  # the key one z-step on starts where the previous one's run ends
                    pos = torch.where(found, run_end_x.index_select(0, pos), pos)
                found = srt_x.index_select(0, pos) == srt + self._deltas[k]
                ok = torch.nonzero(found).squeeze(1)
                self.pairs[k] = (perm.index_select(0, ok), perm_x.index_select(0, pos.index_select(0, ok)))

    def _lookup(self, q: torch.Tensor) -> torch.Tensor:
        n = self.num_points
        if n == 0:
            return torch.zeros_like(q)
        pos = torch.searchsorted(self._sorted, q).clamp_(max=n - 1)
        found = self._sorted[pos] == q
        return torch.where(found, self._perm[pos], torch.full_like(pos, n))

    def scatter_index(self, k: int) -> torch.Tensor:
        """``cat(j, i)`` of offset ``k``: the destinations of both directions of its pairs."""
        cache = self.__dict__.setdefault("_scatter", {})
        if k not in cache:
            j, i = self.pairs[k]
            cache[k] = torch.cat([j, i])
        return cache[k]

    @property
    def neighbours(self) -> torch.Tensor:
        if self._neighbours is None:
            self._neighbours = self._lookup(self._keys[:, None] + self._deltas[None, :])
        return self._neighbours


def submanifold_conv3d(
    feat: torch.Tensor,
    rulebook: Rulebook,
    weight: torch.Tensor,
    bias: torch.Tensor | None = None,
    *,
    dense_gather: bool = False,
    chunk_elements: int = 1 << 24,
) -> torch.Tensor:
    """Apply a 3x3x3 submanifold convolution.

    The default is the rulebook form (one gather-GEMM-scatter per kernel offset over the existing
    neighbour pairs, as spconv computes it). ``dense_gather=True`` evaluates the textbook formula
    with a ``(N, 27 * C_in)`` gather instead (unique voxels only; the benchmark's naive baseline).

    Args:
        feat: (N, C_in) float features.
        rulebook: the :class:`Rulebook` of the N voxels.
        weight: (C_out, 3, 3, 3, C_in).
        bias: (C_out,) or None.
        dense_gather: use the dense formula.
        chunk_elements: bound on the gathered buffer of the dense formula.

    Returns:
        (N, C_out) features.
    """
    n, c_in = feat.shape
    c_out = weight.shape[0]
    w = weight.reshape(c_out, 27, c_in)
    if dense_gather and rulebook.unique:
        w_flat = w.reshape(c_out, 27 * c_in).t()
        padded = torch.cat([feat, feat.new_zeros(1, c_in)], 0)
        rows = max(1, chunk_elements // (27 * c_in))
        out = feat.new_empty(n, c_out)
        for s in range(0, n, rows):
            nb = rulebook.neighbours[s : s + rows]
            out[s : s + rows] = padded[nb].reshape(nb.shape[0], 27 * c_in) @ w_flat
    elif (feat.dtype == weight.dtype and not torch.is_autocast_enabled(feat.device.type)
          and not (torch.is_grad_enabled() and (feat.requires_grad or weight.requires_grad))):
        # inference: reuse one gather and one product buffer for every offset (``out=`` forms,
        # no per-offset allocations), both directions of an offset in one scatter-add
        out = feat @ w[:, _CENTRE].t() if bias is None else torch.addmm(bias, feat, w[:, _CENTRE].t())
        # pieces of at most ``piece`` pairs keep the buffers cache-sized on large batches
        piece = max(1, _PIECE_ELEMENTS // max(c_in, c_out))
        rows = 2 * min(piece, max((j.numel() for j, _ in rulebook.pairs.values()), default=0))
        gbuf = feat.new_empty(rows, c_in)
        pbuf = feat.new_empty(rows, c_out)
        for k, (j_all, i_all) in rulebook.pairs.items():
            dst_all = rulebook.scatter_index(k)
            m_all = j_all.numel()
            for s in range(0, m_all, piece):
                j, i = j_all[s : s + piece], i_all[s : s + piece]
                m = j.numel()
                torch.index_select(feat, 0, i, out=gbuf[:m])
                torch.index_select(feat, 0, j, out=gbuf[m : 2 * m])
                torch.mm(gbuf[:m], w[:, k].t(), out=pbuf[:m])
                torch.mm(gbuf[m : 2 * m], w[:, 26 - k].t(), out=pbuf[m : 2 * m])
                dst = dst_all if m == m_all else torch.cat([j, i])
                out.index_add_(0, dst, pbuf[: 2 * m])
        return out
    else:
        out = feat @ w[:, _CENTRE].t()
        for k, (j, i) in rulebook.pairs.items():
            if j.numel() == 0:
                continue
            out.index_add_(0, j, feat[i] @ w[:, k].t())
            out.index_add_(0, i, feat[j] @ w[:, 26 - k].t())
    if bias is not None:
        out = out + bias
    return out


# ---------------------------------------------------------------------- optional spconv backend
_SPCONV: dict[str, object] = {}


def spconv_available() -> bool:
    """Whether ``spconv`` (2.x, ``spconv.pytorch``) imports."""
    if "ok" not in _SPCONV:
        try:
            import spconv.pytorch as sp  # noqa: F401

            _SPCONV["module"] = sp
            _SPCONV["ok"] = True
        except Exception:  # ImportError, or a broken native build
            _SPCONV["ok"] = False
    return bool(_SPCONV["ok"])


def _use_spconv(feat: torch.Tensor) -> bool:
    """Whether the conv of ``feat`` goes through spconv (``runtime_options.conv_backend``).

    "auto" uses spconv on CUDA when it is installed and plain PyTorch otherwise: on CPU spconv
    2.3.8 was measured no faster than the PyTorch rulebook path here (single thread, small
    preset, 12k points) and its CPU build is known to write wrong rows with several threads.
    """
    name = runtime_options.conv_backend
    if name == "torch":
        return False
    if name == "spconv":
        return True
    return feat.is_cuda and spconv_available()


def spconv_submanifold_conv3d(feat: torch.Tensor, rulebook: Rulebook, weight: torch.Tensor,
                              bias: torch.Tensor | None = None, module: nn.Module | None = None
                              ) -> torch.Tensor:
    """The same convolution through ``spconv.pytorch.SubMConv3d`` (weight layout KRSC as ours).

    spconv's indice pairs are computed once per voxel set and kept on the rulebook; the bias is
    added outside (spconv's CPU build refuses a fused bias). ``module`` is a reusable spconv conv
    whose ``weight`` is set to ``weight`` (one is made when None).
    """
    if not spconv_available():
        from pwkit.errors import OptionalDependencyError

        raise OptionalDependencyError("spconv is not installed")
    sp = _SPCONV["module"]
    c_out, c_in = weight.shape[0], weight.shape[-1]
    if module is None:
        module = sp.SubMConv3d(c_in, c_out, 3, bias=False, indice_key="pwkit_subm")
    module.weight = weight if isinstance(weight, nn.Parameter) else nn.Parameter(weight, requires_grad=False)
    idx = rulebook.indices
    key = ("indices", feat.device)
    if key not in rulebook.spconv_cache:
        n = idx.shape[0]
        shape = ((idx[:, 1:].max(0).values + 1).tolist() if n else [1, 1, 1])
        rulebook.spconv_cache[key] = (idx.to(device=feat.device, dtype=torch.int32).contiguous(), shape,
                                      int(idx[:, 0].max()) + 1 if n else 1)
    ind, shape, bs = rulebook.spconv_cache[key]
    x = sp.SparseConvTensor(feat.contiguous(), ind, shape, bs)
    pairs = rulebook.spconv_cache.get(("pairs", feat.device))
    if pairs is not None:
        x.indice_dict = pairs
    y = module(x)
    rulebook.spconv_cache[("pairs", feat.device)] = y.indice_dict
    out = y.features
    return out if bias is None else out + bias


class SubMConv3d(nn.Module):
    """3x3x3 submanifold sparse convolution with spconv's parameter layout.

    Parameters are ``weight`` (C_out, 3, 3, 3, C_in) and ``bias`` (C_out,), so spconv state dicts
    load unchanged. ``forward(feat, rulebook)`` takes features ``(N, C_in)`` and the
    :class:`Rulebook` of their voxels.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, bias: bool = True,
                 *, device=None, dtype=None):
        super().__init__()
        if kernel_size != 3:
            from pwkit.errors import ConfigError

            raise ConfigError(f"SubMConv3d: kernel_size={kernel_size!r} is not supported; expected 3")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.weight = nn.Parameter(torch.empty(out_channels, 3, 3, 3, in_channels, device=device, dtype=dtype))
        self.bias = nn.Parameter(torch.empty(out_channels, device=device, dtype=dtype)) if bias else None
        if self.weight.device.type != "meta":
            nn.init.trunc_normal_(self.weight, std=0.02)
            if self.bias is not None:
                nn.init.zeros_(self.bias)

    def forward(self, feat: torch.Tensor, rulebook: Rulebook) -> torch.Tensor:
        if not runtime_options.reference_conv and _use_spconv(feat):
            sp_mod = self.__dict__.get("_spconv_module")
            if sp_mod is None:  # kept out of _modules: the state dict stays spconv's own layout
                sp_mod = _SPCONV["module"].SubMConv3d(self.in_channels, self.out_channels, 3, bias=False,
                                                      indice_key="pwkit_subm")
                self.__dict__["_spconv_module"] = sp_mod
            return spconv_submanifold_conv3d(feat, rulebook, self.weight, self.bias, sp_mod)
        return submanifold_conv3d(feat, rulebook, self.weight, self.bias,
                                  dense_gather=runtime_options.reference_conv)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, kernel_size=3, bias={self.bias is not None}"



__all__ = ["Rulebook", "SubMConv3d", "spconv_available", "spconv_submanifold_conv3d",
           "submanifold_conv3d"]
