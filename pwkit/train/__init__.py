"""pwkit.train: the official PointWorld loss and metrics, the trainer (single process or torchrun
DDP), evaluation with baselines, and expert-confidence filtering.

Conventions: batches are collated dicts with the released key names (``pwkit.data.collate``);
models return the release's output dict and carry per-domain ``norm_stats_per_step_mean`` /
``norm_stats_per_step_var`` buffers. Distances are metres; metric keys are the release's
(``l2_moved/mean``, ``full_eval/<split>/...``). Everything loads lazily (no torch at import).
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

_LAZY = {
    "LossConfig": ".losses",
    "LossOutput": ".losses",
    "pointworld_loss": ".losses",
    "prepare_log_var": ".losses",
    "normalize_flows": ".losses",
    "unnormalize_flows": ".losses",
    "collect_metrics": ".metrics",
    "filtered_metrics": ".metrics",
    "EvalAccumulator": ".metrics",
    "TrainConfig": ".trainer",
    "Trainer": ".trainer",
    "TrainingDivergedError": ".trainer",
    "seed_everything": ".trainer",
    "evaluate": "._evaluate",
    "zero_motion_outputs": "._evaluate",
    "rigid_follow_outputs": "._evaluate",
    "ConfidenceRecord": ".confidence",
    "confidence_file_path": ".confidence",
    "ExpertConfidenceFile": ".confidence",
    "annotate_sample": ".confidence",
    "annotate_batches": ".confidence",
    "write_expert_confidence": ".confidence",
    "scene_filter_mask": ".confidence",
    "PRESETS": ".presets",
    "Preset": ".presets",
    "get_preset": ".presets",
    "make_model": ".presets",
    "WdsBatches": ".data",
    "cache_patch_tokens": ".token_cache",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = sorted(_LAZY)
