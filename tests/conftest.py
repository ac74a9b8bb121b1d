"""Shared pytest fixtures: the golden fixtures directory and markers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
GOLDEN = Path(os.environ.get("PWKIT_GOLDEN", REPO.parent / "shared" / "golden"))


def pytest_collection_modifyitems(config, items):
    import torch

    if not torch.cuda.is_available():
        skip = pytest.mark.skip(reason="needs CUDA")
        for item in items:
            if "gpu" in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    """The official-implementation fixtures in ../shared/golden (skips when absent)."""
    if not GOLDEN.is_dir():
        pytest.skip(f"golden fixtures not found at {GOLDEN} (set PWKIT_GOLDEN)")
    return GOLDEN


@pytest.fixture(scope="session")
def load_golden(golden_dir):
    """Load a golden .pt file by name, with weights_only=True."""
    import torch

    cache: dict[str, object] = {}

    def _load(name: str):
        if name not in cache:
            path = golden_dir / name
            if not path.exists():
                pytest.skip(f"golden fixture {path} missing")
            cache[name] = torch.load(path, weights_only=True)
        return cache[name]

    return _load
