"""Expert-confidence voxel files: write, read, and turn into a per-point filter mask.

The release evaluates "filtered" metrics that ignore scene points an expert (uncertainty) model
was unsure about. The file, ``<data_dir>/<split>/expert_confidence-seed=<seed>.h5``, holds:

- file attrs ``seed`` (int), ``split`` (str) and ``dataset_dir`` (str);
- one group per sample key (a key with ``/`` nests groups), with a sub-group
  ``low_confidence_voxels`` of datasets ``t000`` .. ``t{T-1:03d}``: int32 (M_t, 3) world voxels
  ``floor(p_world / grid_size)``, unique and lexsorted (x, then y, then z);
- group attrs ``mask_version`` = 3, ``grid_size``, ``confidence_keep_frac``,
  ``confidence_threshold``, ``num_low_voxels``, ``num_scene_points``, ``aggregation`` =
  "per_timestep" and ``num_timesteps``.

Conventions: world = model-input coordinates minus ``__shift_amount__`` (the centering shift).
A point at step t is dropped if the voxel of its context position (``batch["scene_flows"][:, t]``,
which repeats t = 0) is in step t's set; the mask is also ANDed with ``scene_exists``. Simulation
domains are never filtered. A point is "low confidence" when it exists and its confidence is below
the (1 - keep_frac) quantile of the sample's existing confidences over all (t, n).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwkit._io import atomic_path
from pwkit.data import keys as K
from pwkit.errors import ConfigError, FormatError, ShapeError, UnknownNameError

__all__ = [
    "MASK_VERSION",
    "ConfidenceRecord",
    "ExpertConfidenceFile",
    "annotate_sample",
    "confidence_file_path",
    "scene_filter_mask",
    "voxelize_world_points",
    "write_expert_confidence",
]

MASK_VERSION = 3
VOXELS = "low_confidence_voxels"


def confidence_file_path(data_dir: str | os.PathLike, split: str, seed: int) -> Path:
    """``<data_dir>/<split>/expert_confidence-seed=<seed>.h5``."""
    return Path(data_dir) / str(split) / f"expert_confidence-seed={int(seed)}.h5"


def voxelize_world_points(points: np.ndarray, grid_size: float) -> np.ndarray:
    """Unique, lexsorted voxels of world points.

    Args:
        points: (N, 3) float, m, world frame.
        grid_size: voxel edge, m.

    Returns:
        (M, 3) int64 voxel indices ``floor(points / grid_size)``, sorted by x, then y, then z.
    """
    grid = float(grid_size)
    if not np.isfinite(grid) or grid <= 0:
        raise ConfigError(f"grid_size must be positive and finite, got {grid_size!r}")
    points = np.asarray(points)
    if points.size == 0:
        return np.empty((0, 3), dtype=np.int64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ShapeError(f"points must be (N, 3), got {points.shape}")
    vox = np.unique(np.floor(points / grid).astype(np.int64), axis=0)
    order = np.lexsort((vox[:, 2], vox[:, 1], vox[:, 0]))
    return vox[order]


@dataclass
class ConfidenceRecord:
    """Low-confidence voxels of one sample.

    Attributes:
        voxels: T arrays, each (M_t, 3) int32 world voxels.
        grid_size: voxel edge, m.
        confidence_keep_frac: fraction of predictions kept.
        confidence_threshold: the quantile the sample's confidences were cut at (NaN if none).
        num_scene_points: existing scene points of the sample.
    """

    voxels: list[np.ndarray]
    grid_size: float = 0.015
    confidence_keep_frac: float = 0.8
    confidence_threshold: float = float("nan")
    num_scene_points: int = 0
    attrs: dict = field(default_factory=dict)

    @property
    def num_timesteps(self) -> int:
        return len(self.voxels)

    @property
    def num_low_voxels(self) -> int:
        return int(sum(v.shape[0] for v in self.voxels))


def annotate_sample(
    confidence: np.ndarray,
    scene_flows: np.ndarray,
    shift: np.ndarray,
    exists: np.ndarray | None = None,
    *,
    keep_frac: float = 0.8,
    grid_size: float = 0.015,
) -> ConfidenceRecord:
    """The release's annotation rule for one sample.

    Args:
        confidence: (T, Ns) expert confidence in [0, 1] (padding may be included).
        scene_flows: (T, Ns, 3) m, model-input coordinates (context-masked: every t equals t = 0).
        shift: (3,) the sample's ``__shift_amount__``; world = coords - shift.
        exists: (T, Ns) bool, or None for all points.
        keep_frac: fraction of the sample's existing predictions to keep.
        grid_size: voxel edge, m.

    Returns:
        A :class:`ConfidenceRecord` whose step-t set holds the voxels of points with
        ``exists & conf < quantile(conf[exists], 1 - keep_frac)``.
    """
    conf = np.asarray(confidence)
    flows = np.asarray(scene_flows)
    if conf.ndim != 2 or flows.shape != conf.shape + (3,):
        raise ShapeError(f"confidence must be (T, Ns) and scene_flows (T, Ns, 3), got {conf.shape}, {flows.shape}")
    keep = float(np.clip(keep_frac, 0.0, 1.0))
    if exists is not None:
        exists = np.asarray(exists, dtype=bool)
        if exists.shape != conf.shape:
            raise ShapeError(f"exists must be {conf.shape}, got {exists.shape}")
        ns = int(exists.any(axis=0).sum())
    else:
        ns = conf.shape[1]
    conf = conf[:, :ns]
    flows = flows[:, :ns]
    valid = exists[:, :ns] if exists is not None else np.ones_like(conf, dtype=bool)
    if valid.any():
        thr = float(np.quantile(conf[valid], max(0.0, 1.0 - keep)))
        low = valid & (conf < thr)
    else:
        thr = float("nan")
        low = np.zeros_like(conf, dtype=bool)
    world = flows - np.asarray(shift).reshape(1, 1, 3)
    voxels = [
        voxelize_world_points(world[t][low[t]], grid_size).astype(np.int32)
        if low[t].any()
        else np.empty((0, 3), dtype=np.int32)
        for t in range(conf.shape[0])
    ]
    return ConfidenceRecord(
        voxels=voxels,
        grid_size=float(grid_size),
        confidence_keep_frac=keep,
        confidence_threshold=thr,
        num_scene_points=ns,
    )


def write_expert_confidence(
    path: str | os.PathLike,
    records: Mapping[str, ConfidenceRecord],
    *,
    seed: int,
    split: str,
    dataset_dir: str | os.PathLike = "",
) -> Path:
    """Write an expert-confidence file (replacing any existing one, atomically).

    Args:
        path: the .h5 file to write.
        records: sample key -> record.
        seed: the evaluation seed the file belongs to.
        split: the split name.
        dataset_dir: stored as the ``dataset_dir`` attribute.
    """
    import h5py

    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["seed"] = int(seed)
        f.attrs["dataset_dir"] = str(dataset_dir)
        f.attrs["split"] = str(split)
        for key, rec in records.items():
            grp = f
            for part in str(key).split("/"):
                grp = grp.require_group(part)
            vg = grp.create_group(VOXELS)
            for t, vox in enumerate(rec.voxels):
                vox = np.asarray(vox)
                if vox.ndim != 2 or vox.shape[1] != 3:
                    raise ShapeError(f"record {key!r} step {t}: voxels must be (M, 3), got {vox.shape}")
                kw = {"compression": "gzip"} if vox.shape[0] else {}
                vg.create_dataset(f"t{t:03d}", data=vox.astype(np.int32), dtype="i4", **kw)
            grp.attrs["mask_version"] = MASK_VERSION
            grp.attrs["grid_size"] = float(rec.grid_size)
            grp.attrs["confidence_keep_frac"] = float(rec.confidence_keep_frac)
            grp.attrs["confidence_threshold"] = float(rec.confidence_threshold)
            grp.attrs["num_low_voxels"] = rec.num_low_voxels
            grp.attrs["num_scene_points"] = int(rec.num_scene_points)
            grp.attrs["aggregation"] = "per_timestep"
            grp.attrs["num_timesteps"] = rec.num_timesteps
    return path


def _key_candidates(key: str) -> list[str]:
    out = [key]
    uuid, sep, clip = key.rpartition("-")
    if sep and uuid.endswith("_flows"):
        out.append(f"{uuid[: -len('_flows')]}-{clip}")
    return out


class ExpertConfidenceFile:
    """Read access to an expert-confidence file (a context manager).

    Args:
        path: the .h5 file.
        grid_size: the evaluation grid; each record's ``grid_size`` must match it.
        seed: when given, the file's ``seed`` attribute must match it.
    """

    def __init__(self, path: str | os.PathLike, *, grid_size: float = 0.015, seed: int | None = None) -> None:
        import h5py

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(
                f"expert-confidence file {str(self.path)!r} not found; create it with "
                "`pwkit eval --annotate-confidence` (or pwkit.train.write_expert_confidence)"
            )
        self.grid_size = float(grid_size)
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as e:
            raise FormatError(f"{str(self.path)!r} is not a readable HDF5 file: {e}") from e
        self.seed = int(self._f.attrs["seed"]) if "seed" in self._f.attrs else None
        self.split = str(self._f.attrs.get("split", ""))
        if seed is not None and self.seed is not None and self.seed != int(seed):
            self.close()
            raise ConfigError(f"{str(self.path)!r} has seed {self.seed!r}, expected {int(seed)!r}")
        self._cache: dict[str, list[np.ndarray]] = {}

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> ExpertConfidenceFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _group(self, key: str):
        for cand in _key_candidates(str(key)):
            grp = self._f
            for part in cand.split("/"):
                if part not in grp:
                    grp = None
                    break
                grp = grp[part]
            if grp is not None and VOXELS in grp:
                return grp
        return None

    def __contains__(self, key: str) -> bool:
        return self._group(key) is not None

    def record(self, key: str) -> ConfidenceRecord:
        """The stored record of ``key``.

        Raises:
            UnknownNameError: the key has no voxels in the file.
            FormatError: wrong mask version, grid size or missing steps.
        """
        import h5py

        grp = self._group(key)
        where = f"{str(self.path)!r} key {key!r}"
        if grp is None:
            raise UnknownNameError(f"{where}: no {VOXELS!r} group; regenerate the expert-confidence file")
        node = grp[VOXELS]
        if not isinstance(node, h5py.Group):
            raise FormatError(f"{where}: {VOXELS!r} must be a group of tNNN datasets")
        version = int(grp.attrs.get("mask_version", 0))
        if version != MASK_VERSION:
            raise FormatError(f"{where}: mask_version is {version}, expected {MASK_VERSION}")
        grid = float(grp.attrs.get("grid_size", float("nan")))
        if not np.isfinite(grid) or abs(grid - self.grid_size) > 1e-9:
            raise FormatError(f"{where}: grid_size is {grid!r}, expected {self.grid_size!r}")
        nt = int(grp.attrs.get("num_timesteps", len(node)))
        voxels = []
        for t in range(nt):
            name = f"t{t:03d}"
            if name not in node:
                raise FormatError(f"{where}: missing step dataset {name!r}")
            arr = node[name][()]
            if arr.ndim != 2 or (arr.size and arr.shape[1] != 3):
                raise FormatError(f"{where}/{name}: expected (M, 3) voxels, got {arr.shape}")
            voxels.append(arr.reshape(-1, 3))
        attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in grp.attrs.items()}
        return ConfidenceRecord(
            voxels=voxels,
            grid_size=grid,
            confidence_keep_frac=float(attrs.get("confidence_keep_frac", float("nan"))),
            confidence_threshold=float(attrs.get("confidence_threshold", float("nan"))),
            num_scene_points=int(attrs.get("num_scene_points", 0)),
            attrs=attrs,
        )

    def keys(self) -> list[str]:
        """Every sample key with voxels (nested groups joined with ``/``)."""
        out: list[str] = []

        def walk(grp, prefix):
            for name, child in grp.items():
                if name == VOXELS:
                    out.append(prefix.rstrip("/"))
                elif hasattr(child, "items"):
                    walk(child, prefix + name + "/")

        walk(self._f, "")
        return sorted(out)


def _as_void(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a.astype(np.int64, copy=False))
    return a.view(np.dtype((np.void, 24))).reshape(a.shape[:-1])


def _last_occurrence(v: np.ndarray) -> np.ndarray:
    """(N,) bool: True where no later entry of ``v`` equals this one."""
    n = v.shape[0]
    _, first_rev = np.unique(v[::-1], return_index=True)
    out = np.zeros(n, dtype=bool)
    out[n - 1 - first_rev] = True
    return out


def scene_filter_mask(
    batch: Mapping,
    files: ExpertConfidenceFile | Mapping[str, ExpertConfidenceFile] | None,
    *,
    grid_size: float = 0.015,
    sim_keywords: Sequence[str] = ("behavior",),
    missing: str = "raise",
    duplicates: str = "reference",
):
    """The (B, T, Ns) bool filter mask of a collated batch (True = keep).

    Args:
        batch: needs ``scene_flows`` (B, T, Ns, 3), ``__shift_amount__`` (B, 3), ``__key__`` and
            ``__domain__``; ``scene_exists`` is ANDed in when present.
        files: one file for every domain, or domain -> file. Domains without a file are not
            filtered.
        grid_size: voxel edge, m.
        sim_keywords: simulation domains are never filtered.
        missing: "raise" when a real-domain key has no record, or "keep" to leave it unfiltered.
        duplicates: "reference" reproduces the release exactly: at a step whose set has at least
            10 * Ns ** 0.145 voxels, a point whose voxel is shared with a later point (padding
            included) of the same step is dropped as well (the release calls numpy's membership
            test with assume_unique=True on non-unique points; numpy's sort-based path, taken for
            sets that large, then flags all but the last duplicate). "exact" drops only points
            whose voxel is in the set.

    Returns:
        torch.BoolTensor (B, T, Ns) on the device of ``scene_flows``.
    """
    import torch

    from pwkit.train._losses import is_sim_domain

    if missing not in ("raise", "keep"):
        raise ConfigError(f"missing must be 'raise' or 'keep', got {missing!r}")
    if duplicates not in ("reference", "exact"):
        raise ConfigError(f"duplicates must be 'reference' or 'exact', got {duplicates!r}")
    for k in (K.SCENE_FLOWS, K.SHIFT_AMOUNT, K.KEY, K.DOMAIN):
        if k not in batch:
            raise UnknownNameError(f"batch is missing {k!r}; needed to build scene_filter_mask")
    flows_t = batch[K.SCENE_FLOWS]
    B, T, Ns, _ = flows_t.shape
    flows = flows_t.detach().cpu().numpy()
    shift = np.asarray(batch[K.SHIFT_AMOUNT].detach().cpu().numpy() if hasattr(batch[K.SHIFT_AMOUNT], "detach") else batch[K.SHIFT_AMOUNT])
    mask = np.ones((B, T, Ns), dtype=bool)
    for b in range(B):
        dom = str(batch[K.DOMAIN][b])
        key = str(batch[K.KEY][b])
        if is_sim_domain(dom, sim_keywords):
            continue
        f = files.get(dom) if isinstance(files, Mapping) else files
        if f is None:
            continue
        if key not in f:
            if missing == "keep":
                continue
            raise UnknownNameError(f"{str(f.path)!r} has no low-confidence voxels for key {key!r} (domain {dom!r})")
        rec = f.record(key)
        if rec.num_timesteps != T:
            raise FormatError(f"{str(f.path)!r} key {key!r}: {rec.num_timesteps} steps, batch has {T}")
        coords = _as_void(np.floor((flows[b] - shift[b]) / float(grid_size)).astype(np.int64))
        for t in range(T):
            if rec.voxels[t].shape[0] == 0:
                continue
            bad = np.isin(coords[t], _as_void(rec.voxels[t]))
            if duplicates == "reference" and rec.voxels[t].shape[0] >= 10 * Ns**0.145:
                # The release's numpy membership test with assume_unique=True takes its sort-based
                # path for sets this large, and that path also flags every non-last duplicate.
                bad |= ~_last_occurrence(coords[t])
            mask[b, t] &= ~bad
    out = torch.from_numpy(mask).to(flows_t.device)
    if K.SCENE_EXISTS in batch and isinstance(batch[K.SCENE_EXISTS], torch.Tensor):
        ex = batch[K.SCENE_EXISTS]
        if ex.ndim == 4:
            ex = ex.squeeze(-1)
        out &= ex.to(out.device).bool()
    return out


def annotate_batches(
    predict,
    batches: Iterable[Mapping],
    *,
    keep_frac: float = 0.8,
    grid_size: float = 0.015,
    sim_keywords: Sequence[str] = ("behavior",),
) -> dict[str, ConfidenceRecord]:
    """Run an uncertainty model over batches and collect one record per real-domain sample.

    Args:
        predict: callable batch -> outputs dict with ``confidence`` (B, T, Ns).
        batches: collated batches (with ``scene_flows``, ``__shift_amount__``, ``__key__``,
            ``__domain__`` and ``scene_exists``).
    """
    import torch

    from pwkit.train._losses import is_sim_domain

    records: dict[str, ConfidenceRecord] = {}
    with torch.no_grad():
        for batch in batches:
            conf = predict(batch)["confidence"].detach().float().cpu().numpy()
            flows = batch[K.SCENE_FLOWS].detach().cpu().numpy()
            shift = batch[K.SHIFT_AMOUNT].detach().cpu().numpy()
            exists = batch[K.SCENE_EXISTS].detach().cpu().numpy().astype(bool) if K.SCENE_EXISTS in batch else None
            for b, key in enumerate(batch[K.KEY]):
                if is_sim_domain(str(batch[K.DOMAIN][b]), sim_keywords):
                    continue
                records[str(key)] = annotate_sample(
                    conf[b], flows[b], shift[b], None if exists is None else exists[b],
                    keep_frac=keep_frac, grid_size=grid_size,
                )
    return records
