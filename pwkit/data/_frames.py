"""The pipeline's centred frame and the world frame of a prepared sample.

``prepare_sample`` centres every position of a clip (scene and robot flows, camera extrinsics) by
adding the sample's ``__shift_amount__`` (3,), so ``world = centred - __shift_amount__``; a
collated batch stores one shift per sample, (B, 3). Conventions: metres; world = robot base.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np

from pwkit.errors import ShapeError

from . import _keys as K

ArrayT = TypeVar("ArrayT")


def _shift_like(sample: Mapping[str, Any], x: Any) -> Any:
    shift = sample.get(K.SHIFT_AMOUNT)
    if shift is None:
        raise ShapeError(f"sample has no {K.SHIFT_AMOUNT!r}: not the output of pwkit.data.prepare_sample / collate")
    if hasattr(x, "detach"):  # torch, without importing it here
        shift = x.new_tensor(np.asarray(shift.detach().cpu() if hasattr(shift, "detach") else shift))
    else:
        shift = np.asarray(shift.detach().cpu() if hasattr(shift, "detach") else shift, dtype=np.asarray(x).dtype)
    if shift.shape[-1:] != (3,) or x.shape[-1:] != (3,) or x.ndim < shift.ndim:
        raise ShapeError(f"points {tuple(x.shape)} and {K.SHIFT_AMOUNT} {tuple(shift.shape)}: expected (..., 3) "
                         "points with the shift's leading (batch) dims")
    return shift.reshape(tuple(shift.shape[:-1]) + (1,) * (x.ndim - shift.ndim) + (3,))


def centred_to_world(sample: Mapping[str, Any], points: ArrayT) -> ArrayT:
    """Positions in a prepared sample's centred frame -> the world frame (``points - shift``).

    Args:
        sample: a prepared sample (``__shift_amount__`` (3,)) or a collated batch ((B, 3)).
        points: (..., 3) numpy array or torch tensor, m, centred frame; with a batch the leading
            dim is B (e.g. (B, T, N, 3) flows).

    Returns:
        The same positions in the world frame, same type, dtype and shape.
    """
    return points - _shift_like(sample, points)


def world_to_centred(sample: Mapping[str, Any], points: ArrayT) -> ArrayT:
    """World-frame positions -> a prepared sample's centred frame (``points + shift``); the
    inverse of :func:`centred_to_world`, same arguments."""
    return points + _shift_like(sample, points)


__all__ = ["centred_to_world", "world_to_centred"]
