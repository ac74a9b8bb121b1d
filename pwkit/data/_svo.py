"""DROID SVO recordings through the ZED SDK's Python module (``pyzed.sl``), when it is installed.

DROID's raw release also ships ``recordings/SVO/<serial>.svo``: the ZED's own container, which
only the ZED SDK reads. This adapter opens one with the SDK, streams the SDK's *rectified* left
and right views (``VIEW.LEFT`` / ``VIEW.RIGHT``, what DROID's MP4s were exported from) with each
frame's image timestamp, and reads the rectified calibration the SDK applies.

UNTESTED HERE: the ZED SDK needs an NVIDIA GPU and Stereolabs' installer (it is not on PyPI), so
neither this machine nor CI can run it. The calls follow the SDK's Python API as documented by
Stereolabs (``Camera.open`` with ``InitParameters.set_from_svo_file``, ``grab``,
``retrieve_image``, ``get_timestamp(TIME_REFERENCE.IMAGE)``,
``get_camera_information().camera_configuration.calibration_parameters``); only the error raised
without the SDK is tested.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from pwkit.errors import ConfigError, FormatError

INSTALL_HINT = (
    "reading SVO files needs the ZED SDK and its Python module pyzed (not on PyPI): install the ZED "
    "SDK from https://www.stereolabs.com/developers/release (it needs CUDA), then run its "
    "get_python_api.py in this environment; or use the MP4s of the DROID raw release instead"
)


def import_pyzed():
    """``pyzed.sl``, or a :class:`pwkit.errors.ConfigError` naming what to install."""
    try:
        import pyzed.sl as sl
    except ImportError as e:
        raise ConfigError(f"{INSTALL_HINT} ({e})") from e
    return sl


def _open(path: Path):
    sl = import_pyzed()
    if not path.exists():
        raise FormatError(f"{path}: SVO file missing")
    init = sl.InitParameters()
    init.set_from_svo_file(str(path))
    init.svo_real_time_mode = False
    init.depth_mode = sl.DEPTH_MODE.NONE
    init.coordinate_units = sl.UNIT.METER
    cam = sl.Camera()
    err = cam.open(init)
    if err != sl.ERROR_CODE.SUCCESS:
        raise FormatError(f"{path}: the ZED SDK cannot open it ({err})")
    return sl, cam


def svo_calibration(path: str | os.PathLike) -> tuple[np.ndarray, float, tuple[int, int]]:
    """The rectified calibration the SDK applies to an SVO: ``(K (3, 3), baseline m, (W, H))``."""
    sl, cam = _open(Path(path))
    try:
        conf = cam.get_camera_information().camera_configuration
        c = conf.calibration_parameters
        K = np.array(
            [[c.left_cam.fx, 0, c.left_cam.cx], [0, c.left_cam.fy, c.left_cam.cy], [0, 0, 1.0]]
        )
        baseline = float(abs(c.get_camera_baseline()))
        size = (int(conf.resolution.width), int(conf.resolution.height))
    finally:
        cam.close()
    return K, baseline, size


def iter_svo(
    path: str | os.PathLike, *, keep=None, size: tuple[int, int] | None = None
) -> Iterator[tuple]:
    """Stream an SVO: yields ``(index, timestamp_ms, left, right)`` with (H, W, 3) uint8 RGB
    rectified views, resized to ``size`` (W, H) when given; only frames in ``keep`` (None: all)."""
    import cv2

    path = Path(path)
    sl, cam = _open(path)
    keep = None if keep is None else {int(k) for k in keep}
    rt = sl.RuntimeParameters()
    mats = {"left": sl.Mat(), "right": sl.Mat()}
    views = {"left": sl.VIEW.LEFT, "right": sl.VIEW.RIGHT}
    try:
        i = 0
        while True:
            err = cam.grab(rt)
            if err == sl.ERROR_CODE.END_OF_SVOFILE_REACHED:
                break
            if err != sl.ERROR_CODE.SUCCESS:
                raise FormatError(f"{path}: frame {i} does not decode ({err})")
            if keep is None or i in keep:
                ts = int(cam.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_milliseconds())
                out = []
                for e in ("left", "right"):
                    cam.retrieve_image(mats[e], views[e])
                    img = cv2.cvtColor(np.asarray(mats[e].get_data()), cv2.COLOR_BGRA2RGB)
                    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
                        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
                    out.append(img)
                yield i, ts, out[0], out[1]
            i += 1
            if keep is not None and i > max(keep, default=-1):
                break
    finally:
        cam.close()


__all__ = ["INSTALL_HINT", "import_pyzed", "iter_svo", "svo_calibration"]
