"""Short texts for notebook output: numbers that may be undefined, said in words.

Conventions: a metric that is NaN (or None) is undefined for a reason (no moving points, no
true motion in the clip); it is printed as that reason, never as ``nan``.
"""

from __future__ import annotations

import math


def describe_value(
    value, *, scale: float = 1.0, unit: str = "", fmt: str = ".2f", undefined: str = "undefined"
) -> str:
    """``value * scale`` formatted with ``fmt`` and ``unit``, or ``undefined`` (the reason it has
    no value) when it is None or NaN.

    Args:
        value: a number, a 0-d array or tensor, or None.
        scale: multiply by this first (e.g. 100 for m -> cm).
        unit: appended after a space (e.g. ``"cm"``, ``"%"`` is appended without one).
        fmt: a format spec (``".2f"``, ``".0%"``).
        undefined: what to print instead of ``nan``, e.g. ``"undefined: no moving points"``.
    """
    if value is None:
        return undefined
    v = float(value.item() if hasattr(value, "item") else value)
    if not math.isfinite(v):
        return undefined
    text = format(v * scale, fmt)
    if unit:
        text += unit if unit == "%" else f" {unit}"
    return text
