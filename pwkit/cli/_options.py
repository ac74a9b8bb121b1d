"""Parsers shared by several subcommands' options."""

from __future__ import annotations

from collections.abc import Collection

from pwkit.errors import ConfigError


def parse_name_values(text: str, option: str, *, names: Collection[str] | None = None) -> list[tuple[str, float]]:
    """``"a=1, b=0.5"`` -> ``[("a", 1.0), ("b", 0.5)]``, in the given order.

    Args:
        text: comma-separated ``NAME=VALUE`` items (empty items are ignored).
        option: the option's flag, for the error messages.
        names: the allowed names (None: any; the caller checks them).

    Raises:
        ConfigError: an item without ``=``, a name not in ``names``, a value that is not a
            number, or no item at all.
    """
    pairs = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or (names is not None and key not in names):
            allowed = f" with NAME in {sorted(names)}" if names is not None else " separated by commas"
            raise ConfigError(f"{option}: expected NAME=VALUE items{allowed}, got {item!r}")
        try:
            pairs.append((key, float(value)))
        except ValueError:
            raise ConfigError(f"{option}: {key}={value.strip()!r} is not a number") from None
    if not pairs:
        raise ConfigError(f"{option}: no NAME=VALUE items given")
    return pairs


def check_number(value, option: str, *, minimum: float | None = None, above: float | None = None,
                 optional: bool = True) -> None:
    """Raise `ConfigError` naming ``option`` unless ``value`` is finite and ``>= minimum`` /
    ``> above`` (``None`` passes when ``optional``: the option was not given)."""
    import math

    if value is None:
        if optional:
            return
        raise ConfigError(f"{option}: a value is required")
    ok = math.isfinite(float(value))
    ok = ok and (minimum is None or value >= minimum) and (above is None or value > above)
    if not ok:
        want = f">= {minimum}" if minimum is not None else f"> {above}" if above is not None else "finite"
        raise ConfigError(f"{option}: expected a finite number {want}, got {value!r}")


def given_or(value, default):
    """``value`` unless the option was not given (None); never replaces 0 or '' by ``default``."""
    return default if value is None else value
