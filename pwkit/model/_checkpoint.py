"""PointWorld checkpoints: the released ``model-best.pt`` format (schema v1) and slim safetensors.

Official format (what ``torch.save`` wrote in the release's trainer), a dict with keys in this
order: ``model`` (state dict), ``optimizer`` (AdamW state dict), ``args`` (``argparse.Namespace``),
``exp_name``, ``wandb_id``, ``batch_count``, ``epoch_count``, ``sample_count``,
``checkpoint_schema_version`` (1), ``model_contract`` (12 keys; published v1 files may carry only
the first 8, the 4 camera counts then default to 1 / 3 / 2 / 2) and ``data_contract``
(``{"domains": [...]}``, whose order is the domain index of the norm buffers).

Loading never unpickles arbitrary code: ``torch.load(weights_only=True)`` with only
``argparse.Namespace`` allowlisted (more only if the caller names them), and ``mmap=True`` so the
13 GB large checkpoints are paged in lazily. Optimizer state is dropped unless ``training=True``.

Slim format (``pwkit convert``): ``<name>.safetensors`` with the model state dict (parameters
optionally bf16; buffers stay float32) and ``<name>.json`` with the schema version and contracts.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from pwkit._io import atomic_path, atomic_write_json
from pwkit.errors import FormatError

CHECKPOINT_SCHEMA_VERSION = 1
TOP_LEVEL_KEYS = ("model", "optimizer", "args", "exp_name", "wandb_id", "batch_count", "epoch_count",
                  "sample_count", "checkpoint_schema_version", "model_contract", "data_contract")
MODEL_CONTRACT_KEYS = ("ptv3_size", "ptv3_patch_size", "predictor_dim", "max_scene_points",
                       "max_robot_points", "grid_size", "depth_threshold", "norm_stats_path",
                       "train_min_num_cameras", "train_max_num_cameras", "eval_min_num_cameras",
                       "eval_max_num_cameras")
LEGACY_CONTRACT_DEFAULTS = {"train_min_num_cameras": 1, "train_max_num_cameras": 3,
                            "eval_min_num_cameras": 2, "eval_max_num_cameras": 2}
DEFAULT_MODEL_CONTRACT = {"ptv3_size": "small", "ptv3_patch_size": 256, "predictor_dim": 128,
                          "max_scene_points": 12000, "max_robot_points": 500, "grid_size": 0.015,
                          "depth_threshold": 0.003, "norm_stats_path": "stats/droid",
                          **LEGACY_CONTRACT_DEFAULTS}
SAFE_GLOBALS = (argparse.Namespace,)
SLIM_FORMAT = "pwkit-slim-v1"


def _opt_int(v):
    return None if v is None else int(v)


_CASTERS = {"ptv3_size": str, "ptv3_patch_size": int, "predictor_dim": int, "max_scene_points": int,
            "max_robot_points": int, "grid_size": float, "depth_threshold": float, "norm_stats_path": str,
            "train_min_num_cameras": _opt_int, "train_max_num_cameras": _opt_int,
            "eval_min_num_cameras": int, "eval_max_num_cameras": int}


def validate_model_contract(contract: Mapping[str, Any], *, context: str = "checkpoint") -> dict[str, Any]:
    """Check and normalise a model contract (legacy 8-key contracts get the camera defaults)."""
    if not isinstance(contract, Mapping):
        raise FormatError(f"{context}: model_contract must be a mapping; got {type(contract).__name__}")
    c = dict(contract)
    missing = [k for k in MODEL_CONTRACT_KEYS if k not in c]
    bad = [k for k in missing if k not in LEGACY_CONTRACT_DEFAULTS]
    if bad:
        raise FormatError(f"{context}: model_contract is missing keys {missing}")
    for k in missing:
        c[k] = LEGACY_CONTRACT_DEFAULTS[k]
    out = {}
    for k in MODEL_CONTRACT_KEYS:
        try:
            out[k] = _CASTERS[k](c[k])
        except (TypeError, ValueError):
            raise FormatError(f"{context}: model_contract[{k!r}] has invalid value {c[k]!r}") from None
    return out


def validate_data_contract(contract: Mapping[str, Any], *, context: str = "checkpoint") -> dict[str, Any]:
    if not isinstance(contract, Mapping) or "domains" not in contract:
        raise FormatError(f"{context}: data_contract must be a mapping with 'domains'")
    doms = contract["domains"]
    if isinstance(doms, str):
        doms = doms.split(",")
    if not isinstance(doms, (list, tuple)):
        raise FormatError(f"{context}: data_contract['domains'] must be a list; got {doms!r}")
    doms = [str(d).strip() for d in doms if str(d).strip()]
    if not doms:
        raise FormatError(f"{context}: data_contract['domains'] is empty")
    return {"domains": doms}


@dataclass
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        state_dict: model tensors (mmap-backed for ``.pt`` files).
        model_contract: the 12-key model contract. data_contract: ``{"domains": [...]}``.
        args: the saved ``args`` as a plain dict (empty for slim files).
        optimizer: optimizer state dict (only with ``training=True``).
        meta: exp_name, wandb_id, batch_count, epoch_count, sample_count.
        path: where it came from.
    """

    state_dict: dict[str, torch.Tensor]
    model_contract: dict[str, Any]
    data_contract: dict[str, Any]
    args: dict[str, Any] = field(default_factory=dict)
    optimizer: dict[str, Any] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    arch: dict[str, Any] = field(default_factory=dict)

    @property
    def domains(self) -> list[str]:
        return list(self.data_contract["domains"])

    def build_model(self, *, device: str | torch.device = "cpu", shuffle_orders: bool = False,
                    dinov3_config: Mapping[str, Any] | None = None, strict: bool = True):
        """Build the architecture from the contract and load the weights (float32)."""
        from pwkit.model._pointworld import PointWorldModel
        from pwkit.model._ptv3 import PTV3_SIZES

        mc, sd = self.model_contract, self.state_dict
        ptv3 = mc["ptv3_size"]
        if ptv3 not in PTV3_SIZES:
            if "ptv3" not in self.arch:
                raise FormatError(f"{self.path}: ptv3_size {ptv3!r} is not a release size and the file "
                                  "carries no pwkit_arch blueprint")
            ptv3 = self.arch["ptv3"]
        if dinov3_config is None:
            dinov3_config = self.arch.get("dinov3")
        for key in ("scene_norm_mean", "robot_norm_mean"):
            if key not in sd:
                raise FormatError(f"{self.path}: state dict has no {key!r}; not a PointWorld checkpoint")
        with torch.device("meta"):
            model = PointWorldModel(
                mc["predictor_dim"], ptv3, self.domains,
                scene_features_dim=int(sd["scene_norm_mean"].shape[-1]),
                robot_features_dim=int(sd["robot_norm_mean"].shape[-1]),
                ptv3_patch_size=mc["ptv3_patch_size"], grid_size=mc["grid_size"],
                depth_threshold=mc["depth_threshold"], dinov3_config=dinov3_config,
                shuffle_orders=shuffle_orders)
        check_keys(model.state_dict().keys(), sd.keys(), context=str(self.path or "checkpoint"), strict=strict)
        # assign=True: the (mmap-backed) checkpoint tensors become the parameters, no copy, so a
        # 13 GB file needs little more than the pages actually touched
        model.load_state_dict(sd, strict=strict, assign=True)
        if any(t.is_meta for t in list(model.parameters()) + list(model.buffers()) if t is not model.dynamics_predictor._grid_size):
            raise FormatError(f"{self.path}: some model tensors were not filled by the checkpoint")
        model.dynamics_predictor._grid_size = torch.tensor([float(mc["grid_size"])])
        for p in model.scene_feature_encoder.scene_encoder.dinov3.parameters():
            p.requires_grad_(False)
        model = model.to(device)
        return model.float().eval()


def check_keys(expected: Iterable[str], found: Iterable[str], *, context: str, strict: bool = True) -> None:
    """Raise :class:`FormatError` with a readable diff unless the key sets are equal."""
    exp, got = set(expected), set(found)
    if exp == got or not strict:
        return
    missing, extra = sorted(exp - got), sorted(got - exp)

    def fmt(keys):
        return ", ".join(keys[:10]) + (f" ... (+{len(keys) - 10} more)" if len(keys) > 10 else "")

    raise FormatError(
        f"{context}: state dict keys do not match the model built from its contract.\n"
        f"  missing ({len(missing)}): {fmt(missing)}\n  unexpected ({len(extra)}): {fmt(extra)}\n"
        "Check ptv3_size / predictor_dim / domains in the contract.")


def _torch_load(path: Path, *, mmap: bool, extra_safe_globals: Iterable[Any] = ()) -> Any:
    allow = list(SAFE_GLOBALS) + list(extra_safe_globals)
    try:
        with torch.serialization.safe_globals(allow):
            return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as e:
        m = re.search(r"GLOBAL ([\w.]+)", str(e))
        what = m.group(1) if m else "an object"
        raise FormatError(
            f"{path}: refusing to unpickle {what}: only tensors, plain containers and "
            f"{[f'{g.__module__}.{g.__qualname__}' for g in allow]} are allowed. If you trust this "
            "file, pass extra_safe_globals=[...] naming that class.") from None
    except RuntimeError as e:
        if mmap and "mmap" in str(e):
            return _torch_load(path, mmap=False, extra_safe_globals=extra_safe_globals)
        raise FormatError(f"{path}: not a torch checkpoint ({e})") from None


def load(path: str | os.PathLike, *, training: bool = False, mmap: bool = True,
         extra_safe_globals: Iterable[Any] = ()) -> Checkpoint:
    """Load an official ``model-best.pt`` / ``model-last.pt`` or a slim ``.safetensors``.

    Args:
        path: the checkpoint file.
        training: keep the optimizer state (dropped otherwise).
        mmap: memory-map tensor storages (``.pt`` only).
        extra_safe_globals: further classes the caller allows the unpickler to build.

    Raises:
        FileNotFoundError: no such file.
        FormatError: unsafe pickle content, wrong schema version or malformed contract.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.suffix == ".safetensors":
        return _load_slim(path)
    ck = _torch_load(path, mmap=mmap, extra_safe_globals=extra_safe_globals)
    if not isinstance(ck, Mapping) or "model" not in ck:
        raise FormatError(f"{path}: expected a dict with a 'model' state dict; got "
                          f"{type(ck).__name__} with keys {list(ck)[:8] if isinstance(ck, Mapping) else []}")
    args = ck.get("args")
    args_map = vars(args) if isinstance(args, argparse.Namespace) else dict(args or {})
    if "model_contract" in ck and "data_contract" in ck:
        ver = ck.get("checkpoint_schema_version")
        if ver != CHECKPOINT_SCHEMA_VERSION:
            raise FormatError(f"{path}: checkpoint_schema_version is {ver!r}; expected {CHECKPOINT_SCHEMA_VERSION}")
        mc = validate_model_contract(ck["model_contract"], context=str(path))
        dc = validate_data_contract(ck["data_contract"], context=str(path))
    elif args_map:
        mc = validate_model_contract(contract_from_args(args_map), context=f"{path} args")
        dc = validate_data_contract({"domains": args_map.get("domains")}, context=f"{path} args")
    else:
        raise FormatError(f"{path}: no model_contract / data_contract and no args to derive them from")
    sd = ck["model"]
    if not isinstance(sd, Mapping) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise FormatError(f"{path}: 'model' is not a state dict of tensors")
    meta = {k: ck.get(k) for k in ("exp_name", "wandb_id", "batch_count", "epoch_count", "sample_count")}
    arch = args_map.get("pwkit_arch") if isinstance(args_map.get("pwkit_arch"), Mapping) else {}
    return Checkpoint(dict(sd), mc, dc, args_map, ck.get("optimizer") if training else None, meta, path,
                      dict(arch))


def contract_from_args(args: Mapping[str, Any]) -> dict[str, Any]:
    fallbacks = {"max_scene_points": "max_scene_particles", "max_robot_points": "max_robot_particles"}
    out = {}
    for k in MODEL_CONTRACT_KEYS:
        if k in args:
            out[k] = args[k]
        elif fallbacks.get(k) in args:
            out[k] = args[fallbacks[k]]
        elif k in LEGACY_CONTRACT_DEFAULTS:
            continue
        else:
            raise FormatError(f"checkpoint args are missing model-contract field {k!r}")
    return out


def model_contract_for(model, **overrides: Any) -> dict[str, Any]:
    """The 12-key model contract of a :class:`PointWorldModel` (``overrides`` win)."""
    cfg = getattr(model, "config", {})
    mc = dict(DEFAULT_MODEL_CONTRACT)
    ptv3 = cfg.get("ptv3", mc["ptv3_size"])
    mc.update(ptv3_size=ptv3 if isinstance(ptv3, str) else "custom",
              ptv3_patch_size=cfg.get("ptv3_patch_size", 256), predictor_dim=cfg.get("predictor_dim", 128),
              grid_size=cfg.get("grid_size", 0.015), depth_threshold=cfg.get("depth_threshold", 0.003))
    doms = cfg.get("domains", ["droid"])
    mc["norm_stats_path"] = "stats/" + "_".join(doms)
    mc.update(overrides)
    return validate_model_contract(mc, context="model")


def save(path: str | os.PathLike, model, *, optimizer: torch.optim.Optimizer | Mapping | None = None,
         args: argparse.Namespace | Mapping[str, Any] | None = None, exp_name: str = "pwkit",
         wandb_id: str | None = None, batch_count: int = 0, epoch_count: int = 0, sample_count: int = 0,
         model_contract: Mapping[str, Any] | None = None, param_dtype: torch.dtype | None = None) -> Path:
    """Write ``model`` in the official checkpoint format (loadable by the release's trainer).

    ``param_dtype`` (e.g. ``torch.bfloat16``) stores the floating-point parameters in that dtype
    (buffers such as the norm statistics stay as they are); loading casts them back to the
    model's dtype. Halves a file that has to stay small, at the cost of rounding the weights.

    Without an optimizer, a fresh AdamW state (lr 1e-4, weight decay 0.01, over the trainable
    parameters in ``model.parameters()`` order) is written, as the official loader expects one.
    The file is written to a temporary name and renamed.
    """
    path = Path(path)
    mc = validate_model_contract(model_contract or model_contract_for(model), context="save")
    domains = list(getattr(model, "domains", None) or ["droid"])
    if optimizer is None:
        params = [p for p in model.parameters() if p.requires_grad]
        opt_sd = torch.optim.AdamW(params, lr=1e-4, weight_decay=0.01).state_dict() if params else {
            "state": {}, "param_groups": []}
    elif isinstance(optimizer, Mapping):
        opt_sd = dict(optimizer)
    else:
        opt_sd = optimizer.state_dict()
    if args is None:
        ns = argparse.Namespace(**mc, domains=domains)
    elif isinstance(args, argparse.Namespace):
        ns = args
    else:
        ns = argparse.Namespace(**dict(args))
    for k, v in mc.items():
        if not hasattr(ns, k):
            setattr(ns, k, v)
    if not hasattr(ns, "domains"):
        ns.domains = domains
    cfg = getattr(model, "config", {})
    arch = {}
    if not isinstance(cfg.get("ptv3", "small"), str):
        arch["ptv3"] = dict(cfg["ptv3"])
    if cfg.get("dinov3_config") is not None:
        arch["dinov3"] = dict(cfg["dinov3_config"])
    if arch and not hasattr(ns, "pwkit_arch"):
        ns.pwkit_arch = arch  # pwkit's addition beside the official args (ignored by the release)
    ck = {
        "model": _stored_state_dict(model, param_dtype),
        "optimizer": opt_sd,
        "args": ns,
        "exp_name": exp_name,
        "wandb_id": wandb_id,
        "batch_count": int(batch_count),
        "epoch_count": int(epoch_count),
        "sample_count": int(sample_count),
        "checkpoint_schema_version": CHECKPOINT_SCHEMA_VERSION,
        "model_contract": mc,
        "data_contract": {"domains": domains},
    }
    with atomic_path(path) as tmp:
        torch.save(ck, tmp)
    return path


def _stored_state_dict(model, param_dtype: torch.dtype | None) -> dict[str, torch.Tensor]:
    sd = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    if param_dtype is not None:
        for name, _ in model.named_parameters():
            if name in sd and sd[name].is_floating_point():
                sd[name] = sd[name].to(param_dtype)
    return sd


# ---------------------------------------------------------------------- slim safetensors
def _slim_json(path: Path) -> Path:
    return path.with_suffix(".json")


def convert(src: str | os.PathLike, dst: str | os.PathLike, *, dtype: str = "float32") -> tuple[Path, Path]:
    """Official checkpoint -> slim ``dst.safetensors`` + ``dst.json`` (weights and contracts only).

    Args:
        src: the official ``.pt`` file (or another slim file).
        dst: output path; ``.safetensors`` is appended if missing.
        dtype: "float32" or "bfloat16" (parameters only; buffers stay float32).
    """
    from safetensors.torch import save_file

    if dtype not in ("float32", "bfloat16", "fp32", "bf16"):
        from pwkit.errors import ConfigError

        raise ConfigError(f"dtype={dtype!r}; choose from ['bfloat16', 'float32']")
    half = dtype in ("bfloat16", "bf16")
    ck = load(src)
    dst = Path(dst)
    if dst.suffix != ".safetensors":
        dst = dst.with_name(dst.name + ".safetensors")
    buffers = _buffer_like_keys(ck.state_dict)
    tensors = {}
    for k, v in ck.state_dict.items():
        v = v.detach()
        if half and v.is_floating_point() and k not in buffers:
            v = v.to(torch.bfloat16)
        tensors[k] = v.contiguous().clone()
    contract = {"format": SLIM_FORMAT, "checkpoint_schema_version": CHECKPOINT_SCHEMA_VERSION,
                "model_contract": ck.model_contract, "data_contract": ck.data_contract,
                "dtype": "bfloat16" if half else "float32", "source": Path(src).name,
                **({"pwkit_arch": ck.arch} if ck.arch else {}), **{
                    k: v for k, v in ck.meta.items() if isinstance(v, (int, str)) and k != "wandb_id"}}
    meta = {"pwkit_contract": json.dumps(contract)}
    with atomic_path(dst) as tmp:
        save_file(tensors, tmp, metadata=meta)
    js = _slim_json(dst)
    atomic_write_json(js, contract, indent=2)
    return dst, js


def _buffer_like_keys(sd: Mapping[str, torch.Tensor]) -> set[str]:
    names = ("time_steps", "norm_stats_per_step_mean", "norm_stats_per_step_var", "robot_norm_mean",
             "robot_norm_var", "scene_norm_mean", "scene_norm_var")
    return {k for k in sd if k in names or k.endswith(("bias_mask", "rope_embed.periods"))}


def _load_slim(path: Path) -> Checkpoint:
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        sd = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    js = _slim_json(path)
    if js.is_file():
        contract = json.loads(js.read_text())
    elif "pwkit_contract" in meta:
        contract = json.loads(meta["pwkit_contract"])
    else:
        raise FormatError(f"{path}: no contract found (expected {js.name} beside it)")
    if contract.get("checkpoint_schema_version") != CHECKPOINT_SCHEMA_VERSION:
        raise FormatError(f"{js}: checkpoint_schema_version is {contract.get('checkpoint_schema_version')!r}; "
                          f"expected {CHECKPOINT_SCHEMA_VERSION}")
    mc = validate_model_contract(contract.get("model_contract", {}), context=str(js))
    dc = validate_data_contract(contract.get("data_contract", {}), context=str(js))
    extra = {k: contract.get(k) for k in ("exp_name", "batch_count", "epoch_count", "sample_count")}
    arch = contract.get("pwkit_arch") or {}
    return Checkpoint(sd, mc, dc, {}, None, extra, path, dict(arch))


__all__ = [
    "CHECKPOINT_SCHEMA_VERSION",
    "Checkpoint",
    "check_keys",
    "convert",
    "load",
    "model_contract_for",
    "save",
    "validate_data_contract",
    "validate_model_contract",
]
