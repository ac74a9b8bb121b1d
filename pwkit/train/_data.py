"""Batches for training and evaluation from WebDataset shards (glue over ``pwkit.data``).

Conventions: raw samples come from ``pwkit.data.iter_wds_samples``, are prepared with
``pwkit.data.prepare_sample`` (train pipeline with the seed ``seed + epoch`` and per-rank
sample sharding, or the deterministic eval pipeline) and collated with ``pwkit.data.collate``.
Several data directories are mixed by interleaving their samples with fixed ratios. Prepared
eval samples can be cached in memory (the eval pipeline is deterministic).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from pwkit.errors import ConfigError

__all__ = ["WdsBatches", "collate_fn"]


def collate_fn():
    """``pwkit.data.collate`` (imported lazily, with a clear error while it is missing)."""
    try:
        from pwkit import data as _data

        return _data.collate
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"pwkit.data.collate is not available ({e}); the data layer provides it") from e


@dataclass
class WdsBatches:
    """A re-iterable source of collated batches (callable with the epoch for :meth:`Trainer.fit`).

    Args:
        data_dirs: WDS roots (one per domain mix entry).
        split: split directory inside each root ("train", "test", ...).
        domains: the model's domains (they select the feature layouts).
        batch_size: samples per batch (per process).
        train: use the training pipeline (augmentation, shuffling) instead of the eval one.
        seed: base seed.
        mix: sampling weight of each data dir (default: equal); samples are interleaved by a
            seeded draw per sample.
        rank, world_size: shard samples across processes (sample i goes to rank i % world_size).
        max_samples: stop each epoch after this many samples (per process).
        cache: keep prepared samples in memory after the first epoch (eval, or a fixed train set).
        drop_last: drop a final incomplete batch.
        pipeline_config: a ``pwkit.data.PipelineConfig`` (e.g. a smaller ``max_scene_points``).
    """

    data_dirs: Sequence[str | os.PathLike]
    split: str
    domains: Sequence[str]
    batch_size: int = 4
    train: bool = True
    seed: int = 0
    mix: Sequence[float] | None = None
    rank: int = 0
    world_size: int = 1
    max_samples: int | None = None
    cache: bool = False
    drop_last: bool = False
    shuffle_buffer: int = 64
    """Train without cache: samples pass through a seeded shuffle buffer of this size."""
    pipeline_config: object | None = None
    _cached: list | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size!r}")
        if not self.data_dirs:
            raise ConfigError("data_dirs must name at least one WDS directory")
        if self.mix is not None and len(self.mix) != len(self.data_dirs):
            raise ConfigError(f"mix has {len(self.mix)} weights for {len(self.data_dirs)} data dirs")

    def _raw(self, epoch: int) -> Iterator[dict]:
        from pwkit.data import iter_wds_samples

        its = [iter(iter_wds_samples(d, split=self.split)) for d in self.data_dirs]
        if len(its) == 1:
            yield from its[0]
            return
        w = np.asarray(self.mix if self.mix is not None else [1.0] * len(its), dtype=np.float64)
        rng = np.random.default_rng([self.seed, epoch, 7])
        alive = list(range(len(its)))
        while alive:
            p = w[alive] / w[alive].sum()
            k = alive[int(rng.choice(len(alive), p=p))]
            try:
                yield next(its[k])
            except StopIteration:
                alive.remove(k)

    def _prepared(self, epoch: int) -> Iterator[dict]:
        from pwkit.data import prepare_sample

        n = 0
        for i, raw in enumerate(self._raw(epoch)):
            if i % self.world_size != self.rank:
                continue
            if self.max_samples is not None and n >= self.max_samples:
                break
            kw = {} if self.pipeline_config is None else {"config": self.pipeline_config}
            seed = self.seed + epoch * 1000 + self.rank if self.train else self.seed
            yield prepare_sample(raw, train=self.train, seed=seed, domains=list(self.domains), **kw)
            n += 1

    def samples(self, epoch: int = 0) -> list[dict] | Iterator[dict]:
        if self.cache:
            if self._cached is None:
                self._cached = list(self._prepared(epoch))
            if self.train:
                order = np.random.default_rng([self.seed, epoch]).permutation(len(self._cached))
                return [self._cached[j] for j in order]
            return self._cached
        if self.train and self.shuffle_buffer > 1:
            return self._shuffled(self._prepared(epoch), epoch)
        return self._prepared(epoch)

    def _shuffled(self, it: Iterator[dict], epoch: int) -> Iterator[dict]:
        rng = np.random.default_rng([self.seed, epoch, self.rank, 11])
        buf: list[dict] = []
        for s in it:
            buf.append(s)
            if len(buf) >= self.shuffle_buffer:
                yield buf.pop(int(rng.integers(len(buf))))
        while buf:
            yield buf.pop(int(rng.integers(len(buf))))

    def __call__(self, epoch: int = 0) -> Iterator[Mapping]:
        collate = collate_fn()
        buf: list[dict] = []
        for s in self.samples(epoch):
            buf.append(s)
            if len(buf) == self.batch_size:
                yield collate(buf)
                buf = []
        if buf and not self.drop_last:
            yield collate(buf)

    def __iter__(self) -> Iterator[Mapping]:
        return self(0)
