"""Benchmark (opt-in, not in CI): load time and peak RSS of a large PointWorld checkpoint.

Usage:
    .venv/bin/python benchmarks/bench_model_checkpoint.py [--manifest large-droid+behavior]
        [--dir /tmp/pwkit_bench_ckpt] [--with-optimizer] [--keep]

Writes a synthetic checkpoint in the official ``model-best.pt`` format from a golden manifest
(random weights in the manifest's key order and shapes; ``--with-optimizer`` adds AdamW moments
for the trainable parameters, as the released 13 GB files carry, and needs about that much RAM to
write). Then, in a fresh subprocess each, measures (a) ``pwkit.model._checkpoint.load`` +
``build_model`` (mmap, zero-copy) and (b) the baseline of a plain ``torch.load`` without mmap
followed by a copying ``load_state_dict``, reporting wall time and peak RSS. Prints one JSON
object per result. Needs ../shared/golden/manifests.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFESTS = Path(os.environ.get("PWKIT_GOLDEN", REPO.parent / "shared" / "golden")) / "manifests"

_MEASURE = r"""
import json, sys, time
import torch
mode, path = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
from pwkit.model import checkpoint
if mode == "pwkit":
    ck = checkpoint.load(path)
    model = ck.build_model()
else:  # baseline: read everything into RAM, then copy into a materialised model
    import argparse
    with torch.serialization.safe_globals([argparse.Namespace]):
        raw = torch.load(path, map_location="cpu", weights_only=True, mmap=False)
    ck = checkpoint.Checkpoint(raw["model"], checkpoint.validate_model_contract(raw["model_contract"]),
                               checkpoint.validate_data_contract(raw["data_contract"]))
    from pwkit.model._pointworld import PointWorldModel
    mc = ck.model_contract
    model = PointWorldModel(mc["predictor_dim"], mc["ptv3_size"], ck.domains,
                            scene_features_dim=int(raw["model"]["scene_norm_mean"].shape[-1]),
                            robot_features_dim=int(raw["model"]["robot_norm_mean"].shape[-1]),
                            shuffle_orders=False)
    model.load_state_dict(raw["model"])
dt = time.perf_counter() - t0
n = sum(p.numel() for p in model.parameters())
# VmHWM: this process's own peak RSS (ru_maxrss may carry the parent's across fork + exec)
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
print(json.dumps({"seconds": dt, "peak_rss_gib": int(hwm) / 2**20, "parameters": n}))
"""


def write_checkpoint(manifest: dict, path: Path, with_optimizer: bool) -> float:
    import argparse as ap

    import torch

    t0 = time.perf_counter()
    g = torch.Generator().manual_seed(0)
    sd = {}
    for key, shape, dtype in manifest["state_dict"]:
        t = torch.empty(shape, dtype=getattr(torch, dtype))
        if t.is_floating_point():
            t.normal_(0, 0.02, generator=g)
        sd[key] = t
    opt_state = {}
    trainable = manifest["optimizer_param_order"]
    if with_optimizer:
        for i, key in enumerate(trainable):
            opt_state[i] = {"step": torch.tensor(1.0), "exp_avg": torch.zeros_like(sd[key]),
                            "exp_avg_sq": torch.zeros_like(sd[key])}
    group = {"lr": 1e-4, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.01, "amsgrad": False,
             "foreach": None, "maximize": False, "capturable": False, "differentiable": False,
             "fused": None, "params": list(range(len(trainable)))}
    mc = manifest["model_contract"]
    ck = {"model": sd, "optimizer": {"state": opt_state, "param_groups": [group]},
          "args": ap.Namespace(**mc, domains=manifest["data_contract"]["domains"]), "exp_name": "synthetic",
          "wandb_id": None, "batch_count": 0, "epoch_count": 0, "sample_count": 0,
          "checkpoint_schema_version": manifest["checkpoint_schema_version"], "model_contract": mc,
          "data_contract": manifest["data_contract"]}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ck, path)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--manifest", default="large-droid+behavior")
    p.add_argument("--dir", default="/tmp/pwkit_bench_ckpt")
    p.add_argument("--with-optimizer", action="store_true")
    p.add_argument("--skip-baseline", action="store_true")
    p.add_argument("--keep", action="store_true", help="keep the written file")
    args = p.parse_args(argv)
    manifest = json.loads((MANIFESTS / f"{args.manifest}.json").read_text())
    path = Path(args.dir) / args.manifest / "model-best.pt"
    if not path.exists():
        wt = write_checkpoint(manifest, path, args.with_optimizer)
        print(json.dumps({"bench": "write_synthetic_checkpoint", "manifest": args.manifest,
                          "seconds": round(wt, 1), "gib": round(path.stat().st_size / 2**30, 2)}), flush=True)
    try:
        modes = ["pwkit"] + ([] if args.skip_baseline else ["baseline"])
        res = {}
        for mode in modes:
            out = subprocess.run([sys.executable, "-c", _MEASURE, mode, str(path)], capture_output=True,
                                 text=True, cwd=REPO, check=False)
            if out.returncode != 0:
                res[mode] = {"error": out.stderr.strip().splitlines()[-1] if out.stderr else "failed"}
            else:
                res[mode] = json.loads(out.stdout.strip().splitlines()[-1])
            print(json.dumps({"bench": "load_checkpoint", "mode": mode, "manifest": args.manifest,
                              "file_gib": round(path.stat().st_size / 2**30, 2), **res[mode]}), flush=True)
        if "baseline" in res and "seconds" in res.get("baseline", {}) and "seconds" in res["pwkit"]:
            print(json.dumps({"bench": "load_checkpoint_ratio", "speedup": round(res["baseline"]["seconds"] / res["pwkit"]["seconds"], 2),
                              "peak_rss_ratio": round(res["baseline"]["peak_rss_gib"] / res["pwkit"]["peak_rss_gib"], 2)}))
    finally:
        if not args.keep:
            path.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
