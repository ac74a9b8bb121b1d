"""The released clip contract: dtypes and shapes of every stored key, and a validator.

Conventions: a "raw sample" is the flat dict of a clip exactly as stored (see `pwkit.data._keys`);
T frames, N scene points per camera. Validation never casts: a wrong dtype is an error that says
which key, what was found and what is expected.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pwkit.errors import FormatError, ShapeError

from . import _keys as K

IMAGE_HW = (180, 320)

# modality -> (dtype, shape template); "T"/"N" are sizes that must agree within a camera / clip.
DROID_CAMERA_SPEC: dict[str, tuple[np.dtype, tuple]] = {
    K.SCENE_FLOWS: (np.dtype(np.float16), ("T", "N", 3)),
    K.SCENE_COLORS: (np.dtype(np.uint8), ("T", "N", 3)),
    K.SCENE_NORMALS: (np.dtype(np.int8), ("T", "N", 3)),
    K.SCENE_VISIBILITY: (np.dtype(np.bool_), ("T", "N")),
    K.SCENE_DEPTH_VALID_MASK: (np.dtype(np.bool_), ("T", "N")),
}
IMAGE_SPEC: dict[str, tuple[np.dtype, tuple]] = {
    K.INITIAL_RGB: (np.dtype(np.uint8), (*IMAGE_HW, 3)),
    K.INITIAL_DEPTH: (np.dtype(np.uint16), IMAGE_HW),
    K.INTRINSIC: (np.dtype(np.float32), (3, 3)),
    K.EXTRINSIC: (np.dtype(np.float32), (4, 4)),
}
DROID_CLIP_SPEC: dict[str, tuple[np.dtype, tuple]] = {
    K.JOINT_POSITIONS: (np.dtype(np.float32), ("T", 7)),
    K.GRIPPER_POSITIONS: (np.dtype(np.float32), ("T",)),
    K.GRIPPER_OPEN: (np.dtype(np.bool_), ("T", 1)),
    K.GRIPPER_POSE: (np.dtype(np.float32), ("T", 7)),
}


def _check_array(value: Any, key: str, dtype: np.dtype, shape: tuple, sizes: dict, where: str) -> None:
    if not isinstance(value, np.ndarray):
        raise FormatError(f"{where}: key {key!r} must be a numpy array, got {type(value).__name__}")
    if value.dtype != dtype:
        raise ShapeError(
            f"{where}: key {key!r} has dtype {value.dtype}, expected {dtype} (the released format)"
        )
    if value.ndim != len(shape):
        raise ShapeError(f"{where}: key {key!r} has shape {value.shape}, expected {_fmt(shape)}")
    for dim, want in zip(value.shape, shape, strict=True):
        if isinstance(want, str):
            got = sizes.setdefault(want, dim)
            if got != dim:
                raise ShapeError(
                    f"{where}: key {key!r} has shape {value.shape}, expected {_fmt(shape)} with "
                    f"{want} = {got} (from the other keys)"
                )
        elif dim != want:
            raise ShapeError(f"{where}: key {key!r} has shape {value.shape}, expected {_fmt(shape)}")


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def detect_domain(sample: dict) -> str:
    """``"behavior"`` if the sample holds per-mesh local points, else ``"droid"``."""
    for key in sample:
        if key.endswith("_" + K.LOCAL_SCENE_POINTS):
            return "behavior"
    return "droid"


def check_finite(sample: dict, *, where: str = "sample") -> None:
    """Raise `FormatError` when a floating-point array of ``sample`` (also inside per-mesh dicts)
    holds NaN or inf; the message names ``where``, the clip key and the key (tar member
    ``<__key__>.<key>.npy`` / ``.pyd``), and how many values are bad."""
    clip = sample.get(K.KEY)
    for k, v in sample.items():
        if k.startswith("__"):
            continue
        items = v.items() if isinstance(v, dict) else [(None, v)]
        for sub, a in items:
            if isinstance(a, np.ndarray) and a.dtype.kind in "fc" and a.size:
                bad = int(a.size - np.count_nonzero(np.isfinite(a)))
                if bad:
                    ext = K.WDS_EXT_PYD if sub is not None else K.WDS_EXT_NPY
                    inner = f" [{sub!r}]" if sub is not None else ""
                    raise FormatError(
                        f"{where} [{clip}]: key {k!r}{inner} (member '{clip}.{k}.{ext}') holds {bad} "
                        f"non-finite value(s) (NaN/inf) of {a.size}"
                    )


def validate_sample(sample: dict, *, where: str = "sample", rgb_encoded_ok: bool = True, finite: bool = False) -> str:
    """Check a raw sample against the released contract; return its domain.

    Args:
        sample: the flat dict of one clip (see `pwkit.data._keys`).
        where: what to name in error messages (a file, or file and member).
        rgb_encoded_ok: accept ``bytes`` (already JPEG-encoded) for ``*_initial_rgb``.
        finite: also require every floating-point array to be finite (`check_finite`); the
            readers and `check_integrity` ask for this.

    Returns:
        ``"droid"`` or ``"behavior"``.

    Raises:
        FormatError: a required key is missing or of the wrong kind.
        ShapeError: an array has the wrong dtype or shape, or T / N disagree between keys.
    """
    if not isinstance(sample, dict):
        raise FormatError(f"{where}: expected a dict of arrays, got {type(sample).__name__}")
    key = sample.get(K.KEY)
    if not isinstance(key, str) or not key:
        raise FormatError(f"{where}: missing or empty {K.KEY!r} (a non-empty str)")
    base_where, where = where, f"{where} [{key}]"
    if "." in key or "/" in key:
        raise FormatError(f"{where}: {K.KEY!r} {key!r} may not contain '.' or '/' (tar member naming)")
    domain = detect_domain(sample)
    cams = K.camera_names(sample)
    if not cams:
        raise FormatError(f"{where}: no camera_* keys (expected e.g. 'camera_0_initial_rgb')")
    clip_sizes: dict[str, int] = {}
    for cam in cams:
        cam_sizes: dict[str, int] = {}
        if domain == "droid":
            for mod, (dt, shape) in DROID_CAMERA_SPEC.items():
                k = f"{cam}_{mod}"
                if k not in sample:
                    raise FormatError(f"{where}: missing key {k!r} (no member '{key}.{k}.*')")
                _check_array(sample[k], k, dt, shape, cam_sizes, where)
            t = cam_sizes["T"]
            if clip_sizes.setdefault("T", t) != t:
                raise ShapeError(
                    f"{where}: key {cam}_{K.SCENE_FLOWS!r} has T = {t}, expected T = {clip_sizes['T']}"
                )
        else:
            for mod in K.BEHAVIOR_SCENE_KEYS:
                k = f"{cam}_{mod}"
                if k not in sample:
                    raise FormatError(f"{where}: missing key {k!r} (no member '{key}.{k}.*')")
                if not isinstance(sample[k], dict):
                    raise FormatError(f"{where}: key {k!r} must be a dict mesh -> array")
        for mod, (dt, shape) in IMAGE_SPEC.items():
            k = f"{cam}_{mod}"
            if k not in sample:
                raise FormatError(f"{where}: missing key {k!r} (no member '{key}.{k}.*')")
            if mod == K.INITIAL_RGB and isinstance(sample[k], (bytes, bytearray)) and rgb_encoded_ok:
                continue
            _check_array(sample[k], k, dt, shape, cam_sizes, where)
    if domain == "droid":
        for mod, (dt, shape) in DROID_CLIP_SPEC.items():
            if mod not in sample:
                raise FormatError(f"{where}: missing key {mod!r} (no member '{key}.{mod}.*')")
            _check_array(sample[mod], mod, dt, shape, clip_sizes, where)
        for cam in cams:
            n = sample[f"{cam}_{K.SCENE_NORMALS}"]
            if n.size and int(n.min()) < -127:
                raise ShapeError(f"{where}: key {cam}_{K.SCENE_NORMALS!r} holds -128; expected [-127, 127]")
    else:
        if K.JOINT_POSITIONS not in sample:
            raise FormatError(f"{where}: missing key {K.JOINT_POSITIONS!r} (no member '{key}.{K.JOINT_POSITIONS}.*')")
    if finite:
        check_finite(sample, where=base_where)
    return domain


def quantize_normals(normals: np.ndarray) -> np.ndarray:
    """Unit normals (..., 3) float to the stored int8 form ``round(n * 127)``, clipped to [-127, 127]."""
    n = np.asarray(normals, dtype=np.float32)
    return np.clip(np.rint(n * 127.0), -127, 127).astype(np.int8)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth (H, W) in metres to the stored uint16 millimetres (0 = invalid), truncating like the
    released writer. Raises ShapeError for depths beyond 65.535 m."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.size and (np.nanmax(d) > 65.535):
        raise ShapeError(f"depth_to_mm: depth up to {np.nanmax(d):.3f} m does not fit uint16 mm")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    return (d * 1000.0).astype(np.uint16)
