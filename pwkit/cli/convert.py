"""``pwkit convert``: an official PointWorld checkpoint -> slim safetensors + JSON contract."""

from __future__ import annotations

import argparse

NAME = "convert"
HELP = "convert a PointWorld model-best.pt into a slim .safetensors + .json contract"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="official checkpoint (model-best.pt / model-last.pt)")
    parser.add_argument("dst", help="output path; '.safetensors' is appended if missing")
    parser.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32",
                        help="storage dtype of the parameters (buffers stay float32)")
    parser.add_argument("--verify", action="store_true",
                        help="reload the written file and compare every tensor with the source")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    import torch

    from pwkit.model import checkpoint

    if not Path(args.src).is_file():
        print(f"pwkit convert: error: no such checkpoint: {args.src}", file=sys.stderr)
        return 1
    dst, js = checkpoint.convert(args.src, args.dst, dtype=args.dtype)
    print(f"wrote {dst} and {js}")
    if args.verify:
        src, out = checkpoint.load(args.src), checkpoint.load(dst)
        if set(src.state_dict) != set(out.state_dict):
            print("verify: key sets differ")
            return 1
        worst = 0.0
        for k, v in src.state_dict.items():
            w = out.state_dict[k]
            if args.dtype == "float32" and not torch.equal(v, w):
                print(f"verify: {k} differs")
                return 1
            if v.is_floating_point():
                worst = max(worst, float((v.float() - w.float()).abs().max()) if v.numel() else 0.0)
        print(f"verify: ok ({len(src.state_dict)} tensors, max abs diff {worst:.3g})")
    return 0
