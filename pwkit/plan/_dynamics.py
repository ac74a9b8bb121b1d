"""The dynamics interface used by the planner, and a toy "points follow the gripper" dynamics.

Conventions: scene points (N, 3) or per candidate (B, N, 3), metres, world frame; candidate joint
trajectories (B, 1 + H, J) rad, frame 0 the current configuration; predicted flows
(B, 1 + H, N, 3) with ``flows[:, 0]`` the input points. A dynamics predicts ``chunk_steps`` steps
per call; :meth:`Dynamics.rollout` chains calls, each chunk starting from the previous chunk's
last predicted points (and whatever extra state the dynamics carries, e.g. a simulator state).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch

from pwkit.errors import ConfigError, ShapeError


class Dynamics(ABC):
    """Predicts scene point flows for a batch of candidate joint trajectories.

    Subclasses implement :meth:`predict_chunk`; the planner calls :meth:`rollout` once per
    iteration with every candidate in one batch (one ``predict_chunk`` call per chunk).
    """

    #: Steps predicted per call (PointWorld: 10).
    chunk_steps: int = 10

    def initial_state(self, batch: int) -> Any:
        """Extra state for the first chunk of ``batch`` candidates (None for point-only models)."""
        return None

    @abstractmethod
    def predict_chunk(self, points: torch.Tensor, joints: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any]:
        """One chunk.

        Args:
            points: (B, N, 3) current scene points per candidate, m.
            joints: (B, 1 + k, J) joints, frame 0 the configuration at ``points``; k <= chunk_steps.
            state: what :meth:`initial_state` or the previous chunk returned.

        Returns:
            ``(flows (B, 1 + k, N, 3), state)`` with ``flows[:, 0] == points``.
        """

    def rollout(self, points, joints, *, state: Any = None) -> torch.Tensor:
        """Predict (B, 1 + H, N, 3) for joints (B, 1 + H, J), in chunks of ``chunk_steps``."""
        joints = torch.as_tensor(joints)
        if joints.ndim != 3 or joints.shape[1] < 2:
            raise ShapeError(f"joints: expected shape (B, 1 + H, J) with H >= 1, got {tuple(joints.shape)}")
        b, t1 = joints.shape[:2]
        pts = torch.as_tensor(points, dtype=torch.float32)
        if pts.ndim == 2:
            pts = pts.expand(b, *pts.shape)
        if pts.ndim != 3 or pts.shape[0] != b or pts.shape[-1] != 3:
            raise ShapeError(f"points: expected (N, 3) or ({b}, N, 3), got {tuple(pts.shape)}")
        if state is None:
            state = self.initial_state(b)
        out = [pts[:, None]]
        cur = pts
        c = int(self.chunk_steps)
        for s in range(0, t1 - 1, c):
            q = joints[:, s : min(s + c, t1 - 1) + 1]
            flows, state = self.predict_chunk(cur, q, state)
            out.append(flows[:, 1:])
            cur = flows[:, -1]
        return torch.cat(out, 1)


class FollowGripperDynamics(Dynamics):
    """Toy dynamics: a point within ``radius`` of the end effector moves with it.

    At each step, every point closer than ``radius`` to the end-effector position of the
    previous step is displaced by the end effector's translation over the step; other points stay.
    Markov in (points, joints), hence chunk-consistent: any chunking gives the same rollout.

    Args:
        radius: capture radius, m.
        ik: the :class:`pwkit.robot.IKSolver` whose end effector drives the points (default one).
        chunk_steps: steps per call.
    """

    def __init__(self, *, radius: float = 0.04, ik=None, chunk_steps: int = 10) -> None:
        if not radius > 0:
            raise ConfigError(f"radius: expected > 0 m, got {radius!r}")
        if chunk_steps < 1:
            raise ConfigError(f"chunk_steps: expected >= 1, got {chunk_steps!r}")
        if ik is None:
            from pwkit.robot import IKSolver

            ik = IKSolver()
        self.radius, self.ik, self.chunk_steps = float(radius), ik, int(chunk_steps)

    def predict_chunk(self, points, joints, state):
        ee = self.ik.fk(joints)[..., :3, 3].to(points.dtype)  # (B, 1 + k, 3)
        out = [points]
        cur = points
        for t in range(1, ee.shape[1]):
            near = (cur - ee[:, t - 1, None]).norm(dim=-1, keepdim=True) < self.radius
            cur = cur + near * (ee[:, t] - ee[:, t - 1])[:, None]
            out.append(cur)
        return torch.stack(out, 1), state


def as_generator(rng: np.random.Generator | int | None) -> np.random.Generator:
    """Normalise a seed / generator argument once."""
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


__all__ = ["Dynamics", "FollowGripperDynamics", "as_generator"]
