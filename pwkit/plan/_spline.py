"""Smooth MPPI perturbations: cubic splines through a few knots, and the noise-scale schedule.

Conventions: a perturbation is (B, H, D) over the H action steps ``t = 1..H`` (step 0 is the
current state). Knots sit at evenly spaced times over ``[0, H]``; with ``anchor_start`` the knot
at t = 0 is pinned to zero, so every perturbation starts at the nominal (no jump from the current
pose) and the remaining knots carry independent Gaussian values. Interpolation is a natural cubic
spline (C2: continuous position, velocity and acceleration, zero curvature at the ends).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from pwkit.errors import ConfigError


def natural_cubic_matrix(knot_times: np.ndarray, query_times: np.ndarray) -> np.ndarray:
    """The linear map (Q, K) from knot values to natural-cubic-spline values at query times."""
    x = np.asarray(knot_times, dtype=np.float64)
    K = len(x)
    if K < 2 or np.any(np.diff(x) <= 0):
        raise ConfigError(f"knot_times: expected >= 2 strictly increasing values, got {x.tolist()}")
    h = np.diff(x)
    # Second derivatives m solve A m = B y with m_0 = m_{K-1} = 0.
    A = np.zeros((K, K))
    Bm = np.zeros((K, K))
    A[0, 0] = A[-1, -1] = 1.0
    for i in range(1, K - 1):
        A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
        Bm[i, i - 1] = 6 / h[i - 1]
        Bm[i, i] = -6 / h[i - 1] - 6 / h[i]
        Bm[i, i + 1] = 6 / h[i]
    Mm = np.linalg.solve(A, Bm)  # knot values -> second derivatives
    q = np.clip(np.asarray(query_times, dtype=np.float64), x[0], x[-1])
    seg = np.clip(np.searchsorted(x, q, side="right") - 1, 0, K - 2)
    out = np.zeros((len(q), K))
    for r, (t, s) in enumerate(zip(q, seg, strict=True)):
        a, b, hs = x[s], x[s + 1], h[s]
        u, v = (b - t) / hs, (t - a) / hs
        out[r, s] += u
        out[r, s + 1] += v
        out[r] += (hs**2 / 6) * ((u**3 - u) * Mm[s] + (v**3 - v) * Mm[s + 1])
    return out


class SplineNoise:
    """Gaussian perturbations (B, H, D) that are cubic splines through ``num_knots`` knots.

    Args:
        horizon: H action steps.
        dim: D action dimensions.
        num_knots: knots including the one at t = 0.
        anchor_start: pin the t = 0 knot to zero (see module docstring).
    """

    def __init__(self, horizon: int, dim: int, *, num_knots: int = 4, anchor_start: bool = True) -> None:
        if horizon < 1 or dim < 1:
            raise ConfigError(f"horizon, dim: expected >= 1, got {horizon!r}, {dim!r}")
        if num_knots < 2:
            raise ConfigError(f"num_knots: expected >= 2, got {num_knots!r}")
        self.horizon, self.dim, self.num_knots, self.anchor_start = horizon, dim, num_knots, anchor_start
        self.knot_times = np.linspace(0.0, float(horizon), num_knots)
        self.basis = torch.as_tensor(natural_cubic_matrix(self.knot_times, np.arange(1, horizon + 1)))
        self.free = slice(1, None) if anchor_start else slice(None)

    def sample(self, n: int, scale, *, generator: torch.Generator | None = None,
               dtype: torch.dtype = torch.float32) -> torch.Tensor:  # fmt: skip
        """``n`` perturbations (n, H, D); knot values ~ N(0, scale^2), scale a float or (D,)."""
        K = self.num_knots - (1 if self.anchor_start else 0)
        knots = torch.randn(n, K, self.dim, generator=generator, dtype=torch.float64)
        s = torch.as_tensor(scale, dtype=torch.float64)
        full = torch.zeros(n, self.num_knots, self.dim, dtype=torch.float64)
        full[:, self.free] = knots * s
        return torch.einsum("hk,nkd->nhd", self.basis, full).to(dtype)


def noise_schedule(num_iterations: int, start: float = 0.5, end: float = 0.05,
                   kind: Literal["geometric", "linear"] = "geometric") -> np.ndarray:  # fmt: skip
    """Noise scale per MPPI iteration, from ``start`` (first) to ``end`` (last)."""
    if num_iterations < 1:
        raise ConfigError(f"num_iterations: expected >= 1, got {num_iterations!r}")
    if not (start > 0 and end > 0):
        raise ConfigError(f"noise scales: expected > 0, got start={start!r}, end={end!r}")
    if num_iterations == 1:
        return np.array([start])
    s = np.linspace(0.0, 1.0, num_iterations)
    if kind == "geometric":
        return start * (end / start) ** s
    if kind == "linear":
        return start + (end - start) * s
    raise ConfigError(f"noise schedule kind: expected 'geometric' or 'linear', got {kind!r}")


__all__ = ["SplineNoise", "natural_cubic_matrix", "noise_schedule"]
