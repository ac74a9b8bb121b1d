"""Space-filling-curve codes for sparse voxel grids (z-order and Hilbert).

Conventions: ``grid`` is ``(N, 3)`` non-negative integer voxel coordinates ``(x, y, z)``;
``depth`` is the number of bits per axis (at most 16). Codes are int64. The batch index goes into
the bits above the ``3 * depth`` key bits, so sorting a code sorts by sample first.

Bit layouts (those of the released PointWorld / Pointcept PTv3):

- z-order: bit ``i`` of x goes to bit ``3i + 2``, of y to ``3i + 1``, of z to ``3i``.
- Hilbert: Skilling's transpose algorithm (axis 0 = x is the most significant of each bit triple),
  followed by the Gray-to-binary prefix XOR of the interleaved bits.
- ``-trans`` variants swap x and y before encoding.
"""

from __future__ import annotations

import torch

ORDERS = ("z", "z-trans", "hilbert", "hilbert-trans")
MAX_DEPTH = 16


def z_order_key(grid: torch.Tensor, depth: int) -> torch.Tensor:
    """Morton key of ``(N, 3)`` integer coordinates, ``depth`` bits per axis -> ``(N,)`` int64."""
    g = grid.long()
    x, y, z = g[:, 0], g[:, 1], g[:, 2]
    key = torch.zeros_like(x)
    for i in range(depth):
        bit = 1 << i
        key |= ((x & bit) << (2 * i + 2)) | ((y & bit) << (2 * i + 1)) | ((z & bit) << (2 * i))
    return key


def hilbert_key(grid: torch.Tensor, depth: int) -> torch.Tensor:
    """Hilbert index of ``(N, 3)`` integer coordinates, ``depth`` bits per axis -> ``(N,)`` int64."""
    g = grid.long()
    axes = [g[:, 0].clone(), g[:, 1].clone(), g[:, 2].clone()]
    # Skilling's "axes to transpose", undoing the excess work from the top bit down.
    for level in range(depth - 1, 0, -1):
        q = 1 << level
        low = q - 1
        for d in range(3):
            on = (axes[d] & q) != 0
            if d == 0:
                axes[0] = torch.where(on, axes[0] ^ low, axes[0])
                continue
            axes[0] = torch.where(on, axes[0] ^ low, axes[0])
            swap = torch.where(on, torch.zeros_like(axes[0]), (axes[0] ^ axes[d]) & low)
            axes[0] = axes[0] ^ swap
            axes[d] = axes[d] ^ swap
    # Interleave: for each bit from the top, axis 0 first.
    code = torch.zeros_like(axes[0])
    for level in range(depth - 1, -1, -1):
        for d in range(3):
            code = (code << 1) | ((axes[d] >> level) & 1)
    # Gray -> binary over the whole interleaved word (prefix XOR from the top bit).
    shift = 1
    while shift < 64:
        code = code ^ (code >> shift)
        shift <<= 1
    return code


def encode(grid: torch.Tensor, batch: torch.Tensor | None, depth: int, order: str) -> torch.Tensor:
    """Serialization code of one order: ``(batch << 3 * depth) | key``.

    Args:
        grid: (N, 3) int, voxel coordinates (non-negative).
        batch: (N,) int64 sample index, or None.
        depth: bits per axis, ``1 <= depth <= 16``.
        order: one of ``"z"``, ``"z-trans"``, ``"hilbert"``, ``"hilbert-trans"``.

    Returns:
        (N,) int64 codes.
    """
    if order not in ORDERS:
        from pwkit.errors import UnknownNameError

        raise UnknownNameError(f"unknown serialization order {order!r}; choose from {list(ORDERS)}")
    if order.endswith("-trans"):
        grid = grid[:, [1, 0, 2]]
    key = z_order_key(grid, depth) if order.startswith("z") else hilbert_key(grid, depth)
    if batch is not None:
        key = (batch.long() << (3 * depth)) | key
    return key


__all__ = ["ORDERS", "encode", "hilbert_key", "z_order_key"]
