"""``WorldModel``: load a PointWorld checkpoint and predict scene point flows for robot motions.

Conventions: world = robot base, metres; time step 0.1 s; one model call predicts 10 steps after
the current one (T = 11 frames). A joint trajectory is ``(T, J)`` or a batch ``(B, T, J)`` of
candidates sharing the current scene (the MPPI case), with J the embodiment's joint vector
(Franka + Robotiq: ``panda_joint1..7``, ``finger_joint`` rad). ``T = 1 + 10 k`` frames are
rolled out in ``k`` chained calls (each starts from the previous call's last predicted points).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pwkit.data import FeatureLayout
from pwkit.data import keys as K
from pwkit.errors import ConfigError, ShapeError
from pwkit.geometry import voxel_first
from pwkit.model._inputs import GRIPPER_OPEN_BELOW, SceneSet, scene_from_cameras
from pwkit.model._pointworld import NUM_STEPS, PointWorldModel
from pwkit.model._workers import GroupPredictor, WorkerPools, collate_candidates


@dataclass
class Prediction:
    """What :meth:`WorldModel.predict` returns (world frame, torch tensors on the CPU).

    Attributes:
        flows: (B, T, Ns, 3) predicted scene point positions, m; ``flows[:, 0]`` = ``points``.
        confidence: (B, T, Ns) in [0, 1] (t = 0 carries the model's value for log_var = 0, 0.99);
            None from ``predict(..., with_confidence=False)``.
        points: (Ns, 3) the scene points used. colors / normals: (Ns, 3).
        robot_points: (B, T, Nr, 3) the robot surface points fed to the model.
        log_var: (B, T, Ns) predicted log-variance (normalised units); None as ``confidence``.
    """

    flows: torch.Tensor
    confidence: torch.Tensor | None
    points: torch.Tensor
    colors: torch.Tensor
    normals: torch.Tensor
    robot_points: torch.Tensor
    log_var: torch.Tensor | None
    extras: dict[str, Any] = field(default_factory=dict)


class WorldModel:
    """A PointWorld model ready for inference.

    Get one with :func:`pwkit.load_model` (released ``model-best.pt``, a slim ``.safetensors``
    or a model name) or wrap a :class:`PointWorldModel`. ``predict`` takes either calibrated RGB-D cameras or an
    already prepared sample (the output of ``pwkit.data.prepare_sample``).
    """

    def __init__(self, model: PointWorldModel, *, device: str | torch.device = "cpu",
                 embodiment=None, domain: str | None = None, contract: Mapping[str, Any] | None = None,
                 num_robot_points: int = 500, seed: int = 0, dtype: torch.dtype | None = None,
                 workers_backend: str | None = None):
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.dtype = dtype
        self.domain = domain or model.domains[0]
        if self.domain not in model.domains:
            raise ConfigError(f"domain {self.domain!r} unknown; the model knows {model.domains}")
        self.contract = dict(contract or {})
        self._embodiment = embodiment
        self._samples = None
        self._camera_features = None  # (scene, centre, features) of the last rollout
        # "process" unless told otherwise (here or by PWKIT_WORKERS_BACKEND=thread)
        self._pools = WorkerPools(workers_backend or os.environ.get("PWKIT_WORKERS_BACKEND", "process"))
        self.num_robot_points = int(num_robot_points)
        self.seed = int(seed)
        self.grid_size = float(model.config.get("grid_size", 0.015))
        self.max_scene_points = int(self.contract.get("model_contract", {}).get("max_scene_points", 12000))
        #: grippers in the feature layouts: 1 (DROID, robot 16 / scene 31) or 2 (droid+behavior
        #: models, 17 / 42; a single-arm robot's left gripper reads as closed = 0)
        self.num_grippers = int(model.config["robot_features_dim"]) - FeatureLayout(0).robot_dim
        if self.num_grippers not in (1, 2) or int(model.config["scene_features_dim"]) != FeatureLayout(self.num_grippers).scene_dim:
            raise ConfigError(f"unsupported feature layout: robot {model.config['robot_features_dim']}, "
                              f"scene {model.config['scene_features_dim']} (expected 16/31 or 17/42)")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, *, device: str | torch.device = "cpu",
                        compile: bool = False, **kwargs: Any) -> WorldModel:
        """Deprecated: use :func:`pwkit.load_model` (same arguments, same result)."""
        import warnings

        from pwkit._load import load_model

        warnings.warn("WorldModel.from_checkpoint is deprecated; use pwkit.load_model(path, device=...)",
                      DeprecationWarning, stacklevel=2)
        return load_model(path, device=device, compile=compile, **kwargs)

    @property
    def embodiment(self):
        if self._embodiment is None:
            from pwkit.robot import franka_robotiq_2f85

            self._embodiment = franka_robotiq_2f85()
        return self._embodiment

    @property
    def surface_samples(self):
        if self._samples is None:
            self._samples = self.embodiment.sample_surface(self.num_robot_points, seed=self.seed)
        return self._samples

    @property
    def predictor(self) -> GroupPredictor:
        """The function that puts one group of candidates through the model (see ``predict``)."""
        return GroupPredictor(self.model, self.domain, self.num_grippers, self.device, self.dtype)

    def start_workers(self, workers: int | None = None) -> None:
        """Start the CPU worker processes of ``predict`` now rather than on its first call
        (``workers`` default: as ``predict``'s). Planning front-ends call this while the user
        picks a goal. The robot's surface samples (the first prediction's ~1 s of mesh loading
        and sampling) are made here too."""
        self.surface_samples  # noqa: B018 (loads the embodiment and samples its surface, once)
        self._pools.start(self.predictor, self._default_workers() if workers is None else int(workers))

    def close_workers(self) -> None:
        """Stop the worker processes now, to free their memory (a change to the model's weights
        restarts them by itself). The next ``predict`` starts new ones."""
        self._pools.close()

    def _default_workers(self) -> int:
        return 1 if self.device.type == "cuda" else min(torch.get_num_threads(), CPU_DEFAULT_WORKERS)

    # ------------------------------------------------------------------ observation
    def scene_from_observation(self, observation: Any, *, keep_near=None) -> SceneSet:
        """Cameras (a list of dicts) or a prepared sample -> the scene point set (world frame).

        ``keep_near`` (K, 3): world points whose neighbourhood survives the point cap (cameras only).
        """
        if isinstance(observation, SceneSet):
            return observation
        if isinstance(observation, Mapping) and K.SCENE_FLOWS in observation:
            return _scene_from_prepared(observation)
        if isinstance(observation, Mapping):
            observation = [observation]
        if isinstance(observation, Sequence):
            return scene_from_cameras(observation, grid_size=self.grid_size,
                                      max_points=self.max_scene_points, seed=self.seed, keep_near=keep_near)
        raise ShapeError("observation: expected camera dicts (rgb, depth, intrinsic, extrinsic) or a "
                         f"prepared sample with 'scene_flows'; got {type(observation).__name__}")

    def _robot(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, T, J) joints -> voxel-selected robot points / normals (B, T, Nr, 3), open (B, T)."""
        emb = self.embodiment
        if q.shape[-1] != emb.num_joints:
            raise ShapeError(f"joint_trajectory: last dim is {q.shape[-1]}; {emb.name} has {emb.num_joints} joints")
        pts, nrm = emb.robot_flows(q.double(), samples=self.surface_samples)
        pts, nrm = pts.float(), nrm.float()
        keep = voxel_first(pts[0, 0].double(), self.grid_size)  # float64 voxel coordinates
        finger = q[..., -1]
        return pts[:, :, keep], nrm[:, :, keep], finger < GRIPPER_OPEN_BELOW

    # ------------------------------------------------------------------ prediction
    @torch.no_grad()
    def predict(self, observation: Any, joint_trajectory, *, max_batch: int = 16,
                robot_points: tuple[torch.Tensor, torch.Tensor] | None = None,
                gripper_open=None, workers: int | None = None,
                generator: torch.Generator | None = None, with_confidence: bool = True) -> Prediction:
        """Predict how the scene moves under each candidate joint trajectory.

        Args:
            observation: a list of RGB-D camera dicts (``rgb``, ``depth``, ``intrinsic``,
                ``extrinsic``), one such dict, a prepared sample (``pwkit.data.prepare_sample``
                output) or a :class:`SceneSet`.
            joint_trajectory: (T, J) or (B, T, J), rad, T = 1 + 10 k. May be None with a prepared
                sample: its own robot points are used.
            max_batch: candidates per model call.
            robot_points: optional ``(points, normals)`` (B, T, Nr, 3) world frame instead of FK.
            gripper_open: optional (B, T) (or (B, T, G) right / left) bool, instead of
                ``finger_joint < 0.1``.
            workers: candidate groups run at once, each with one torch thread (default: on the
                CPU, ``torch.get_num_threads()`` up to :data:`CPU_DEFAULT_WORKERS`; on a GPU 1).
                Candidates are independent, so this splits the batch across cores instead of
                splitting every small op, which is faster on few cores. On the CPU the groups run
                in worker processes that stay up between calls (``workers_backend="thread"``
                or ``PWKIT_WORKERS_BACKEND=thread`` keeps them in this process; see
                :mod:`pwkit.model._workers`). The groups share
                the whole batch's voxel grid and serialization depth, so the predictions are
                those of one call of all candidates, whatever the split or the backend.
            generator: draws the PTv3 serialization-order shuffle (default: torch's global
                RNG). Every group of one chunk uses the same shuffle, so a candidate's
                prediction does not depend on how the batch is split.
            with_confidence: False skips the log-variance head (a planner reads the flows
                only): ``confidence`` and ``log_var`` are None, the flows are unchanged.

        Returns:
            :class:`Prediction`.
        """
        scene = self.scene_from_observation(observation)
        if robot_points is None and joint_trajectory is None:
            if not (isinstance(observation, Mapping) and K.ROBOT_FLOWS in observation):
                raise ShapeError("joint_trajectory is required unless a prepared sample gives robot_flows")
            shift = _shift_amount(observation)
            rex = observation.get(K.ROBOT_EXISTS)
            if rex is not None and not bool(_t(rex, torch.bool).all()):
                keep = _t(rex, torch.bool).all(0)
                observation = dict(observation, robot_flows=_t(observation[K.ROBOT_FLOWS])[:, keep],
                                   robot_features=_t(observation[K.ROBOT_FEATURES])[:, keep])
            rp = _t(observation[K.ROBOT_FLOWS])[None] - shift
            rn = _t(observation[K.ROBOT_FEATURES])[None, ..., 6:9]
            go = _t(observation[K.ROBOT_FEATURES])[None, :, 0, 9: 9 + self.num_grippers] > 0.5
        elif robot_points is not None:
            rp, rn = (_t(a) for a in robot_points)
            if rp.ndim == 3:
                rp, rn = rp[None], rn[None]
            go = None
        else:
            q = _t(joint_trajectory)
            if q.ndim == 2:
                q = q[None]
            if q.ndim != 3:
                raise ShapeError(f"joint_trajectory must be (T, J) or (B, T, J); got {tuple(q.shape)}")
            rp, rn, go = self._robot(q)
        if gripper_open is not None:
            go = _t(gripper_open, torch.bool)
            go = go[None] if go.ndim == 1 else go
        if go is None:
            raise ShapeError("gripper_open is required with robot_points")
        b, t_total = rp.shape[:2]
        if (t_total - 1) % (NUM_STEPS - 1) or t_total < NUM_STEPS:
            raise ShapeError(f"trajectory length T={t_total}; expected 1 + 10 k frames (11, 21, ...)")
        go = go.unsqueeze(-1) if go.ndim == 2 else go
        if max_batch < 1:
            raise ConfigError(f"max_batch: expected >= 1, got {max_batch!r}")
        if workers is None:
            workers = self._default_workers()
        if workers < 1:
            raise ConfigError(f"workers: expected >= 1, got {workers!r}")
        return self._rollout(scene, rp, rn, go.expand(b, t_total, go.shape[-1]), max_batch=max_batch,
                             workers=workers, generator=generator, with_confidence=with_confidence)

    def _rollout(self, scene: SceneSet, rp, rn, go, *, max_batch: int, workers: int = 1,
                 generator: torch.Generator | None = None, with_confidence: bool = True) -> Prediction:
        dev = self.device
        model = self.model
        b, t_total, nr, _ = rp.shape
        ns = scene.points.shape[0]
        centre = scene.origin if scene.origin is not None else torch.cat([scene.points, rp[0, 0]]).mean(0)
        cams = []
        for cam in scene.cameras:
            e = cam["extrinsic"].clone().float()
            e[:3, 3] = e[:3, 3] + e[:3, :3] @ centre
            cams.append(dict(cam, extrinsic=e))
        cur = (scene.points - centre).expand(b, ns, 3).clone()  # per-candidate current points
        colors, normals = scene.colors, scene.normals
        if not cams:
            raise ShapeError("the scene featurizer needs the observation's cameras")
        # the DINO part of the scene token depends on the scene and the centre only: a planner
        # predicts the same scene from the same start many times
        cached = getattr(self, "_camera_features", None)
        if cached is not None and cached[0] is scene and torch.equal(cached[1], centre):
            dino = cached[2]
        else:
            batch0 = collate_candidates(cur[:1], colors, normals, rp[:1, :NUM_STEPS] - centre, rn[:1, :NUM_STEPS],
                                        go[:1, :NUM_STEPS], cams, domain=self.domain,
                                        num_grippers=self.num_grippers, device=dev)
            dino = model.scene_feature_encoder.camera_features(batch0).to(dev)
            self._camera_features = (scene, centre.clone(), dino)
        flows = torch.empty(b, t_total, ns, 3)
        conf = torch.empty(b, t_total, ns) if with_confidence else None
        logv = torch.empty(b, t_total, ns) if with_confidence else None
        flows[:, 0] = scene.points
        if with_confidence:
            logv[:, 0] = 0.0
        offset = centre.expand(b, 3).clone()  # centred -> world per candidate
        size = _group_size(b, max_batch, workers)
        groups = [(s, min(b, s + size)) for s in range(0, b, size)]

        def centred(c0: int, s: int, e: int):
            """Group [s, e) of chunk c0 re-centred on its current scene + robot t=0 points."""
            sl = slice(c0, c0 + NUM_STEPS)
            world_pts = cur[s:e] + offset[s:e, None]
            r_world = rp[s:e, sl]
            cen = centre.expand(e - s, 3) if c0 == 0 else torch.cat([world_pts, r_world[:, 0]], 1).mean(1)
            return world_pts - cen[:, None], r_world - cen[:, None, None], cen

        predictor = self.predictor
        grid_size = model.dynamics_predictor._grid_size
        for c0 in range(0, t_total - 1, NUM_STEPS - 1):
            sl = slice(c0, c0 + NUM_STEPS)
            # one order shuffle per chunk, shared by its groups (each group runs on its own worker)
            seed = int(torch.randint(0, 2**62, (1,), generator=generator))
            parts = [centred(c0, s, e) for s, e in groups]
            frame = _grid_frame(parts, grid_size) if len(groups) > 1 else None
            jobs = [(p0, colors, normals, rpc, rn[s:e, sl], go[s:e, sl], dino, seed, frame, with_confidence)
                    for (s, e), (p0, rpc, _) in zip(groups, parts, strict=True)]
            results = self._pools.run(predictor, workers, jobs)
            for (s, e), (_, _, cen), (sf, cf, lv) in zip(groups, parts, results, strict=True):
                sf = sf + cen[:, None, None]
                flows[s:e, sl] = sf
                if with_confidence:
                    conf[s:e, c0 + 1: c0 + NUM_STEPS] = cf[:, 1:]
                    if c0 == 0:
                        conf[s:e, 0] = cf[:, 0]
                    logv[s:e, c0 + 1: c0 + NUM_STEPS] = lv[:, 1:]
                cur[s:e] = sf[:, -1] - offset[s:e, None]
        return Prediction(flows, conf, scene.points, colors, normals, rp, logv,
                          {"centre": centre, "domain": self.domain})


#: Default workers of a CPU prediction (see ``WorldModel.predict``). Measured, one reduced plan
#: (32 candidates x 6 iterations) on 2 cores: one thread 27.1 s, two groups of 16 on two threads
#: 17.1 s, on two worker processes 15.1 s (benchmarks/bench_plan_speed.py, 2026-12-17); after
#: the exact kernel changes of 2026-12-18: 23.7 s / 16.4 s / 13.8 s (README, Benchmarks).
CPU_DEFAULT_WORKERS = 2

#: Fewest candidates per group when a batch is split across workers: smaller groups
#: spend more in per-call overhead than a second core gives back.
CPU_GROUP_MIN = 4


def _group_size(b: int, max_batch: int, workers: int) -> int:
    """Candidates per model call: at most ``max_batch``, and split ``workers`` ways."""
    if workers <= 1:
        return min(b, max_batch)
    return max(1, min(max_batch, max(CPU_GROUP_MIN, -(-b // workers))))


def _grid_frame(parts, grid_size: torch.Tensor) -> tuple[torch.Tensor, int]:
    """The voxel grid of the whole batch (its coordinate minimum and largest grid coordinate)
    for groups of centred ``(scene, robot, centre)`` points: PTv3 quantises a call's points from
    the call's minimum, so groups given this frame predict exactly what one call of all would."""
    lo = torch.stack([torch.minimum(p.reshape(-1, 3).min(0)[0], r.reshape(-1, 3).min(0)[0]) for p, r, _ in parts]).min(0)[0]
    hi = max(int(torch.div(torch.cat([p.reshape(-1, 3), r.reshape(-1, 3)]) - lo, grid_size, rounding_mode="trunc")
                 .int().max()) for p, r, _ in parts)  # fmt: skip
    return lo, hi


def flow_l2_metrics(pred_flows, gt_flows, *, supervised=None, moved=None) -> dict[str, float]:
    """Mean L2 error (m) of predicted point positions over steps t >= 1.

    Args:
        pred_flows / gt_flows: (T, N, 3) positions in the same frame.
        supervised: optional (T, N) bool, points with valid ground truth.
        moved: optional (T, N) bool, points that move (e.g. ``scene_moved_mask``).

    Returns:
        ``{"l2/mean", "l2_moved/mean", "l2_static/mean", "l2_per_step"}`` (NaN where empty).
    """
    p, g = _t(pred_flows), _t(gt_flows)
    if p.shape != g.shape or p.ndim != 3:
        raise ShapeError(f"pred_flows and gt_flows must both be (T, N, 3); got {tuple(p.shape)}, {tuple(g.shape)}")
    l2 = (p - g).norm(dim=-1)[1:]
    sup = torch.ones_like(l2, dtype=torch.bool) if supervised is None else _t(supervised, torch.bool)[1:]

    def mean(mask):
        return float(l2[mask].mean()) if bool(mask.any()) else float("nan")

    out = {"l2/mean": mean(sup)}
    if moved is not None:
        mv = _t(moved, torch.bool)[1:]
        out["l2_moved/mean"] = mean(sup & mv)
        out["l2_static/mean"] = mean(sup & ~mv)
    out["l2_per_step"] = [float(l2[t][sup[t]].mean()) if bool(sup[t].any()) else float("nan")
                          for t in range(l2.shape[0])]
    return out


def _t(x, dtype=torch.float32) -> torch.Tensor:
    return x.to(dtype) if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=dtype)


def _shift_amount(sample: Mapping[str, Any]) -> torch.Tensor:
    s = sample.get(K.SHIFT_AMOUNT)
    return _t(s).reshape(3) if s is not None else torch.zeros(3)


def _scene_from_prepared(sample: Mapping[str, Any]) -> SceneSet:
    """A prepared sample (centred frame, ``World = coords - __shift_amount__``) -> world SceneSet."""
    shift = _shift_amount(sample)
    flows = _t(sample[K.SCENE_FLOWS])
    if flows.ndim != 3:
        raise ShapeError(f"prepared sample: scene_flows must be (T, Ns, 3); got {tuple(flows.shape)}")
    feats = _t(sample[K.SCENE_FEATURES]).reshape(-1, _t(sample[K.SCENE_FEATURES]).shape[-1])
    pts = flows[0] - shift
    cams = []
    i = 0
    while K.model_camera_key(i, K.INITIAL_RGB) in sample:
        e = _t(sample[K.model_camera_key(i, K.EXTRINSIC)]).clone()
        e[:3, 3] = e[:3, 3] + e[:3, :3] @ shift  # centred-frame extrinsic -> world-frame extrinsic
        cams.append({"rgb": _t(sample[K.model_camera_key(i, K.INITIAL_RGB)], torch.uint8),
                     "depth": _t(sample[K.model_camera_key(i, K.INITIAL_DEPTH)]),
                     "intrinsic": _t(sample[K.model_camera_key(i, K.INTRINSIC)]), "extrinsic": e})
        i += 1
    return SceneSet(pts, feats[:, 3:6].clone(), feats[:, 6:9].clone(), cams, origin=-shift)


__all__ = ["Prediction", "WorldModel", "flow_l2_metrics"]
