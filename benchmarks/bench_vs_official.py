"""Benchmark: pwkit's PTv3 against the official NVlabs/PointWorld PTv3, same process, CPU (opt-in).

Usage:
    git clone https://github.com/NVlabs/PointWorld /path/to/PointWorld   # not vendored here
    .venv/bin/pip install -e '.[fast]' addict                             # spconv CPU build, addict
    .venv/bin/python benchmarks/bench_vs_official.py --official /path/to/PointWorld [--repeats 5]

Both models are the small preset (predictor dim 128, patch 256, order shuffling off, eval, fp32,
1 thread) on ``bench_model.make_input(1, 12000, 190, 128)``. The official PTv3 imports CUDA-only
packages; exact CPU stand-ins are installed in ``sys.modules`` before it is imported:

- ``flash_attn.flash_attn_varlen_qkvpacked_func``: softmax attention inside each ``cu_seqlens``
  segment, fp32, one Python loop step per patch (the official code has no non-flash path);
- ``torch_scatter.segment_csr``: ``torch.segment_reduce`` over the same segments;
- ``timm.layers.DropPath``: identity (what it is in eval mode);
- the official ``prepare_flash_attn_dtype`` (a cast to fp16) becomes identity, so attention stays fp32;
- spconv 2.3.8's CPU conv refuses a bias in eval, so the bias is added after the conv.

Prints JSON: parity (pwkit's random weights loaded with ``strict=True`` into the official model,
max abs difference of the outputs; also on the same points with 178 duplicate voxels, as pwkit
orders tied points and with the official CPU tie order) and interleaved timings with their ratio.
Measured 2026-12-15 on the 2-core machine: official / pwkit = 1.11-1.28 (four runs), parity 1.1e-5
to 1.4e-5; with duplicates 0.04-0.05 (tie order) and 1.2e-5 (the CPU tie order).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import types

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_model  # noqa: E402

from pwkit.model import _ptv3 as ptv3  # noqa: E402


def _flash_varlen_standin(qkv, cu_seqlens, max_seqlen, dropout_p=0.0, softmax_scale=None, causal=False, **_):
    if dropout_p or causal:
        raise NotImplementedError("stand-in: inference only (no dropout, not causal)")
    scale = softmax_scale if softmax_scale is not None else qkv.shape[-1] ** -0.5
    out = qkv.new_empty(qkv.shape[0], *qkv.shape[2:])
    cu = cu_seqlens.tolist()
    for s, e in zip(cu[:-1], cu[1:], strict=True):
        q, k, v = qkv[s:e].permute(1, 2, 0, 3).unbind(0)  # (H, L, D)
        out[s:e] = (torch.softmax((q * scale) @ k.transpose(-1, -2), -1) @ v).transpose(0, 1)
    return out


def _segment_csr_standin(src, indptr, out=None, reduce="sum"):
    lengths = torch.diff(indptr)
    if out is not None or indptr.dim() != 1 or not bool((lengths > 0).all()):
        raise NotImplementedError("stand-in: 1-D indptr with non-empty segments only")
    return torch.segment_reduce(src, reduce, lengths=lengths, axis=0, unsafe=True)


class _DropPathStandin(torch.nn.Module):
    def __init__(self, drop_prob: float = 0.0, scale_by_keep: bool = True):
        super().__init__()

    def forward(self, x):
        if self.training:
            raise NotImplementedError("stand-in: eval only")
        return x


def _install_standins() -> None:
    fa, fai = types.ModuleType("flash_attn"), types.ModuleType("flash_attn.flash_attn_interface")
    fa.flash_attn_varlen_qkvpacked_func = fai.flash_attn_varlen_qkvpacked_func = _flash_varlen_standin
    fa.__path__ = []  # a package, so "from flash_attn.flash_attn_interface import ..." works
    fa.flash_attn_interface = fai
    ts = types.ModuleType("torch_scatter")
    ts.segment_csr = _segment_csr_standin
    timm, layers = types.ModuleType("timm"), types.ModuleType("timm.layers")
    layers.DropPath = _DropPathStandin
    timm.layers = layers
    timm.__path__ = []
    sys.modules.update({"flash_attn": fa, "flash_attn.flash_attn_interface": fai, "torch_scatter": ts,
                        "timm": timm, "timm.layers": layers})

    from spconv.pytorch.conv import SparseConvolution

    def forward_bias_after(self, input, add_input=None):
        out = self._conv_forward(self.training, input, self.weight, None, add_input, name=self.name,
                                 sparse_unique_name=self._sparse_unique_name, act_type=self.act_type,
                                 act_alpha=self.act_alpha, act_beta=self.act_beta)
        return out if self.bias is None else out.replace_feature(out.features + self.bias)

    SparseConvolution.forward = forward_bias_after


def build_official(repo: str, channels: int = 128, patch: int = 256):
    """The official PTv3 small preset from ``repo``/ptv3 (arguments as the release builds it)."""
    import yaml

    _install_standins()
    sys.path.insert(0, repo)
    import ptv3.ptv3 as official

    official.prepare_flash_attn_dtype = lambda t: t
    with open(os.path.join(repo, "ptv3", "ptv3_arch.yaml")) as f:
        cfg = yaml.safe_load(f)["sizes"]["small"]
    ch = lambda xs: tuple(channels if x == "channels" else int(x) for x in xs)  # noqa: E731
    n_enc, n_dec = len(cfg["enc_depths"]), len(cfg["dec_depths"])
    torch.manual_seed(0)
    return official.PointTransformerV3(
        in_channels=channels, order=("z", "z-trans", "hilbert", "hilbert-trans"), stride=(2,) * (n_enc - 1),
        enc_depths=tuple(cfg["enc_depths"]), enc_channels=ch(cfg["enc_channels"]),
        enc_num_head=tuple(cfg["enc_num_head"]), enc_patch_size=(patch,) * n_enc,
        dec_depths=tuple(cfg["dec_depths"]), dec_channels=ch(cfg["dec_channels"]),
        dec_num_head=tuple(cfg["dec_num_head"]), dec_patch_size=(patch,) * n_dec, mlp_ratio=4,
        qkv_bias=True, attn_drop=0.0, proj_drop=0.0, drop_path=0.3, pre_norm=True, shuffle_orders=False,
        enable_rpe=False, traceable=True, mask_token=False, freeze_encoder=False, enc_mode=False,
        attention_cls=None, attention_kwargs={},
    ).eval()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--official", required=True, help="a checkout of NVlabs/PointWorld (uses its ptv3/)")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # spconv's CPU build also writes wrong rows with several threads
    data = bench_model.make_input(1, 12000, 190, 128)
    official = build_official(args.official)
    ours = bench_model.build("small")

    def run_official(model=official):
        with torch.inference_mode():
            return model(dict(data)).feat  # the official forward adds keys to its input

    def run_ours():
        with torch.inference_mode():
            return ours(data).feat

    loaded = build_official(args.official)
    loaded.load_state_dict(ours.state_dict(), strict=True)
    a, b = run_official(loaded), run_ours()
    # the same points with the grid left to the model: float32 rounding puts 178 of them in a
    # voxel another point has, which tests the duplicate conv rule and the serialization tie order
    # (pwkit keeps tied points in input order, as the release's CUDA sort does; the official code
    # on the CPU sorts ties otherwise, so the second figure swaps in the CPU's unstable sort)
    merged = {k: v for k, v in data.items() if k != "grid_coord"}
    with torch.inference_mode():
        a_dup, b_dup = loaded(dict(merged)).feat, ours(merged).feat
        stable_order = ptv3.serialization_order
        ptv3.serialization_order = torch.argsort
        try:
            b_cpu = ours(merged).feat
        finally:
            ptv3.serialization_order = stable_order
    print(json.dumps({"parity": {
        "keys": len(ours.state_dict()), "max_abs_diff": float((a - b).abs().max()),
        "max_abs_output": float(b.abs().max()),
        "duplicate_voxels_max_abs_diff": float((a_dup - b_dup).abs().max()),
        "duplicate_voxels_cpu_tie_order_max_abs_diff": float((a_dup - b_cpu).abs().max())}}),
        flush=True)
    del loaded
    for _ in range(2):
        run_official()
        run_ours()
    rows: dict[str, list] = {"official": [], "pwkit": []}
    for _ in range(args.repeats):  # interleaved, so load changes hit both alike
        rows["official"].append(bench_model.timed(run_official))
        rows["pwkit"].append(bench_model.timed(run_ours))
    out = {}
    for name, r in rows.items():
        wall, cpu = [x[0] for x in r], [x[1] for x in r]
        out[name] = {"wall_min_s": round(min(wall), 4), "wall_median_s": round(float(np.median(wall)), 4),
                     "cpu_min_s": round(min(cpu), 4), "cpu_median_s": round(float(np.median(cpu)), 4)}
    o, u = out["official"], out["pwkit"]
    out["official_over_pwkit"] = {k: round(o[k] / u[k], 2) for k in o}
    print(json.dumps({"bench": "ptv3_small_vs_official_cpu", "threads": 1, **out}))


if __name__ == "__main__":
    main()
