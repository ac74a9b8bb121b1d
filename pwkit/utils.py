"""pwkit.utils: small helpers shared by pwkit, its widgets and benchmarks.

What it gives: crash-safe writes (:func:`atomic_write` for a file object, :func:`atomic_path`
for writers that want a file name, and :func:`atomic_write_bytes` / :func:`atomic_write_text` /
:func:`atomic_write_json`), the cache folder (:func:`cache_dir`: ``$PWKIT_CACHE`` or
``~/.cache/pwkit``), and :func:`lazy_getattr`, the module ``__getattr__`` every pwkit package
``__init__`` uses for its lazy exports. Importing it loads nothing heavy.
"""

from __future__ import annotations

from pwkit._io import atomic_path as atomic_path
from pwkit._io import atomic_write as atomic_write
from pwkit._io import atomic_write_bytes as atomic_write_bytes
from pwkit._io import atomic_write_json as atomic_write_json
from pwkit._io import atomic_write_text as atomic_write_text
from pwkit._io import cache_dir as cache_dir
from pwkit._lazy import lazy_getattr as lazy_getattr

__all__ = ["atomic_path", "atomic_write", "atomic_write_bytes", "atomic_write_json", "atomic_write_text",
           "cache_dir", "lazy_getattr"]
