"""Calibrated RGB-D frames and the camera-source interface every source implements.

Conventions: world = robot base, metres, seconds. ``K`` is the (3, 3) pinhole of the colour
image; depth is registered to the colour image (same pixels, same ``K``), float32 metres along
the optical axis, 0 = invalid; ``T_cam_world`` is world-to-camera (4, 4), OpenCV axes.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pwkit.errors import ConfigError, ShapeError

#: Where a frame's depth comes from: the sensor's own depth, or the infrared / left-right
#: stereo pair through pwkit's stereo depth stage (:func:`stereo_depth_estimator`).
DepthSource = Literal["sensor", "stereo"]


@dataclass
class RGBDFrame:
    """One calibrated RGB-D capture.

    Attributes:
        rgb: (H, W, 3) uint8 colour image.
        depth: (H, W) float32 depth, m, registered to ``rgb``; 0 = invalid.
        K: (3, 3) float64 intrinsics of ``rgb`` (and ``depth``).
        T_cam_world: (4, 4) float64 world-to-camera extrinsics (OpenCV axes, world = robot base).
        timestamp: capture time, s (the source's clock).
        serial: camera serial number (or a stable name for simulated cameras).
        name: a human name of the camera (e.g. ``"ext1"``).
        joints: (8,) float64 robot joints at capture time (``panda_joint1..7``, ``finger_joint``),
            rad, when the source knows them (simulated cameras, recordings with a joints file);
            None otherwise.
        index: frame number within the source.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_cam_world: np.ndarray
    timestamp: float = 0.0
    serial: str = ""
    name: str = ""
    joints: np.ndarray | None = None
    index: int = 0
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rgb = np.asarray(self.rgb)
        self.depth = np.asarray(self.depth, dtype=np.float32)
        self.K = np.asarray(self.K, dtype=np.float64)
        self.T_cam_world = np.asarray(self.T_cam_world, dtype=np.float64)
        if self.rgb.ndim != 3 or self.rgb.shape[-1] != 3 or self.rgb.dtype != np.uint8:
            raise ShapeError(
                f"RGBDFrame.rgb: expected (H, W, 3) uint8, got {self.rgb.shape} {self.rgb.dtype}"
            )
        if self.depth.shape != self.rgb.shape[:2]:
            raise ShapeError(
                f"RGBDFrame.depth: expected {self.rgb.shape[:2]} (the rgb's H, W), got {self.depth.shape}"
            )
        if self.K.shape != (3, 3):
            raise ShapeError(f"RGBDFrame.K: expected (3, 3), got {self.K.shape}")
        if self.T_cam_world.shape != (4, 4):
            raise ShapeError(
                f"RGBDFrame.T_cam_world: expected (4, 4), got {self.T_cam_world.shape}"
            )
        if self.joints is not None:
            self.joints = np.asarray(self.joints, dtype=np.float64)
            if self.joints.shape != (8,):
                raise ShapeError(
                    f"RGBDFrame.joints: expected (8,) joints (7 arm + finger), got {self.joints.shape}"
                )

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    def points_world(self) -> tuple[np.ndarray, np.ndarray]:
        """Back-projected valid depth: points (M, 3) float64 m world frame, and their (M,) flat
        pixel indices (row-major) into the image."""
        from pwkit.geometry import backproject_depth, invert_transform

        P = backproject_depth(
            self.depth.astype(np.float64), self.K, invert_transform(self.T_cam_world)
        )
        ok = self.depth.reshape(-1) > 0
        return P.reshape(-1, 3)[ok], np.flatnonzero(ok)


class CameraSource(abc.ABC):
    """A camera that yields calibrated :class:`RGBDFrame` s; a context manager.

    ``read()`` returns the next frame (raising ``StopIteration`` at the end of a recording or a
    folder); ``frames()`` iterates until the end (forever for a live camera: break out).
    ``T_cam_world`` is the calibration the frames carry; :func:`pwkit.sense.calibrate_camera`
    estimates it and :meth:`set_extrinsic` replaces it (sources that read a calibration file say
    where in their docstring).
    """

    serial: str = ""
    name: str = ""

    @abc.abstractmethod
    def read(self) -> RGBDFrame:
        """The next frame."""

    def frames(self, limit: int | None = None) -> Iterator[RGBDFrame]:
        """Frames until the source ends, at most ``limit``."""
        n = 0
        while limit is None or n < limit:
            try:
                f = self.read()
            except StopIteration:
                return
            n += 1
            yield f

    def set_extrinsic(self, T_cam_world: np.ndarray) -> None:
        """Use ``T_cam_world`` (4, 4) world-to-camera for the frames read from now on."""
        T = np.asarray(T_cam_world, dtype=np.float64)
        if T.shape != (4, 4):
            raise ShapeError(f"T_cam_world: expected (4, 4), got {T.shape}")
        self._T_override = T

    def _extrinsic(self, default: np.ndarray) -> np.ndarray:
        T = getattr(self, "_T_override", None)
        return default if T is None else T.copy()

    def close(self) -> None:  # noqa: B027 - optional hook: sources without resources need nothing
        """Release the device or file (idempotent)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[RGBDFrame]:
        return self.frames()


def stereo_depth_estimator(estimator=None, *, foundation_stereo: str | None = None):
    """The stereo depth stage of :mod:`pwkit.annotate` for left/right pairs.

    Args:
        estimator: an estimator to use as is (``estimator(left, right, K, baseline)``), or None.
        foundation_stereo: a FoundationStereo checkpoint (``.pth`` with ``cfg.yaml`` beside it,
            or a run folder). When given and present, FoundationStereo is used; otherwise SGBM.

    Returns:
        A depth estimator (``pwkit.annotate.SGBMDepth`` by default).
    """
    if estimator is not None:
        return estimator
    from pwkit.annotate import make_depth_estimator

    if foundation_stereo is not None:
        from pathlib import Path

        if not Path(foundation_stereo).exists():
            raise ConfigError(f"foundation_stereo checkpoint {foundation_stereo!r}: not found")
        return make_depth_estimator("foundation_stereo", checkpoint=str(foundation_stereo))
    return make_depth_estimator("sgbm")


def _as_rgb3(img: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 1) grey -> (H, W, 3) uint8 (stereo estimators take colour images)."""
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[-1] == 3:
        return np.ascontiguousarray(img)
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    return np.ascontiguousarray(np.repeat(img[..., None], 3, axis=-1))


def reproject_depth(
    depth: np.ndarray,
    K_src: np.ndarray,
    T_dst_src: np.ndarray,
    K_dst: np.ndarray,
    size_dst: tuple[int, int],
) -> np.ndarray:
    """Depth of one camera re-rendered in another (nearest point per pixel).

    Args:
        depth: (H, W) float m in the source camera, 0 = invalid.
        K_src: (3, 3) source intrinsics. T_dst_src: (4, 4) source-to-destination camera transform.
        K_dst: (3, 3) destination intrinsics. size_dst: (H, W) of the destination image.

    Returns:
        (H', W') float32 depth, m, in the destination camera; 0 where nothing projects.
    """
    from pwkit.geometry import backproject_depth
    from pwkit.robot import render_point_depth

    P = backproject_depth(np.asarray(depth, np.float64), np.asarray(K_src, np.float64))
    P = P.reshape(-1, 3)[np.asarray(depth).reshape(-1) > 0]
    if len(P) == 0:
        return np.zeros(size_dst, np.float32)
    return np.asarray(
        render_point_depth(
            P, np.asarray(K_dst, np.float64), np.asarray(T_dst_src, np.float64), size_dst
        ),
        dtype=np.float32,
    )


__all__ = ["CameraSource", "DepthSource", "RGBDFrame", "reproject_depth", "stereo_depth_estimator"]
