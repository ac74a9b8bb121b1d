"""Matplotlib plots of clips: flow magnitude histograms, camera RGB / depth panels.

Conventions: inputs are `SceneContent` (see `pwkit.viz._content`); functions take an optional
``ax`` and return the figure, never call ``plt.show()``.
"""

from __future__ import annotations

import numpy as np

from ._content import SceneContent


def flow_magnitudes(content: SceneContent, *, pred: bool = False) -> np.ndarray:
    """(T-1, N) per-step displacement magnitudes ``|x[t] - x[t-1]|``, m."""
    f = content.pred_flows if pred and content.pred_flows is not None else content.flows
    return np.linalg.norm(np.diff(f, axis=0), axis=-1)


def plot_flow_histogram(content: SceneContent, *, ax=None, threshold: float = 0.01, bins: int = 50):
    """Histogram of each point's max displacement from t = 0 (log counts), moving vs static
    split at ``threshold`` m."""
    import matplotlib.pyplot as plt

    fig = ax.figure if ax is not None else plt.figure(figsize=(6, 3.2))
    ax = ax or fig.add_subplot(111)
    d = content.displacement() * 100
    mv = d > threshold * 100
    edges = np.linspace(0, max(d.max(), threshold * 100 * 2), bins + 1)
    ax.hist(d[~mv], bins=edges, color="tab:blue", label=f"static ({(~mv).sum()})")
    ax.hist(d[mv], bins=edges, color="tab:orange", label=f"moving ({mv.sum()})")
    ax.set_yscale("log")
    ax.set_xlabel("max displacement from t=0 [cm]")
    ax.set_ylabel("points")
    ax.legend()
    ax.set_title(content.key, fontsize=8)
    return fig


def plot_cameras(content: SceneContent, *, figsize_per: tuple[float, float] = (3.2, 1.9)):
    """RGB (top) and depth (bottom) of every camera."""
    import matplotlib.pyplot as plt

    n = max(len(content.cameras), 1)
    fig, axes = plt.subplots(2, n, figsize=(figsize_per[0] * n, figsize_per[1] * 2), squeeze=False)
    for i, cam in enumerate(content.cameras):
        if cam.rgb is not None:
            axes[0, i].imshow(cam.rgb)
        if cam.depth is not None:
            axes[1, i].imshow(np.where(cam.depth > 0, cam.depth, np.nan), cmap="viridis")
        axes[0, i].set_title(cam.name, fontsize=8)
        for a in axes[:, i]:
            a.axis("off")
    fig.tight_layout()
    return fig
