"""The tie order of numpy 1.25/1.26's default ``argsort`` of 64-bit keys on AVX-512 CPUs.

Why: the official voxel grid keeps "the first point per voxel in ``np.argsort`` order". numpy's
default argsort is not stable; on AVX-512 machines numpy 1.25/1.26 dispatch 64-bit keys to the
x86-simd-sort library (Intel, BSD-3-Clause), whose order among equal keys follows from its
algorithm. This module re-implements that algorithm's data movement in numpy, so pwkit can pick
the same point per voxel as the official fixtures (``PipelineConfig(voxel_ties="numpy1-avx512")``).
numpy 2.x ships a newer x86-simd-sort with a different tie order; other CPUs use introsort.

The algorithm: quicksort with the pivot = median of 8 samples; the partition streams 8-lane
vectors from both ends (4 unrolled above 256 elements) and writes the indices with keys below
the pivot left, the others right, each compressed in lane order; ranges of at most 64 are sorted
by bitonic key/index networks on 8-lane registers (padding lanes hold the largest key), where a
compare-exchange keeps its own index whenever the kept key equals its own. Recursion depth is
capped at 2 log2(n) (then a comparison sort; not reached on practical inputs).

Conventions: ``keys`` (N,) uint64; returns (N,) int64 indices that sort ``keys``.
"""

from __future__ import annotations

import math

import numpy as np

_MAX = np.uint64(0xFFFFFFFFFFFFFFFF)
_LANES = 8


def _lanes_from_set(*v: int) -> np.ndarray:
    """A lane-index vector given as ``_mm512_set_epi64`` would (highest lane first)."""
    return np.array(v[::-1], dtype=np.intp)


_REV = _lanes_from_set(0, 1, 2, 3, 4, 5, 6, 7)  # lane i <- 7 - i
_REV4 = _lanes_from_set(4, 5, 6, 7, 0, 1, 2, 3)  # reverse each half
_SWAP2 = _lanes_from_set(5, 4, 7, 6, 1, 0, 3, 2)  # swap pairs of lanes
_SWAP4 = _lanes_from_set(3, 2, 1, 0, 7, 6, 5, 4)  # swap halves
_SWAP1 = np.array([1, 0, 3, 2, 5, 4, 7, 6], dtype=np.intp)  # swap neighbours


def _bits(m: int) -> np.ndarray:
    return np.array([(m >> i) & 1 for i in range(_LANES)], dtype=bool)


_M_AA, _M_CC, _M_F0 = _bits(0xAA), _bits(0xCC), _bits(0xF0)


def _cmp_merge(k, ix, perm, take_max):
    """Lane-wise compare with the permuted register: lanes in ``take_max`` keep the max, the
    others the min; an index follows its key unless the kept key equals the lane's own key."""
    kp, ip = k[..., perm], ix[..., perm]
    out = np.where(take_max, np.maximum(kp, k), np.minimum(kp, k))
    return out, np.where(out == k, ix, ip)


def _sort8(k, ix):
    k, ix = _cmp_merge(k, ix, _SWAP1, _M_AA)
    k, ix = _cmp_merge(k, ix, _REV4, _M_CC)
    k, ix = _cmp_merge(k, ix, _SWAP1, _M_AA)
    k, ix = _cmp_merge(k, ix, _REV, _M_F0)
    k, ix = _cmp_merge(k, ix, _SWAP2, _M_CC)
    k, ix = _cmp_merge(k, ix, _SWAP1, _M_AA)
    return k, ix


def _half_clean(k, ix):
    k, ix = _cmp_merge(k, ix, _SWAP4, _M_F0)
    k, ix = _cmp_merge(k, ix, _SWAP2, _M_CC)
    k, ix = _cmp_merge(k, ix, _SWAP1, _M_AA)
    return k, ix


def _coex(k1, i1, k2, i2):
    lo, hi = np.minimum(k1, k2), np.maximum(k1, k2)
    own = lo == k1
    return lo, np.where(own, i1, i2), hi, np.where(own, i2, i1)


def _merge2(K, IX, a, b):
    kb, ib = K[b][..., _REV], IX[b][..., _REV]
    lo, ilo, hi, ihi = _coex(K[a], IX[a], kb, ib)
    hi, ihi = hi[..., _REV], ihi[..., _REV]
    K[a], IX[a] = _half_clean(lo, ilo)
    K[b], IX[b] = _half_clean(hi, ihi)


def _merge4(K, IX, o):
    k2r, i2r = K[o + 2][..., _REV], IX[o + 2][..., _REV]
    k3r, i3r = K[o + 3][..., _REV], IX[o + 3][..., _REV]
    t1, it1, m1, im1 = _coex(K[o], IX[o], k3r, i3r)
    t2, it2, m2, im2 = _coex(K[o + 1], IX[o + 1], k2r, i2r)
    t3, it3 = m2[..., _REV], im2[..., _REV]
    t4, it4 = m1[..., _REV], im1[..., _REV]
    a, ia, b, ib = _coex(t1, it1, t2, it2)
    c, ic, d, id_ = _coex(t3, it3, t4, it4)
    for j, (kk, ii) in enumerate(((a, ia), (b, ib), (c, ic), (d, id_))):
        K[o + j], IX[o + j] = _half_clean(kk, ii)


def _merge8(K, IX):
    t, it, m, im = [], [], [], []
    for j in range(4):
        lo, ilo, hi, ihi = _coex(K[j], IX[j], K[7 - j][..., _REV], IX[7 - j][..., _REV])
        t.append(lo), it.append(ilo), m.append(hi), im.append(ihi)
    t += [m[3 - j][..., _REV] for j in range(4)]
    it += [im[3 - j][..., _REV] for j in range(4)]
    for a, b in ((0, 2), (1, 3), (4, 6), (5, 7), (0, 1), (2, 3), (4, 5), (6, 7)):
        t[a], it[a], t[b], it[b] = _coex(t[a], it[a], t[b], it[b])
    for j in range(8):
        K[j], IX[j] = _half_clean(t[j], it[j])


def _sort_leaves(keys: np.ndarray, arg: np.ndarray, leaves: list[tuple[int, int]]) -> None:
    """Sort every (left, n <= 64) range of ``arg`` with the register networks, batched by the
    number of registers (1, 2, 4 or 8)."""
    groups: dict[int, list[tuple[int, int]]] = {}
    for left, n in leaves:
        regs = 1 if n <= 8 else 2 if n <= 16 else 4 if n <= 32 else 8
        groups.setdefault(regs, []).append((left, n))
    for regs, items in groups.items():
        L = len(items)
        idx = np.zeros((L, regs * _LANES), np.int64)
        valid = np.zeros((L, regs * _LANES), bool)
        for r, (left, n) in enumerate(items):
            # the first half of the registers is loaded full, the rest up to n (masked)
            idx[r, :n] = arg[left : left + n]
            valid[r, :n] = True
        key = np.where(valid, keys[idx], _MAX)
        idx = np.where(valid, idx, 0)
        K = [key[:, j * _LANES : (j + 1) * _LANES] for j in range(regs)]
        IX = [idx[:, j * _LANES : (j + 1) * _LANES] for j in range(regs)]
        for j in range(regs):
            K[j], IX[j] = _sort8(K[j], IX[j])
        if regs >= 2:
            for j in range(0, regs, 2):
                _merge2(K, IX, j, j + 1)
        if regs >= 4:
            for o in range(0, regs, 4):
                _merge4(K, IX, o)
        if regs == 8:
            _merge8(K, IX)
        out = np.concatenate(IX, axis=1)
        for r, (left, n) in enumerate(items):
            arg[left : left + n] = out[r, :n]


def _partition(ge: np.ndarray, arg: np.ndarray, left: int, right: int, unroll: int) -> int:
    """Vector partition of ``arg[left:right]`` around the pivot (``ge[i]``: key i >= pivot).

    Every vector is read before any store reaches it, so the stores are a function of the
    original contents: the block order and store offsets are tracked with integers, then all
    indices are scattered at once.
    """
    step = _LANES * unroll
    for _ in range((right - left) % step):
        if ge[arg[left]]:
            right -= 1
            arg[left], arg[right] = arg[right], arg[left]
        else:
            left += 1
    if left == right:
        return left
    orig = arg[left:right].copy()
    g = ge[orig].reshape(-1, _LANES)
    ngt = g.sum(axis=1).tolist()
    nvec = len(ngt)
    l_dst = [0] * nvec
    h_dst = [0] * nvec
    base = left
    if unroll == 1 and nvec == 1:
        l_dst[0], h_dst[0] = left, right - ngt[0]
        end = left + _LANES - ngt[0]
    else:
        r_store, l_store = right - _LANES, left
        lo_ptr, hi_ptr = left + step, right - step

        def emit(first_vec: int) -> None:
            nonlocal l_store, r_store
            for v in range(first_vec, first_vec + unroll):
                l_dst[v] = l_store
                h_dst[v] = r_store + _LANES - ngt[v]
                l_store += _LANES - ngt[v]
                r_store -= ngt[v]

        while hi_ptr != lo_ptr:
            if (r_store + _LANES) - hi_ptr < lo_ptr - l_store:
                hi_ptr -= step
                emit((hi_ptr - base) // _LANES)
            else:
                emit((lo_ptr - base) // _LANES)
                lo_ptr += step
        emit(0)
        emit(nvec - unroll)
        end = l_store
    lo_rank = np.cumsum(~g, axis=1) - 1
    hi_rank = np.cumsum(g, axis=1) - 1
    dest = np.where(g, np.asarray(h_dst)[:, None] + hi_rank, np.asarray(l_dst)[:, None] + lo_rank)
    arg[dest.ravel()] = orig
    return end


def numpy1_avx512_argsort(keys: np.ndarray) -> np.ndarray:
    """Indices sorting ``keys`` (N,) uint64 with the tie order of numpy 1.25/1.26 on AVX-512."""
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    n = keys.shape[0]
    arg = np.arange(n, dtype=np.int64)
    if n <= 1:
        return arg
    leaves: list[tuple[int, int]] = []
    stack = [(0, n - 1, 2 * int(math.log2(n)))]
    while stack:
        left, right, iters = stack.pop()
        size = right + 1 - left
        if size <= 0:
            continue
        if iters <= 0:  # the library falls back to std::sort here (ties unspecified)
            seg = arg[left : right + 1]
            arg[left : right + 1] = seg[np.argsort(keys[seg], kind="stable")]
            continue
        if size <= 64:
            leaves.append((left, size))
            continue
        if right - left >= _LANES:
            s = (right - left) // _LANES
            pivot = np.sort(keys[arg[[left + j * s for j in range(1, 9)]]])[4]
        else:
            pivot = keys[arg[right]]
        seg_keys = keys[arg[left : right + 1]]
        smallest, biggest = seg_keys.min(), seg_keys.max()
        ge = keys >= pivot
        unroll = 1 if size <= 8 * 4 * _LANES else 4
        p = _partition(ge, arg, left, right + 1, unroll)
        # process the left part first, as the recursion does (leaves are independent anyway)
        if pivot != biggest:
            stack.append((p, right, iters - 1))
        if pivot != smallest:
            stack.append((left, p - 1, iters - 1))
    _sort_leaves(keys, arg, leaves)
    return arg
