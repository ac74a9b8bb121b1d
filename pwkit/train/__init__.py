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
    "LossConfig": "._losses",
    "LossOutput": "._losses",
    "pointworld_loss": "._losses",
    "prepare_log_var": "._losses",
    "normalize_flows": "._losses",
    "unnormalize_flows": "._losses",
    "collect_metrics": "._metrics",
    "filtered_metrics": "._metrics",
    "EvalAccumulator": "._metrics",
    "TrainConfig": "._trainer",
    "Trainer": "._trainer",
    "TrainingDivergedError": "._trainer",
    "seed_everything": "._trainer",
    "evaluate": "._evaluate",
    "zero_motion_outputs": "._evaluate",
    "rigid_follow_outputs": "._evaluate",
    "ConfidenceRecord": "._confidence",
    "confidence_file_path": "._confidence",
    "ExpertConfidenceFile": "._confidence",
    "annotate_sample": "._confidence",
    "annotate_batches": "._confidence",
    "write_expert_confidence": "._confidence",
    "scene_filter_mask": "._confidence",
    "PRESETS": "._presets",
    "Preset": "._presets",
    "get_preset": "._presets",
    "make_model": "._presets",
    "WdsBatches": "._data",
    "FINETUNE_FRACTION": "._finetune",
    "FinetuneInit": "._finetune",
    "model_for_finetune": "._finetune",
    "cache_patch_tokens": "._token_cache",
    "ddp": "._ddp:",  # the torchrun helpers (rank, world size, init_from_env, ...)
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = sorted(_LAZY)
