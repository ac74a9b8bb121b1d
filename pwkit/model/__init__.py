"""pwkit.model: PTv3 backbone, DINOv3 scene featurizer, the PointWorld model, checkpoints, inference.

Conventions: world = robot base, metres; T = 11 frames (1 context + 10 predicted, 0.1 s apart);
state-dict keys, checkpoint files and numerics follow the released PointWorld code (see the
golden-fixture parity tests in ``tests/model``). Importing this package loads no torch; the
names below load on first use.

What it gives:

- ``WorldModel`` / ``Prediction``: a model ready for inference; predict scene flows for joint
  trajectories. Load one with ``pwkit.load_model(path_or_name, device=...)``.
- ``flow_l2_metrics``: L2 errors of predicted vs ground-truth flows (all / moved points, per step).
- ``build_model(size, predictor_dim, domains, device=...)`` -> ``PointWorldModel``.
- ``PointTransformerV3``, ``PTV3_SIZES``, ``DinoVisionTransformer``: the backbones.
- ``checkpoint``: ``load`` / ``save`` (official format), ``convert`` (slim safetensors); also
  ``load_checkpoint`` / ``save_checkpoint``.
- ``RuntimeOptions`` / ``runtime_options``: how the model computes (sparse-conv backend, fused CPU
  kernels, reference code paths); the live object starts from ``PWKIT_CONV_BACKEND`` /
  ``PWKIT_FUSED_CPU`` and ``runtime_options.override(...)`` changes it inside a ``with`` block.
  ``spconv_available()`` says whether the spconv backend can be chosen.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

_LAZY = {
    "WorldModel": "._api",
    "Prediction": "._api",
    "flow_l2_metrics": "._api",
    "build_model": "._pointworld",
    "PointWorldModel": "._pointworld",
    "PointTransformerV3": "._ptv3",
    "PTV3_SIZES": "._ptv3",
    "DinoVisionTransformer": "._dinov3",
    "load_checkpoint": "._checkpoint:load",
    "save_checkpoint": "._checkpoint:save",
    "RuntimeOptions": "._options",
    "runtime_options": "._options",
    "spconv_available": "._sparse_conv",
    "serialization_order": "._ptv3",
    # the official checkpoint format as a namespace: checkpoint.load / save / convert / ...
    "checkpoint": "._checkpoint:",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = sorted(_LAZY)
