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


def _spread3(v: torch.Tensor) -> torch.Tensor:
    """Bit ``i`` of ``v`` (< 2**16) moved to bit ``3i`` (the "magic number" bit interleave)."""
    v = v & 0xFFFF
    v = (v | (v << 16)) & 0x0000FF0000FF
    v = (v | (v << 8)) & 0x00F00F00F00F
    v = (v | (v << 4)) & 0x0C30C30C30C3
    return (v | (v << 2)) & 0x249249249249


def _interleave(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, depth: int) -> torch.Tensor:
    """Bit ``i`` of x -> bit ``3i + 2``, of y -> ``3i + 1``, of z -> ``3i``; bits >= ``depth`` dropped."""
    m = (1 << depth) - 1
    return (_spread3(x & m) << 2) | (_spread3(y & m) << 1) | _spread3(z & m)


def z_order_key(grid: torch.Tensor, depth: int) -> torch.Tensor:
    """Morton key of ``(N, 3)`` integer coordinates, ``depth`` bits per axis -> ``(N,)`` int64."""
    g = grid.long()
    return _interleave(g[:, 0], g[:, 1], g[:, 2], depth)


def hilbert_key(grid: torch.Tensor, depth: int) -> torch.Tensor:
    """Hilbert index of ``(N, 3)`` integer coordinates, ``depth`` bits per axis -> ``(N,)`` int64.

    Branch-free: a bit test becomes an all-ones / all-zeros mask (``-(bit)``), so each step is a
    few integer ops with no ``torch.where`` (about 3x faster; the same codes, see the tests).
    The axes (at most 16 bits) go through that loop as int32, which halves the memory each op
    touches (1.6x faster at 32400 points); the code is assembled in int64."""
    g = grid.int()
    a0, a1, a2 = g[:, 0].clone(), g[:, 1].clone(), g[:, 2].clone()
    # Skilling's "axes to transpose", undoing the excess work from the top bit down.
    for level in range(depth - 1, 0, -1):
        low = (1 << level) - 1
        a0 ^= ((a0 >> level) & 1).neg_() & low  # axis 0's bit set: invert its low bits
        for ad in (a1, a2):
            on = ((ad >> level) & 1).neg_()
            a0 ^= on & low  # axis d's bit set: invert axis 0's low bits
            swap = (a0 ^ ad) & low & ~on  # clear: exchange the low bits of axes 0 and d
            a0 ^= swap
            ad ^= swap
    code = _interleave(a0.long(), a1.long(), a2.long(), depth)  # axis 0: the most significant of each triple
    # Gray -> binary over the whole interleaved word (prefix XOR from the top bit).
    shift = 1
    while shift < 64:
        code ^= code >> shift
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
