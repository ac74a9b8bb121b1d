"""Trainer checkpoints in the official ``model-last.pt`` layout, plus pwkit's resume state.

Layout (the release's top-level keys): ``model`` (state dict), ``optimizer`` (state dict),
``args`` (``argparse.Namespace``), ``exp_name``, ``wandb_id``, ``batch_count``, ``epoch_count``,
``sample_count``, ``checkpoint_schema_version`` = 1, ``model_contract`` and ``data_contract``
(``{"domains": [...]}``). pwkit adds ``pwkit_trainer`` beside them (RNG states, skip counters,
format version) so that a resumed run continues bit-identically.

When ``pwkit.model.checkpoint`` provides ``build_contract(model)`` the contract comes from there;
otherwise from ``model.model_contract`` (a dict) if the model has one. Saving and loading are
local to the trainer until the model package's writer is wired in (see the issue note).
Files are written to a temporary name and renamed. Loading uses ``weights_only=True`` with only
``argparse.Namespace`` allowed.
"""

from __future__ import annotations

import argparse
import os
import random
import tempfile
from pathlib import Path

import numpy as np
import torch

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


def model_contract_of(model: torch.nn.Module) -> dict:
    try:  # the model package's contract builder, when it exists
        from pwkit.model import checkpoint as _mc  # type: ignore

        if hasattr(_mc, "build_contract"):
            return dict(_mc.build_contract(model))
    except ImportError:
        pass
    if getattr(model, "model_contract", None):
        return dict(model.model_contract)
    cfg = getattr(model, "config", None)
    if isinstance(cfg, dict) and "predictor_dim" in cfg:
        ptv3 = cfg.get("ptv3")
        return {
            "ptv3_size": ptv3 if isinstance(ptv3, str) else "custom",
            "ptv3_patch_size": int(cfg.get("ptv3_patch_size", 256)),
            "predictor_dim": int(cfg["predictor_dim"]),
            "max_scene_points": int(cfg.get("max_scene_points", 12000)),
            "max_robot_points": int(cfg.get("max_robot_points", 500)),
            "grid_size": float(cfg.get("grid_size", 0.015)),
            "depth_threshold": float(cfg.get("depth_threshold", 0.003)),
            "norm_stats_path": str(cfg.get("norm_stats_path", "stats/" + "_".join(cfg.get("domains", ["droid"])))),
            "train_min_num_cameras": 1,
            "train_max_num_cameras": 3,
            "eval_min_num_cameras": 2,
            "eval_max_num_cameras": 2,
        }
    return {}


def load_model(path: str | os.PathLike, *, device: str | torch.device = "cpu", shuffle_orders: bool = False):
    """Rebuild a PointWorld model from a trainer checkpoint and load its weights (strict).

    The architecture comes from ``args.pwkit_model_config`` (written by pwkit's trainer), or
    else from the official ``model_contract`` (released sizes) and ``data_contract`` domains.

    Returns:
        (model in eval mode, the checkpoint dict).
    """
    from pwkit.model.pointworld import build_model

    ck = load_checkpoint(path)
    args = ck.get("args")
    cfg = dict(getattr(args, "pwkit_model_config", None) or {}) if args is not None else {}
    if cfg:
        cfg = dict(cfg)
        size = cfg.pop("ptv3")
        dim = cfg.pop("predictor_dim")
        domains = cfg.pop("domains")
        for k in ("max_scene_points", "max_robot_points", "norm_stats_path"):
            cfg.pop(k, None)
    else:
        mc, dc = ck.get("model_contract") or {}, ck.get("data_contract") or {}
        if "ptv3_size" not in mc or "domains" not in dc:
            raise FormatError(f"{str(path)!r}: no pwkit_model_config and no model_contract/data_contract to rebuild from")
        size, dim, domains = mc["ptv3_size"], int(mc["predictor_dim"]), list(dc["domains"])
        cfg = {"ptv3_patch_size": int(mc.get("ptv3_patch_size", 256)), "grid_size": float(mc.get("grid_size", 0.015)),
               "depth_threshold": float(mc.get("depth_threshold", 0.003))}
    model = build_model(size, dim, domains, shuffle_orders=shuffle_orders, **cfg)
    missing = set(model.state_dict()) ^ set(ck["model"])
    if missing:
        raise FormatError(f"{str(path)!r}: state dict keys differ from the rebuilt model: {sorted(missing)[:10]}")
    model.load_state_dict(ck["model"], strict=True)
    return model.to(device).eval(), ck


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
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
