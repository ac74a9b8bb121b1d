"""Trainer checkpoints in the official ``model-last.pt`` layout, plus pwkit's resume state.

Layout (the release's top-level keys): ``model`` (state dict), ``optimizer`` (state dict),
``args`` (``argparse.Namespace``), ``exp_name``, ``wandb_id``, ``batch_count``, ``epoch_count``,
``sample_count``, ``checkpoint_schema_version`` = 1, ``model_contract`` and ``data_contract``
(``{"domains": [...]}``). pwkit adds ``pwkit_trainer`` beside them (RNG states, skip counters,
format version) so that a resumed run continues bit-identically.

The model contract comes from ``pwkit.model._checkpoint.model_contract_for`` and custom
architectures are described by ``args.pwkit_arch``, exactly as ``pwkit.model._checkpoint.save``
writes them, so ``pwkit.model._checkpoint.load`` (and the release's loader) read these files; the
trainer writes the file itself only to add ``pwkit_trainer``. Files are written to a temporary
name and renamed. Loading uses ``weights_only=True`` with only ``argparse.Namespace`` allowed.
"""

from __future__ import annotations

import argparse
import os
import random
from pathlib import Path

import numpy as np
import torch

from pwkit._io import atomic_path
from pwkit.errors import FormatError

SCHEMA_VERSION = 1
TRAINER_STATE_VERSION = 1
OFFICIAL_KEYS = (
    "model",
    "optimizer",
    "args",
    "exp_name",
    "wandb_id",
    "batch_count",
    "epoch_count",
    "sample_count",
    "checkpoint_schema_version",
    "model_contract",
    "data_contract",
)


def rng_state() -> dict:
    npst = np.random.get_state(legacy=False)
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "bit_generator": npst["bit_generator"],
            "key": torch.from_numpy(npst["state"]["key"].astype(np.int64)),
            "pos": int(npst["state"]["pos"]),
            "has_gauss": int(npst["has_gauss"]),
            "gauss": float(npst["gauss"]),
        },
        "python": [random.getstate()[0], list(random.getstate()[1]), random.getstate()[2]],
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        {
            "bit_generator": n["bit_generator"],
            "state": {"key": n["key"].numpy().astype(np.uint32), "pos": int(n["pos"])},
            "has_gauss": int(n["has_gauss"]),
            "gauss": float(n["gauss"]),
        }
    )
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def model_contract_of(model: torch.nn.Module, **overrides) -> dict:
    """The 12-key model contract: ``pwkit.model._checkpoint.model_contract_for`` when available."""
    try:
        from pwkit.model._checkpoint import model_contract_for
    except ImportError:
        model_contract_for = None
    if model_contract_for is not None and isinstance(getattr(model, "config", None), dict):
        return dict(model_contract_for(model, **overrides))
    if getattr(model, "model_contract", None):
        return {**dict(model.model_contract), **overrides}
    return dict(overrides)


def arch_of(model: torch.nn.Module) -> dict:
    """``pwkit_arch`` (custom PTv3 blueprint / DINOv3 config) as ``pwkit.model._checkpoint`` reads it."""
    cfg = getattr(model, "config", None)
    if not isinstance(cfg, dict):
        return {}
    arch = {}
    if not isinstance(cfg.get("ptv3", "small"), str):
        arch["ptv3"] = dict(cfg["ptv3"])
    if cfg.get("dinov3_config") is not None:
        arch["dinov3"] = dict(cfg["dinov3_config"])
    return arch


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` atomically to ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path: str | os.PathLike, *, map_location="cpu") -> dict:
    """Load a checkpoint without unpickling arbitrary code.

    Raises:
        FileNotFoundError: no such file.
        FormatError: not a checkpoint in the official layout.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {str(path)!r} not found")
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - re-raised with the file name
        raise FormatError(f"{str(path)!r} is not a loadable checkpoint: {e}") from e
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise FormatError(f"{str(path)!r}: expected a dict with a 'model' state dict")
    if ckpt.get("checkpoint_schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
        raise FormatError(
            f"{str(path)!r}: checkpoint_schema_version is {ckpt.get('checkpoint_schema_version')!r}, "
            f"expected {SCHEMA_VERSION}"
        )
    return ckpt
