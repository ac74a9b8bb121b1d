"""A pickle reader that only builds data: the ``.pyd`` members of released BEHAVIOR shards.

The released WebDataset shards store dicts and lists (BEHAVIOR per-mesh payloads, clip
attributes, joint names) as pickles (``.pyd``). A pickle can name any importable callable, so
unpickling a file from elsewhere can run code. :func:`safe_loads` reads a pickle with an
unpickler that resolves only

- plain containers and scalars: ``dict``, ``list``, ``tuple``, ``set``, ``frozenset``, ``int``,
  ``float``, ``complex``, ``str``, ``bytes``, ``bytearray``, ``bool`` (``None`` needs no name);
- numpy arrays and scalars: ``numpy.ndarray``, ``numpy.dtype`` and the reconstruct functions
  numpy's own pickles call (``_reconstruct`` for ``ndarray`` only, ``_frombuffer``, ``scalar``);
- ``_codecs.encode`` with the ``latin1`` encoding only (protocol-2 pickles of bytes use it).

Anything else (``os.system``, ``builtins.eval``, a class with a ``__reduce__``) raises
:class:`~pwkit.errors.FormatError` before it is called, naming where the pickle came from.
:func:`safe_dumps` is the writing side: it pickles only values that :func:`safe_loads` reads back.
"""

from __future__ import annotations

import io
import pickle
from typing import Any

import numpy as np

from pwkit.errors import FormatError

#: Pickle protocol of the values pwkit writes (readable by Python >= 3.4, as the released data).
PROTOCOL = 4

_BUILTINS = {
    name: getattr(__import__("builtins"), name)
    for name in ("dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "str", "bytes",
                 "bytearray", "bool")
}  # fmt: skip


def _encode_latin1(obj: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    if str(encoding).lower().replace("_", "-") not in ("latin1", "latin-1", "iso-8859-1"):
        raise pickle.UnpicklingError(f"_codecs.encode with encoding {encoding!r} (only 'latin1' is allowed)")
    if not isinstance(obj, str):
        raise pickle.UnpicklingError(f"_codecs.encode of a {type(obj).__name__} (only str is allowed)")
    return obj.encode("latin1", errors="strict")


def _numpy_functions() -> dict[tuple[str, str], Any]:
    try:
        from numpy._core import multiarray, numeric
    except ImportError:  # numpy < 2
        from numpy.core import multiarray, numeric  # type: ignore[no-redef]

    def reconstruct(subtype, shape, dtype):
        if subtype is not np.ndarray:
            raise pickle.UnpicklingError(f"numpy _reconstruct of {subtype!r} (only numpy.ndarray is allowed)")
        return multiarray._reconstruct(subtype, shape, dtype)

    out: dict[tuple[str, str], Any] = {}
    for mod in ("numpy._core.multiarray", "numpy.core.multiarray"):
        out[(mod, "_reconstruct")] = reconstruct
        out[(mod, "scalar")] = multiarray.scalar
    for mod in ("numpy._core.numeric", "numpy.core.numeric"):
        if hasattr(numeric, "_frombuffer"):
            out[(mod, "_frombuffer")] = numeric._frombuffer
    out[("numpy", "ndarray")] = np.ndarray
    out[("numpy", "dtype")] = np.dtype
    return out


_ALLOWED: dict[tuple[str, str], Any] = {
    **{(mod, n): v for mod in ("builtins", "__builtin__") for n, v in _BUILTINS.items()},
    ("_codecs", "encode"): _encode_latin1,
    **_numpy_functions(),
}


class _DataOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:  # noqa: D102
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refers to {module}.{name}") from None

    def persistent_load(self, pid: Any) -> Any:  # noqa: D102
        raise pickle.UnpicklingError("uses a persistent id")


def safe_loads(data: bytes, *, where: str) -> Any:
    """Read a pickle that holds only data (see module docstring); never runs code from it.

    Args:
        data: the pickle bytes.
        where: what the bytes are (file and member), for the error message.

    Raises:
        FormatError: the pickle names anything outside the allowed set, or is corrupt; the
            message starts with ``where``.
    """
    try:
        return _DataOnlyUnpickler(io.BytesIO(bytes(data))).load()
    except pickle.UnpicklingError as exc:
        raise FormatError(
            f"{where}: pickle {exc}; pwkit reads pickles only when they hold plain containers, numbers, "
            "strings, bytes, bool/None and numpy arrays (nothing that can run code)"
        ) from None
    except Exception as exc:  # truncated or otherwise broken bytes: EOFError, ValueError, ...
        raise FormatError(f"{where}: not a readable pickle ({type(exc).__name__}: {exc})") from None


def safe_dumps(value: Any, *, where: str) -> bytes:
    """Pickle ``value`` when :func:`safe_loads` can read it back, else raise `FormatError`."""
    try:
        data = pickle.dumps(value, protocol=PROTOCOL)
    except Exception as exc:
        raise FormatError(f"{where}: value of type {type(value).__name__} does not pickle ({exc})") from None
    safe_loads(data, where=f"{where}: value of type {type(value).__name__}")
    return data


__all__ = ["PROTOCOL", "safe_dumps", "safe_loads"]
