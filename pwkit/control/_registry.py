"""Driver registry: ``make_driver("sim" | "franky", ...)`` imports lazily."""

from __future__ import annotations

import importlib

from pwkit.errors import UnknownNameError

#: name -> (module, class)
DRIVERS = {
    "sim": ("pwkit.control._sim", "SimFranka"),
    "franky": ("pwkit.control._franky", "FrankyFranka"),
}


def make_driver(name: str, **kwargs):
    """Build (not connect) a driver by name; real robots need ``address=``."""
    if name not in DRIVERS:
        raise UnknownNameError(f"unknown driver {name!r}; choose from {sorted(DRIVERS)}")
    mod, cls = DRIVERS[name]
    return getattr(importlib.import_module(mod), cls)(**kwargs)


__all__ = ["DRIVERS", "make_driver"]
