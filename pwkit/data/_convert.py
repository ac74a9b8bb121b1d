"""H5 clip files to WebDataset shards, split into train / test by a manifest (released layout).

Conventions: JPEG images pass through unchanged (no re-encoding); clips are sorted by their
``__key__``; a clip is "test" when its key is in the manifest's ``test_clip_keys`` (the released
``wds_manifest.v1`` JSON: ``{"schema_version", "domain", "test_clip_keys", ["include_clip_keys"]}``),
else "train". Ranks split the sorted clips round-robin, as the released converter does.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from pwkit.errors import ConfigError, FormatError

from . import _keys as K
from ._io_h5 import iter_h5_clips
from ._io_wds import write_wds_shards

MANIFEST_SCHEMA = "wds_manifest.v1"


def load_manifest(path: str | os.PathLike, *, domain: str | None = None) -> dict:
    """Read a released split manifest (``wds_manifest.v1``), checking its schema and domain."""
    p = Path(path)
    try:
        m = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FormatError(f"{p}: unreadable manifest ({exc})") from exc
    if m.get("schema_version") != MANIFEST_SCHEMA:
        raise FormatError(f"{p}: schema_version {m.get('schema_version')!r}, expected {MANIFEST_SCHEMA!r}")
    if domain is not None and m.get("domain") != domain:
        raise FormatError(f"{p}: manifest domain {m.get('domain')!r}, expected {domain!r}")
    if not isinstance(m.get("test_clip_keys"), list):
        raise FormatError(f"{p}: 'test_clip_keys' must be a list of clip ids")
    return m


def convert_h5_to_wds(
    h5_files: Iterable[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    test_keys: Sequence[str] | None = None,
    manifest: str | os.PathLike | None = None,
    samples_per_shard: int = 64,
    rank: int = 0,
    world_size: int = 1,
) -> dict[str, list[Path]]:
    """Convert H5 clip files into ``<out_dir>/{train,test}/*.tar`` and ``metadata_rank<rank>.json``.

    Args:
        h5_files: released (or `write_clip_h5`) H5 files.
        out_dir: the WDS root to create.
        test_keys: clip ids for the test split (alternative to ``manifest``).
        manifest: a released split manifest; with ``include_clip_keys`` only those are kept.
        samples_per_shard: clips per shard.
        rank, world_size: this converter's share of the sorted clips (``i % world_size == rank``).

    Returns:
        ``{"train": [shards], "test": [shards]}``.
    """
    if manifest is not None and test_keys is not None:
        raise ConfigError("pass either test_keys or manifest, not both")
    include = None
    if manifest is not None:
        m = load_manifest(manifest)
        test = set(m["test_clip_keys"])
        include = set(m["include_clip_keys"]) if m.get("include_clip_keys") is not None else None
    else:
        test = set(test_keys or ())
    if not 0 <= rank < world_size:
        raise ConfigError(f"rank must be in [0, world_size), got {rank!r} of {world_size!r}")
    index: list[tuple[str, Path]] = []
    for f in h5_files:
        for s in iter_h5_clips(f, decode_rgb=False):
            index.append((s[K.KEY], Path(f)))
    keys = [k for k, _ in index]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})[:3]
        raise FormatError(f"duplicate clip ids across the H5 files: {dup}")
    if include is not None:
        index = [(k, f) for k, f in index if k in include]
    index.sort()
    mine = [kf for i, kf in enumerate(index) if i % world_size == rank]

    def clips(split: str):
        by_file: dict[Path, set[str]] = {}
        for k, f in mine:
            if (k in test) == (split == "test"):
                by_file.setdefault(f, set()).add(k)
        for f in sorted(by_file):
            for s in iter_h5_clips(f, decode_rgb=False):
                if s[K.KEY] in by_file[f]:
                    yield s

    return {
        split: write_wds_shards(clips(split), out_dir, samples_per_shard=samples_per_shard, rank=rank, split=split,
                                warn_small=False)  # fmt: skip
        for split in K.WDS_SPLITS
    }
