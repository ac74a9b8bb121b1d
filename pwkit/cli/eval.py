"""``pwkit eval``: evaluate a checkpoint on a split; write metrics.json with the official keys.

Usage:
    pwkit eval --checkpoint data/samples/checkpoints/tiny-droid-sim/model-last.pt --data data/samples/wds --split test --out runs/eval

Values are checked (``--batch-size 0`` is an error), a split that gives no batch is an error, and
NaN/inf per-batch values are counted under ``<metric>/nonfinite`` (a metric never finite has
``count`` 0 and a null mean) and reported on stderr.

metrics.json holds ``full_eval/<split>/<metric>`` (the release's names, e.g.
``full_eval/test/l2_moved/mean``) and the same metrics for two baselines on the same clips:
``baseline_zero/<split>/...`` (no motion) and ``baseline_rigid/<split>/...`` (every scene point
translates with its nearest gripper point). With ``--confidence-file`` (or
``--annotate-confidence``) the filtered metrics ``filtered_l2*/mean`` are added.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pwkit.utils import atomic_write_json

NAME = "eval"
HELP = "evaluate a checkpoint (official full_eval metrics plus zero-motion and rigid baselines)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="model-last.pt / model-best.pt in the official format")
    p.add_argument("--data", required=True, metavar="WDS_DIR", help="WDS root with <split>/ shards")
    p.add_argument("--split", default="test", help="split to evaluate (default: test)")
    p.add_argument("--out", required=True, help="output directory for metrics.json")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--max-batches", type=int, default=None)
    p.add_argument("--max-scene-points", type=int, default=None,
                   help="scene point cap (default: the one the checkpoint was trained with, else 12000)")
    p.add_argument("--seed", type=int, default=42, help="evaluation seed (the release uses 42)")
    p.add_argument("--confidence-file", default=None, help="expert-confidence .h5 for filtered metrics")
    p.add_argument("--annotate-confidence", action="store_true",
                   help="first write <data>/<split>/expert_confidence-seed=<seed>.h5 with this model")
    p.add_argument("--rigid-radius", type=float, default=None,
                   help="rigid baseline: only points within this distance (m) of the gripper follow it")
    p.add_argument("--no-baselines", action="store_true")
    p.add_argument("--device", default=None)
    p.add_argument("--threads", type=int, default=None)


def run(args: argparse.Namespace) -> int:
    import torch

    from pwkit import load_model
    from pwkit.cli._options import check_number, given_or
    from pwkit.train import (
        ExpertConfidenceFile,
        WdsBatches,
        annotate_batches,
        confidence_file_path,
        evaluate,
        write_expert_confidence,
    )

    for flag, v in (("--batch-size", args.batch_size), ("--max-batches", args.max_batches),
                    ("--max-scene-points", args.max_scene_points), ("--threads", args.threads)):  # fmt: skip
        check_number(v, flag, minimum=1)
    check_number(args.rigid_radius, "--rigid-radius", above=0)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    wm = load_model(args.checkpoint, device=device)
    model, ck_args = wm.model, wm.contract.get("args", {})
    domains = list(model.domains)
    # the checkpoint's own settings fill in what was not given (a value it lacks or stores as None
    # means the release default); a given option always wins
    max_points = given_or(args.max_scene_points, int(given_or(ck_args.get("max_scene_points"), 12000)))
    robot_points = int(given_or(ck_args.get("max_robot_points"), 500))
    from pwkit.data import PipelineConfig

    src = WdsBatches([args.data], args.split, domains, batch_size=args.batch_size, train=False, seed=args.seed,
                     cache=True, pipeline_config=PipelineConfig(max_scene_points=max_points, max_robot_points=robot_points))

    def predict(b):
        return model(b, training=False)

    conf_path = args.confidence_file
    if args.annotate_confidence:
        recs = annotate_batches(predict, src)
        conf_path = str(confidence_file_path(args.data, args.split, args.seed))
        write_expert_confidence(conf_path, recs, seed=args.seed, split=args.split, dataset_dir=args.data)
    conf = ExpertConfidenceFile(conf_path, seed=args.seed) if conf_path else None
    try:
        res = evaluate(predict, src, split=args.split, domains=domains, norm_mean=model.norm_stats_per_step_mean,
                       norm_var=model.norm_stats_per_step_var, device=device, baselines=not args.no_baselines,
                       rigid_radius=args.rigid_radius, confidence_file=conf, seed=args.seed,
                       max_batches=args.max_batches, progress=True)
    finally:
        if conf is not None:
            conf.close()
    bad = {k: v for k, v in res.items() if k.endswith("/nonfinite") and v}
    if bad:
        import sys

        worst = max(bad, key=bad.get)
        print(f"pwkit eval: warning: {sum(bad.values())} non-finite metric values (NaN/inf) left out of the means, "
              f"e.g. {worst} = {bad[worst]} batches; see the '/nonfinite' keys in metrics.json", file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "metrics.json", {k: (v if v == v else None) for k, v in res.items()}, indent=2,
                      sort_keys=True, newline=False)
    summary = {p: res.get(f"{p}/{args.split}/l2_moved/mean") for p in ("full_eval", "baseline_zero", "baseline_rigid")}
    print(json.dumps({"metrics": str(out / "metrics.json"), "l2_moved": summary}))
    return 0
