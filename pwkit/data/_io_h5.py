"""H5 clip files in the released PointWorld layout.

Layout: one file per episode, named ``<uuid>.h5``, file attrs ``uuid`` and ``domain``; one group
per clip (the clip key; DROID uses ``"start:end"``) holding the clip-level datasets
(``joint_positions``, ``gripper_positions``, ``gripper_open``, ``gripper_pose``) and one
``camera_<name>`` group per camera with ``scene_*`` datasets, ``intrinsic``, ``extrinsic``,
``initial_depth`` (uint16 mm, gzip) and ``initial_rgb`` (a (1,) variable-length uint8 dataset of
JPEG bytes). Every dataset carries ``write_complete = True``. The WDS ``__key__`` of a clip is
``f"{uuid}-{clip_key}"``. The official integrity check and H5-to-WDS converter only consider
clip groups whose name contains ':' (the ``"start:end"`` convention), so name clips that way.

Safety: nothing is unpickled with the plain pickle module. Values outside the released layout
(scalars, nested lists) are written as JSON text datasets (attribute ``json = True``); datasets
marked ``pickled`` (written by earlier pwkit versions) are read with
`pwkit.data._safe_pickle.safe_loads`, which builds only plain data and raises `FormatError`
naming file, clip and dataset for anything else.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pwkit._io import atomic_path
from pwkit.errors import FormatError

from . import _keys as K
from ._io_wds import JPEG_QUALITY, decode_rgb_image, encode_rgb_jpeg
from ._safe_pickle import safe_dumps, safe_loads
from ._schema import validate_sample


def split_key(key: str, uuid: str | None = None) -> tuple[str, str]:
    """``__key__`` to ``(uuid, clip_key)``: strip ``uuid + "-"`` when given, else split at the last '-'."""
    if uuid and key.startswith(uuid + "-") and len(key) > len(uuid) + 1:
        return uuid, key[len(uuid) + 1 :]
    head, dash, tail = key.rpartition("-")
    if not dash or not head or not tail:
        raise FormatError(f"__key__ {key!r} is not of the form '<uuid>-<clip key>'")
    return head, tail


def _write_group(f, sample: dict, uuid: str, *, jpeg_quality: int) -> None:
    import h5py

    key = sample[K.KEY]
    _, clip_key = split_key(key, uuid)
    if clip_key in f:
        raise FormatError(f"clip {clip_key!r} written twice")
    g = f.create_group(clip_key)
    cams = K.camera_names(sample)
    cam_groups = {c: g.create_group(c) for c in cams}
    for k, v in sample.items():
        if k.startswith("__"):
            continue
        if k == K.CLIP_ATTRIBUTES and isinstance(v, dict):  # BEHAVIOR: attributes of the clip group
            for name, val in v.items():
                g.attrs[name] = val
            continue
        cam = next((c for c in cams if k.startswith(c + "_")), None)
        parent = cam_groups[cam] if cam else g
        name = k[len(cam) + 1 :] if cam else k
        if name == K.INITIAL_RGB:
            data = v if isinstance(v, (bytes, bytearray)) else encode_rgb_jpeg(v, quality=jpeg_quality)
            ds = parent.create_dataset(name, (1,), dtype=h5py.vlen_dtype(np.dtype(np.uint8)))
            ds[0] = np.frombuffer(bytes(data), dtype=np.uint8)
            ds.attrs["format"] = "jpeg"
            ds.attrs["quality"] = jpeg_quality
            ds.attrs["original_shape"] = (180, 320, 3) if isinstance(v, (bytes, bytearray)) else v.shape
        elif name == K.INITIAL_DEPTH:
            ds = parent.create_dataset(name, data=v, dtype=np.uint16, compression="gzip", compression_opts=4)
            ds.attrs["format"] = "uint16_mm"
            ds.attrs["scale"] = "millimeters"
        elif isinstance(v, np.ndarray):
            ds = parent.create_dataset(name, data=v)
        elif isinstance(v, dict):  # BEHAVIOR per-mesh payloads
            sub = parent.create_group(name)
            for mesh, arr in v.items():
                sub.create_dataset(str(mesh), data=np.asarray(arr)).attrs["write_complete"] = True
            continue
        elif isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v):
            ds = parent.create_dataset(name, data=np.array([s.encode() for s in v], dtype=object), dtype=h5py.string_dtype())
        else:
            try:
                text = json.dumps(v, allow_nan=True)
            except (TypeError, ValueError):
                text = None
            if text is not None:
                ds = parent.create_dataset(name, data=text, dtype=h5py.string_dtype())
                ds.attrs["json"] = True
            else:  # e.g. a list of arrays: a data-only pickle, as the released .pyd members
                ds = parent.create_dataset(name, data=np.void(safe_dumps(v, where=f"clip {key!r}: key {k!r}")))
                ds.attrs["pickled"] = True
        ds.attrs["write_complete"] = True
    g.attrs["clip_complete"] = True
    if K.JOINT_POSITIONS in sample:
        g.attrs["demo_length"] = int(np.asarray(sample[K.JOINT_POSITIONS]).shape[0])


def write_h5_clips(
    samples: Iterable[dict],
    path: str | os.PathLike,
    *,
    uuid: str | None = None,
    domain: str | None = None,
    jpeg_quality: int = JPEG_QUALITY,
) -> Path:
    """Write several clips of one episode into one H5 file (temp file, then rename).

    Args:
        samples: raw sample dicts; each ``__key__`` must be ``f"{uuid}-{clip_key}"``.
        path: the output ``.h5`` path; by the released convention ``<uuid>.h5``.
        uuid: the episode id (default: the file stem).
        domain: stored as a file attribute (default: detected from the first sample).
        jpeg_quality: JPEG quality of ``initial_rgb``.

    Returns:
        The path written.
    """
    import h5py

    path = Path(path)
    uuid = uuid or path.stem
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["uuid"] = uuid
        n = 0
        for i, s in enumerate(samples):
            d = validate_sample(s, where=f"write_h5 {path} sample #{i}")
            if "domain" not in f.attrs:
                f.attrs["domain"] = domain or d
            _write_group(f, s, uuid, jpeg_quality=jpeg_quality)
            n += 1
        f.attrs["episode_complete"] = True
        f.attrs["write_complete"] = True
        f.attrs["num_clips"] = n
    return path


def write_clip_h5(sample: dict, path: str | os.PathLike, *, uuid: str | None = None, jpeg_quality: int = JPEG_QUALITY) -> Path:
    """Write one clip to ``path`` in the released H5 layout (see module docstring).

    The episode uuid is the file stem when ``__key__`` starts with ``"<stem>-"``, else the part
    of ``__key__`` before its last '-'.
    """
    path = Path(path)
    if uuid is None and isinstance(sample, dict) and isinstance(sample.get(K.KEY), str):
        uuid = split_key(sample[K.KEY], path.stem)[0]
    return write_h5_clips([sample], path, uuid=uuid, jpeg_quality=jpeg_quality)


def _read_dataset(ds, where: str, decode_rgb: bool) -> Any:
    name = ds.name.rsplit("/", 1)[-1]
    try:
        if name == K.INITIAL_RGB:
            if ds.shape != (1,):
                raise FormatError(f"{where}: initial_rgb has shape {ds.shape}, expected (1,) of JPEG bytes")
            data = bytes(np.asarray(ds[0], dtype=np.uint8))
            return decode_rgb_image(data, where=where) if decode_rgb else data
        if ds.attrs.get("pickled", False):
            return safe_loads(ds[()].tobytes(), where=f"{where}: dataset marked 'pickled'")
        if ds.attrs.get("json", False):
            raw = ds[()]
            return json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
        if ds.dtype.kind == "O" or ds.dtype.kind == "S":
            return [x.decode() if isinstance(x, bytes) else str(x) for x in ds[()]]
        return ds[()]
    except FormatError:
        raise
    except Exception as exc:
        raise FormatError(f"{where}: unreadable dataset ({exc})") from exc


def _read_group(g, uuid: str, where: str, decode_rgb: bool) -> dict:
    import h5py

    clip_key = g.name.lstrip("/")
    sample: dict[str, Any] = {K.KEY: f"{uuid}-{clip_key}"}
    if any(a in g.attrs for a in K.BEHAVIOR_CLIP_ATTRIBUTE_KEYS if a != "clip_complete"):
        sample[K.CLIP_ATTRIBUTES] = {
            a: (g.attrs[a].item() if hasattr(g.attrs[a], "item") else g.attrs[a])
            for a in K.BEHAVIOR_CLIP_ATTRIBUTE_KEYS
            if a in g.attrs
        }
    for name, item in g.items():
        if isinstance(item, h5py.Group) and name.startswith(K.CAMERA_PREFIX):
            for mod, sub in item.items():
                w = f"{where}/{clip_key}/{name}/{mod}"
                if isinstance(sub, h5py.Group):
                    sample[f"{name}_{mod}"] = {m: _read_dataset(d, f"{w}/{m}", decode_rgb) for m, d in sub.items()}
                else:
                    sample[f"{name}_{mod}"] = _read_dataset(sub, w, decode_rgb)
        elif isinstance(item, h5py.Group):
            sample[name] = {m: _read_dataset(d, f"{where}/{clip_key}/{name}/{m}", decode_rgb) for m, d in item.items()}
        else:
            sample[name] = _read_dataset(item, f"{where}/{clip_key}/{name}", decode_rgb)
    return sample


def _open_h5(path: Path):
    import h5py

    try:
        return h5py.File(path, "r")
    except (OSError, ValueError) as exc:
        raise FormatError(f"{path}: not a readable H5 file ({exc})") from exc


def clip_keys_h5(path: str | os.PathLike) -> list[str]:
    """The clip group names in an H5 clip file, sorted."""
    path = Path(path)
    with _open_h5(path) as f:
        return sorted(k for k in f.keys())


def _checked(sample: dict, path: Path, decode_rgb: bool, validate: bool) -> dict:
    if validate:
        validate_sample(sample, where=str(path), rgb_encoded_ok=not decode_rgb, finite=True)
    return sample


def iter_h5_clips(path: str | os.PathLike, *, decode_rgb: bool = True, validate: bool = True) -> Iterator[dict]:
    """Yield every clip of an H5 file as a raw sample dict (arrays as stored, RGB decoded).

    With ``validate`` each clip is checked against the released contract (missing datasets,
    dtypes, shapes, NaN/inf) first; errors name the file, the clip key and the key.
    """
    path = Path(path)
    with _open_h5(path) as f:
        uuid = f.attrs.get("uuid", path.stem)
        uuid = uuid.decode() if isinstance(uuid, bytes) else str(uuid)
        for ck in sorted(f.keys()):
            yield _checked(_read_group(f[ck], uuid, str(path), decode_rgb), path, decode_rgb, validate)


def read_clip_h5(
    path: str | os.PathLike, *, clip_key: str | None = None, decode_rgb: bool = True, validate: bool = True
) -> dict:
    """Read one clip of an H5 file as the raw sample dict that `write_clip_h5` takes.

    Args:
        path: the ``.h5`` file.
        clip_key: the clip group; may be omitted when the file holds exactly one clip.
        decode_rgb: decode the JPEG to (180, 320, 3) uint8 RGB (else keep the bytes).
        validate: check the clip against the released contract (missing keys, NaN/inf, ...).

    Raises:
        FormatError: unreadable file, unknown or ambiguous clip, corrupt dataset, a clip that
            breaks the contract (ShapeError for dtypes / shapes).
    """
    path = Path(path)
    with _open_h5(path) as f:
        keys = sorted(f.keys())
        if clip_key is None:
            if len(keys) != 1:
                raise FormatError(f"{path}: holds {len(keys)} clips {keys[:5]}; pass clip_key=")
            clip_key = keys[0]
        if clip_key not in f:
            raise FormatError(f"{path}: no clip {clip_key!r}; clips are {keys[:10]}")
        uuid = f.attrs.get("uuid", path.stem)
        uuid = uuid.decode() if isinstance(uuid, bytes) else str(uuid)
        return _checked(_read_group(f[clip_key], uuid, str(path), decode_rgb), path, decode_rgb, validate)
