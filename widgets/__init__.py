"""widgets: notebook front ends over pwkit (ipywidgets). Each widget is a handle with ``.value``,
``on_change(fn)`` and ``close()``; the math lives in `pwkit.viz` / `pwkit.data`."""

from __future__ import annotations

from pwkit.utils import lazy_getattr

_LAZY = {
    "ClipBrowser": ".clip_browser",
    "RolloutViewer": ".clip_browser",
    "depth_to_rgb": ".clip_browser",
    "GoalPicker": ".goal_picker",
    "mppi_callback": ".goal_picker",
    "world_model_callback": ".goal_picker",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = list(_LAZY)
