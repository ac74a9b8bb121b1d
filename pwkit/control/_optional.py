"""Availability of the optional real-robot packages (imported lazily, with install hints)."""

from __future__ import annotations

import importlib
import importlib.util

from pwkit.errors import OptionalDependencyError

_HINTS = {
    "franky": "pip install franky-control==2.0.0  (or pip install 'pwkit[robot]')",
    "franka": "pip install franka-rs==0.4.0  (or pip install 'pwkit[robot]')",
    "sam2": "pip install 'pwkit[sam2]', then Meta's SAM2: SAM2_BUILD_CUDA=0 pip install --no-deps "
    "--no-build-isolation git+https://github.com/facebookresearch/sam2 (environment.md); its weights "
    "are a local file: PWKIT_SAM2_CHECKPOINT",
    "franky_sim": "pip install franky-sim==1.0.4  (or pip install 'pwkit[robot]')",
}


def has_package(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    return importlib.util.find_spec(module) is not None


def require_package(module: str, *, what: str):
    """Import and return ``module``, or raise :class:`OptionalDependencyError` saying how to
    install it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise OptionalDependencyError(
            f"{what} needs the optional package {module!r}: {_HINTS.get(module, 'pip install ' + module)} ({e})"
        ) from e


__all__ = ["has_package", "require_package"]
