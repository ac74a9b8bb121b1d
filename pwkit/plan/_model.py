"""The world model as planning dynamics: an adapter from :class:`pwkit.model._api.WorldModel`.

Conventions: as :mod:`pwkit.plan._dynamics`. The scene (points, colours, normals and the cameras
the featurizer needs) is fixed when the adapter is built; a rollout of B candidates is one
``WorldModel.predict`` call: one batched model call per 10-step chunk (on the CPU, in groups of
:data:`CPU_MAX_BATCH` candidates), each chunk starting from the previous chunk's predicted points.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from pwkit.errors import ShapeError
from pwkit.plan._dynamics import Dynamics

#: Candidates per model call on the CPU. Measured (tiny sample model, 1024 scene points, 256
#: candidates x 30 steps, 2 threads): all 256 in one call 39.6 s, groups of 64 27.2 s, of 32
#: 25.5 s: large packed batches fall out of cache. On a GPU every candidate goes in one call.
#: Speed only: the groups of one call share its voxel grid, so they predict what one call would.
CPU_MAX_BATCH = 32


class WorldModelDynamics(Dynamics):
    """PointWorld predictions for candidate joint trajectories.

    Args:
        model: a :class:`pwkit.model.WorldModel` (e.g. ``pwkit.load_model(path)``).
        observation: what ``model.predict`` accepts as an observation (camera dicts with ``rgb``,
            ``depth``, ``intrinsic``, ``extrinsic``, a prepared sample, or a ``SceneSet``).
        max_batch: candidates per model call (default: all of them on a GPU,
            :data:`CPU_MAX_BATCH` on the CPU).
        keep_near: (K, 3) world points (the clicked object points) whose neighbourhood the
            model's point set keeps when the scene is capped to the model's point budget.
        workers: candidate groups predicted at once, one thread each (default: the model's
            default, two on a CPU with two or more torch threads, see ``WorldModel.predict``).
        seed: seed of the model's serialization-order shuffles (PTv3 draws one per call), so
            that a plan is reproducible; None draws them from torch's global RNG.
    """

    chunk_steps = 10

    def __init__(self, model, observation: Any, *, max_batch: int | None = None, keep_near=None,
                 workers: int | None = None, seed: int | None = 0) -> None:  # fmt: skip
        self.model = model
        self.scene = model.scene_from_observation(observation, keep_near=keep_near)
        self.max_batch = max_batch
        self.workers = workers
        self.generator = None if seed is None else torch.Generator().manual_seed(int(seed))

    @property
    def points(self) -> torch.Tensor:
        """(N, 3) the scene points the model uses (plan with these)."""
        return self.scene.points

    def _check_points(self, points: torch.Tensor) -> None:
        ref = self.scene.points
        p = points if points.ndim == 2 else points[0]
        if p.shape != ref.shape or (points.ndim == 3 and not bool((points == points[:1]).all())):
            raise ShapeError("points: WorldModelDynamics predicts from its own scene points "
                             f"{tuple(ref.shape)} shared by every candidate; got {tuple(points.shape)}")  # fmt: skip

    def _max_batch(self, b: int) -> int:
        if self.max_batch:
            return self.max_batch
        on_gpu = torch.device(getattr(self.model, "device", "cpu")).type == "cuda"
        return b if on_gpu else min(b, CPU_MAX_BATCH)

    def predict_chunk(self, points, joints, state):
        self._check_points(points)
        scene = dataclasses.replace(self.scene, points=points[0].float())
        pred = self.model.predict(scene, joints, max_batch=self._max_batch(joints.shape[0]), workers=self.workers,
                                  generator=self.generator, with_confidence=False)
        return pred.flows, state

    def rollout(self, points, joints, *, state: Any = None) -> torch.Tensor:
        joints = torch.as_tensor(joints)
        if joints.ndim != 3:
            raise ShapeError(f"joints: expected shape (B, 1 + H, J), got {tuple(joints.shape)}")
        pts = torch.as_tensor(points, dtype=torch.float32)
        self._check_points(pts)
        pred = self.model.predict(self.scene, joints, max_batch=self._max_batch(joints.shape[0]),
                                  workers=self.workers, generator=self.generator, with_confidence=False)
        return pred.flows


__all__ = ["WorldModelDynamics"]
