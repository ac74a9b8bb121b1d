"""Distributed helpers: torchrun environment, rank queries, metric and weight reductions.

Conventions: a process group is used only when one is initialised (``torchrun`` sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``); every helper is a no-op in a
single process. CPU uses the gloo backend, CUDA uses nccl.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import torch
import torch.distributed as dist

from pwkit.data import keys as K

__all__ = [
    "all_reduce_mean",
    "barrier",
    "global_point_weights",
    "init_from_env",
    "is_distributed",
    "is_main_process",
    "rank",
    "world_size",
]


def is_distributed() -> bool:
    """Whether a process group with more than one process is active."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def rank() -> int:
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def world_size() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def is_main_process() -> bool:
    return rank() == 0


def barrier() -> None:
    if is_distributed():
        dist.barrier()


def init_from_env(device: str | torch.device | None = None) -> torch.device:
    """Initialise the process group from torchrun's environment, if it is set.

    Args:
        device: "cpu", "cuda" or None (CUDA when available).

    Returns:
        The device this process should use (``cuda:LOCAL_RANK`` under CUDA).
    """
    dev = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    if ws > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
    if dev.type == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    return dev


def all_reduce_mean(values: Mapping[str, float], device: torch.device | None = None) -> dict[str, float]:
    """Mean over processes of each value; NaN entries count as missing on their rank."""
    if not is_distributed() or not values:
        return dict(values)
    keys = sorted(values)
    v = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=device)
    finite = torch.isfinite(v)
    packed = torch.stack([torch.where(finite, v, torch.zeros_like(v)), finite.double()])
    dist.all_reduce(packed)
    mean = packed[0] / packed[1]
    return {k: float(mean[i]) for i, k in enumerate(keys)}


def global_point_weights(batch: Mapping, device: torch.device | None = None) -> torch.Tensor:
    """Point weights renormalised over the global batch of all processes, times world size.

    The collate normalises ``point_weights`` over the local batch (dividing by ``weights_norm``,
    the local sum clamped to >= 1). Under DDP, gradients are averaged over processes, so using
    these weights makes the update equal to a single-process step on the concatenated batch.
    In a single process the weights are returned unchanged.
    """
    w = batch[K.POINT_WEIGHTS]
    if device is not None:
        w = w.to(device)
    if not is_distributed():
        return w
    norm = batch.get(K.WEIGHTS_NORM)
    norm = torch.as_tensor(1.0 if norm is None else norm, dtype=torch.float64, device=w.device)
    raw = w.double() * norm
    total = raw.sum().reshape(1)
    dist.all_reduce(total)
    return (raw / total.clamp(min=1.0) * world_size()).to(w.dtype)
