"""MPPI over end-effector pose targets and the gripper, rolled out through any :class:`Dynamics`.

Conventions: actions ``u`` (H, 7) in normalised units over steps t = 1..H: position offset
``u[:3] * pos_scale`` m and rotation offset ``u[3:6] * rot_scale`` rad (rotation vector, world
frame) of the end-effector target from the plan's start pose, and a finger offset
``u[6] * grip_scale`` rad from the start finger joint. So ``T_t = (R_exp(r_t) R_0, p_0 + d_t)``.
The nominal starts at zero (stay put). Each iteration draws ``num_samples`` candidates (the first
is the nominal itself) as nominal + spline noise with the scheduled scale, solves batched IK from
the nominal's joints, rolls every candidate through the dynamics in one batch per chunk, scores
them, and updates ``nominal <- ema * sum_i w_i u_i + (1 - ema) * nominal`` with
``w = softmax(-J' / temperature)``, ``J' = (J - min J) / (median J - min J)`` (or the max).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from pwkit.errors import ConfigError, ShapeError
from pwkit.geometry import so3_exp, so3_log
from pwkit.plan._costs import CostWeights, PointGoal, total_cost
from pwkit.plan._dynamics import Dynamics
from pwkit.plan._spline import SplineNoise, noise_schedule
from pwkit.robot import FINGER_CLOSED


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings; the defaults are the paper's."""

    num_samples: int = 256
    """Candidates per iteration (all go through the dynamics as one batch)."""
    num_iterations: int = 20
    """Iterations per plan."""
    horizon: int = 30
    """Planned steps (rolled out in chunks of the dynamics' ``chunk_steps``)."""
    num_knots: int = 4
    """Spline knots of the perturbations (the first, at t = 0, pinned to zero)."""
    noise_start: float = 0.5
    """Noise scale of the first iteration, normalised units."""
    noise_end: float = 0.05
    """Noise scale of the last iteration."""
    noise_schedule: Literal["geometric", "linear"] = "geometric"
    """How the scale decays between the two."""
    temperature: float = 0.05
    """beta of the weights exp(-J' / beta) on normalised costs J' (see ``normalize``)."""
    normalize: Literal["median", "minmax"] = "median"
    """Cost normalisation before the weights: ``J' = (J - min) / (s - min)`` with s the median
    (robust: a few very bad samples do not flatten the weights of the rest) or the maximum."""
    ema: float = 0.9
    """Weight of the new weighted mean in the nominal update."""
    pos_scale: float = 0.1
    """Metres per normalised unit of position."""
    rot_scale: float = 0.3
    """Radians per normalised unit of rotation."""
    grip_scale: float = FINGER_CLOSED
    """Finger-joint radians per normalised unit (default: open to closed)."""
    action_mask: tuple[bool, ...] = (True,) * 7
    """Which of (x, y, z, rx, ry, rz, gripper) are planned; masked ones stay at the nominal."""
    ik_iters: int = 3
    """DLS iterations per candidate, warm-started from the nominal's joints."""
    nominal_ik_iters: int = 30
    """DLS iterations for the nominal after each update."""
    weights: CostWeights = field(default_factory=CostWeights)
    """Cost weights."""
    seed: int = 0
    """Seed of the noise (a plan call may pass its own)."""
    keep_candidates: int = 0
    """How many candidates of the last iteration to keep in the result (for viewing)."""
    step_dt: float = 0.1
    """Seconds per planned step (PointWorld: 0.1 s)."""
    max_joint_speed: tuple[float, ...] | None = None
    """Arm joint speeds (rad/s, one per arm joint) the executor accepts; candidates faster than
    this pay ``weights.speed`` per rad/s of excess (e.g. :func:`pwkit.control.plan_speed_limits`).
    None: no speed term."""

    def __post_init__(self) -> None:
        for name in ("num_samples", "num_iterations", "horizon", "ik_iters"):
            if getattr(self, name) < 1:
                raise ConfigError(f"MPPIConfig.{name}: expected >= 1, got {getattr(self, name)!r}")
        if not 0 < self.ema <= 1:
            raise ConfigError(f"MPPIConfig.ema: expected in (0, 1], got {self.ema!r}")
        if not self.temperature > 0:
            raise ConfigError(f"MPPIConfig.temperature: expected > 0, got {self.temperature!r}")
        if self.normalize not in ("median", "minmax"):
            raise ConfigError(f"MPPIConfig.normalize: expected 'median' or 'minmax', got {self.normalize!r}")
        if len(self.action_mask) != 7:
            raise ConfigError(f"MPPIConfig.action_mask: expected 7 flags (x, y, z, rx, ry, rz, gripper), "
                              f"got {self.action_mask!r}")  # fmt: skip
        noise_schedule(self.num_iterations, self.noise_start, self.noise_end, self.noise_schedule)
        if not self.step_dt > 0:
            raise ConfigError(f"MPPIConfig.step_dt: expected > 0 s, got {self.step_dt!r}")
        if self.max_joint_speed is not None and not all(v > 0 for v in self.max_joint_speed):
            raise ConfigError(f"MPPIConfig.max_joint_speed: expected positive rad/s, got {self.max_joint_speed!r}")


@dataclass
class PlanResult:
    """A plan (torch tensors on the CPU).

    Attributes:
        u: (H, 7) the nominal actions, normalised units.
        T_ee: (1 + H, 4, 4) end-effector targets, step 0 the start pose.
        joints: (1 + H, J) joint trajectory, step 0 the start configuration; execute ``joints[1:]``.
        flows: (1 + H, N, 3) the dynamics' prediction for the plan.
        cost: total cost of the plan; terms: its unweighted terms.
        reachable: (H,) whether IK met its tolerance at each step.
        history: per iteration ``{"sigma", "cost_min", "cost_mean", "cost_nominal", "seconds"}``.
        candidates: the last iteration's first ``keep_candidates`` samples: ``flows``
            (K, 1 + H, N, 3), ``ee`` (K, 1 + H, 3), ``cost`` (K,), ``weight`` (K,).
        seconds: wall time of the plan.
    """

    u: torch.Tensor
    T_ee: torch.Tensor
    joints: torch.Tensor
    flows: torch.Tensor
    cost: float
    terms: dict[str, float]
    reachable: torch.Tensor
    history: list[dict[str, float]]
    candidates: dict[str, torch.Tensor] = field(default_factory=dict)
    seconds: float = 0.0


class MPPIPlanner:
    """Plans end-effector motions that move goal points of the scene to their goals.

    Args:
        dynamics: any :class:`Dynamics` (toy, simulator oracle, world model).
        config: :class:`MPPIConfig`.
        ik: an :class:`pwkit.robot.IKSolver` (default: the DROID tool frame).
    """

    def __init__(self, dynamics: Dynamics, config: MPPIConfig | None = None, *, ik=None) -> None:
        if not isinstance(dynamics, Dynamics):
            raise ConfigError(f"dynamics: expected a pwkit.plan.Dynamics, got {type(dynamics).__name__}")
        self.dynamics = dynamics
        self.config = config or MPPIConfig()
        if ik is None:
            from pwkit.robot import IKSolver

            ik = IKSolver()
        self.ik = ik
        c = self.config
        self.noise = SplineNoise(c.horizon, 7, num_knots=c.num_knots)
        self.scale = torch.tensor([c.pos_scale] * 3 + [c.rot_scale] * 3 + [c.grip_scale], dtype=torch.float64)
        self.mask = torch.tensor(c.action_mask, dtype=torch.float64)
        lo, hi = self.ik.embodiment.joint_limits
        self.finger_range = (float(lo[-1]), float(hi[-1]))

    # ------------------------------------------------------------------------- actions
    def targets(self, u: torch.Tensor, T0: torch.Tensor, f0: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions (..., H, 7) -> end-effector poses (..., 1 + H, 4, 4) and fingers (..., 1 + H)."""
        u = u.to(torch.float64)
        lead = u.shape[:-2]
        T = torch.zeros(*lead, u.shape[-2] + 1, 4, 4, dtype=torch.float64)
        T[..., 0, :, :] = T0
        T[..., 1:, :3, :3] = so3_exp(u[..., 3:6] * self.scale[3:6]) @ T0[:3, :3]
        T[..., 1:, :3, 3] = T0[:3, 3] + u[..., :3] * self.scale[:3]
        T[..., 1:, 3, 3] = 1.0
        f = torch.empty(*lead, u.shape[-2] + 1, dtype=torch.float64)
        f[..., 0] = f0
        f[..., 1:] = (f0 + u[..., 6] * self.scale[6]).clamp(*self.finger_range)
        return T, f

    def actions_from_targets(self, T: torch.Tensor, f: torch.Tensor, T0: torch.Tensor, f0: float) -> torch.Tensor:
        """Inverse of :meth:`targets`: poses (H, 4, 4) and fingers (H,) -> actions (H, 7)."""
        T = T.to(torch.float64)
        u = torch.zeros(T.shape[0], 7, dtype=torch.float64)
        u[:, :3] = (T[:, :3, 3] - T0[:3, 3]) / self.scale[:3]
        u[:, 3:6] = so3_log(T[:, :3, :3] @ T0[:3, :3].T) / self.scale[3:6]
        u[:, 6] = (f.to(torch.float64) - f0) / self.scale[6]
        return u * self.mask

    def shift(self, previous: PlanResult, steps: int, T0: torch.Tensor, f0: float) -> torch.Tensor:
        """Warm start: the previous plan's targets after ``steps`` executed steps, re-expressed
        from the new start pose ``T0`` / finger ``f0``, the tail held at the last target."""
        H = self.config.horizon
        Tp, fp = previous.T_ee[1:], previous.joints[1:, -1]
        idx = torch.clamp(torch.arange(steps, steps + H), max=Tp.shape[0] - 1)
        return self.actions_from_targets(Tp[idx], fp[idx], T0, f0)

    # ------------------------------------------------------------------------- evaluation
    def _evaluate(self, points, q0, u, q_init, goals, iters):
        """u (B, H, 7) -> cost (B,), terms, flows, T (B, 1+H, 4, 4), joints (B, 1+H, J), ik."""
        B, H = u.shape[:2]
        T, f = self.targets(u, self._T0, self._f0)
        ik = self.ik.solve(T[:, 1:], q_init.expand(B, H, -1), iters=iters)
        q = torch.empty(B, H + 1, q0.shape[-1], dtype=torch.float64)
        q[:, 0] = q0
        q[:, 1:] = ik.q
        q[:, 1:, -1] = f[:, 1:]
        flows = self.dynamics.rollout(points, q.float())
        c = self.config
        cost, terms = total_cost(flows, T, ik.pos_err, ik.rot_err, goals, c.weights, joints=q,
                                 max_joint_speed=c.max_joint_speed, dt=c.step_dt)
        return cost, terms, flows, T, q, ik

    def plan(self, points, q0, goals: list[PointGoal] | PointGoal, *, warm_start: torch.Tensor | None = None,
             rng: int | torch.Generator | None = None, callback=None) -> PlanResult:  # fmt: skip
        """Plan from the current scene.

        Args:
            points: (N, 3) scene points, m, world frame.
            q0: (J,) current joint configuration (arm + finger), rad.
            goals: one or more :class:`PointGoal`.
            warm_start: (H, 7) initial nominal (e.g. :meth:`shift` of the previous plan).
            rng: seed or ``torch.Generator`` of the noise (default: ``config.seed``).
            callback: ``callback(iteration, info)`` after each iteration; returning ``True``
                stops planning there (a Stop button): the plan is the nominal so far, and
                ``history`` holds the iterations that ran.

        Returns:
            :class:`PlanResult`.
        """
        t_start = time.perf_counter()
        c = self.config
        goals = [goals] if isinstance(goals, PointGoal) else list(goals)
        if not goals:
            raise ConfigError("goals: expected at least one PointGoal")
        pts = torch.as_tensor(np.asarray(points) if not isinstance(points, torch.Tensor) else points,
                              dtype=torch.float32)  # fmt: skip
        if pts.ndim != 2 or pts.shape[-1] != 3:
            raise ShapeError(f"points: expected shape (N, 3), got {tuple(pts.shape)}")
        J = self.ik.embodiment.num_joints
        q0 = torch.as_tensor(np.asarray(q0, dtype=np.float64) if not isinstance(q0, torch.Tensor) else q0,
                             dtype=torch.float64)  # fmt: skip
        if q0.shape != (J,):
            raise ShapeError(f"q0: expected shape ({J},), got {tuple(q0.shape)}")
        gen = rng if isinstance(rng, torch.Generator) else torch.Generator().manual_seed(c.seed if rng is None else int(rng))
        self._T0 = self.ik.fk(q0)
        self._f0 = float(q0[-1])
        H = c.horizon
        if warm_start is not None:
            nominal = torch.as_tensor(warm_start, dtype=torch.float64).clone()
            if nominal.shape != (H, 7):
                raise ShapeError(f"warm_start: expected shape ({H}, 7), got {tuple(nominal.shape)}")
            nominal = nominal * self.mask
        else:
            nominal = torch.zeros(H, 7, dtype=torch.float64)
        Tn, _ = self.targets(nominal, self._T0, self._f0)
        q_nom = self.ik.solve(Tn[1:], q0, iters=c.nominal_ik_iters).q
        sigmas = noise_schedule(c.num_iterations, c.noise_start, c.noise_end, c.noise_schedule)
        history = []
        last = None
        for it, sigma in enumerate(sigmas):
            t_it = time.perf_counter()
            eps = self.noise.sample(c.num_samples, float(sigma), generator=gen, dtype=torch.float64) * self.mask
            eps[0] = 0.0  # the nominal itself
            u = nominal + eps
            cost, terms, flows, T, q, _ = self._evaluate(pts, q0, u, q_nom, goals, c.ik_iters)
            cost = torch.nan_to_num(cost.double(), nan=float("inf"), posinf=float("inf"))
            finite = torch.isfinite(cost)
            lo = cost[finite].min()
            top = cost[finite].median() if c.normalize == "median" else cost[finite].max()
            span = (top - lo).clamp(min=1e-12)
            jn = torch.where(finite, (cost - lo) / span, torch.full_like(cost, float("inf")))
            w = torch.softmax(-jn / c.temperature, 0)
            mean = (w[:, None, None] * u).sum(0)
            nominal = c.ema * mean + (1 - c.ema) * nominal
            Tn, _ = self.targets(nominal, self._T0, self._f0)
            q_nom = self.ik.solve(Tn[1:], q_nom, iters=c.nominal_ik_iters).q
            info = {"iteration": it, "sigma": float(sigma), "cost_min": float(lo),
                    "cost_mean": float(cost[finite].mean()), "cost_nominal": float(cost[0]),
                    "seconds": time.perf_counter() - t_it}  # fmt: skip
            history.append(info)
            last = (flows, T, cost, w)
            if callback is not None and callback(it, info) is True:
                break
        cost, terms, flows, T, q, ik = self._evaluate(pts, q0, nominal[None], q_nom, goals, c.nominal_ik_iters)
        cands = {}
        if c.keep_candidates > 0 and last is not None:
            k = min(c.keep_candidates, c.num_samples)
            cands = {"flows": last[0][:k].detach().clone(), "ee": last[1][:k, :, :3, 3].clone(),
                     "cost": last[2][:k].clone(), "weight": last[3][:k].clone()}  # fmt: skip
        return PlanResult(
            u=nominal, T_ee=T[0], joints=q[0], flows=flows[0].detach(), cost=float(cost[0]),
            terms={k: float(v[0]) for k, v in terms.items()}, reachable=ik.reachable[0],
            history=history, candidates=cands, seconds=time.perf_counter() - t_start,
        )


def plan_to_joint_targets(result: PlanResult, steps: int | None = None) -> np.ndarray:
    """The first ``steps`` joint targets (steps, J) of a plan (all H by default), numpy float64."""
    q = result.joints[1:].numpy().astype(np.float64)
    return q if steps is None else q[:steps]


__all__ = ["MPPIConfig", "MPPIPlanner", "PlanResult", "plan_to_joint_targets"]
