"""Fixtures for the data-layer tests: the golden raw sample as numpy, synthetic clips."""

from __future__ import annotations

import numpy as np
import pytest


def to_numpy(d: dict) -> dict:
    import torch

    out = {}
    for k, v in d.items():
        out[k] = v.numpy().copy() if isinstance(v, torch.Tensor) else v
    return out


@pytest.fixture(scope="session")
def golden_pipeline(load_golden):
    return load_golden("pipeline.pt")


@pytest.fixture()
def golden_raw(golden_pipeline) -> dict:
    return to_numpy(golden_pipeline["raw_sample"])


@pytest.fixture()
def synth():
    from pwkit.data import synthetic_clip

    return synthetic_clip(num_cameras=2, points_per_camera=300)


def assert_close(a, b, *, atol=1e-5, rtol=0.0, name=""):
    """Max-diff report with location and shape."""
    a = np.asarray(a)
    b = np.asarray(b)
    assert a.shape == b.shape, f"{name}: shape {a.shape} != {b.shape}"
    if a.dtype == bool or b.dtype == bool or a.size == 0:
        bad = np.argwhere(a != b)
        assert bad.size == 0, f"{name}: {len(bad)} mismatches, first at {tuple(bad[0])}"
        return
    diff = np.abs(a.astype(np.float64) - b.astype(np.float64))
    tol = atol + rtol * np.abs(b.astype(np.float64))
    if not np.all(diff <= tol):
        i = np.unravel_index(np.argmax(diff - tol), diff.shape)
        raise AssertionError(f"{name}: max diff {diff.max():.3g} at {i} (shape {a.shape}), {a[i]} vs {b[i]}")
