"""Dense 2D tracking: chained DIS optical flow or pyramidal Lucas-Kanade with a forward-backward
check (defaults, no weights), and a CoTracker3 adapter.

Conventions: pixel coordinates (x right, y down), pixel centres at integers; queries are
seeded at the clip's first frame on a regular grid (``grid_step`` px, the release's
``space_skip_ratio`` of 2). A track is visible at frame t while every step so far passed the
forward-backward check (error below ``fb_threshold`` px) and it stays inside the image.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from pwkit.errors import ConfigError, FormatError, ShapeError

from ._depth import _import_object, load_torch_checkpoint


class Tracker(Protocol):
    """``tracker(video (T, H, W, 3) uint8, queries (N, 2)) -> (tracks (T, N, 2), visible (T, N))``."""

    name: str

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def grid_queries(size: tuple[int, int], step: int = 2, mask: np.ndarray | None = None) -> np.ndarray:
    """Pixel positions (N, 2) float32 on a ``step``-px grid of an image of ``size`` (W, H),
    optionally only where ``mask`` (H, W) is True."""
    W, H = size
    if step < 1:
        raise ConfigError(f"grid step: expected >= 1, got {step!r}")
    off = (step - 1) // 2
    ys, xs = np.mgrid[off:H:step, off:W:step]
    q = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
    if mask is not None:
        q = q[mask[ys.ravel(), xs.ravel()]]
    return q


@dataclass(frozen=True)
class TrackConfig:
    """Classical tracker settings."""

    method: Literal["dis", "lk"] = "dis"
    """``"dis"``: chained dense DIS flow (fast); ``"lk"``: chained pyramidal Lucas-Kanade."""
    fb_threshold: float = 1.0
    """Forward-backward error above which a track turns invisible, px."""
    dis_preset: Literal["ultrafast", "fast", "medium"] = "medium"
    lk_window: int = 21
    lk_levels: int = 3

    def __post_init__(self) -> None:
        if self.method not in ("dis", "lk"):
            raise ConfigError(f"TrackConfig.method: unknown {self.method!r}; choose from ['dis', 'lk']")
        if not self.fb_threshold > 0:
            raise ConfigError(f"TrackConfig.fb_threshold: expected > 0, got {self.fb_threshold!r}")


def _gray(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)


def _digest(img: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(img).data, digest_size=12).digest()


def _sample(field: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Bilinear sample of an (H, W, 2) field at points (N, 2)."""
    import cv2

    n = len(p)
    cols = 1024
    rows = max(1, -(-n // cols))
    buf = np.zeros((rows * cols, 2), np.float32)
    buf[:n] = p
    mx = np.ascontiguousarray(buf[:, 0].reshape(rows, cols))
    my = np.ascontiguousarray(buf[:, 1].reshape(rows, cols))
    out = cv2.remap(field, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 2)[:n]


class FlowTracker:
    """Chained optical-flow tracker (DIS dense flow or pyramidal LK) with a forward-backward check.

    Flows between frame pairs are cached by image content, so overlapping clips of one camera
    reuse them.
    """

    def __init__(self, config: TrackConfig | None = None) -> None:
        self.config = config or TrackConfig()
        self.name = self.config.method
        self._flows: dict[tuple[bytes, bytes], np.ndarray] = {}
        self._dis = None

    def _flow(self, a: np.ndarray, b: np.ndarray, ka: bytes, kb: bytes) -> np.ndarray:
        import cv2

        key = (ka, kb)
        if key not in self._flows:
            if self._dis is None:
                preset = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
                          "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[self.config.dis_preset]
                self._dis = cv2.DISOpticalFlow_create(preset)
            self._flows[key] = self._dis.calc(a, b, None)
        return self._flows[key]

    def clear_cache(self) -> None:
        self._flows.clear()

    def _lk(self, a, b, p):
        import cv2

        c = self.config
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p.reshape(-1, 1, 2), None, winSize=(c.lk_window, c.lk_window),
                                              maxLevel=c.lk_levels, criteria=crit)
        return nxt.reshape(-1, 2), st.reshape(-1).astype(bool)

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        video = np.asarray(video)
        if video.ndim != 4 or video.shape[-1] != 3:
            raise ShapeError(f"video: expected (T, H, W, 3), got {video.shape}")
        q = np.asarray(queries, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != 2:
            raise ShapeError(f"queries: expected (N, 2), got {q.shape}")
        T, H, W = video.shape[:3]
        grays = [_gray(f) for f in video]
        keys = [_digest(g) for g in grays]
        tracks = np.zeros((T, len(q), 2), np.float32)
        vis = np.zeros((T, len(q)), bool)
        tracks[0] = q
        vis[0] = (q[:, 0] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] >= 0) & (q[:, 1] <= H - 1)
        p = q.copy()
        alive = vis[0].copy()
        thr = self.config.fb_threshold
        for t in range(T - 1):
            a, b = grays[t], grays[t + 1]
            if self.config.method == "dis":
                fw = self._flow(a, b, keys[t], keys[t + 1])
                bw = self._flow(b, a, keys[t + 1], keys[t])
                p1 = p + _sample(fw, p)
                back = p1 + _sample(bw, p1)
                ok = np.ones(len(p), bool)
            else:
                p1, ok1 = self._lk(a, b, p)
                back, ok2 = self._lk(b, a, p1)
                ok = ok1 & ok2
            err = np.linalg.norm(back - p, axis=1)
            inside = (p1[:, 0] >= 0) & (p1[:, 0] <= W - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= H - 1)
            alive = alive & ok & (err < thr) & inside
            p = p1
            tracks[t + 1] = p
            vis[t + 1] = alive
        return tracks, vis


# ---------------------------------------------------------------------------------------------
# CoTracker3


@dataclass(frozen=True)
class CoTrackerConfig:
    """Where the CoTracker3 code and weights live (nothing is downloaded)."""

    checkpoint: str
    """A local CoTracker3 checkpoint (e.g. ``scaled_offline.pth``): a state dict, or ``{'model': ...}``."""
    model_factory: str = "cotracker.predictor:CoTrackerPredictor"
    """``module:Name`` called with ``checkpoint=None`` to build the predictor."""
    visibility_threshold: float = 0.5
    """Visibility probabilities above this count as visible."""
    device: str = "cpu"


class CoTrackerAdapter:
    """CoTracker3 through its own code and a local checkpoint.

    The factory's object is called as ``model(video, queries=queries)`` with video (1, T, 3, H, W)
    float 0-255 and queries (1, N, 3) rows ``[t, x, y]`` (here t = 0) and returns
    ``(tracks (1, T, N, 2), visibility (1, T, N))``. Weights load into its ``.model`` submodule
    when it has one (as ``CoTrackerPredictor`` does), else into the object itself.
    """

    name = "cotracker3"

    def __init__(self, config: CoTrackerConfig, model=None) -> None:
        import torch

        self.config = config
        p = Path(config.checkpoint)
        if not p.is_file():
            raise FormatError(f"CoTracker3 checkpoint {p}: file not found (set CoTrackerConfig.checkpoint)")
        if model is None:
            factory = _import_object(config.model_factory, hint="install CoTracker (github.com/facebookresearch/co-tracker) or set model_factory")
            try:
                model = factory(checkpoint=None)
            except TypeError:
                model = factory()
        state = load_torch_checkpoint(p, what="CoTracker3")
        if "model" in state and isinstance(state["model"], dict):
            state = state["model"]
        target = model.model if isinstance(getattr(model, "model", None), torch.nn.Module) else model
        try:
            target.load_state_dict(state)
        except RuntimeError as e:
            raise FormatError(f"CoTracker3 checkpoint {p}: weights do not fit the model ({e})") from e
        self.model = model.to(config.device).eval() if hasattr(model, "to") else model
        self._torch = torch

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        torch = self._torch
        video = np.asarray(video)
        if video.ndim != 4 or video.shape[-1] != 3:
            raise ShapeError(f"video: expected (T, H, W, 3), got {video.shape}")
        q = np.asarray(queries, dtype=np.float32)
        v = torch.as_tensor(video).float().permute(0, 3, 1, 2)[None].to(self.config.device)
        qq = torch.cat([torch.zeros(len(q), 1), torch.as_tensor(q)], 1)[None].to(self.config.device)
        with torch.inference_mode():
            tr, vis = self.model(v, queries=qq)
        tr = tr[0].float().cpu().numpy()
        vis = vis[0].cpu().numpy()
        if tr.shape != (len(video), len(q), 2):
            raise ShapeError(f"CoTracker3 output tracks: expected {(len(video), len(q), 2)}, got {tr.shape}")
        if vis.dtype != bool:
            vis = vis > self.config.visibility_threshold
        return tr.astype(np.float32), vis


def make_tracker(kind: str = "dis", **options) -> Tracker:
    """``"dis"`` / ``"lk"`` (:class:`TrackConfig` options) or ``"cotracker3"``
    (:class:`CoTrackerConfig` options, ``checkpoint=`` required)."""
    if kind in ("dis", "lk"):
        return FlowTracker(TrackConfig(method=kind, **options))
    if kind == "cotracker3":
        if "checkpoint" not in options:
            raise ConfigError("tracker 'cotracker3' needs checkpoint=<local .pth>")
        return CoTrackerAdapter(CoTrackerConfig(**options))
    raise ConfigError(f"unknown tracker {kind!r}; choose from ['cotracker3', 'dis', 'lk']")


__all__ = [
    "CoTrackerAdapter",
    "CoTrackerConfig",
    "FlowTracker",
    "TrackConfig",
    "Tracker",
    "grid_queries",
    "make_tracker",
]
