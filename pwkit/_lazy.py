"""Lazy re-exports for package ``__init__`` modules, so importing a package loads no heavy deps.

Usage in a package ``__init__``::

    __getattr__ = lazy_getattr(__name__, {"Name": ".module", ...})
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_getattr(package: str, table: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that imports ``table[name]`` (relative to ``package``) on first use
    and caches the attribute in the package's namespace."""
    import sys

    def __getattr__(name: str) -> Any:
        mod = table.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod, package), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__
