"""The JSON files beside camera data: a camera file (calibration) and a frames file (times, joints).

Both the RGB-D folder and the RealSense recording use them, so ``pwkit calibrate`` writes one
place for every file source:

- camera file (``<folder>/camera.json``, ``<recording>.camera.json``)::

    {"format": "pwkit-camera", "version": 1, "serial": "...", "name": "...",
     "T_cam_world": 4x4 world-to-camera (OpenCV axes, world = robot base, m),
     "K": 3x3 (folders only; recordings carry intrinsics inside the SDK file),
     "width": W, "height": H, "calibration": {...how T_cam_world was obtained...}}

- frames file (``<folder>/frames.json``, ``<recording>.frames.json``)::

    {"format": "pwkit-frames", "version": 1,
     "frames": [{"index": i, "timestamp": s, "joints": [8 floats] or null, ...}, ...]}
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pwkit.errors import FormatError, ShapeError
from pwkit.utils import atomic_write_json

CAMERA_FORMAT = "pwkit-camera"
FRAMES_FORMAT = "pwkit-frames"
VERSION = 1


def _load(path: Path, fmt: str) -> dict:
    try:
        obj = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise
    except (OSError, json.JSONDecodeError) as e:
        raise FormatError(f"{path}: unreadable JSON ({e})") from e
    if not isinstance(obj, dict) or obj.get("format") != fmt:
        raise FormatError(
            f"{path}: expected a JSON object with format {fmt!r}, got {str(obj)[:80]!r}"
        )
    if obj.get("version") != VERSION:
        raise FormatError(
            f"{path}: version {obj.get('version')!r} unknown; this pwkit reads version {VERSION}"
        )
    return obj


def _matrix(obj: dict, key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    if key not in obj:
        raise FormatError(f"{path}: key {key!r} missing")
    try:
        m = np.asarray(obj[key], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise FormatError(f"{path}: key {key!r} is not a numeric matrix ({e})") from e
    if m.shape != shape or not np.isfinite(m).all():
        raise FormatError(
            f"{path}: key {key!r}: expected a finite {shape} matrix, got shape {m.shape}"
        )
    return m


def read_camera_file(path: str | Path) -> dict:
    """A camera file as a dict with ``T_cam_world`` (4, 4) and, when present, ``K`` (3, 3) as arrays.

    Raises:
        FileNotFoundError: no such file. FormatError: not a pwkit camera file, or bad matrices.
    """
    path = Path(path)
    obj = _load(path, CAMERA_FORMAT)
    obj["T_cam_world"] = _matrix(obj, "T_cam_world", (4, 4), path)
    if "K" in obj:
        obj["K"] = _matrix(obj, "K", (3, 3), path)
    return obj


def write_camera_file(path: str | Path, *, T_cam_world: np.ndarray, serial: str = "", name: str = "",
                      K: np.ndarray | None = None, size: tuple[int, int] | None = None,
                      calibration: dict | None = None) -> Path:  # fmt: skip
    """Write (atomically) a camera file; keys of an existing file that are not given are kept.

    Args:
        path: the camera file.
        T_cam_world: (4, 4) world-to-camera. K: (3, 3) intrinsics. size: (W, H), px.
        calibration: how ``T_cam_world`` was obtained (JSON-friendly).
    """
    path = Path(path)
    T = np.asarray(T_cam_world, dtype=np.float64)
    if T.shape != (4, 4):
        raise ShapeError(f"T_cam_world: expected (4, 4), got {T.shape}")
    obj: dict = {}
    if path.exists():
        old = read_camera_file(path)
        obj = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in old.items()}
    obj.update({"format": CAMERA_FORMAT, "version": VERSION, "T_cam_world": T.tolist()})
    if serial or "serial" not in obj:
        obj["serial"] = str(serial)
    if name or "name" not in obj:
        obj["name"] = str(name)
    if K is not None:
        obj["K"] = np.asarray(K, dtype=np.float64).tolist()
    if size is not None:
        obj["width"], obj["height"] = int(size[0]), int(size[1])
    if calibration is not None:
        obj["calibration"] = calibration
    return atomic_write_json(path, obj)


def read_frames_file(path: str | Path) -> list[dict]:
    """The frame records of a frames file (``joints`` as (8,) float64 arrays or None)."""
    path = Path(path)
    obj = _load(path, FRAMES_FORMAT)
    frames = obj.get("frames")
    if not isinstance(frames, list):
        raise FormatError(f"{path}: key 'frames' missing or not a list")
    out = []
    for i, f in enumerate(frames):
        if not isinstance(f, dict) or "timestamp" not in f:
            raise FormatError(f"{path}: frames[{i}]: expected an object with 'timestamp'")
        f = dict(f)
        if f.get("joints") is not None:
            q = np.asarray(f["joints"], dtype=np.float64)
            if q.shape != (8,):
                raise FormatError(
                    f"{path}: frames[{i}].joints: expected 8 numbers (7 arm + finger), got shape {q.shape}"
                )
            f["joints"] = q
        out.append(f)
    return out


def write_frames_file(path: str | Path, frames: list[dict]) -> Path:
    """Write (atomically) a frames file from records with ``index``, ``timestamp``, ``joints``."""
    recs = []
    for f in frames:
        r = {k: v for k, v in f.items()}
        if r.get("joints") is not None:
            r["joints"] = np.asarray(r["joints"], dtype=np.float64).tolist()
        recs.append(r)
    return atomic_write_json(path, {"format": FRAMES_FORMAT, "version": VERSION, "frames": recs})


__all__ = ["read_camera_file", "read_frames_file", "write_camera_file", "write_frames_file"]
