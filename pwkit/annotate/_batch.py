"""Dataset-scale annotation: episodes in parallel (local processes or Ray), and the shards.

:func:`iter_parallel` runs `pwkit.annotate._pipeline.run_batch_episode` for many episodes at
once and yields each status entry as it finishes; :func:`pwkit.annotate.annotate_batch` drives
it (``workers=N`` or ``ray_address=...``) and keeps the one batch format: ``<out>/<uuid>.h5``
(or ``wds/<uuid>/``), ``<out>/episodes/<uuid>.json`` and ``<out>/report.json``.

Crash safety: a worker writes an episode's output and then its status file, each atomically
(`pwkit._io.atomic_path`); the status file is what a re-run trusts. A batch killed at any
moment (the driver, a worker or the whole machine) therefore loses only the episodes then
running: they have no status file (or the one of an earlier run with other options) and are
annotated again; the temporaries a killed writer left are removed before an episode reruns.
A worker holds the episode's lock file (``episodes/.<uuid>.lock``, an ``flock``) while it works,
so a re-run started while a worker of the killed batch still finishes (Ray reaps a dead driver's
workers after a few seconds) waits for that episode and then skips it instead of interleaving
writes (``flock`` must work on the output's file system: local disks do, some NFS set-ups not).

- Local processes: a ``spawn`` process pool, each worker pinned to one thread. A worker that dies
  (killed, out of memory) breaks the pool: the episodes then in flight are retried once in a
  new pool and recorded ``failed`` ("worker died") when that dies too.
- Ray: one task per episode (``num_cpus=1``, retried once by Ray when its worker dies).
  ``"local"`` starts a local instance of ``workers`` CPUs (no dashboard) and stops it at the
  end; another address (``"auto"``, ``"host:port"``, ``"ray://host:10001"``) joins a running
  cluster. Every node must see the episodes and the output folder at the same paths (a shared
  file system) and have pwkit installed (``pip install 'pwkit[ray]'``).

:func:`write_annotated_shards` turns the finished episodes of an output folder into WebDataset
shards in the released layout (``train/``, ``test/``, ``metadata_rank0.json``) plus the
released split manifest ``wds_manifest.json`` (``wds_manifest.v1``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from pwkit.errors import ConfigError, FormatError, OptionalDependencyError

from ._pipeline import STATUS_DIR, AnnotateConfig, resume_key, run_batch_episode

LOCK_NAME = ".annotate.lock"
SHARDS_WRITER = "pwkit annotate"


@contextlib.contextmanager
def batch_lock(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Hold ``<out_dir>/.annotate.lock`` (an ``flock``) for one batch; released when the holder
    exits or is killed. Raises `ConfigError` when another batch holds it."""
    import fcntl

    path = Path(out_dir) / LOCK_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{out_dir}: another 'pwkit annotate' batch is writing here (it holds {path}); "
                              "wait for it or choose another --out") from None  # fmt: skip
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield path
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def _episode_task(
    episode_dir: str, out_dir: str, config: AnnotateConfig, output_format: str, resume: bool = True
) -> dict:
    """One episode in a worker: the status entry only (results stay on disk)."""
    return run_batch_episode(
        episode_dir, out_dir, config, output_format=output_format, progress=False, resume=resume
    )[0]


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"  # before torch / OpenCV load in this process
    os.environ.setdefault("MKL_NUM_THREADS", "1")


def _died(
    episode_dir: str, out_dir: str, config: AnnotateConfig, output_format: str, why: str
) -> dict:
    """The ``failed`` entry of an episode whose worker died; written as its status file too."""
    from ._pipeline import _episode_uuid, _write_json

    d = Path(episode_dir)
    uuid = _episode_uuid(d)
    rd = {
        "uuid": uuid,
        "path": str(d),
        "status": "failed",
        "error": f"worker died: {why}",
        "resume_key": resume_key(d, config, output_format),
    }
    _write_json(Path(out_dir) / STATUS_DIR / f"{uuid}.json", rd)
    return rd


def iter_parallel(
    episode_dirs: Sequence[str],
    out_dir: str,
    config: AnnotateConfig,
    *,
    output_format: str = "h5",
    workers: int = 2,
    ray_address: str | None = None,
    resume: bool = True,
) -> Iterator[tuple[str, dict, None]]:
    """Annotate episodes in parallel; yield ``(uuid, status entry, None)`` as each finishes.

    Args:
        episode_dirs: episode folders (each runs once; the caller removes duplicates).
        out_dir: the batch's output folder.
        config: the annotation options.
        output_format: ``"h5"`` or ``"wds"``.
        workers: local processes, or the CPUs of a ``"local"`` Ray instance.
        ray_address: None for local processes; else a Ray address (see module docstring).
        resume: skip an episode whose status says done by the time its worker takes it.

    Raises:
        OptionalDependencyError: ``ray_address`` given and Ray is not installed.
    """
    if not episode_dirs:
        return
    if ray_address is None:
        yield from _iter_processes(episode_dirs, out_dir, config, output_format, workers, resume)
    else:
        yield from _iter_ray(
            episode_dirs, out_dir, config, output_format, workers, ray_address, resume
        )


def _iter_processes(
    dirs, out_dir, config, output_format, workers, resume
) -> Iterator[tuple[str, dict, None]]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(reversed(dirs))  # pop() takes them in order
    deaths: dict[str, int] = {}
    window = 2 * workers
    while queue:
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker
        )
        pending: dict = {}
        broken = False
        try:
            while queue or pending:
                while queue and len(pending) < window and not broken:
                    d = queue.pop()
                    pending[
                        pool.submit(_episode_task, d, out_dir, config, output_format, resume)
                    ] = d
                if not pending:
                    break
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    d = pending.pop(f)
                    try:
                        rd = f.result()
                    except BrokenProcessPool as e:
                        broken = True
                        deaths[d] = deaths.get(d, 0) + 1
                        if deaths[d] < 2:
                            queue.append(d)  # retried once, in a new pool
                            continue
                        rd = _died(d, out_dir, config, output_format, f"{type(e).__name__}: {e}")
                    yield rd["uuid"], rd, None
                if broken and not pending:
                    break
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _import_ray():
    try:
        import ray
    except ImportError as e:
        raise OptionalDependencyError(
            "--ray / ray_address needs Ray: pip install 'pwkit[ray]'"
        ) from e
    return ray


def _iter_ray(
    dirs, out_dir, config, output_format, workers, address, resume
) -> Iterator[tuple[str, dict, None]]:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            try:
                ray.init(address=address, log_to_driver=False)
            except ConnectionError as e:
                raise ConfigError(f"--ray {address!r}: no Ray cluster reachable there ({e}); start one with "
                                  "'ray start --head' or pass 'local'") from e  # fmt: skip
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(_episode_task)
        slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
        window = 2 * slots
        queue = list(reversed(dirs))
        pending: dict = {}
        cfg_ref = ray.put(config)
        while queue or pending:
            while queue and len(pending) < window:
                d = queue.pop()
                pending[task.remote(d, out_dir, cfg_ref, output_format, resume)] = d
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                d = pending.pop(ref)
                try:
                    rd = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a worker that died twice (RayTaskError, WorkerCrashedError)
                    rd = _died(d, out_dir, config, output_format, f"{type(e).__name__}: {e}")
                yield rd["uuid"], rd, None
    finally:
        if started:
            ray.shutdown()


def _done_h5_files(out: Path, include_rejected: bool) -> list[tuple[str, Path]]:
    """``(uuid, h5 path)`` of each episode in ``out`` whose status is done (or rejected) with clips."""
    ok = ("done", "rejected") if include_rejected else ("done",)
    found = []
    for p in sorted((out / STATUS_DIR).glob("*.json")):
        if p.name.startswith("."):
            continue
        try:
            st = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise FormatError(
                f"{p}: unreadable episode status ({e}); re-run 'pwkit annotate' into {out}"
            ) from e
        if st.get("status") not in ok or not st.get("clips") or not st.get("h5"):
            continue
        h5 = Path(st["h5"])
        if h5.suffix != ".h5":
            raise ConfigError(f"{p}: episode written as WebDataset ({h5}); shards are made from H5 output "
                              "(annotate with --format h5)")  # fmt: skip
        if not h5.is_file():
            raise FormatError(
                f"{p}: says done, but its clips {h5} are missing; re-run 'pwkit annotate' into {out}"
            )
        found.append((st.get("uuid", p.stem), h5))
    return found


def _is_annotate_shards(path: Path) -> bool:
    try:
        return (
            json.loads((path / "wds_manifest.json").read_text()).get("pwkit", {}).get("writer")
            == SHARDS_WRITER
        )
    except (OSError, ValueError, AttributeError):
        return False


def write_annotated_shards(
    out_dir: str | os.PathLike,
    shard_dir: str | os.PathLike,
    *,
    manifest: str | os.PathLike | None = None,
    test_keys: Sequence[str] | None = None,
    samples_per_shard: int = 64,
    include_rejected: bool = False,
    domain: str = "droid",
) -> dict:
    """Turn the finished episodes of an annotation folder into released-layout WebDataset shards.

    Every episode whose status file (``<out_dir>/episodes/<uuid>.json``) says ``done`` (and
    ``rejected`` ones written with ``write_rejected`` when ``include_rejected``) contributes its
    clips, each exactly once: clips are sorted by ``__key__`` and split into ``train`` / ``test``
    by `pwkit.data.convert_h5_to_wds`. The folder is built beside ``shard_dir`` and swapped in
    whole; an existing ``shard_dir`` is replaced only when an earlier call wrote it.

    Args:
        out_dir: an annotation output folder (``--format h5``).
        shard_dir: the WDS root to write (``train/``, ``test/``, ``metadata_rank0.json``,
            ``wds_manifest.json``).
        manifest: a released split manifest (``wds_manifest.v1``) whose ``test_clip_keys`` (and
            ``include_clip_keys``) decide the split.
        test_keys: clip ids for the test split (instead of ``manifest``); default: none.
        samples_per_shard: clips per tar file.
        include_rejected: also take the clips of rejected episodes that were written.
        domain: the manifest's domain.

    Returns:
        The manifest written (``wds_manifest.v1`` plus a ``pwkit`` entry: writer, source folder,
        episodes and clip counts per split).

    Raises:
        ConfigError: ``shard_dir`` exists and was not written by this function, or the episodes
            were written as WebDataset.
        FormatError: a status file is unreadable or its clips are missing.
    """
    from pwkit.data import convert_h5_to_wds, load_manifest
    from pwkit.data._convert import MANIFEST_SCHEMA

    out, dst = Path(out_dir), Path(shard_dir)
    if dst.exists() and (not dst.is_dir() or (any(dst.iterdir()) and not _is_annotate_shards(dst))):
        raise ConfigError(f"{dst}: exists and was not written by write_annotated_shards / "
                          "'pwkit annotate --shards'; choose another folder")  # fmt: skip
    if dst.resolve() == out.resolve():
        raise ConfigError(
            f"{dst}: would overwrite the annotation folder {out}; choose another folder"
        )
    eps = _done_h5_files(out, include_rejected)
    given = load_manifest(manifest, domain=domain) if manifest is not None else None
    dst.parent.mkdir(parents=True, exist_ok=True)
    for stale in dst.parent.glob(f".{dst.name}.*.tmp"):  # what a killed earlier call left
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent))
    try:
        h5s = [h for _, h in eps]
        kw = (
            {"manifest": manifest} if manifest is not None else {"test_keys": list(test_keys or ())}
        )
        paths = convert_h5_to_wds(h5s, tmp, samples_per_shard=samples_per_shard, **kw)
        from pwkit.data import iter_wds_samples

        keys = {split: [s["__key__"] for s in iter_wds_samples(tmp, shards=ps, decode_rgb=False, validate=False)]
                for split, ps in paths.items()}  # fmt: skip
        every = sorted(k for ks in keys.values() for k in ks)
        m = {
            "schema_version": MANIFEST_SCHEMA,
            "domain": domain,
            "test_clip_keys": sorted(keys.get("test", [])),
            "include_clip_keys": every,
            "pwkit": {
                "writer": SHARDS_WRITER,
                "source": str(out.resolve()),
                "episodes": sorted(u for u, _ in eps),
                "clips": {s: len(k) for s, k in keys.items()},
                "split_manifest": str(manifest) if given is not None else None,
            },
        }
        from pwkit._io import atomic_write_json

        atomic_write_json(tmp / "wds_manifest.json", m, indent=1)
        old = None
        if dst.exists():
            old = dst.with_name(f".{dst.name}.old-{os.getpid()}.tmp")
            os.replace(dst, old)
        os.replace(tmp, dst)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return m


__all__ = ["batch_lock", "iter_parallel", "write_annotated_shards"]
