"""Package exports: a lazily exported name must not also be a submodule's name.

Importing a submodule binds it on its package, so a function exported under the same name would
turn into the module once anything imports that submodule (``pwkit.train.evaluate`` did)."""

from __future__ import annotations

import importlib
import pkgutil

import pwkit

#: pwkit.model exports some submodules themselves (lazily), on purpose.
SUBMODULE_EXPORTS = {"pwkit.model": {"api", "checkpoint", "dinov3", "featurizer", "pointworld", "ptv3"}}


def test_no_export_is_shadowed_by_a_submodule():
    for info in pkgutil.iter_modules(pwkit.__path__):
        if not info.ispkg:
            continue
        name = f"pwkit.{info.name}"
        pkg = importlib.import_module(name)
        subs = {m.name for m in pkgutil.iter_modules(pkg.__path__)}
        clash = (subs & set(getattr(pkg, "__all__", ()))) - SUBMODULE_EXPORTS.get(name, set())
        assert not clash, f"{name}: exports {sorted(clash)} that are also submodule names"
        for export in SUBMODULE_EXPORTS.get(name, ()):
            assert getattr(pkg, export).__name__ == f"{name}.{export}"
