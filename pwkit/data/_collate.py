"""Ragged collate of prepared samples into a batch (the official collate semantics).

Conventions: per-point fields ``(T, N, ...)`` whose name contains ``scene`` / ``robot`` are padded
with zeros to the largest N of the batch; ``scene_exists`` / ``robot_exists`` (B, T, N) mark real
points. Camera payloads ``cam{i}_*`` are filled with zeros for samples with fewer cameras and
flagged by ``cam{i}_exists`` (B,). ``point_weights`` (B, T, Ns) are the soft movement selector,
zeroed at context steps, padding and unsupervised points, divided by ``weights_norm`` =
max(sum, 1) over the whole batch. Metadata (``__key__``, ...) become lists.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from pwkit.errors import ShapeError

from . import _keys as K

WEIGHT_GAMMA = 1.0
_CAM_SUFFIXES = tuple("_" + m for m in K.IMAGE_KEYS)
_CAM_RE = re.compile(r"cam\d+")
_META = {K.KEY, K.DOMAIN, K.OUT_OF_BOUNDS, K.SCENE_EXCEEDS_MAX, K.JOINT_NAMES, K.BASE_POSE}


def _cam_prefix(key: str) -> str | None:
    for suf in _CAM_SUFFIXES:
        if key.endswith(suf) and _CAM_RE.fullmatch(key[: -len(suf)]):
            return key[: -len(suf)]
    return None


def collate(samples: Sequence[dict]) -> dict[str, Any]:
    """Collate `prepare_sample` outputs into one batch dict (B leading).

    Args:
        samples: dicts from `pwkit.data.prepare_sample` (torch tensors).

    Returns:
        The batch: stacked / padded tensors, ``scene_exists``, ``robot_exists``,
        ``cam{i}_exists``, ``point_weights`` and ``weights_norm``; metadata as lists.

    Raises:
        ShapeError: a non-ragged field differs in shape between samples (e.g. mixed feature
            layouts), naming the key.
    """
    import torch

    if not samples:
        raise ShapeError("collate: empty batch")
    ns = [int(s[K.SCENE_FLOWS_IN].shape[1]) for s in samples]
    nr = [int(s[K.ROBOT_FLOWS].shape[1]) for s in samples]
    max_s, max_r = max(ns), max(nr)

    common = None
    cams: set[str] = set()
    for s in samples:
        keys = set()
        for k in s:
            p = _cam_prefix(k)
            if p is None:
                keys.add(k)
            else:
                cams.add(p)
        common = keys if common is None else common & keys
    common = set(common or ()) | {k for s in samples for k in s if k in (K.JOINT_NAMES, K.BASE_POSE)}
    cam_list = sorted(cams, key=lambda c: int(c[3:]))
    templates = {}
    for c in cam_list:
        for suf in _CAM_SUFFIXES:
            for s in samples:
                if c + suf in s:
                    templates[c + suf] = s[c + suf]
                    break

    def pad(t, n_max):
        out = t.new_zeros((t.shape[0], n_max) + tuple(t.shape[2:]))
        out[:, : t.shape[1]] = t
        return out

    batch: dict[str, Any] = {}
    for k in sorted(common):
        vals = []
        for s, n_s, n_r in zip(samples, ns, nr, strict=True):
            v = s.get(k)
            if isinstance(v, torch.Tensor) and v.ndim >= 2 and "scene" in k and v.shape[1] == n_s:
                v = pad(v, max_s)
            elif isinstance(v, torch.Tensor) and v.ndim >= 2 and "robot" in k and v.shape[1] == n_r:
                v = pad(v, max_r)
            vals.append(v)
        if k in _META or not all(isinstance(v, torch.Tensor) for v in vals):
            batch[k] = vals
            continue
        shapes = {tuple(v.shape) for v in vals}
        if len(shapes) > 1:
            raise ShapeError(
                f"collate: key {k!r} has shapes {sorted(shapes)} across the batch; mixed feature "
                "layouts (e.g. droid-only and droid+behavior models) cannot share a batch"
            )
        batch[k] = torch.stack(vals)
    for c in cam_list:
        exists = []
        for suf in _CAM_SUFFIXES:
            batch[c + suf] = torch.stack(
                [s[c + suf] if c + suf in s else torch.zeros_like(templates[c + suf]) for s in samples]
            )
        for s in samples:
            exists.append(all(c + suf in s for suf in _CAM_SUFFIXES))
        batch[f"{c}_exists"] = torch.tensor(exists, dtype=torch.bool)

    B = len(samples)
    T = int(samples[0][K.SCENE_FLOWS_IN].shape[0])
    scene_exists = torch.zeros((B, T, max_s), dtype=torch.bool)
    robot_exists = torch.zeros((B, T, max_r), dtype=torch.bool)
    for b, (n_s, n_r) in enumerate(zip(ns, nr, strict=True)):
        scene_exists[b, :, :n_s] = True
        robot_exists[b, :, :n_r] = True
    batch[K.SCENE_EXISTS] = scene_exists
    batch[K.ROBOT_EXISTS] = robot_exists

    if K.SCENE_SELECTOR_GT in batch:
        sel = batch[K.SCENE_SELECTOR_GT]
        ctx = batch[K.SCENE_CONTEXT_MASK].bool().squeeze(-1)
        sup = batch[K.SCENE_SUPERVISED_MASK].bool()
        w = sel.pow(WEIGHT_GAMMA)
        w = torch.where(~ctx & scene_exists & sup, w, torch.zeros_like(w))
        norm = w.sum().clamp(min=1.0)
        batch[K.POINT_WEIGHTS] = w / norm
        batch[K.WEIGHTS_NORM] = norm
    return batch
