"""Camera timing faults of real recordings, applied to a simulated DROID episode.

Real DROID recordings drop and duplicate frames and each camera's capture clock may be offset
from the robot's. :func:`degrade_camera_timing` turns a camera with one frame per trajectory row
into one with such faults, recording which source frame each video frame shows (the truth a
test checks the alignment against).
"""

from __future__ import annotations

import numpy as np

from pwkit.errors import ConfigError


def degrade_camera_timing(
    camera,
    robot_ts_ms: np.ndarray,
    *,
    drop: int = 0,
    duplicate: int = 0,
    clock_offset_ms: float = 0.0,
    rng=0,
) -> np.ndarray:
    """Drop ``drop`` and duplicate ``duplicate`` random frames of ``camera`` (a
    :class:`pwkit.data.droid.DroidCamera`, changed in place) and stamp its frames on a clock
    ``clock_offset_ms`` ahead of the robot's (``camera time = robot time + offset``). A
    duplicated frame repeats the previous image and its capture time, as a stalled grabber does.

    Returns:
        (N,) index of the source frame (trajectory row) each new video frame shows.
    """
    rng = np.random.default_rng(rng)
    T = len(camera.left)
    ts = np.asarray(robot_ts_ms, dtype=np.int64)
    if len(ts) != T:
        raise ConfigError(f"camera {camera.serial}: {T} frames but {len(ts)} robot timestamps")
    if drop + duplicate > T - 4 or drop < 0 or duplicate < 0:
        raise ConfigError(
            f"drop={drop}, duplicate={duplicate}: expected >= 0 and together < {T - 4}"
        )
    inner = np.arange(1, T - 1)
    dropped = rng.choice(inner, size=drop, replace=False) if drop else np.zeros(0, int)
    src = np.setdiff1d(np.arange(T), dropped)
    dup_at = (
        np.sort(rng.choice(np.arange(1, len(src)), size=duplicate, replace=False))
        if duplicate
        else []
    )
    src = np.insert(src, dup_at, src[np.asarray(dup_at, dtype=int) - 1]) if duplicate else src
    camera.left = camera.left[src]
    camera.right = camera.right[src] if camera.right is not None else None
    camera.capture_timestamps_ms = ts[src] + int(round(clock_offset_ms))
    return src


__all__ = ["degrade_camera_timing"]
