"""Fused CPU inference kernels for the dense parts of a PTv3 block (oneDNN through ``torch.ops.mkldnn``).

In eager PyTorch a Linear followed by GELU, or by a residual add, makes two or three passes over
its (N, C) output; oneDNN applies the GELU (exact erf form) or the add inside the GEMM. Measured
on the 2-core machine, 1 thread: a 2048 x 128 -> 512 Linear + GELU took 2.8 ms instead of 6.0 ms;
the result is bit-identical for K = 128 and differs by float rounding (a few 1e-6) for K >= 512.

Used only where it is safe: CPU float32 tensors, no autograd, no autocast, the oneDNN op present
and agreeing with eager on a probe at first use. ``runtime_options.fused_cpu = False``
(:data:`pwkit.model.runtime_options`; ``PWKIT_FUSED_CPU=0`` in the environment) turns it off;
everything else falls back to the plain modules.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pwkit.model._options import runtime_options

#: whether the oneDNN ops exist here and agree with eager (a memo of the probe, not an option)
_PROBE: dict[str, bool | None] = {"works": None}


def _probe() -> bool:
    """Whether the oneDNN ops exist here and agree with eager (checked once)."""
    if _PROBE["works"] is None:
        ok = False
        try:
            op = torch.ops.mkldnn._linear_pointwise
            g = torch.Generator().manual_seed(0)
            x, r = torch.randn(8, 16, generator=g), torch.randn(8, 4, generator=g)
            w, b = torch.randn(4, 16, generator=g), torch.randn(4, generator=g)
            with torch.no_grad():
                ok = bool(torch.allclose(op(x, w, b, "gelu", [], "none"), F.gelu(F.linear(x, w, b)), atol=1e-5)
                          and torch.allclose(op.binary(x, r, w, b, "add"), r + F.linear(x, w, b), atol=1e-5))
        except Exception:  # no mkldnn build, or an op signature this torch does not have
            ok = False
        _PROBE["works"] = ok
    return bool(_PROBE["works"])


def fusable(x: torch.Tensor) -> bool:
    """Whether the fused kernels may be used for input ``x`` now."""
    return bool(runtime_options.fused_cpu and x.device.type == "cpu" and x.dtype == torch.float32
                and not torch.is_grad_enabled() and not torch.is_autocast_enabled("cpu") and _probe())


def linear_gelu(x: torch.Tensor, linear: nn.Linear) -> torch.Tensor:
    """``gelu(linear(x))`` (exact GELU) in one oneDNN call."""
    return torch.ops.mkldnn._linear_pointwise(x.contiguous(), linear.weight, linear.bias, "gelu", [], "none")


def linear(x: torch.Tensor, module: nn.Linear) -> torch.Tensor:
    """``module(x)`` (any leading dims); where :func:`fusable`, one oneDNN call, which adds the
    bias inside the GEMM instead of first copying it into every output row as ``addmm`` does
    (the same numbers; a 32768 x 32 -> 96 qkv projection 3.2 -> 2.4 ms)."""
    if not fusable(x):
        return module(x)
    y = torch.ops.mkldnn._linear_pointwise(x.reshape(-1, x.shape[-1]).contiguous(), module.weight, module.bias,
                                           "none", [], "")
    return y.view(*x.shape[:-1], y.shape[-1])


def linear_add(x: torch.Tensor, linear: nn.Linear, residual: torch.Tensor) -> torch.Tensor:
    """``residual + linear(x)`` in one oneDNN call."""
    return torch.ops.mkldnn._linear_pointwise.binary(x.contiguous(), residual.contiguous(), linear.weight,
                                                     linear.bias, "add")


__all__ = ["fusable", "linear", "linear_add", "linear_gelu"]
