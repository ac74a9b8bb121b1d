"""Integrity check of WDS shards and H5 clip files: the first bad file, key and reason.

Conventions: a check reads every member, decodes it and validates each clip against the released
contract (`pwkit.data._schema`, NaN/inf included); pickled members are read with the data-only
unpickler (`pwkit.data._safe_pickle`), so checking a file from elsewhere never runs code from it;
for a WDS root it also compares the clip count with
``metadata_rank*.json``. It stops at the first problem.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from pwkit.errors import FormatError, PwkitError

from . import _keys as K
from ._io_h5 import iter_h5_clips
from ._io_wds import iter_wds_samples, list_shards, read_metadata
from ._schema import validate_sample


@dataclass(frozen=True)
class IntegrityReport:
    """Result of `check_integrity`."""

    ok: bool
    """True when nothing was wrong."""
    num_files: int = 0
    """Files checked (up to and including the bad one)."""
    num_samples: int = 0
    """Clips that passed."""
    file: str | None = None
    """The first bad file."""
    key: str | None = None
    """The clip ``__key__`` (or member) where it failed, if known."""
    reason: str | None = None
    """What was wrong."""
    keys: list[str] = field(default_factory=list, repr=False)
    """The ``__key__`` of every clip that passed."""

    def raise_if_bad(self) -> None:
        """Raise `FormatError` naming file, key and reason when not ``ok``."""
        if not self.ok:
            raise FormatError(f"{self.file}: clip {self.key!r}: {self.reason}")


def _files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or directory")
    out = list_shards(path) + sorted(path.rglob("*.h5")) + sorted(path.rglob("*.hdf5"))
    return [p for p in out if not p.name.startswith(".")]


def check_integrity(path: str | os.PathLike, *, check_metadata: bool = True) -> IntegrityReport:
    """Check every shard / H5 file under ``path`` and report the first problem.

    Args:
        path: a ``.tar`` shard, an ``.h5`` file, or a directory (a WDS root, a split
            directory, or a folder of H5 files).
        check_metadata: for a WDS root, compare the clip count per split with
            ``metadata_rank*.json``.

    Returns:
        An `IntegrityReport`; ``report.raise_if_bad()`` turns it into an exception.
    """
    root = Path(path)
    files = _files(root)
    if not files:
        return IntegrityReport(False, file=str(root), reason="no .tar or .h5 files found")
    keys: list[str] = []
    per_split: dict[str, int] = {}
    seen: set[str] = set()
    for n_files, f in enumerate(files, start=1):
        key = None
        try:
            it = iter_h5_clips(f, validate=False) if f.suffix in (".h5", ".hdf5") else iter_wds_samples(f, validate=False)
            for sample in it:
                key = sample.get(K.KEY)
                validate_sample(sample, where=str(f), rgb_encoded_ok=False, finite=True)
                if key in seen:
                    raise FormatError(f"duplicate {K.KEY} {key!r}")
                seen.add(key)
                keys.append(key)
                if f.suffix == ".tar":
                    split = f.parent.name
                    per_split[split] = per_split.get(split, 0) + 1
        except (PwkitError, OSError) as exc:
            reason = str(exc)
            if reason.startswith(str(f)):
                reason = reason[len(str(f)) :].lstrip(": ")
            return IntegrityReport(False, n_files, len(keys), str(f), key, reason, keys)
    if check_metadata and root.is_dir() and list(root.glob("metadata_rank*.json")):
        try:
            meta = read_metadata(root)
        except FormatError as exc:
            return IntegrityReport(False, len(files), len(keys), str(root), None, str(exc), keys)
        for split, n in per_split.items():
            if meta.get(split, 0) != n:
                return IntegrityReport(
                    False, len(files), len(keys), str(root / K.WDS_METADATA_PATTERN.format(rank="*")), None,
                    f"metadata says {meta.get(split, 0)} clips in split {split!r}, shards hold {n}", keys,
                )
    return IntegrityReport(True, len(files), len(keys), keys=keys)
