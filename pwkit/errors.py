"""pwkit's exception hierarchy.

Every error raised for bad user input subclasses :class:`PwkitError` and names the file, key or
argument that was wrong and what was expected. Each also subclasses the builtin a caller would
naturally catch (``ValueError``, ``KeyError``, ...), so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class PwkitError(Exception):
    """Base class of every error pwkit raises on purpose."""


class ShapeError(PwkitError, ValueError):
    """An array had the wrong shape or dtype."""


class ConfigError(PwkitError, ValueError):
    """An argument or configuration value is out of range or unknown."""


class UnknownNameError(PwkitError, KeyError):
    """A joint, link, camera or registry name does not exist."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly instead
        return str(self.args[0]) if self.args else ""


class AssetError(PwkitError, FileNotFoundError):
    """A robot asset (URDF, mesh, MJCF) is missing or unreadable."""


class FormatError(PwkitError, ValueError):
    """A file does not follow the format it claims (wrong keys, dtypes, truncated)."""


class OptionalDependencyError(PwkitError, ImportError):
    """An optional package is needed for this call; the message says how to install it."""


__all__ = [
    "AssetError",
    "ConfigError",
    "FormatError",
    "OptionalDependencyError",
    "PwkitError",
    "ShapeError",
    "UnknownNameError",
]
