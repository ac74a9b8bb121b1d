"""widgets: notebook front ends over pwkit (ipywidgets). Each widget is a handle with ``.value``,
``on_change(fn)`` and ``close()``; the math lives in `pwkit.viz` / `pwkit.data`."""

from __future__ import annotations

from typing import Any

_LAZY = {
    "ClipBrowser": ".clip_browser",
    "RolloutViewer": ".clip_browser",
    "depth_to_rgb": ".clip_browser",
    "GoalPicker": ".goal_picker",
    "mppi_callback": ".goal_picker",
}


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'widgets' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod, __name__), name)
    globals()[name] = value
    return value


__all__ = list(_LAZY)
