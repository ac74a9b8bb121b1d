"""Crash-safe file writes and pwkit's cache folder: the one home of both.

Every pwkit writer goes through :func:`atomic_path` (or the helpers built on it): the data is
written to a temporary file in the destination's folder, flushed to disk (``fsync``) and renamed
over the destination, so a crash or an exception never leaves half a file under the final name.
On failure the temporary file is removed and the exception propagates; the destination keeps
its previous content (or stays absent). Temporary names are ``.<name>.<random>.tmp`` (with the
destination's suffix appended when a writer needs it, e.g. ``np.savez``). Files get the usual
permissions (``0o666`` less the umask), as :func:`open` would give them.

The cache folder is ``$PWKIT_CACHE`` when set, else ``~/.cache/pwkit`` (:func:`cache_dir`).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Literal

__all__ = ["atomic_path", "atomic_write", "atomic_write_bytes", "atomic_write_json", "atomic_write_text",
           "cache_dir"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_path(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    try:
        _fsync_path(path)
    except OSError:  # some file systems cannot open or sync a directory; the rename still happened
        pass


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path``.

    For writers that want a file name (``torch.save``, ``h5py.File``, ``np.savez``, OpenCV). The
    destination's folder is created when missing. On a clean exit the temporary file is synced
    to disk and renamed to ``path`` (atomic on POSIX); on an exception it is removed and the
    exception propagates.

    Args:
        path: the destination file.
        keep_suffix: end the temporary name with ``path``'s suffix too (``.tmp.npz``), for writers
            that pick the format from, or append, an extension.

    Yields:
        The temporary file's path (the file exists, empty).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = ".tmp" + (path.suffix if keep_suffix else "")
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        _fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: Literal["wb", "w"] = "wb", *,
                 encoding: str | None = None) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; on a clean exit it replaces ``path``.

    Args:
        path: the destination file.
        mode: ``"wb"`` (bytes) or ``"w"`` (text; ``encoding`` defaults to UTF-8).
        encoding: text encoding for ``mode="w"``.

    Yields:
        The open file object. Raises ``ValueError`` for another mode.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write: mode {mode!r}; choose 'wb' or 'w'")
    if mode == "w" and encoding is None:
        encoding = "utf-8"
    with atomic_path(path) as tmp, open(tmp, mode, encoding=encoding) as f:
        yield f
        f.flush()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_write(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    with atomic_write(path, "w", encoding=encoding) as f:
        f.write(text)
    return Path(path)


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2, sort_keys: bool = False,
                      default: Any = None, newline: bool = True) -> Path:
    """Write ``obj`` as JSON (``json.dump`` options) to ``path`` atomically, with a final newline
    unless ``newline=False``; returns ``path``."""
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=indent, sort_keys=sort_keys, default=default)
        if newline:
            f.write("\n")
    return Path(path)


def cache_dir(*parts: str) -> Path:
    """pwkit's cache folder, ``$PWKIT_CACHE`` or ``~/.cache/pwkit``, joined with ``parts``.

    Read from the environment at every call; the folder is not created.
    """
    root = os.environ.get("PWKIT_CACHE")
    return Path(root if root else Path.home() / ".cache" / "pwkit").joinpath(*parts)
