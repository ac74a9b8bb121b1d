"""Helpers for the model tests."""

from __future__ import annotations

import torch


def assert_close(actual: torch.Tensor, expected: torch.Tensor, atol: float = 1e-4, name: str = "") -> float:
    """Assert max |actual - expected| <= atol; report the max diff, its location and the shape."""
    assert actual.shape == expected.shape, f"{name}: shape {tuple(actual.shape)} != {tuple(expected.shape)}"
    diff = (actual.double() - expected.double()).abs()
    m = float(diff.max()) if diff.numel() else 0.0
    if not m <= atol:
        loc = tuple(int(i) for i in torch.unravel_index(diff.argmax(), diff.shape))
        raise AssertionError(f"{name}: max abs diff {m:.3g} at {loc} (shape {tuple(actual.shape)}) > {atol}")
    return m
