"""Loading SAM2 (the ``sam2`` package, 1.1.0) from local files, beside a CPU-only torch.

What the ``sam2`` package needs, measured with sam2 1.1.0 and torch 2.13 (CPU build):

- at import: ``hydra-core`` (``import sam2`` initialises hydra on the package's configs),
  ``omegaconf`` and ``iopath`` (the Hiera backbone); ``torchvision`` only in
  ``sam2.utils.transforms`` (the image predictor's ``ToTensor``, ``Resize``, ``Normalize``) and in
  the automatic mask generator (NMS), which pwkit does not use;
- at inference: torch alone (the optional CUDA hole-filling kernel is skipped unless asked for).

PyPI's torchvision wheels are CUDA builds: beside a CPU torch their ``_C.so`` needs
``libtorch_cuda.so`` and ``import torchvision`` fails with ``RuntimeError: operator
torchvision::nms does not exist``. When torchvision does not import, :func:`image_predictor_class`
imports SAM2's image predictor with torch-only versions of those three transforms (same
arithmetic: ``ToTensor`` scales uint8 by 1/255, ``Resize`` is antialiased bilinear
interpolation, ``Normalize`` subtracts the mean and divides by the std), offered to sam2 only
while it is imported; a working torchvision is always used as it is.

Conventions: checkpoints are SAM2's format, a ``torch.save`` dict whose ``"model"`` key holds the
``SAM2Base`` state dict; configs are a name inside the sam2 package
(``configs/sam2.1/sam2.1_hiera_t.yaml``) or a local hydra ``.yaml`` file.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pwkit.errors import ConfigError, FormatError

#: Which image transforms the loaded predictor uses: ``"torchvision"`` or ``"pwkit"``.
_STATE: dict[str, Any] = {"transforms": None, "torchvision_error": None}


def _torch_transforms_module() -> types.ModuleType:
    """A stand-in ``torchvision.transforms`` with the three classes SAM2 imports (TorchScript-able,
    as sam2 scripts ``Resize`` and ``Normalize``)."""
    import numpy as np
    import torch
    import torch.nn.functional as F
    from torch import nn

    class ToTensor:
        """(H, W, C) array or PIL image -> (C, H, W) float tensor; uint8 scaled to [0, 1]."""

        def __call__(self, pic: Any) -> torch.Tensor:
            a = np.asarray(pic)
            if a.ndim == 2:
                a = a[:, :, None]
            t = torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))
            if t.dtype == torch.uint8:
                return t.to(torch.get_default_dtype()).div(255)
            return t

    class Resize(nn.Module):
        """(C, H, W) or (B, C, H, W) float tensor -> ``size`` (H', W'), antialiased bilinear."""

        def __init__(self, size: list[int] | tuple[int, int]) -> None:
            super().__init__()
            self.size: list[int] = [int(s) for s in size]

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            batched = x.dim() == 4
            y = x if batched else x.unsqueeze(0)
            y = F.interpolate(
                y, size=self.size, mode="bilinear", align_corners=False, antialias=True
            )
            return y if batched else y.squeeze(0)

    class Normalize(nn.Module):
        """Per-channel ``(x - mean) / std`` of a (..., C, H, W) tensor."""

        def __init__(self, mean: list[float], std: list[float]) -> None:
            super().__init__()
            self.mean: list[float] = [float(m) for m in mean]
            self.std: list[float] = [float(s) for s in std]

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            m = torch.tensor(self.mean, dtype=x.dtype, device=x.device).view(-1, 1, 1)
            s = torch.tensor(self.std, dtype=x.dtype, device=x.device).view(-1, 1, 1)
            return (x - m) / s

    mod = types.ModuleType("torchvision.transforms")
    mod.__doc__ = "pwkit's torch-only stand-in, offered to sam2 while it imports (torchvision does not import)."
    mod.ToTensor, mod.Resize, mod.Normalize = ToTensor, Resize, Normalize
    return mod


@contextlib.contextmanager
def _offered_transforms(mod: types.ModuleType) -> Iterator[None]:
    """``torchvision`` / ``torchvision.transforms`` resolve to ``mod`` inside the block only; the
    previous ``sys.modules`` entries come back afterwards."""
    keys = ("torchvision", "torchvision.transforms")
    saved = {k: sys.modules.get(k) for k in keys}
    pkg = types.ModuleType("torchvision")
    pkg.__path__ = []  # a package, so that ``from torchvision.transforms import ...`` resolves
    pkg.transforms = mod
    sys.modules["torchvision"], sys.modules["torchvision.transforms"] = pkg, mod
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def _torchvision_error() -> str | None:
    """None when ``torchvision.transforms`` imports; else why not (the exception, one line)."""
    if importlib.util.find_spec("torchvision") is None:
        return "torchvision is not installed"
    try:
        importlib.import_module("torchvision.transforms")
    except Exception as e:  # a CUDA wheel beside a CPU torch raises RuntimeError, not ImportError
        return f"{type(e).__name__}: {e}"
    return None


def image_predictor_class() -> type:
    """``sam2.sam2_image_predictor.SAM2ImagePredictor``, imported with torchvision when it works,
    else with pwkit's torch-only transforms (see the module docstring). ``import sam2`` must
    already work (the caller checks the package)."""
    loaded = sys.modules.get("sam2.sam2_image_predictor")
    if loaded is None:
        err = _torchvision_error()
        if err is None:
            loaded = importlib.import_module("sam2.sam2_image_predictor")
            _STATE["transforms"] = "torchvision"
        else:
            with _offered_transforms(_torch_transforms_module()):
                loaded = importlib.import_module("sam2.sam2_image_predictor")
            _STATE["transforms"], _STATE["torchvision_error"] = "pwkit", err
    return loaded.SAM2ImagePredictor


def transforms_in_use() -> tuple[str | None, str | None]:
    """(``"torchvision"`` or ``"pwkit"`` or None before any import, why torchvision was not used)."""
    if _STATE["transforms"] is None and "sam2.utils.transforms" in sys.modules:
        tv = getattr(sys.modules["sam2.utils.transforms"], "Resize", None)
        _STATE["transforms"] = (
            "torchvision" if getattr(tv, "__module__", "").startswith("torchvision") else "pwkit"
        )
    return _STATE["transforms"], _STATE["torchvision_error"]


def package_configs() -> list[str]:
    """The model config names inside the installed sam2 package (``configs/...yaml``)."""
    import sam2

    root = Path(sam2.__path__[0])
    return sorted(str(p.relative_to(root)) for p in (root / "configs").rglob("*.yaml"))


@contextlib.contextmanager
def _hydra_config_dir(directory: str) -> Iterator[None]:
    """Hydra's global config search path is ``directory`` inside the block (sam2's ``build_sam2``
    composes from it); sam2's own initialisation comes back afterwards."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    gh = GlobalHydra.instance()
    saved = gh.hydra if gh.is_initialized() else None
    gh.clear()
    try:
        with initialize_config_dir(config_dir=os.path.abspath(directory), version_base="1.2"):
            yield
    finally:
        GlobalHydra.instance().clear()
        if saved is not None:
            GlobalHydra.instance().initialize(saved)


def _build_random(config: str, device: str) -> Any:
    """SAM2Base from ``config`` (a package config name or a local ``.yaml`` file), random
    weights, through sam2's own ``build_sam2``."""
    from hydra.errors import HydraException, MissingConfigException
    from omegaconf.errors import OmegaConfBaseException
    from sam2.build_sam import build_sam2

    local = os.path.isfile(config)
    try:
        if local:
            with _hydra_config_dir(os.path.dirname(os.path.abspath(config))):
                return build_sam2(Path(config).stem, None, device=device)
        return build_sam2(config, None, device=device)
    except MissingConfigException as e:
        raise ConfigError(f"Sam2Segmenter: SAM2 config {config!r} is neither a local .yaml file nor a config "
                          f"of the sam2 package ({package_configs()!r})") from e  # fmt: skip
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(f"Sam2Segmenter: the SAM2 config {config!r} does not build a model: "
                          f"{type(e).__name__}: {e}") from e  # fmt: skip


def load_sam2_model(config: str, checkpoint: str | os.PathLike, *, device: str = "cpu") -> Any:
    """SAM2's model (``SAM2Base``, eval mode, on ``device``) from a local checkpoint.

    Args:
        config: a config name inside the sam2 package (``configs/sam2.1/sam2.1_hiera_t.yaml``)
            or the path of a local hydra ``.yaml`` model config.
        checkpoint: a local SAM2 checkpoint (a dict with key ``"model"``: the state dict).
        device: torch device.

    Raises:
        ConfigError: the config is unknown or does not build, or the checkpoint's weights do not
            match it (the message names the first missing / unexpected / mis-shaped keys).
        FormatError: the file is not a torch checkpoint holding a ``"model"`` state dict.
    """
    import torch

    path = os.fspath(checkpoint)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise FormatError(f"Sam2Segmenter: {path!r} is not a loadable SAM2 checkpoint "
                          f"(torch.load(weights_only=True): {type(e).__name__}: {e})") from e  # fmt: skip
    if not isinstance(ck, dict) or not isinstance(ck.get("model"), dict):
        keys = sorted(ck)[:8] if isinstance(ck, dict) else type(ck).__name__
        raise FormatError(f"Sam2Segmenter: {path!r} is not in SAM2's checkpoint format: expected a dict "
                          f"with key 'model' holding the state dict, got {keys!r}")  # fmt: skip
    model = _build_random(config, device)
    own = model.state_dict()
    sd = ck["model"]
    missing = [k for k in own if k not in sd]
    unexpected = [k for k in sd if k not in own]
    shapes = [f"{k} {tuple(sd[k].shape)} vs {tuple(v.shape)}" for k, v in own.items()
              if k in sd and tuple(sd[k].shape) != tuple(v.shape)]  # fmt: skip
    if missing or unexpected or shapes:
        raise ConfigError(f"Sam2Segmenter: checkpoint {path!r} does not match config {config!r}: "
                          f"{len(missing)} missing keys {missing[:3]!r}, {len(unexpected)} unexpected "
                          f"{unexpected[:3]!r}, {len(shapes)} of another shape {shapes[:3]!r}; pass the "
                          f"config of the model size the weights are for (config= or PWKIT_SAM2_CONFIG)")  # fmt: skip
    model.load_state_dict(sd, strict=True)
    return model.eval()


__all__ = ["image_predictor_class", "load_sam2_model", "package_configs", "transforms_in_use"]
