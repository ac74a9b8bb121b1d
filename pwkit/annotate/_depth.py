"""Stereo depth: OpenCV StereoSGBM with a left-right check (default), FoundationStereo adapter.

SGBM's disparity is refined to sub-pixel by a few Lucas-Kanade steps along the epipolar line
(:func:`refine_disparity`): SGBM's own sub-pixel step (a parabola through the aggregated cost,
in 1/16 px) locks towards whole pixels. On the simulated DROID episodes its disparity reads
0.08-0.17 px low, the same at every depth (``benchmarks/sgbm_bias.py``): depth 0.25-0.5 % too
far, about 4 mm at 1 m. After the refinement the median error is -0.003 to -0.028 px and the
mean absolute error 30-60 % lower (seeds 120 and 126, both cameras, at 320 and 640 px wide; on
the slanted test plane 0.125 -> 0.04 px). A bias averaged over hundreds of robot pixels is what
the extrinsics refinement cannot average away (see :mod:`pwkit.annotate._extrinsics`).

Conventions: rectified pairs, right eye at +x of the left one; disparity in pixels of the left
image; depth ``fx * baseline / disparity`` in metres, 0 = invalid. Depth outside
``(0, max_depth]`` (4.0 m, the release's lifting range) is set to 0.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pwkit.errors import ConfigError, FormatError, OptionalDependencyError, ShapeError

#: The release lifts depth in (0, 4.0] m and refines extrinsics on depth in [0.3, 2.0] m.
MAX_DEPTH_M = 4.0
TRUSTED_DEPTH_M = (0.3, 2.0)


class DepthEstimator(Protocol):
    """``estimator(left, right, K, baseline) -> depth (H, W) float32 m, 0 = invalid``."""

    name: str

    def __call__(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline: float) -> np.ndarray: ...


def disparity_to_depth(disp: np.ndarray, fx: float, baseline: float, *, max_depth: float = MAX_DEPTH_M) -> np.ndarray:
    """Disparity (H, W) px -> depth (H, W) float32 m; 0 where the disparity is <= 0, where the
    matching pixel falls off the right image (``x - d < 0``), or beyond ``max_depth``."""
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2:
        raise ShapeError(f"disp: expected shape (H, W), got {d.shape}")
    xs = np.arange(d.shape[1], dtype=np.float32)[None, :]
    ok = np.isfinite(d) & (d > 0) & (xs - d >= 0)
    z = np.zeros_like(d)
    z[ok] = float(fx) * float(baseline) / d[ok]
    z[(z > max_depth)] = 0.0
    return z


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    if left.ndim != 3 or left.shape[-1] != 3 or left.shape != right.shape:
        raise ShapeError(f"left/right: expected two (H, W, 3) images of one shape, got {left.shape} and {right.shape}")


_SGBM_MODES = {"3way": "STEREO_SGBM_MODE_SGBM_3WAY", "sgbm": "STEREO_SGBM_MODE_SGBM", "hh": "STEREO_SGBM_MODE_HH",
               "hh4": "STEREO_SGBM_MODE_HH4"}


@dataclass(frozen=True)
class SGBMConfig:
    """Classical stereo settings (OpenCV StereoSGBM)."""

    min_depth: float = TRUSTED_DEPTH_M[0]
    """Nearest depth to search, m; sets the number of disparities."""
    block_size: int = 3
    """Matching block size (odd). Small blocks fatten foreground edges less (thin gripper parts,
    object borders); the semi-global smoothness term, not the block, fills flat regions."""
    lr_tolerance: float = 1.0
    """Left-right consistency: max |d_left(x) - d_right(x - d_left(x))| in px (<= 0 turns it off)."""
    uniqueness: int = 5
    """StereoSGBM uniquenessRatio (%)."""
    max_depth: float = MAX_DEPTH_M
    """Depth beyond this is invalid, m."""
    mode: str = "3way"
    """StereoSGBM path set: ``"3way"`` (fast), ``"sgbm"`` (5 directions), ``"hh"`` (8 directions),
    ``"hh4"`` (4 directions)."""
    p1: int = 8
    p2: int = 32
    """Smoothness penalties per channel and block pixel (OpenCV's suggested 8 and 32)."""
    speckle_window: int = 100
    speckle_range: int = 2
    subpixel_window: int = 15
    """Window (px, odd) of the Lucas-Kanade sub-pixel refinement of SGBM's disparity
    (:func:`refine_disparity`); 0 keeps SGBM's own sub-pixel values. Chosen at 640 px wide on
    seeds 120 and 126 with a first form of the refinement (7 to 15 px removed the same bias; 15
    was the least noisy); the shipped form was not re-tuned."""
    subpixel_iterations: int = 3
    """Lucas-Kanade steps of that refinement."""

    def __post_init__(self) -> None:
        if self.mode not in _SGBM_MODES:
            raise ConfigError(f"SGBMConfig.mode: unknown {self.mode!r}; choose from {sorted(_SGBM_MODES)}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ConfigError(f"SGBMConfig.block_size: expected a positive odd int, got {self.block_size!r}")
        if not self.min_depth > 0:
            raise ConfigError(f"SGBMConfig.min_depth: expected > 0, got {self.min_depth!r}")
        if self.subpixel_window < 0 or (self.subpixel_window and self.subpixel_window % 2 == 0):
            raise ConfigError(f"SGBMConfig.subpixel_window: expected 0 or a positive odd int, got {self.subpixel_window!r}")
        if self.subpixel_iterations < 0:
            raise ConfigError(f"SGBMConfig.subpixel_iterations: expected >= 0, got {self.subpixel_iterations!r}")


#: A sub-pixel refinement that moves a disparity by this much or more is not trusted (occlusion
#: edges, where one window holds two depths): SGBM's value is kept there.
SUBPIXEL_MAX_SHIFT_PX = 1.0
#: Largest change of one Lucas-Kanade step, px.
SUBPIXEL_MAX_STEP_PX = 0.5


def refine_disparity(left: np.ndarray, right: np.ndarray, disp: np.ndarray, *, window: int = 15,
                     iterations: int = 3) -> np.ndarray:
    """Sub-pixel refinement of a left disparity map by Lucas-Kanade steps along the rows.

    Each step warps the right image by the current disparity (``right(x - d)``, bicubic) and
    solves the windowed least-squares shift that best aligns it with the left image (grey
    levels, valid pixels only; the window sums are box filters, so the whole map moves at once).
    That shift corrects the window's *mean* disparity, so the new value of a pixel is the
    window's mean disparity plus the shift: SGBM's per-pixel whole-pixel locking (a sawtooth
    over a slanted surface) averages out, and a surface whose disparity is linear over the
    window keeps its slant (the mean of a linear function over a centred window is its centre
    value). A pixel's refined value is kept only when it ends less than
    :data:`SUBPIXEL_MAX_SHIFT_PX` from the input (occlusion edges, where a window holds two
    depths, keep SGBM's value); NaN (invalid) stays NaN.

    Args:
        left, right: (H, W, 3) uint8 rectified images.
        disp: (H, W) float disparity in px, NaN where invalid.
        window: odd window size, px.
        iterations: Lucas-Kanade steps.

    Returns:
        (H, W) float32 disparity, px.
    """
    import cv2

    _check_pair(left, right)
    d_in = np.asarray(disp, dtype=np.float32)
    if d_in.shape != left.shape[:2]:
        raise ShapeError(f"disp: expected shape {left.shape[:2]}, got {d_in.shape}")
    valid = np.isfinite(d_in)
    if window <= 0 or iterations <= 0 or not valid.any():
        return d_in.copy()
    gl = cv2.cvtColor(np.ascontiguousarray(left), cv2.COLOR_RGB2GRAY).astype(np.float32)
    gr = cv2.cvtColor(np.ascontiguousarray(right), cv2.COLOR_RGB2GRAY).astype(np.float32)
    H, W = gl.shape
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    d0 = np.where(valid, d_in, 0.0).astype(np.float32)
    d = d0.copy()
    grad = cv2.Sobel(gr, cv2.CV_32F, 1, 0, ksize=3) / 8.0  # d right / dx, grey levels per px
    box = (window, window)
    vf = valid.astype(np.float32)
    count = cv2.boxFilter(vf, -1, box, normalize=False)
    for _ in range(iterations):
        mx = xs - d
        warped = cv2.remap(gr, mx, ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        g = cv2.remap(grad, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        # right(x - d - s) ~ warped - s g = left  =>  s = sum(g (warped - left)) / sum(g^2)
        num = cv2.boxFilter(g * (warped - gl) * vf, -1, box, normalize=False)
        den = cv2.boxFilter(g * g * vf, -1, box, normalize=False)
        step = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-3)
        mean = np.divide(cv2.boxFilter(d * vf, -1, box, normalize=False), count, out=d.copy(), where=count > 0)
        d = mean + np.clip(step, -SUBPIXEL_MAX_STEP_PX, SUBPIXEL_MAX_STEP_PX)
    keep = valid & (np.abs(d - d0) < SUBPIXEL_MAX_SHIFT_PX)
    return np.where(keep, d, d_in).astype(np.float32)


class SGBMDepth:
    """OpenCV StereoSGBM (3-way) with a left-right consistency check; needs no weights."""

    name = "sgbm"

    def __init__(self, config: SGBMConfig | None = None) -> None:
        self.config = config or SGBMConfig()
        self._cache: dict[int, Any] = {}

    def _matcher(self, num_disp: int, min_disp: int = 0):
        import cv2

        key = (num_disp, min_disp)
        if key not in self._cache:
            c = self.config
            bs = c.block_size
            self._cache[key] = cv2.StereoSGBM_create(
                minDisparity=min_disp, numDisparities=num_disp, blockSize=bs,
                P1=c.p1 * 3 * bs * bs, P2=c.p2 * 3 * bs * bs, disp12MaxDiff=-1,
                uniquenessRatio=c.uniqueness, speckleWindowSize=c.speckle_window, speckleRange=c.speckle_range,
                preFilterCap=63, mode=getattr(cv2, _SGBM_MODES[c.mode]),
            )
        return self._cache[key]

    def disparity(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline: float) -> np.ndarray:
        """Left disparity (H, W) float32 px, NaN where invalid or inconsistent."""
        import cv2

        _check_pair(left, right)
        fx = float(K[0, 0])
        max_d = fx * float(baseline) / self.config.min_depth
        num = int(np.ceil(max_d / 16.0) * 16)
        num = max(16, min(num, (left.shape[1] // 16) * 16))
        gl = cv2.cvtColor(np.ascontiguousarray(left), cv2.COLOR_RGB2GRAY)
        gr = cv2.cvtColor(np.ascontiguousarray(right), cv2.COLOR_RGB2GRAY)
        m = self._matcher(num)
        W0 = gl.shape[1]

        def run(a, b):  # pad on the left so SGBM also scores the first `num` columns
            a = cv2.copyMakeBorder(a, 0, 0, num, 0, cv2.BORDER_REPLICATE)
            b = cv2.copyMakeBorder(b, 0, 0, num, 0, cv2.BORDER_REPLICATE)
            return m.compute(a, b)[:, num : num + W0].astype(np.float32) / 16.0

        dl = run(gl, gr)
        dl[dl <= 0] = np.nan
        if self.config.lr_tolerance > 0:
            # right-view disparity via the mirrored problem: flip both, swap roles
            dr = run(np.ascontiguousarray(gr[:, ::-1]), np.ascontiguousarray(gl[:, ::-1]))[:, ::-1]
            dr[dr <= 0] = np.nan
            H, W = dl.shape
            xs = np.arange(W, dtype=np.float32)[None, :].repeat(H, 0)
            xr = np.rint(xs - np.nan_to_num(dl, nan=0.0)).astype(np.int64)
            inside = (xr >= 0) & (xr < W) & np.isfinite(dl)
            rows = np.arange(H)[:, None].repeat(W, 1)
            d_back = np.full_like(dl, np.nan)
            d_back[inside] = dr[rows[inside], xr[inside]]
            bad = ~(np.abs(dl - d_back) <= self.config.lr_tolerance)
            dl[bad] = np.nan
        c = self.config
        if c.subpixel_window and c.subpixel_iterations:
            dl = refine_disparity(left, right, dl, window=c.subpixel_window, iterations=c.subpixel_iterations)
        return dl

    def __call__(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline: float) -> np.ndarray:
        d = self.disparity(left, right, K, baseline)
        return disparity_to_depth(d, float(K[0, 0]), baseline, max_depth=self.config.max_depth)


# ---------------------------------------------------------------------------------------------
# FoundationStereo


class _AttrDict(dict):
    """A dict whose keys read as attributes (stands in for OmegaConf when it is absent)."""

    def __getattr__(self, k):
        try:
            v = self[k]
        except KeyError as e:
            raise AttributeError(k) from e
        return _AttrDict(v) if isinstance(v, dict) else v

    def __setattr__(self, k, v):
        self[k] = v


def resolve_foundation_stereo_checkpoint(path: str | os.PathLike, cfg_path: str | os.PathLike | None = None) -> tuple[Path, Path]:
    """Locate ``(checkpoint .pth, cfg.yaml)`` as the release does.

    ``path`` is either a ``.pth`` file with ``cfg.yaml`` beside it, or a folder holding exactly
    one sub-folder with ``cfg.yaml`` and a ``.pth`` (``model_best*.pth`` preferred).

    Raises:
        FormatError: the file or folder does not hold what is expected (named in the message).
    """
    p = Path(path)
    if cfg_path is not None:
        c = Path(cfg_path)
        if not c.is_file():
            raise FormatError(f"FoundationStereo cfg {c}: file not found")
        if not p.is_file():
            raise FormatError(f"FoundationStereo checkpoint {p}: expected a .pth file when cfg_path is given")
        return p, c
    if p.is_dir():
        found = []
        for sub in sorted(q for q in p.iterdir() if q.is_dir()):
            cfg = sub / "cfg.yaml"
            pths = sorted(glob.glob(str(sub / "*.pth")))
            if cfg.is_file() and pths:
                best = [x for x in pths if Path(x).name.startswith("model_best")]
                found.append((Path(best[0] if best else pths[0]), cfg))
        if len(found) != 1:
            raise FormatError(
                f"FoundationStereo checkpoint folder {p}: expected exactly one sub-folder with cfg.yaml "
                f"and a .pth, found {len(found)}"
            )
        return found[0]
    if not p.is_file():
        raise FormatError(f"FoundationStereo checkpoint {p}: file not found")
    cfg = p.parent / "cfg.yaml"
    if not cfg.is_file():
        raise FormatError(f"FoundationStereo checkpoint {p}: cfg.yaml expected beside it ({cfg})")
    return p, cfg


def _import_object(spec: str, *, hint: str):
    import importlib

    mod, _, attr = spec.partition(":")
    if not attr:
        raise ConfigError(f"model_factory {spec!r}: expected 'module.path:Name'")
    try:
        m = importlib.import_module(mod)
    except ImportError as e:
        raise OptionalDependencyError(f"cannot import {mod!r} for {spec!r} ({e}); {hint}") from e
    try:
        return getattr(m, attr)
    except AttributeError as e:
        raise OptionalDependencyError(f"{mod!r} has no {attr!r}; {hint}") from e


def load_torch_checkpoint(path: Path, *, what: str) -> dict:
    """``torch.load`` a local checkpoint (weights only), with a clear error on a bad file."""
    import torch

    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds on corrupt files
        raise FormatError(f"{what} checkpoint {path}: not a readable torch checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(ck, dict):
        raise FormatError(f"{what} checkpoint {path}: expected a dict, got {type(ck).__name__}")
    return ck


@dataclass(frozen=True)
class FoundationStereoConfig:
    """Where the FoundationStereo code and weights live (nothing is downloaded)."""

    checkpoint: str
    """A ``.pth`` with ``cfg.yaml`` beside it, or a folder with one run sub-folder (release layout)."""
    cfg_path: str | None = None
    """Explicit ``cfg.yaml`` (then ``checkpoint`` must be a file)."""
    repo_dir: str | None = None
    """A FoundationStereo checkout to put on ``sys.path`` (provides ``core.foundation_stereo``)."""
    model_factory: str = "core.foundation_stereo:FoundationStereo"
    """``module:Name`` called with the cfg to build the network."""
    iters: int = 32
    """Refinement iterations of the network."""
    device: str = "cpu"
    max_depth: float = MAX_DEPTH_M


class FoundationStereoDepth:
    """FoundationStereo through its own code and a local checkpoint (``{'model': state_dict}``).

    The network is called as ``model(left, right, iters=..., test_mode=True)`` on (1, 3, H, W)
    float 0-255 images padded to a multiple of 32, returning (1, 1, H, W) disparity.
    """

    name = "foundation_stereo"

    def __init__(self, config: FoundationStereoConfig) -> None:
        import sys

        import torch
        import yaml

        self.config = config
        ckpt, cfg_path = resolve_foundation_stereo_checkpoint(config.checkpoint, config.cfg_path)
        try:
            cfg = yaml.safe_load(cfg_path.read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            raise FormatError(f"FoundationStereo cfg {cfg_path}: unreadable YAML ({e})") from e
        if not isinstance(cfg, dict) or "vit_size" not in cfg:
            raise FormatError(f"FoundationStereo cfg {cfg_path}: key 'vit_size' missing (e.g. vit_size: vitl)")
        if config.repo_dir:
            if not Path(config.repo_dir).is_dir():
                raise ConfigError(f"FoundationStereoConfig.repo_dir {config.repo_dir!r}: not a folder")
            if config.repo_dir not in sys.path:
                sys.path.insert(0, config.repo_dir)
        factory = _import_object(config.model_factory, hint="set FoundationStereoConfig.repo_dir to a FoundationStereo checkout")
        try:
            from omegaconf import OmegaConf  # the release's cfg type, when available

            args = OmegaConf.create(cfg)
        except ImportError:
            args = _AttrDict(cfg)
        self.model = factory(args)
        state = load_torch_checkpoint(ckpt, what="FoundationStereo")
        if "model" not in state:
            raise FormatError(f"FoundationStereo checkpoint {ckpt}: key 'model' (the state dict) missing")
        try:
            self.model.load_state_dict(state["model"])
        except RuntimeError as e:
            raise FormatError(f"FoundationStereo checkpoint {ckpt}: weights do not fit the model ({e})") from e
        self.model.to(config.device).eval()
        self.checkpoint = ckpt
        self.step = state.get("global_step")
        self._torch = torch

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        torch = self._torch
        _check_pair(left, right)
        H, W = left.shape[:2]
        ph, pw = (-H) % 32, (-W) % 32
        pads = (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2)

        def prep(img):
            t = torch.as_tensor(np.ascontiguousarray(img)).float().permute(2, 0, 1)[None].to(self.config.device)
            return torch.nn.functional.pad(t, pads, mode="replicate")

        with torch.inference_mode():
            d = self.model(prep(left), prep(right), iters=self.config.iters, test_mode=True)
        d = d.float().reshape(d.shape[-2], d.shape[-1])
        d = d[pads[2] : pads[2] + H, pads[0] : pads[0] + W]
        return d.cpu().numpy()

    def __call__(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline: float) -> np.ndarray:
        return disparity_to_depth(self.disparity(left, right), float(K[0, 0]), baseline, max_depth=self.config.max_depth)


def make_depth_estimator(kind: str = "sgbm", **options) -> DepthEstimator:
    """``"sgbm"`` (default, :class:`SGBMConfig` options) or ``"foundation_stereo"``
    (:class:`FoundationStereoConfig` options, ``checkpoint=`` required)."""
    if kind == "sgbm":
        return SGBMDepth(SGBMConfig(**options))
    if kind == "foundation_stereo":
        if "checkpoint" not in options:
            raise ConfigError("depth 'foundation_stereo' needs checkpoint=<.pth or run folder>")
        return FoundationStereoDepth(FoundationStereoConfig(**options))
    raise ConfigError(f"unknown depth estimator {kind!r}; choose from ['foundation_stereo', 'sgbm']")


__all__ = [
    "MAX_DEPTH_M",
    "TRUSTED_DEPTH_M",
    "DepthEstimator",
    "FoundationStereoConfig",
    "FoundationStereoDepth",
    "SGBMConfig",
    "SGBMDepth",
    "disparity_to_depth",
    "refine_disparity",
    "make_depth_estimator",
    "resolve_foundation_stereo_checkpoint",
]
