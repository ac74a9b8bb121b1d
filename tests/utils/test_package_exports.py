"""Package exports: public names only, never shadowed by a submodule.

Importing a submodule binds it on its package, so a function exported under the same name would
turn into the module once anything imports that submodule (``pwkit.train.evaluate`` did). Every
implementation module is private (``_name.py``); a package exports names, or a private module
under a public name where the module is the API (``pwkit.model.checkpoint``)."""

from __future__ import annotations

import importlib
import pkgutil
import types

import pwkit

#: exports that are a private module on purpose
MODULE_EXPORTS = {"pwkit.model": {"checkpoint": "pwkit.model._checkpoint"}, "pwkit.train": {"ddp": "pwkit.train._ddp"}}


def _packages():
    for info in pkgutil.iter_modules(pwkit.__path__):
        if info.ispkg:
            yield f"pwkit.{info.name}", importlib.import_module(f"pwkit.{info.name}")


def test_no_export_is_shadowed_by_a_submodule():
    for name, pkg in _packages():
        subs = {m.name for m in pkgutil.iter_modules(pkg.__path__)}
        clash = subs & set(getattr(pkg, "__all__", ()))
        assert not clash, f"{name}: exports {sorted(clash)} that are also submodule names"


def test_implementation_modules_are_private():
    for name, pkg in _packages():
        public = [m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
        # pwkit.cli discovers one public module per subcommand; pwkit.data.droid is the DROID reader
        allowed = {"pwkit.cli": set(public), "pwkit.data": {"droid"}}.get(name, set())
        assert set(public) <= allowed, f"{name}: public implementation modules {sorted(set(public) - allowed)}"


def test_module_exports_are_the_private_modules():
    for name, exports in MODULE_EXPORTS.items():
        pkg = importlib.import_module(name)
        for export, module in exports.items():
            value = getattr(pkg, export)
            assert isinstance(value, types.ModuleType) and value.__name__ == module
