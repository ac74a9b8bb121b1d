"""The clicked object's mask: region growing on the scene points (default), or SAM2 on the
camera images when the ``sam2`` package and its local weights are present.

:class:`ClickSegmenter` is what ``widgets.GoalPicker`` calls on a click: given the scene points
and the clicked point, it prompts an image segmenter with the clicked point's pixel in every
camera that sees it and keeps the scene points that fall inside a mask (and agree with that
camera's depth). :class:`Sam2Segmenter` is the SAM2 image predictor behind it, built from a
local checkpoint only (it never downloads). Without SAM2 the segmenter reports
``available = False`` and the picker grows a region instead.

Conventions: points (N, 3) m, world (= robot base) frame; cameras are dicts with ``rgb``
(H, W, 3) uint8, ``depth`` (H, W) m (0 = invalid), ``intrinsic`` (3, 3) and ``extrinsic``
(4, 4) world-to-camera (OpenCV axes); pixels are ``(u, v)`` = (column, row).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np

from pwkit.errors import ConfigError, ShapeError

#: Environment variable holding the path of a local SAM2 checkpoint (e.g. ``sam2.1_hiera_tiny.pt``).
SAM2_CHECKPOINT_ENV = "PWKIT_SAM2_CHECKPOINT"
#: Environment variable naming the SAM2 model config that matches the checkpoint.
SAM2_CONFIG_ENV = "PWKIT_SAM2_CONFIG"
#: The config of the smallest SAM2.1 model (a name inside the ``sam2`` package).
DEFAULT_SAM2_CONFIG = "configs/sam2.1/sam2.1_hiera_t.yaml"


def _camera(
    cam: Mapping[str, Any], i: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    for key in ("rgb", "depth", "intrinsic", "extrinsic"):
        if key not in cam:
            raise ShapeError(
                f"camera {i}: missing {key!r}; expected rgb, depth, intrinsic, extrinsic"
            )
    depth = np.asarray(cam["depth"], np.float64)
    K, T = np.asarray(cam["intrinsic"], np.float64), np.asarray(cam["extrinsic"], np.float64)
    if depth.ndim != 2 or K.shape != (3, 3) or T.shape != (4, 4):
        raise ShapeError(f"camera {i}: expected depth (H, W), intrinsic (3, 3), extrinsic (4, 4); got "
                         f"{depth.shape}, {K.shape}, {T.shape}")  # fmt: skip
    return np.asarray(cam["rgb"]), depth, K, T


def _visible_pixels(points: np.ndarray, depth: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
                    tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Pixel column (N,), row (N,) of each point and whether the camera sees it (in the image,
    in front, and its depth within ``tol`` of the depth image)."""
    from pwkit.geometry import project_points

    uv, z = project_points(points, K, T_cam_world)
    H, W = depth.shape
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    d = np.zeros(len(points))
    d[ok] = depth[v[ok], u[ok]]
    ok &= (d > 0) & (np.abs(d - z) < tol)
    return u, v, ok


def points_in_image_mask(
    points, mask, intrinsic, extrinsic, depth, *, tol: float = 0.01
) -> np.ndarray:
    """Which scene points a camera sees inside an image mask.

    Args:
        points: (N, 3) m, world frame.
        mask: (H, W) bool image mask.
        intrinsic: (3, 3) camera matrix. extrinsic: (4, 4) world-to-camera.
        depth: (H, W) m, the camera's depth image (0 = invalid): a point counts only where its
            depth agrees within ``tol`` (m), so points hidden behind the masked object do not.

    Returns:
        (N,) bool.
    """
    p = np.asarray(points, np.float64)
    m = np.asarray(mask, bool)
    d = np.asarray(depth, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"points: expected shape (N, 3), got {p.shape}")
    if m.shape != d.shape:
        raise ShapeError(f"mask: expected the depth image's shape {d.shape}, got {m.shape}")
    u, v, ok = _visible_pixels(
        p, d, np.asarray(intrinsic, np.float64), np.asarray(extrinsic, np.float64), tol
    )
    out = np.zeros(len(p), bool)
    out[ok] = m[v[ok], u[ok]]
    return out


class Sam2Segmenter:
    """SAM2's image predictor, from a local checkpoint (never downloaded).

    The model is built by sam2's own ``build_sam2`` from ``config`` and its weights are loaded
    from ``checkpoint`` (SAM2's format: a dict whose ``"model"`` key is the state dict), strictly:
    weights of another model size are an error, not a silent partial load. Beside a CPU torch,
    where PyPI's torchvision does not import, SAM2's three image transforms come from torch
    alone (``pwkit.control._sam2``; ``transforms`` says which are in use).

    Args:
        checkpoint: path of the SAM2 weights (``.pt``); default: the environment variable
            :data:`SAM2_CHECKPOINT_ENV`.
        config: the matching SAM2 model config: a name inside the ``sam2`` package or a local
            hydra ``.yaml`` file; default :data:`SAM2_CONFIG_ENV` or :data:`DEFAULT_SAM2_CONFIG`.
        device: torch device.

    Raises:
        ConfigError: no checkpoint given, the file does not exist, the config is unknown, or
            the weights do not match the config.
        FormatError: the file is not a SAM2 checkpoint (no ``"model"`` state dict).
        OptionalDependencyError: the ``sam2`` package (or its hydra / iopath) is not installed.
    """

    def __init__(self, checkpoint: str | os.PathLike | None = None, *, config: str | os.PathLike | None = None,
                 device: str = "cpu") -> None:  # fmt: skip
        path = checkpoint if checkpoint is not None else os.environ.get(SAM2_CHECKPOINT_ENV)
        if not path:
            raise ConfigError(f"Sam2Segmenter: no SAM2 weights given; pass checkpoint='.../sam2.1_hiera_tiny.pt' "
                              f"or set {SAM2_CHECKPOINT_ENV} (weights are loaded from a local file only)")  # fmt: skip
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ConfigError(f"Sam2Segmenter: SAM2 weights not found at {path!r} (checkpoint / "
                              f"{SAM2_CHECKPOINT_ENV}); put the local sam2.1_hiera_*.pt file there")  # fmt: skip
        from pwkit.control._optional import require_package

        require_package("sam2", what="Sam2Segmenter")
        from pwkit.control._sam2 import image_predictor_class, load_sam2_model, transforms_in_use

        self.checkpoint = path
        self.config = os.fspath(config or os.environ.get(SAM2_CONFIG_ENV) or DEFAULT_SAM2_CONFIG)
        predictor_cls = image_predictor_class()
        self.predictor = predictor_cls(load_sam2_model(self.config, path, device=device))
        #: ``"torchvision"`` or ``"pwkit"`` (torch-only stand-ins): SAM2's image transforms in use.
        self.transforms = transforms_in_use()[0]
        self._image_key: tuple | None = None

    @staticmethod
    def _key(img: np.ndarray) -> tuple:
        """The image's identity for the embedding cache: shape and a digest of its bytes (a
        camera that refills the same array gets a new embedding)."""
        import hashlib

        return img.shape, hashlib.blake2b(np.ascontiguousarray(img).data, digest_size=16).digest()

    def mask(self, rgb: np.ndarray, uv) -> np.ndarray:
        """The best-scoring of SAM2's three masks for one positive click.

        Args:
            rgb: (H, W, 3) uint8 colour image.
            uv: the clicked pixel (column, row), px; inside the image.

        Returns:
            (H, W) bool mask of ``rgb``'s size.

        Raises:
            ShapeError: ``rgb`` is not (H, W, 3) uint8.
            ConfigError: ``uv`` is not two finite numbers inside the image.
        """
        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ShapeError(f"rgb: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
        H, W = img.shape[:2]
        p = np.asarray(uv, np.float64).reshape(-1)
        if p.shape != (2,) or not np.isfinite(p).all() or not (0 <= p[0] < W and 0 <= p[1] < H):
            raise ConfigError(
                f"uv: expected a pixel (column, row) inside the {W}x{H} image, got {uv!r}"
            )
        key = self._key(img)
        if self._image_key != key:  # the image embedding is the expensive part: once per image
            self.predictor.set_image(img)
            self._image_key = key
        masks, scores, _ = self.predictor.predict(point_coords=p[None].astype(np.float32),
                                                  point_labels=np.array([1]), multimask_output=True)  # fmt: skip
        return np.asarray(masks[int(np.argmax(scores))], bool)


def sam2_weights_present(checkpoint: str | os.PathLike | None = None) -> bool:
    """Whether SAM2 can be used: the ``sam2`` package imports and the weights file exists."""
    from pwkit.control._optional import has_package

    path = checkpoint if checkpoint is not None else os.environ.get(SAM2_CHECKPOINT_ENV)
    return bool(path) and os.path.isfile(os.fspath(path)) and has_package("sam2")


class ClickSegmenter:
    """The clicked object's points from image masks (what ``GoalPicker(segmenter=...)`` calls).

    Args:
        cameras: the camera dicts the scene points came from (see the module docstring).
        method: ``"auto"`` (SAM2 when :func:`sam2_weights_present`, else nothing: the picker
            grows a region), ``"sam2"`` (SAM2, or the error saying what is missing) or
            ``"region"`` (never an image mask).
        image_segmenter: instead of SAM2, any object with ``mask(rgb, uv) -> (H, W) bool``.
        checkpoint: SAM2 weights (see :class:`Sam2Segmenter`).
        tol: depth agreement (m) for a point to count as seen by a camera.
    """

    def __init__(self, cameras: Sequence[Mapping[str, Any]], *, method: Literal["auto", "sam2", "region"] = "auto",
                 image_segmenter: Any = None, checkpoint: str | os.PathLike | None = None,
                 tol: float = 0.01) -> None:  # fmt: skip
        if method not in ("auto", "sam2", "region"):
            raise ConfigError(
                f"ClickSegmenter: method {method!r} unknown; choose from ['auto', 'sam2', 'region']"
            )
        self.cameras = [_camera(c, i) for i, c in enumerate(cameras)]
        self.tol = float(tol)
        self.method = method
        if image_segmenter is None and (
            method == "sam2" or (method == "auto" and sam2_weights_present(checkpoint))
        ):
            image_segmenter = Sam2Segmenter(checkpoint)
        self.image_segmenter = None if method == "region" else image_segmenter

    @property
    def available(self) -> bool:
        """Whether image masks are used (False: the caller grows a region)."""
        return self.image_segmenter is not None

    @property
    def name(self) -> str:
        """``"sam2"``, the image segmenter's class name, or ``"region growing"``."""
        if self.image_segmenter is None:
            return "region growing"
        return (
            "sam2"
            if isinstance(self.image_segmenter, Sam2Segmenter)
            else type(self.image_segmenter).__name__
        )

    def __call__(self, points, seed: int, mask: np.ndarray | None = None) -> np.ndarray | None:
        """Indices (sorted) of the clicked object's points, or None (no image mask: the caller
        falls back to region growing; also when no camera sees the clicked point).

        Args:
            points: (N, 3) scene points, m, world frame.
            seed: index of the clicked point.
            mask: (N,) bool, the points that may be selected (e.g. not the table).
        """
        if self.image_segmenter is None:
            return None
        p = np.asarray(points, np.float64)
        sel = np.zeros(len(p), bool)
        seen = False
        for rgb, depth, K, T in self.cameras:
            u, v, ok = _visible_pixels(p[seed : seed + 1], depth, K, T, self.tol)
            if not ok[0]:
                continue
            seen = True
            m = self.image_segmenter.mask(rgb, (float(u[0]), float(v[0])))
            sel |= points_in_image_mask(p, m, K, T, depth, tol=self.tol)
        if not seen:
            return None
        if mask is not None:
            sel &= np.asarray(mask, bool)
        sel[seed] = True
        return np.flatnonzero(sel)


__all__ = [
    "DEFAULT_SAM2_CONFIG",
    "SAM2_CHECKPOINT_ENV",
    "SAM2_CONFIG_ENV",
    "ClickSegmenter",
    "Sam2Segmenter",
    "points_in_image_mask",
    "sam2_weights_present",
]
