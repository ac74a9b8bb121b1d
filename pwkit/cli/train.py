"""``pwkit train``: train a PointWorld model on WebDataset shards (single process or torchrun DDP).

Usage:
    pwkit train --data data/samples/wds --preset tiny --out runs/tiny --steps 300
    pwkit train --data annotated/wds --init model-best.pt --out runs/finetune   # 5 % of its steps
    torchrun --nproc_per_node 2 .venv/bin/pwkit train --data ... --preset tiny --out runs/ddp
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pwkit.utils import atomic_write_json

NAME = "train"
HELP = "train a PointWorld model (presets tiny/small/base/large) on WebDataset shards"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        action="append",
        required=True,
        metavar="WDS_DIR",
        help="WDS root with <split>/ shards (repeat to mix several data sets)",
    )
    p.add_argument(
        "--mix", type=float, nargs="+", default=None, help="sampling weight of each --data"
    )
    p.add_argument("--split", default="train", help="training split directory (default: train)")
    p.add_argument(
        "--eval-split", default=None, help="evaluate on this split during and after training"
    )
    p.add_argument(
        "--eval-every", type=int, default=0, help="evaluate every N batches (0: only at the end)"
    )
    p.add_argument("--eval-batches", type=int, default=None, help="limit evaluation to N batches")
    p.add_argument("--preset", default="tiny", help="model preset: tiny, small, base, large")
    p.add_argument(
        "--domains", default="droid", help="comma-separated model domains (default: droid)"
    )
    p.add_argument(
        "--norm-stats",
        default=None,
        metavar="JSON",
        help="norm_stats.json; default: computed from the training split and saved in --out",
    )
    p.add_argument(
        "--out", required=True, help="run directory (checkpoints, metrics.jsonl, metrics.csv)"
    )
    p.add_argument(
        "--steps", type=int, default=None, help="number of batches (default: the preset's)"
    )
    p.add_argument("--batch-size", type=int, default=None, help="samples per batch and process")
    p.add_argument(
        "--lr", type=float, default=None, help="AdamW learning rate (default: the preset's)"
    )
    p.add_argument(
        "--lr-schedule",
        default="constant",
        choices=["constant", "cosine"],
        help="constant (release) or cosine decay with linear warm-up",
    )
    p.add_argument("--warmup", type=int, default=0, help="warm-up steps of the cosine schedule")
    p.add_argument(
        "--sim-domains",
        default="behavior",
        metavar="KEYWORDS",
        help="comma-separated keywords: a domain whose name contains one is trained as simulation "
        "data, with the release's constant log-variance instead of the learned one "
        "(default: behavior, as the release; pass the domain name for simulated clips "
        "stored as droid)",
    )
    p.add_argument("--weight-decay", type=float, default=1e-2)
    p.add_argument("--grad-clip", type=float, default=5.0)
    p.add_argument(
        "--max-scene-points", type=int, default=None, help="scene point cap (default: the preset's)"
    )
    p.add_argument(
        "--max-robot-points",
        type=int,
        default=500,
        help="robot surface samples per step (release: 500)",
    )
    p.add_argument(
        "--max-samples", type=int, default=None, help="use at most N training samples per epoch"
    )
    p.add_argument(
        "--cache",
        action="store_true",
        help="prepare the training samples once and keep them (and memoise the frozen DINOv3 tokens)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--deterministic", action="store_true", help="deterministic algorithms")
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="finetune: start from this released-format checkpoint's weights (its architecture; "
        "--preset then only sets defaults) with a fresh optimizer; --steps defaults to 5%% of "
        "the checkpoint's batch_count; its norm statistics are kept unless --recompute-stats",
    )
    p.add_argument(
        "--recompute-stats",
        action="store_true",
        help="with --init: replace the checkpoint's norm statistics by ones computed from the "
        "training split (or given with --norm-stats)",
    )
    p.add_argument(
        "--resume",
        default=None,
        metavar="CKPT|auto",
        help="resume from a checkpoint ('auto': <out>/model-last.pt when it exists)",
    )
    p.add_argument("--save-every", type=int, default=0, help="save model-last.pt every N batches")
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument(
        "--amp", default="auto", choices=["auto", "bf16", "off"], help="bf16 autocast (CUDA only)"
    )
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    p.add_argument(
        "--tensorboard", action="store_true", help="also log to TensorBoard (if installed)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _norm_stats(args, domains, pipeline_config, out: Path) -> dict:
    if args.norm_stats:
        from pwkit.errors import FormatError

        try:
            return json.loads(Path(args.norm_stats).read_text())
        except (OSError, ValueError) as e:
            raise FormatError(
                f"--norm-stats {args.norm_stats}: not a readable norm_stats JSON ({e})"
            ) from e
    from pwkit import data as pdata
    from pwkit.train import WdsBatches

    src = WdsBatches(
        args.data,
        args.split,
        domains,
        batch_size=1,
        train=False,
        seed=args.seed,
        max_samples=args.max_samples,
        pipeline_config=pipeline_config,
    )
    stats = pdata.compute_norm_stats(src.samples()).to_json()
    atomic_write_json(out / "norm_stats.json", stats, indent=1, newline=False)
    return stats


def validate_args(args: argparse.Namespace) -> None:
    """Reject out-of-range values before anything runs (a given value is never replaced by a
    preset default: ``--steps 0`` is an error, not the preset's step count)."""
    from pwkit.cli._options import check_number
    from pwkit.errors import ConfigError

    for flag, v in (("--steps", args.steps), ("--batch-size", args.batch_size), ("--max-scene-points", args.max_scene_points),
                    ("--max-robot-points", args.max_robot_points), ("--max-samples", args.max_samples),
                    ("--eval-batches", args.eval_batches), ("--log-every", args.log_every), ("--threads", args.threads)):  # fmt: skip
        check_number(v, flag, minimum=1)
    for flag, v in (("--eval-every", args.eval_every), ("--save-every", args.save_every), ("--warmup", args.warmup),
                    ("--weight-decay", args.weight_decay)):  # fmt: skip
        check_number(v, flag, minimum=0)
    check_number(args.lr, "--lr", above=0)
    check_number(args.grad_clip, "--grad-clip")
    if args.mix is not None:
        if len(args.mix) != len(args.data):
            raise ConfigError(f"--mix: {len(args.mix)} weights for {len(args.data)} --data folders")
        for w in args.mix:
            check_number(w, "--mix", minimum=0)
        if sum(args.mix) <= 0:
            raise ConfigError(f"--mix: weights must have a positive sum, got {args.mix}")
    if args.recompute_stats and not args.init:
        raise ConfigError(
            "--recompute-stats: only with --init CKPT (a fresh run always computes its statistics)"
        )
    if args.init and args.norm_stats and not args.recompute_stats:
        raise ConfigError(
            "--norm-stats with --init replaces the checkpoint's statistics: add --recompute-stats "
            "to say so (or leave --norm-stats out to keep them)"
        )
    if not [d for d in args.domains.split(",") if d.strip()]:
        raise ConfigError(f"--domains: expected comma-separated domain names, got {args.domains!r}")


def run(args: argparse.Namespace) -> int:
    import torch

    from pwkit.cli._options import given_or
    from pwkit.errors import ConfigError
    from pwkit.train import (
        LossConfig,
        TrainConfig,
        Trainer,
        WdsBatches,
        ddp,
        evaluate,
        get_preset,
        make_model,
    )

    validate_args(args)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = ddp.init_from_env(args.device)
    preset = get_preset(args.preset)
    domains = [d.strip() for d in args.domains.split(",") if d.strip()]
    out = Path(args.out)
    init = None
    if args.init:
        from pwkit.train import model_for_finetune

        init = model_for_finetune(args.init, data_domains=domains)
        max_points = given_or(args.max_scene_points, init.model_contract["max_scene_points"])
    else:
        max_points = given_or(args.max_scene_points, preset.max_scene_points)
    from pwkit.data import PipelineConfig

    pcfg = PipelineConfig(max_scene_points=max_points, max_robot_points=args.max_robot_points)
    wants_stats = init is None or args.recompute_stats
    stats = _norm_stats(args, domains, pcfg, out) if wants_stats and ddp.is_main_process() else None
    if ddp.is_distributed() and wants_stats:
        box = [stats]
        torch.distributed.broadcast_object_list(box, src=0)
        stats = box[0]
    torch.manual_seed(args.seed)
    if init is not None:
        if stats is not None:
            init.replace_norm_stats(stats)
        model = init.model
    else:
        model = make_model(preset, domains, norm_stats=stats)
    if args.cache:
        from pwkit.train import cache_patch_tokens

        cache_patch_tokens(model)
    bs = given_or(args.batch_size, preset.batch_size)
    train_src = WdsBatches(
        args.data,
        args.split,
        domains,
        batch_size=bs,
        train=True,
        seed=args.seed,
        mix=args.mix,
        rank=ddp.rank(),
        world_size=ddp.world_size(),
        max_samples=args.max_samples,
        cache=args.cache,
        pipeline_config=pcfg,
    )
    eval_fn = None
    if args.eval_split:
        eval_src = WdsBatches(
            args.data,
            args.eval_split,
            domains,
            batch_size=bs,
            train=False,
            seed=42,
            cache=True,
            pipeline_config=pcfg,
        )

        def eval_fn(trainer):
            m = trainer.core_model
            m.eval()
            return evaluate(
                lambda b: m(b, training=False),
                eval_src,
                split=args.eval_split,
                domains=domains,
                norm_mean=trainer.norm_mean,
                norm_var=trainer.norm_var,
                device=trainer.device,
                baselines=False,
                max_batches=args.eval_batches,
            )

    cfg = TrainConfig(
        lr=given_or(args.lr, preset.lr),
        lr_schedule=args.lr_schedule,
        warmup_steps=args.warmup,
        weight_decay=args.weight_decay,
        grad_clip=args.grad_clip,
        max_steps=given_or(
            args.steps, init.default_steps(preset.max_steps) if init else preset.max_steps
        ),
        amp=args.amp,
        seed=args.seed,
        deterministic=args.deterministic,
        log_every=args.log_every,
        save_every=args.save_every,
        eval_every=args.eval_every,
        out_dir=str(out),
        exp_name=out.name,
        progress=not args.no_progress,
        tensorboard=args.tensorboard,
    )
    sim_keywords = tuple(k.strip() for k in args.sim_domains.split(",") if k.strip())
    trainer = Trainer(
        model,
        cfg,
        device=device,
        eval_fn=eval_fn,
        loss_config=LossConfig(sim_domain_keywords=sim_keywords),
        args={
            "preset": preset.name,
            "max_scene_points": max_points,
            "batch_size": bs,
            "max_robot_points": args.max_robot_points,
            "sim_domain_keywords": list(sim_keywords),
            "data_dirs": [str(d) for d in args.data],
            "seed": args.seed,
            **(
                {
                    "init_checkpoint": str(init.path),
                    "init_original_steps": init.original_steps,
                    "init_norm_stats": init.norm_stats,
                }
                if init
                else {}
            ),
        },
    )
    resume = args.resume
    if resume == "auto":
        resume = str(out / "model-last.pt") if (out / "model-last.pt").exists() else None
    if resume:
        if not Path(resume).exists():
            raise ConfigError(f"--resume {resume!r}: no such checkpoint")
        trainer.load(resume)
    rows = trainer.fit(train_src)
    if ddp.is_main_process():
        last = rows[-1] if rows else {}
        print(
            json.dumps(
                {
                    "out": str(out),
                    "batch_count": trainer.batch_count,
                    "step": trainer.step,
                    "loss": last.get("loss"),
                    "skipped": trainer.skipped_total,
                    **({"init": str(init.path), "norm_stats": init.norm_stats} if init else {}),
                }
            )
        )
    trainer.close()
    if ddp.is_distributed():
        torch.distributed.destroy_process_group()
    return 0
