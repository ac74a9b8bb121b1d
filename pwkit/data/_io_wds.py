"""WebDataset shards in the released PointWorld layout: writing, reading, shard discovery.

Layout (as the released converter writes it): ``<root>/<split>/<split>-rank<RR>-<NNNNNN>.tar``,
plus ``<root>/metadata_rank<R>.json`` with ``{split: {"processed_count": n, ...}}``. Each clip
is a group of tar members ``<__key__>.<flat key>.<ext>``: arrays as ``np.save`` bytes (``.npy``),
the RGB image as JPEG (``camera_*_initial_rgb.jpg``), dicts and lists pickled (``.pyd``).
Note that the official loader skips shard files under 1 MiB.

Safety: ``.pyd`` / ``.pkl`` members are read with `pwkit.data._safe_pickle.safe_loads`, which
builds only plain containers, numbers, strings and numpy arrays and raises `FormatError` (naming
shard and member) for anything else, so a shard from elsewhere cannot run code. The writer keeps
``.pyd`` for dicts, lists and tuples (the released layout; only values that reader accepts) and
writes other plain values (str, int, float, bool, None) as ``.json``.
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pwkit._io import atomic_write, atomic_write_bytes
from pwkit.errors import ConfigError, FormatError

from . import _keys as K
from ._safe_pickle import safe_dumps, safe_loads
from ._schema import validate_sample

JPEG_QUALITY = 95


def encode_rgb_jpeg(rgb: np.ndarray, *, quality: int = JPEG_QUALITY) -> bytes:
    """RGB (H, W, 3) uint8 to JPEG bytes (OpenCV, as the released writer)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise FormatError("encode_rgb_jpeg: OpenCV failed to encode the image")
    return buf.tobytes()


def decode_rgb_image(data: bytes, *, where: str = "image") -> np.ndarray:
    """JPEG or PNG bytes to RGB (H, W, 3) uint8 (OpenCV decode, BGR to RGB, as the official code)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise FormatError(f"{where}: image bytes do not decode (corrupt or truncated JPEG)")
    return np.ascontiguousarray(img[..., ::-1])


def _npy_bytes(value: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, value, allow_pickle=False)
    return buf.getvalue()


def encode_sample(sample: dict, *, jpeg_quality: int = JPEG_QUALITY) -> dict[str, bytes]:
    """A raw sample to its WDS members ``{"<flat key>.<ext>": bytes}`` (``__key__`` excluded)."""
    out: dict[str, bytes] = {}
    for key, value in sample.items():
        if key.startswith("__"):
            continue
        if key.endswith("_" + K.INITIAL_RGB):
            data = value if isinstance(value, (bytes, bytearray)) else encode_rgb_jpeg(value, quality=jpeg_quality)
            out[f"{key}.{K.WDS_EXT_JPG}"] = bytes(data)
        elif isinstance(value, np.ndarray):
            out[f"{key}.{K.WDS_EXT_NPY}"] = _npy_bytes(value)
        elif isinstance(value, (dict, list, tuple)):  # the released layout pickles these (.pyd)
            where = f"sample {sample.get(K.KEY)!r}: key {key!r}"
            out[f"{key}.{K.WDS_EXT_PYD}"] = safe_dumps(value, where=where)
        elif value is None or isinstance(value, (str, int, float, bool)):  # no pickle where JSON does
            out[f"{key}.json"] = json.dumps(value, allow_nan=True).encode()
        else:
            raise FormatError(
                f"sample {sample.get(K.KEY)!r}: key {key!r} has unsupported type {type(value).__name__}"
            )
    return out


def decode_member(name: str, data: bytes, *, where: str, decode_rgb: bool = True) -> tuple[str, Any]:
    """One WDS member (``<flat key>.<ext>``, bytes) to ``(flat key, value)``."""
    key, _, ext = name.rpartition(".")
    if not key:
        return name, data
    if ext == K.WDS_EXT_NPY:
        try:
            return key, np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as exc:  # numpy raises ValueError / EOFError / others on bad bytes
            raise FormatError(f"{where}: member {name!r} is not a readable .npy ({exc})") from exc
    if ext in ("jpg", "jpeg", "png"):
        return key, decode_rgb_image(data, where=f"{where}: member {name!r}") if decode_rgb else data
    if ext in (K.WDS_EXT_PYD, "pkl", "pickle"):
        return key, safe_loads(data, where=f"{where}: member {name!r}")
    if ext in ("txt", "json", "cls"):
        try:
            text = data.decode("utf-8")
            return key, json.loads(text) if ext == "json" else text
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise FormatError(f"{where}: member {name!r} is not readable {ext} text ({exc})") from exc
    return name, data


def _write_tar(path: Path, members: list[tuple[str, bytes]]) -> None:
    with atomic_write(path, "wb") as f, tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            info.mode = 0o444
            info.mtime = 0
            info.uname = info.gname = "pwkit"
            tar.addfile(info, io.BytesIO(data))


def write_metadata(out_dir: str | os.PathLike, split: str, count: int, *, rank: int = 0, config: dict | None = None) -> Path:
    """Record ``count`` clips of ``split`` in ``<out_dir>/metadata_rank<rank>.json`` (merged with
    what is there; both ``train`` and ``test`` entries always exist). Written atomically."""
    path = Path(out_dir) / K.WDS_METADATA_PATTERN.format(rank=rank)
    meta: dict[str, Any] = {}
    if path.exists():
        try:
            meta = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise FormatError(f"{path}: existing metadata is not valid JSON ({exc})") from exc
    for s in K.WDS_SPLITS:
        meta.setdefault(s, {"processed_count": 0, "global_selected_count": 0, "worker_assigned_count": 0})
    meta[split] = {"processed_count": int(count), "global_selected_count": int(count), "worker_assigned_count": int(count)}
    cfg = dict(meta.get("config", {}))
    cfg.update(config or {})
    cfg.setdefault("writer", "pwkit")
    meta["config"] = cfg
    atomic_write_bytes(path, (json.dumps(meta, indent=2) + "\n").encode())
    return path


def write_wds_shards(
    samples: Iterable[dict],
    out_dir: str | os.PathLike,
    *,
    samples_per_shard: int = 64,
    rank: int = 0,
    split: str = "train",
    jpeg_quality: int = JPEG_QUALITY,
    warn_small: bool = True,
) -> list[Path]:
    """Write raw samples as WebDataset shards in the released layout.

    Args:
        samples: flat clip dicts keyed like the released shards (``__key__``,
            ``camera_{i}_scene_flows`` (T, N, 3) float16, ..., ``camera_{i}_initial_rgb``
            (180, 320, 3) uint8 RGB, ``gripper_pose`` (T, 7) wrist pose); validated, never cast.
        out_dir: the WDS root of one domain; shards go to ``<out_dir>/<split>/``.
        samples_per_shard: clips per tar file.
        rank: writer rank, part of the shard names and the metadata file name.
        split: ``"train"`` or ``"test"``.
        jpeg_quality: JPEG quality of the stored RGB (the released data use 95).
        warn_small: warn when a shard is under 1 MiB, which the official loader skips.

    Returns:
        The shard paths written, in order. Each is written to a temporary file and renamed;
        ``metadata_rank<rank>.json`` is updated last, also atomically.

    Raises:
        ConfigError: bad ``split`` / ``samples_per_shard`` / ``rank``.
        FormatError, ShapeError: a sample breaks the contract (the message names the key).
    """
    if split not in K.WDS_SPLITS:
        raise ConfigError(f"split {split!r} unknown; choose from {list(K.WDS_SPLITS)}")
    if samples_per_shard < 1:
        raise ConfigError(f"samples_per_shard must be >= 1, got {samples_per_shard!r}")
    if rank < 0:
        raise ConfigError(f"rank must be >= 0, got {rank!r}")
    root = Path(out_dir)
    split_dir = root / split
    paths: list[Path] = []
    members: list[tuple[str, bytes]] = []
    n_in_shard = 0
    count = 0
    seen: set[str] = set()

    def flush() -> None:
        nonlocal members, n_in_shard
        if not members:
            return
        path = split_dir / K.WDS_SHARD_PATTERN.format(split=split, rank=rank, index=len(paths))
        _write_tar(path, members)
        paths.append(path)
        members, n_in_shard = [], 0

    for i, sample in enumerate(samples):
        validate_sample(sample, where=f"write_wds_shards sample #{i}")
        key = sample[K.KEY]
        if key in seen:
            raise FormatError(f"write_wds_shards sample #{i}: duplicate {K.KEY} {key!r}")
        seen.add(key)
        for name, data in encode_sample(sample, jpeg_quality=jpeg_quality).items():
            members.append((f"{key}.{name}", data))
        n_in_shard += 1
        count += 1
        if n_in_shard >= samples_per_shard:
            flush()
    flush()
    write_metadata(root, split, count, rank=rank, config={"samples_per_shard": samples_per_shard})
    small = [p.name for p in paths if p.stat().st_size < K.WDS_MIN_SHARD_BYTES]
    if warn_small and small:
        import warnings

        warnings.warn(
            f"{len(small)} shard(s) under 1 MiB in {split_dir} (e.g. {small[0]}): pwkit reads them, but "
            "the official PointWorld loader skips shard files smaller than 1 MiB; raise samples_per_shard",
            stacklevel=2,
        )
    return paths


def list_shards(path_or_dir: str | os.PathLike, *, split: str | None = None) -> list[Path]:
    """Shard files under a WDS root (``<root>/<split>/*.tar``), a split dir, or one tar; sorted."""
    p = Path(path_or_dir)
    if p.is_file():
        return [p]
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such shard file or directory")
    if split is not None:
        if split not in K.WDS_SPLITS:
            raise ConfigError(f"split {split!r} unknown; choose from {list(K.WDS_SPLITS)}")
        p = p / split
    return sorted(q for q in p.rglob("*.tar") if not q.name.startswith("."))


def _iter_tar_groups(path: Path) -> Iterator[tuple[str, list[tuple[str, bytes]]]]:
    """Yield ``(sample key, [(member suffix, bytes), ...])`` for consecutive members of a tar."""
    try:
        tar = tarfile.open(path, mode="r:*")
    except (tarfile.TarError, OSError) as exc:
        raise FormatError(f"{path}: not a readable tar file ({exc})") from exc
    current: str | None = None
    group: list[tuple[str, bytes]] = []
    with tar:
        while True:
            try:
                info = tar.next()
            except (tarfile.TarError, OSError, EOFError) as exc:
                raise FormatError(f"{path}: truncated or corrupt tar after sample {current!r} ({exc})") from exc
            if info is None:
                break
            if not info.isfile():
                continue
            name = info.name.rsplit("/", 1)[-1]
            dirname = info.name[: -len(name)]
            key, dot, suffix = name.partition(".")
            if not dot:
                raise FormatError(f"{path}: member {info.name!r} has no '<key>.<field>.<ext>' form")
            key = dirname + key
            try:
                f = tar.extractfile(info)
                data = f.read() if f is not None else b""
            except (tarfile.TarError, OSError, EOFError) as exc:
                raise FormatError(f"{path}: member {info.name!r} truncated ({exc})") from exc
            if len(data) != info.size:
                raise FormatError(f"{path}: member {info.name!r} truncated ({len(data)} of {info.size} bytes)")
            if key != current:
                if current is not None:
                    yield current, group
                current, group = key, []
            group.append((suffix, data))
    if current is not None:
        yield current, group


def iter_wds_samples(
    path_or_dir: str | os.PathLike,
    *,
    split: str | None = None,
    decode_rgb: bool = True,
    shards: list[Path] | None = None,
    validate: bool = True,
) -> Iterator[dict]:
    """Iterate over the raw samples of a shard, a split directory or a WDS root.

    Arrays come back exactly as stored (float16 flows, int8 normals, uint16 depth); the RGB is
    decoded from JPEG to (180, 320, 3) uint8 RGB unless ``decode_rgb=False`` (then bytes).

    Args:
        path_or_dir: one ``.tar`` file, a split directory, or a WDS root.
        split: with a WDS root, read only ``<root>/<split>``.
        decode_rgb: decode JPEG images.
        shards: explicit shard list (overrides ``path_or_dir`` discovery).
        validate: check each clip against the released contract (missing members, dtypes,
            shapes, NaN/inf in float arrays) before yielding it.

    Yields:
        Flat sample dicts with ``__key__`` and ``__url__`` (the shard path) set.

    Raises:
        FormatError, ShapeError: a shard or member is corrupt or a clip breaks the contract; the
            message names the shard, the clip key and the member.
    """
    for shard in shards if shards is not None else list_shards(path_or_dir, split=split):
        for key, group in _iter_tar_groups(Path(shard)):
            sample: dict[str, Any] = {K.KEY: key, "__url__": str(shard)}
            for suffix, data in group:
                k, v = decode_member(suffix, data, where=f"{shard} [{key}]", decode_rgb=decode_rgb)
                sample[k] = v
            if validate:
                validate_sample(sample, where=str(shard), rgb_encoded_ok=not decode_rgb, finite=True)
            yield sample


def read_metadata(root: str | os.PathLike) -> dict[str, int]:
    """Total ``processed_count`` per split over all ``metadata_rank*.json`` under a WDS root."""
    totals: dict[str, int] = {}
    files = sorted(Path(root).glob("metadata_rank*.json"))
    if not files:
        raise FormatError(f"{root}: no metadata_rank*.json (expected next to the split directories)")
    for f in files:
        try:
            meta = json.loads(f.read_text())
        except json.JSONDecodeError as exc:
            raise FormatError(f"{f}: not valid JSON ({exc})") from exc
        for split, entry in meta.items():
            if isinstance(entry, dict) and "processed_count" in entry:
                totals[split] = totals.get(split, 0) + int(entry["processed_count"])
    return totals
