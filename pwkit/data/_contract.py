"""The data-model contract: time horizons, the feature column layouts and the feature maths.

One home for what the data pipeline (`pwkit.data.prepare_sample`, numpy) and the inference path
(`pwkit.model`, torch) must agree on. Every function is array-API style: numpy in -> numpy out,
torch in -> torch out, in the dtype of the input, with the same float operations on both paths
(the golden fixtures pin them).

Layouts (``G`` grippers: 1 for DROID models, 2 for droid+behavior models; ``T`` = 11 steps):

- robot features ``(T, Nr, 15 + G)``: xyz at t, (1, 0, 1), normal at t, gripper open(t) per
  gripper (right[, left]), velocity, acceleration (`flow_derivatives`). 16 / 17 columns.
- scene features ``(1, Ns, 9 + (G + 1) T)``: xyz at t = 0, RGB in [0, 1], normal, gripper
  open(t) for every step (t-major, right then left), distance from the point to the nearest
  robot point of each step. 31 / 42 columns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

CONTEXT_HORIZON = 1
"""Observed steps at the start of a clip (the model sees t < CONTEXT_HORIZON)."""
PRED_HORIZON = 10
"""Predicted steps after the context."""
NUM_STEPS = CONTEXT_HORIZON + PRED_HORIZON
"""T: steps of one clip."""

ROBOT_COLOR = (1.0, 0.0, 1.0)
"""The constant "colour" columns of every robot point (magenta)."""


@dataclass(frozen=True)
class FeatureLayout:
    """Column layout of the scene and robot features for ``num_grippers`` grippers."""

    num_grippers: int = 1
    num_steps: int = NUM_STEPS

    @property
    def robot_dim(self) -> int:
        return 15 + self.num_grippers

    @property
    def scene_dim(self) -> int:
        return 9 + (self.num_grippers + 1) * self.num_steps

    def robot_columns(self) -> dict[str, slice]:
        g = self.num_grippers
        return {"xyz": slice(0, 3), "color": slice(3, 6), "normal": slice(6, 9),
                "gripper_open": slice(9, 9 + g), "velocity": slice(9 + g, 12 + g),
                "acceleration": slice(12 + g, 15 + g)}  # fmt: skip

    def scene_columns(self) -> dict[str, slice]:
        gt = self.num_grippers * self.num_steps
        return {"xyz": slice(0, 3), "rgb": slice(3, 6), "normal": slice(6, 9),
                "gripper_open": slice(9, 9 + gt), "dist2robot": slice(9 + gt, 9 + gt + self.num_steps)}  # fmt: skip


def num_grippers_for(domains) -> int:
    """Grippers in the layout of a model trained on ``domains``: 2 when ``"behavior"`` is among
    them (bimanual layouts), else 1."""
    return 2 if "behavior" in list(domains) else 1


def feature_layout(domains=("droid",)) -> FeatureLayout:
    """The `FeatureLayout` of a model trained on ``domains``."""
    return FeatureLayout(num_grippers_for(domains))


#: (scene_features_dim, robot_features_dim) of the released domain sets.
FEATURE_DIMS: dict[tuple[str, ...], tuple[int, int]] = {
    d: (feature_layout(d).scene_dim, feature_layout(d).robot_dim) for d in (("droid",), ("droid", "behavior"))
}


def _is_torch(x: Any) -> bool:
    return type(x).__module__.split(".", 1)[0] == "torch"


def flow_derivatives(x, axis: int = -3):
    """Velocity and acceleration of positions along ``axis`` (time; default -3 for
    ``(..., T, N, 3)``): forward difference at t = 0, central ``(x[t+1] - x[t-1]) / 2`` inside,
    backward at the end; the same scheme on the velocity (the release's scheme, which has no
    interior acceleration for T = 3 and is zero for T < 2)."""
    if _is_torch(x):
        y = x.movedim(axis, 0)
        zeros_like = y.new_zeros
    else:
        y = np.moveaxis(np.asarray(x), axis, 0)
        zeros_like = lambda shape: np.zeros(shape, y.dtype)  # noqa: E731

    def d(a):
        out = zeros_like(a.shape)
        T = a.shape[0]
        if T >= 2:
            out[0] = a[1] - a[0]
            if T >= 3:
                two = 2 if _is_torch(a) else np.asarray(2.0, a.dtype)
                out[1:-1] = (a[2:] - a[:-2]) / two
                out[-1] = a[-1] - a[-2]
        return out

    v = d(y)
    a = d(v) if y.shape[0] >= 3 else zeros_like(y.shape)
    if y.shape[0] == 3:
        a[1] = 0
        a[2] = 0
        a[0] = v[1] - v[0]
    if _is_torch(x):
        return v.movedim(0, axis), a.movedim(0, axis)
    return np.moveaxis(v, 0, axis), np.moveaxis(a, 0, axis)


def robot_features(points, normals, gripper_open):
    """``(..., T, Nr, 3)`` points and normals, ``(..., T, G)`` gripper-open values (0 / 1, any
    dtype) -> ``(..., T, Nr, 15 + G)`` robot features in the dtype of ``points``."""
    vel, acc = flow_derivatives(points, axis=-3)
    shape = tuple(points.shape[:-1])
    g_n = gripper_open.shape[-1]
    if _is_torch(points):
        import torch

        color = points.new_tensor(ROBOT_COLOR).expand(*shape, 3)
        g = gripper_open.to(points.dtype)[..., None, :].expand(*shape, g_n)
        return torch.cat([points, color, normals, g, vel, acc], -1)
    color = np.broadcast_to(np.array(ROBOT_COLOR, points.dtype), shape + (3,))
    g = np.broadcast_to(np.asarray(gripper_open).astype(points.dtype)[..., None, :], shape + (g_n,))
    return np.concatenate([points, color, normals, g, vel, acc], axis=-1)


def robot_distances(points0, robot_points, robot_exists=None):
    """``(..., Ns, 3)`` points, ``(..., T, Nr, 3)`` robot points -> ``(..., Ns, T)`` distance
    from each point to the nearest robot point of each step.

    numpy: exact nearest neighbour (KD-tree), unbatched, result float32 (the data pipeline).
    torch: one step at a time, in the dtype of ``points0``; ``robot_exists`` ``(..., T, Nr)``
    bool masks out padded robot points (the inference path). The squared distances come from
    one matrix product ``[-2p, |p|^2, 1] . [r, 1, |r|^2]``, the form ``torch.cdist`` uses for
    more than 25 points (so the same values), and the square root is taken of each minimum
    only: about 1.5x faster than ``cdist(...).min(-1)`` at 16 x 1024 x 91 points.
    """
    t = robot_points.shape[-3]
    if _is_torch(points0):
        import torch

        p_sq = points0.pow(2).sum(-1, keepdim=True)
        p_ext = torch.cat([points0.mul(-2), p_sq, torch.ones_like(p_sq)], -1).mT  # (..., 5, Ns)
        dist = points0.new_empty(*points0.shape[:-1], t)
        for k in range(t):  # one step at a time bounds the (..., Nr, Ns) distance buffer
            r = robot_points[..., k, :, :]
            r_sq = r.pow(2).sum(-1, keepdim=True)
            # (..., Nr, Ns): the minimum over robot points then runs along rows, element-wise
            # over contiguous points (1.5x faster than a reduction along each row of 91)
            d2 = torch.cat([r, torch.ones_like(r_sq), r_sq], -1).matmul(p_ext)
            if robot_exists is not None:
                d2 = d2.masked_fill(~robot_exists[..., k, :].unsqueeze(-1), float("inf"))
            dist[..., k] = d2.amin(-2)
        return dist.clamp_min_(1e-30).sqrt_()
    from ._transforms import nearest_distances

    if robot_exists is not None:
        raise NotImplementedError("robot_distances: robot_exists is supported on torch inputs only")
    return np.stack([nearest_distances(points0, robot_points[k]) for k in range(t)], axis=0).astype(np.float32).T


def scene_features(points0, colors, normals, gripper_open, dist):
    """``(..., Ns, 3)`` t = 0 points, colours in [0, 1] and normals (colours / normals may
    broadcast), ``(..., T, G)`` gripper-open values, ``(..., Ns, T)`` `robot_distances` ->
    ``(..., 1, Ns, 9 + (G + 1) T)`` scene features in the dtype of ``points0``."""
    shape = tuple(points0.shape)
    lead, ns = shape[:-2], shape[-2]
    tg = gripper_open.shape[-2] * gripper_open.shape[-1]
    if _is_torch(points0):
        import torch

        g = gripper_open.to(points0.dtype).reshape(*lead, 1, tg).expand(*lead, ns, tg)
        feat = torch.cat([points0, colors.expand(shape), normals.expand(shape), g, dist], -1)
        return feat.unsqueeze(-3)
    g = np.broadcast_to(np.asarray(gripper_open).astype(points0.dtype).reshape(*lead, 1, tg), (*lead, ns, tg))
    feat = np.concatenate(
        [points0, np.broadcast_to(colors, shape), np.broadcast_to(normals, shape), g, dist], axis=-1
    )
    return np.expand_dims(feat, -3)


__all__ = [
    "CONTEXT_HORIZON",
    "FEATURE_DIMS",
    "FeatureLayout",
    "NUM_STEPS",
    "PRED_HORIZON",
    "ROBOT_COLOR",
    "feature_layout",
    "flow_derivatives",
    "num_grippers_for",
    "robot_distances",
    "robot_features",
    "scene_features",
]
