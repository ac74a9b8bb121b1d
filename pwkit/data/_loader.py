"""A torch DataLoader over released WebDataset shards: read, prepare, collate, with workers.

Conventions: shards are split across (rank, worker) pairs by index (shard ``i`` goes to
``i % (world * workers)``); eval keeps the shard order and prepares deterministically; train
shuffles shards and samples through a buffer, with augmentation seeds derived from
``(seed, epoch, __key__)`` — call `WdsClipDataset.set_epoch` each epoch.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pwkit.errors import ConfigError

from . import _keys as K
from ._io_wds import iter_wds_samples, list_shards
from ._transforms import stable_seed

try:  # torch is a hard dependency of this module only
    from torch.utils.data import IterableDataset, get_worker_info
except ImportError as exc:  # pragma: no cover
    raise ImportError("pwkit.data loaders need torch") from exc


class WdsClipDataset(IterableDataset):
    """Iterable dataset of prepared samples from WDS shards.

    Args:
        paths: a WDS root, split directory, shard file, or a list of shards.
        train: training pipeline (shuffle + augmentation) or eval.
        seed: pipeline seed (the official ``args.seed + rank``).
        domains: model domains (see `prepare_sample`).
        split: with a WDS root, the split directory to read (``"train"`` / ``"test"``).
        shuffle_buffer: train only: samples held for shuffling.
        rank, world_size: distributed position (shards are split across ranks too).
        prepare_kwargs: extra keyword arguments of `prepare_sample` (e.g. ``config=``).
        raw: yield raw samples (no preprocessing).
        skip_errors: warn about and skip a sample that fails to decode or prepare (as the
            official loader's ``warn_and_continue``) instead of raising.
    """

    def __init__(
        self,
        paths: str | os.PathLike | Sequence[str | os.PathLike],
        *,
        train: bool,
        seed: int = 42,
        domains: Sequence[str] = ("droid",),
        split: str | None = None,
        shuffle_buffer: int = 64,
        rank: int = 0,
        world_size: int = 1,
        prepare_kwargs: dict[str, Any] | None = None,
        raw: bool = False,
        skip_errors: bool = False,
    ):
        super().__init__()
        if isinstance(paths, (str, os.PathLike)):
            self.shards = list_shards(paths, split=split)
        else:
            self.shards = [Path(p) for p in paths]
        if not self.shards:
            raise ConfigError(f"no .tar shards found under {paths!r}")
        if not 0 <= rank < world_size:
            raise ConfigError(f"rank must be in [0, world_size), got rank={rank!r}, world_size={world_size!r}")
        self.train, self.seed, self.domains = train, int(seed), list(domains)
        self.shuffle_buffer, self.rank, self.world_size = int(shuffle_buffer), rank, world_size
        self.prepare_kwargs = dict(prepare_kwargs or {})
        self.raw = raw
        self.skip_errors = skip_errors
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """New shard order and augmentations for the next pass (train)."""
        self.epoch = int(epoch)

    def _my_shards(self) -> list[Path]:
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        shards = list(self.shards)
        if self.train:
            np.random.default_rng([self.seed, self.epoch]).shuffle(shards)
        slot, slots = self.rank * nw + wid, self.world_size * nw
        return shards[slot::slots]

    def _prepare(self, s: dict) -> dict:
        from ._schema import validate_sample

        # validated here, not in the reader, so that skip_errors skips one bad clip, not its shard
        validate_sample(s, where=str(s.get("__url__", "shard")), finite=True)
        if self.raw:
            return s
        from ._pipeline import prepare_sample

        seed = self.seed if not self.train else stable_seed(self.seed, self.epoch, s[K.KEY])
        return prepare_sample(s, train=self.train, seed=seed, domains=self.domains, **self.prepare_kwargs)

    def _safe(self, s: dict) -> dict | None:
        if not self.skip_errors:
            return self._prepare(s)
        from pwkit.errors import PwkitError

        try:
            return self._prepare(s)
        except PwkitError as exc:
            import warnings

            warnings.warn(f"skipping sample {s.get('__key__')!r} of {s.get('__url__')}: {exc}", stacklevel=2)
            return None

    def _samples(self) -> Iterator[dict]:
        from pwkit.errors import FormatError

        for shard in self._my_shards():
            try:
                yield from iter_wds_samples(None, shards=[shard], validate=False)
            except FormatError as exc:
                if not self.skip_errors:
                    raise
                import warnings

                warnings.warn(f"skipping the rest of {shard}: {exc}", stacklevel=2)

    def __iter__(self) -> Iterator[dict]:
        it = self._samples()
        if not self.train or self.shuffle_buffer <= 1:
            for s in it:
                out = self._safe(s)
                if out is not None:
                    yield out
            return
        info = get_worker_info()
        rng = np.random.default_rng([self.seed, self.epoch, self.rank, info.id if info else 0])
        buf: list[dict] = []
        for s in it:
            buf.append(s)
            if len(buf) >= self.shuffle_buffer:
                out = self._safe(buf.pop(int(rng.integers(len(buf)))))
                if out is not None:
                    yield out
        rng.shuffle(buf)
        for s in buf:
            out = self._safe(s)
            if out is not None:
                yield out


def make_dataloader(
    paths: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    train: bool,
    batch_size: int = 8,
    num_workers: int = 2,
    seed: int = 42,
    domains: Sequence[str] = ("droid",),
    split: str | None = None,
    rank: int = 0,
    world_size: int = 1,
    pin_memory: bool = False,
    prepare_kwargs: dict[str, Any] | None = None,
    persistent_workers: bool | None = None,
    skip_errors: bool = False,
):
    """A `torch.utils.data.DataLoader` yielding collated batches (see `pwkit.data.collate`).

    Workers are capped at the number of shards of this rank (the official loader does the same).
    """
    from torch.utils.data import DataLoader

    from ._collate import collate

    ds = WdsClipDataset(
        paths, train=train, seed=seed, domains=domains, split=split, rank=rank, world_size=world_size,
        prepare_kwargs=prepare_kwargs, skip_errors=skip_errors,
    )  # fmt: skip
    per_rank = max(1, len(ds.shards[rank::world_size]))
    nw = max(0, min(int(num_workers), per_rank))
    return DataLoader(
        ds, batch_size=batch_size, collate_fn=collate, num_workers=nw, pin_memory=pin_memory,
        persistent_workers=(nw > 0) if persistent_workers is None else persistent_workers,
    )  # fmt: skip
