"""``pwkit convert``: an official PointWorld checkpoint -> slim safetensors + JSON contract.

The two outputs (``DST.safetensors`` and ``DST.json``) replace earlier ``pwkit convert`` outputs
at the same path, but never another file: an existing file there that is not a pwkit slim
checkpoint / contract (or that is the source itself) is an error unless ``--force``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "convert"
HELP = "convert a PointWorld model-best.pt into a slim .safetensors + .json contract"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="official checkpoint (model-best.pt / model-last.pt)")
    parser.add_argument("dst", help="output path; '.safetensors' is appended if missing")
    parser.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32",
                        help="storage dtype of the parameters (buffers stay float32)")
    parser.add_argument("--verify", action="store_true",
                        help="reload the written file and compare every tensor with the source")
    parser.add_argument("--force", action="store_true",
                        help="overwrite DST.safetensors / DST.json even when they are not earlier pwkit outputs")


def output_paths(dst: str) -> tuple[Path, Path]:
    """The two files ``pwkit convert SRC DST`` writes (as `pwkit.model._checkpoint.convert` names them)."""
    p = Path(dst)
    if p.suffix != ".safetensors":
        p = p.with_name(p.name + ".safetensors")
    return p, p.with_suffix(".json")


def _is_pwkit_output(path: Path) -> bool:
    import json

    from pwkit.model._checkpoint import SLIM_FORMAT

    try:
        if path.suffix == ".json":
            return json.loads(path.read_text()).get("format") == SLIM_FORMAT
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        return json.loads(meta.get("pwkit_contract", "{}")).get("format") == SLIM_FORMAT
    except Exception:  # noqa: BLE001 - unreadable or foreign: not ours
        return False


def check_outputs(src: str, dst: str, *, force: bool) -> None:
    """Refuse to write over the source, or over a file that is not an earlier pwkit output."""
    from pwkit.errors import ConfigError

    src_p = Path(src).resolve()
    for p in output_paths(dst):
        if not p.exists():
            continue
        if p.resolve() == src_p:
            raise ConfigError(f"{p}: is the source checkpoint; choose another DST")
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory; choose another DST")
        if not force and not _is_pwkit_output(p):
            raise ConfigError(f"{p}: exists and is not an earlier 'pwkit convert' output; "
                              "choose another DST or pass --force to overwrite it")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    import torch

    from pwkit.errors import ConfigError, FormatError
    from pwkit.model import checkpoint

    if not Path(args.src).is_file():
        raise ConfigError(f"{args.src}: no such checkpoint file")
    check_outputs(args.src, args.dst, force=args.force)
    dst, js = checkpoint.convert(args.src, args.dst, dtype=args.dtype)
    print(f"wrote {dst} and {js}")
    if args.verify:
        src, out = checkpoint.load(args.src), checkpoint.load(dst)
        if set(src.state_dict) != set(out.state_dict):
            diff = sorted(set(src.state_dict) ^ set(out.state_dict))
            raise FormatError(f"--verify: {dst}: key sets differ from {args.src} (e.g. {diff[:3]})")
        worst = 0.0
        for k, v in src.state_dict.items():
            w = out.state_dict[k]
            if args.dtype == "float32" and not torch.equal(v, w):
                raise FormatError(f"--verify: {dst}: tensor {k!r} differs from {args.src}")
            if v.is_floating_point():
                worst = max(worst, float((v.float() - w.float()).abs().max()) if v.numel() else 0.0)
        print(f"verify: ok ({len(src.state_dict)} tensors, max abs diff {worst:.3g})")
    return 0
