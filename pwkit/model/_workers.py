"""Candidate groups of one prediction run at once: on worker processes (CPU default) or threads.

Conventions: a *group* is a slice of the candidates of one 10-step chunk, in the centred frame
of :meth:`pwkit.model.WorldModel.predict`. :class:`GroupPredictor` is the one function that puts
a group through the model; the thread pool calls it in this process, the process pool in worker
processes that got the predictor once, when they started (forked on Linux: see
:func:`_start_method`).

Why processes: measured on 2 idle cores (tiny sample model, 16 candidates x 11 steps x 2025
points a group, one torch thread each), a group takes 0.66 s alone, 0.74 s beside a second
*process* and 0.86-0.88 s per pair beside a second *thread*: the Python between the ops holds
the GIL, which the two threads then take turns on. Both backends run the same code with one
torch thread, so they return the same numbers.

Inputs and outputs travel as numpy arrays through the pool's pipes, not as shared-memory
tensors: no ``/dev/shm`` space is needed (Docker gives 64 MB by default). A forked worker
inherits the model; the pool is keyed to the model's parameter tensors and their in-place
version counters, so an optimizer step, a ``load_state_dict`` or new parameters start fresh
workers at the next prediction.

Known limitation of the forked workers: they inherit every file descriptor the process holds
when they start, so they keep open the pipes of any subprocess started before them. A program
whose subprocess exits on end-of-file of its stdin then hangs when it closes that subprocess:
seen with Playwright (its driver never exits; the browser test of the goal picker pins one
torch thread, hence one worker and no processes). Use ``PWKIT_WORKERS_BACKEND=thread`` (or
``workers_backend="thread"``) in such programs.
"""

from __future__ import annotations

import dataclasses
import warnings
import weakref
from typing import Any

import torch

from pwkit.data import keys as K
from pwkit.errors import ConfigError
from pwkit.model._inputs import robot_features, scene_features

#: Worker backends of :class:`WorkerPools`.
BACKENDS = ("process", "thread")


def collate_candidates(p0, colors, normals, rp, rn, go, cams, *, domain: str, num_grippers: int,
                       device: torch.device) -> dict[str, Any]:  # fmt: skip
    """The collated model batch of n candidates (centred frame): ``p0`` (n, Ns, 3) scene
    points, ``colors`` / ``normals`` (Ns, 3), ``rp`` / ``rn`` (n, T, Nr, 3) robot points and
    normals, ``go`` (n, T, G) gripper open, ``cams`` the camera dicts (or None)."""
    n, ns, _ = p0.shape
    t, nr = rp.shape[1], rp.shape[2]
    feats = scene_features(p0, colors[None], normals[None], rp, go, num_grippers=num_grippers)
    batch: dict[str, Any] = {
        K.SCENE_FLOWS: p0[:, None].expand(n, t, ns, 3),
        K.SCENE_FEATURES: feats,
        K.SCENE_EXISTS: torch.ones(n, t, ns, dtype=torch.bool),
        K.ROBOT_FLOWS: rp,
        K.ROBOT_FEATURES: robot_features(rp, rn, go, num_grippers=num_grippers),
        K.ROBOT_EXISTS: torch.ones(n, t, nr, dtype=torch.bool),
        K.DOMAIN: [domain] * n,
    }
    for i, cam in enumerate(cams or []):
        batch[K.model_camera_key(i, K.INITIAL_RGB)] = cam["rgb"][None]
        batch[K.model_camera_key(i, K.INITIAL_DEPTH)] = cam["depth"][None].float()
        batch[K.model_camera_key(i, K.INTRINSIC)] = cam["intrinsic"][None].float()
        batch[K.model_camera_key(i, K.EXTRINSIC)] = cam["extrinsic"][None].float()
        batch[f"cam{i}_exists"] = torch.ones(1, dtype=torch.bool)
    return {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


@dataclasses.dataclass
class GroupPredictor:
    """One group of candidates through the model: batch, scene token, PTv3, heads.

    Attributes: the :class:`PointWorldModel`, its domain, gripper count, device and autocast
    dtype (None: float32).
    """

    model: torch.nn.Module
    domain: str
    num_grippers: int
    device: torch.device
    dtype: torch.dtype | None = None

    def __call__(self, p0, colors, normals, rp, rn, go, camera_features, seed: int, grid_frame,
                 with_confidence: bool = True):
        """Centred inputs of one group -> (scene flows (n, T, Ns, 3) centred, confidence (n, T, Ns),
        log-variance (n, T, Ns)), float32 on the CPU. ``seed`` seeds the serialization shuffle.
        ``with_confidence=False`` skips the log-variance head: confidence and log-variance are None."""
        batch = collate_candidates(p0, colors, normals, rp, rn, go, None, domain=self.domain,
                                   num_grippers=self.num_grippers, device=self.device)
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        # grad mode is per thread: the caller's no_grad does not reach a pool's threads
        with torch.no_grad(), self._autocast():
            token = self.model.encode_scene(batch, camera_features=camera_features.to(self.device))
            out = self.model(batch, encoded_scene_feat0=token, generator=gen, grid_frame=grid_frame,
                             with_log_var=with_confidence)
        flows = out[K.SCENE_FLOWS].float().cpu()
        if not with_confidence:
            return flows, None, None
        return flows, out["confidence"].float().cpu(), out["log_var"][..., 0].float().cpu()

    def _autocast(self):
        if self.dtype in (torch.bfloat16, torch.float16):
            return torch.autocast(self.device.type, dtype=self.dtype)
        import contextlib

        return contextlib.nullcontext()


# ---------------------------------------------------------------------- worker-process side
_WORKER_PREDICTOR: GroupPredictor | None = None


def _init_worker(predictor: GroupPredictor) -> None:
    global _WORKER_PREDICTOR
    torch.set_num_threads(1)
    _WORKER_PREDICTOR = predictor


def _run_in_worker(args: tuple) -> tuple:
    return _to_numpy(_WORKER_PREDICTOR(*_to_torch(args)))


def _to_numpy(obj):
    """Tensors (in tuples / lists) -> numpy arrays, for plain pickling through a pipe."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().numpy()
    if isinstance(obj, (tuple, list)):
        return type(obj)(_to_numpy(o) for o in obj)
    return obj


def _to_torch(obj):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj)
    if isinstance(obj, (tuple, list)):
        return type(obj)(_to_torch(o) for o in obj)
    return obj


def _weights_key(model: torch.nn.Module) -> tuple:
    """Which tensors hold the weights and how often each was changed in place."""
    return tuple((id(t), t._version) for t in (*model.parameters(), *model.buffers()))


def _ready() -> bool:
    return _WORKER_PREDICTOR is not None


# ---------------------------------------------------------------------- parent side
def _start_method() -> str:
    """"fork" where the platform has it: a forked worker starts in milliseconds and does not
    re-run the user's ``__main__`` script (a spawned one imports it again, which runs an
    unguarded script's top level a second time); "spawn" elsewhere (macOS, Windows), where the
    script needs Python's ``if __name__ == "__main__":`` guard. The forked child sets one torch
    thread before any op, the recipe torch's DataLoader workers use."""
    import multiprocessing as mp
    import sys

    return "fork" if sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods() else "spawn"


_THREAD_POOLS: dict[int, Any] = {}


def thread_pool(workers: int):
    """A persistent pool of ``workers`` threads, each pinned to one torch thread."""
    if workers not in _THREAD_POOLS:
        from concurrent.futures import ThreadPoolExecutor

        _THREAD_POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="pwkit-predict",
                                                    initializer=torch.set_num_threads, initargs=(1,))
    return _THREAD_POOLS[workers]


class WorkerPools:
    """The worker pools of one :class:`~pwkit.model.WorldModel`: run groups, keep the processes.

    ``backend`` "process" (default): ``workers`` processes hold the predictor and stay up for the
    next prediction (started on first use: forked in milliseconds, spawned in about 3 s;
    :meth:`start` starts them ahead).
    If they cannot start or die, the pools warn once and fall back to threads. "thread": a
    thread pool in this process.
    """

    def __init__(self, backend: str = "process") -> None:
        if backend not in BACKENDS:
            raise ConfigError(f"workers backend {backend!r} unknown; choose from {BACKENDS}")
        self.backend = backend
        self._pool = None
        self._key = None
        self._finalizer = None

    def start(self, predictor: GroupPredictor, workers: int) -> None:
        """Start ``workers`` worker processes for ``predictor`` now (no-op for threads and GPUs)."""
        if self._uses_processes(predictor, workers):
            pool = self._process_pool(predictor, workers)
            try:
                for f in [pool.submit(_ready) for _ in range(workers)]:
                    f.result()
            except Exception as e:  # noqa: BLE001 (any start failure: the threads will do)
                self._fall_back(f"worker processes could not start ({e})")

    def run(self, predictor: GroupPredictor, workers: int, jobs: list[tuple]) -> list[tuple]:
        """``predictor(*job)`` for every job, ``workers`` at a time, results in job order."""
        if workers <= 1 or len(jobs) <= 1:
            return [predictor(*job) for job in jobs]
        workers = min(workers, len(jobs))
        if self._uses_processes(predictor, workers):
            from concurrent.futures.process import BrokenProcessPool

            pool = self._process_pool(predictor, workers)
            try:
                futures = [pool.submit(_run_in_worker, _to_numpy(job)) for job in jobs]
            except (OSError, RuntimeError) as e:  # a worker could not start (spawned: no main guard)
                self._fall_back(f"worker processes could not start ({e})")
            else:
                try:
                    return [_to_torch(f.result()) for f in futures]
                except BrokenProcessPool as e:
                    self._fall_back(f"a worker process died ({e})")
        pool = thread_pool(workers)
        return [f.result() for f in [pool.submit(predictor, *job) for job in jobs]]

    def _uses_processes(self, predictor: GroupPredictor, workers: int) -> bool:
        # a forked CUDA context is unusable: GPU models stay on threads
        return self.backend == "process" and workers > 1 and predictor.device.type == "cpu"

    def _process_pool(self, predictor: GroupPredictor, workers: int):
        key = (_weights_key(predictor.model), predictor.domain, predictor.dtype, predictor.device, workers)
        if self._pool is not None and self._key == key:
            return self._pool
        self.close()
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        method = _start_method()
        if method != "fork":  # a spawned worker gets the model pickled: torch shares its tensors
            import torch.multiprocessing  # noqa: F401  (registers the shared-memory reductions)
        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context(method), initializer=_init_worker,
                                   initargs=(predictor,))  # processes start at the first submit
        self._pool, self._key = pool, key
        self._finalizer = weakref.finalize(self, pool.shutdown, wait=False, cancel_futures=True)
        return pool

    def _fall_back(self, why: str) -> None:
        warnings.warn(f"pwkit predict: {why}; running candidate groups on threads instead", RuntimeWarning,
                      stacklevel=3)
        self.close()
        self.backend = "thread"

    def close(self) -> None:
        """Shut the worker processes down (the next prediction starts new ones)."""
        if self._finalizer is not None:
            self._finalizer()
        self._pool = self._key = self._finalizer = None


__all__ = ["BACKENDS", "GroupPredictor", "WorkerPools", "collate_candidates", "thread_pool"]
