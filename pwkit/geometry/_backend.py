"""Array-kind plumbing shared by the geometry modules: one torch implementation serves numpy too."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from pwkit.errors import ShapeError


def _torch():
    import torch

    return torch


def is_torch(x: Any) -> bool:
    """True for a torch tensor (without importing torch when it is not loaded)."""
    import sys

    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def check_last(name: str, x: Any, *dims: int) -> None:
    """Raise :class:`~pwkit.errors.ShapeError` naming ``name`` unless ``x.shape`` ends in ``dims``."""
    shape = tuple(x.shape) if hasattr(x, "shape") else np.shape(x)
    if len(shape) < len(dims) or shape[len(shape) - len(dims) :] != dims:
        want = ", ".join(str(d) for d in dims)
        raise ShapeError(f"{name}: expected shape (..., {want}), got {shape}")


def array_api(fn):
    """Run ``fn`` on torch tensors; numpy inputs are converted in and back out.

    Keeps one implementation for both array kinds. numpy arrays are wrapped without copying
    (float64 stays float64), so results agree bit for bit between the two. Keyword arguments
    that are numpy arrays are converted too.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        torch = _torch()
        vals = list(args) + list(kwargs.values())
        is_numpy = any(isinstance(a, np.ndarray) for a in vals) and not any(isinstance(a, torch.Tensor) for a in vals)
        if not is_numpy:
            return fn(*args, **kwargs)

        def conv(a):
            return torch.from_numpy(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) else a

        out = fn(*[conv(a) for a in args], **{k: conv(v) for k, v in kwargs.items()})
        if isinstance(out, tuple):
            return tuple(o.numpy() if isinstance(o, torch.Tensor) else o for o in out)
        return out.numpy() if isinstance(out, torch.Tensor) else out

    return wrapper


def as_tensor_like(x, ref):
    """``x`` as a tensor on ``ref``'s device with ``ref``'s dtype."""
    torch = _torch()
    if isinstance(x, torch.Tensor):
        return x.to(device=ref.device, dtype=ref.dtype)
    return torch.as_tensor(np.asarray(x), device=ref.device, dtype=ref.dtype)
