"""pwkit.model: PTv3 backbone, DINOv3 scene featurizer, the PointWorld model, checkpoints, inference.

Conventions: world = robot base, metres; T = 11 frames (1 context + 10 predicted, 0.1 s apart);
state-dict keys, checkpoint files and numerics follow the released PointWorld code (see the
golden-fixture parity tests in ``tests/model``). Importing this package loads no torch; the
names below load on first use.

Public entries:

- ``WorldModel`` / ``Prediction``: load a checkpoint, predict scene flows for joint trajectories.
- ``build_model(size, predictor_dim, domains, device=...)`` -> ``PointWorldModel``.
- ``PointTransformerV3``, ``DinoVisionTransformer``: the backbones.
- ``checkpoint``: ``load`` / ``save`` (official format), ``convert`` (slim safetensors).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "WorldModel": ".api",
    "Prediction": ".api",
    "build_model": ".pointworld",
    "PointWorldModel": ".pointworld",
    "PointTransformerV3": ".ptv3",
    "PTV3_SIZES": ".ptv3",
    "DinoVisionTransformer": ".dinov3",
    "load_checkpoint": ".checkpoint",
    "save_checkpoint": ".checkpoint",
}
_RENAMED = {"load_checkpoint": "load", "save_checkpoint": "save"}
_SUBMODULES = {"api", "checkpoint", "dinov3", "featurizer", "pointworld", "ptv3"}


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'pwkit.model' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod, __name__), _RENAMED.get(name, name))
    globals()[name] = value
    return value


__all__ = sorted(_LAZY)
