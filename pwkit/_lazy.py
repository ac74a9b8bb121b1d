"""Lazy re-exports for package ``__init__`` modules, so importing a package loads no heavy deps.

Every pwkit package ``__init__`` (and ``widgets``) has the same shape: a docstring saying what it
gives, eager ``from ._x import Name as Name`` lines only for torch-free names that are cheap,
then::

    _LAZY = {"Name": "._module", "alias": "._module:real_name", ...}
    __getattr__ = lazy_getattr(__name__, _LAZY)
    __all__ = sorted(_LAZY)           # plus the eager names

The public helper is ``pwkit.utils.lazy_getattr``.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_getattr(package: str, table: Mapping[str, str], *, submodules: Iterable[str] = ()) -> Callable[[str], Any]:
    """A module ``__getattr__`` that imports ``table[name]`` on first use and caches the value in
    the package's namespace.

    Args:
        package: the package's ``__name__``.
        table: exported name -> module relative to ``package`` (``"._api"``), or
            ``"._module:attr"`` when the attribute has another name there, or ``"._module:"``
            to export the (private) module itself under that name.
        submodules: public submodules that ``package.NAME`` imports on first use.

    Returns:
        The ``__getattr__`` to assign in the package; an unknown name raises ``AttributeError``.
    """
    subs = frozenset(submodules)

    def __getattr__(name: str) -> Any:
        if name in subs:
            return importlib.import_module(f".{name}", package)
        target = table.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        mod, sep, attr = target.partition(":")
        module = importlib.import_module(mod, package)
        value = module if sep and not attr else getattr(module, attr or name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__
