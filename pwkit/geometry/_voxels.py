"""Voxel grids: one point per occupied voxel.

One primitive, :func:`voxel_select`, keeps one point per voxel of ``floor(p / grid_size)``: the
voxels are ordered by a key of their integer coordinates (``"lex"``: lexicographic x, y, z;
``"fnv"``: the release's 64-bit FNV hash), the points of each voxel by ``argsort`` (stable by
default: lowest input index first), and the first point of each voxel is kept, or a random one
with ``rng`` (the release's ``rng.integers(0, max count) % count``). :func:`voxel_first` is the
common case: the lowest-index point of each voxel, as sorted indices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

from pwkit.errors import ConfigError, ShapeError

from ._backend import _torch, is_torch

#: The release voxeliser's FNV-1 64-bit offset basis and prime.
FNV_OFFSET = np.uint64(14695981039346656037)
FNV_PRIME = np.uint64(1099511628211)


def voxel_coords(points, grid_size: float):
    """Integer voxel coordinates ``floor(points / grid_size)`` (..., D) int64, the division done in
    the dtype of ``points`` (pass float64 points for float64 arithmetic). numpy or torch."""
    if is_torch(points):
        torch = _torch()
        return torch.floor(points / torch.as_tensor(grid_size, dtype=points.dtype)).long()
    points = np.asarray(points)
    return np.floor(points / np.asarray(grid_size, dtype=points.dtype)).astype(np.int64)


def fnv_hash_rows(coords: np.ndarray) -> np.ndarray:
    """64-bit FNV hash of each row of a non-negative int (N, D) array, as the official voxeliser:
    start at the offset basis, then per column ``h = (h * prime) ^ value`` (mod 2**64)."""
    h = np.full(coords.shape[0], FNV_OFFSET, dtype=np.uint64)
    c = coords.astype(np.uint64)
    with np.errstate(over="ignore"):
        for j in range(coords.shape[1]):
            h = h * FNV_PRIME
            h = h ^ c[:, j]
    return h


def _lex_keys(grid):
    """int64 keys ordering non-negative (N, D) voxel coordinates lexicographically."""
    torch_in = is_torch(grid)
    span = (grid.max(0).values if torch_in else grid.max(0)) + 1
    if np.prod([float(s) for s in span]) >= 2.0**62:  # compact each column to its ranks
        if torch_in:
            torch = _torch()
            grid = torch.stack([torch.unique(grid[:, j], return_inverse=True)[1] for j in range(grid.shape[1])], 1)
            span = grid.max(0).values + 1
        else:
            grid = np.stack([np.unique(grid[:, j], return_inverse=True)[1] for j in range(grid.shape[1])], 1)
            span = grid.max(0) + 1
    key = grid[:, 0]
    for j in range(1, grid.shape[1]):
        key = key * span[j] + grid[:, j]
    return key


def voxel_select(
    points,
    grid_size: float,
    *,
    key: Literal["lex", "fnv"] = "lex",
    rng: np.random.Generator | None = None,
    argsort: Callable[[np.ndarray], np.ndarray] | None = None,
):
    """Indices keeping one point per voxel of ``floor(points / grid_size)``, in voxel-key order.

    Args:
        points: (N, D) points (numpy or torch); the division is done in their dtype.
        grid_size: voxel edge.
        key: ``"lex"`` orders voxels lexicographically by their coordinates; ``"fnv"`` by the
            release's FNV hash of the coordinates shifted to a zero minimum (numpy only).
        rng: None keeps the first point of each voxel in ``argsort`` order; a generator keeps a
            random one (``rng.integers(0, max count, size=voxels) % count``, the release's rule).
        argsort: orders the (N,) keys (points of one voxel are contiguous afterwards); default
            a stable argsort, so "first" is the lowest input index.

    Returns:
        (M,) int64 indices, one per occupied voxel, ordered by voxel key (numpy or torch).
    """
    if tuple(points.shape[:1]) == (0,):
        return _torch().zeros(0, dtype=_torch().long) if is_torch(points) else np.zeros(0, dtype=np.int64)
    if points.ndim != 2:
        raise ShapeError(f"points: expected shape (N, D), got {tuple(points.shape)}")
    if key not in ("lex", "fnv"):
        raise ConfigError(f"voxel key {key!r} unknown; choose from ['lex', 'fnv']")
    grid = voxel_coords(points, grid_size)
    grid = grid - (grid.min(0).values if is_torch(grid) else grid.min(axis=0))
    if is_torch(points):
        torch = _torch()
        if key == "fnv" or argsort is not None:
            out = voxel_select(points.detach().cpu().numpy(), grid_size, key=key, rng=rng, argsort=argsort)
            return torch.from_numpy(out).to(points.device)
        keys = _lex_keys(grid)
        order = torch.sort(keys, stable=True).indices
        _, counts = torch.unique_consecutive(keys[order], return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        if rng is not None:
            c = counts.cpu().numpy()
            starts = starts + torch.from_numpy(rng.integers(0, c.max(), size=c.shape) % c).to(starts.device)
        return order[starts]
    keys = fnv_hash_rows(grid) if key == "fnv" else _lex_keys(grid)
    order = np.argsort(keys, kind="stable") if argsort is None else argsort(keys)
    _, counts = np.unique(keys[order], return_counts=True)
    starts = np.cumsum(np.insert(counts, 0, 0)[:-1])
    if rng is None:
        offsets = np.zeros_like(counts)
    else:
        offsets = rng.integers(0, counts.max(), size=counts.shape) % counts
    return order[starts + offsets]


def voxel_first(points, grid_size: float):
    """Sorted indices (M,) int64 of the first point (lowest index) in each occupied voxel of
    ``floor(points / grid_size)``; points (N, D), numpy or torch (division in their dtype)."""
    idx = voxel_select(points, grid_size, key="lex")
    if is_torch(idx):
        return _torch().sort(idx).values
    return np.sort(idx)


__all__ = ["FNV_OFFSET", "FNV_PRIME", "fnv_hash_rows", "voxel_coords", "voxel_first", "voxel_select"]
