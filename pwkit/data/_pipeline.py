"""From a stored clip to model inputs: the official PointWorld sample pipeline (eval and train).

Conventions: input is a raw sample (the flat dict as stored in a shard, see `pwkit.data._keys`);
output is the per-sample model-input dict of the official pipeline (torch tensors: floats as
float32, masks as bool, images uint8), before collation. Coordinates are metres in a centred
world frame: ``world = coords - __shift_amount__`` (eval). Eval preprocessing is deterministic per
``(seed, __key__)``; train preprocessing draws from a generator seeded by ``(seed, __key__)``.

Order of the steps (eval; each a `_stage_*` function, called in turn by `prepare_sample`; every
random draw goes through one `SampleRandom`): decode, robot points, camera sampling, centre shift, +-3 m bounds,
1.5 cm voxel grid (first point per voxel), 12000-point cap, centre shift, colours / 255, GT copy,
context mask, features, helper targets. Train adds: random voxel pick, sphere crop, random cap,
yaw, scale, x/y reflection, centre shift, chromatic auto-contrast / translation / jitter.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from pwkit.errors import ConfigError, FormatError, ShapeError
from pwkit.robot import DROID_T_LINK8_TCP

from . import _contract as C
from . import _keys as K
from . import _transforms as X

#: The official decoder's fixed DROID transform (``T_tcp = T_wrist @ inv(this)``): the inverse of
#: pwkit's one tool frame, in float32 as the release computes it.
DROID_WRIST_TO_TCP = np.linalg.inv(DROID_T_LINK8_TCP).astype(np.float32)
BEHAVIOR_GRIPPER_TRANSFORM = np.array(
    [[-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], dtype=np.float32
)
"""BEHAVIOR gripper poses are OpenGL-style; the official decoder right-multiplies this."""

SOFT_SELECTOR_TAU = 0.005
SOFT_SELECTOR_TEMP_SCALE = 5.0
MAX_RELATIVE_MOVEMENT = 0.5
CONTEXT_HORIZON = C.CONTEXT_HORIZON
DOMAINS = ("droid", "behavior")


@dataclass(frozen=True)
class PipelineConfig:
    """Knobs of the sample pipeline; the defaults are the released ones."""

    grid_size: float = 0.015
    """Voxel edge, m."""
    max_scene_points: int = 12000
    """Scene point cap after voxelisation."""
    max_robot_points: int = 500
    """Robot surface samples before voxelisation."""
    bound: float = 3.0
    """Scene points outside (-bound, bound)^3 at any step are dropped."""
    eval_cameras: tuple[int, int] = (2, 2)
    """(min, max) cameras sampled in eval."""
    train_cameras: tuple[int, int] = (1, 3)
    """(min, max) cameras sampled in train."""
    sphere_crop_prob: float = 1.0
    sphere_crop_radius: tuple[float, float] = (0.10, 0.80)
    sphere_crop_buffer: float = 0.25
    sphere_crop_candidates: int = 10
    sphere_crop_max_spheres: int = 3
    scale_range: tuple[float, float] = (0.90, 1.10)
    flip_prob: float = 0.5
    auto_contrast_prob: float = 0.2
    auto_contrast_blend: float = 0.2
    color_translation_prob: float = 0.95
    color_translation_ratio: float = 0.02
    color_jitter_prob: float = 0.95
    color_jitter_std: float = 0.02
    augment_geometry: bool = True
    """Train only: random yaw, scale and reflection (off to test invariances)."""
    voxel_ties: Literal["official", "stable"] = "official"
    """Eval only: which point of a voxel is "first". ``"official"``: the order of the official
    code under numpy 1.26 on AVX-512 (what the golden fixtures and the released setup give);
    ``"stable"``: the lowest input index (portable, faster). Train picks at random anyway."""

    def __post_init__(self) -> None:
        if not self.grid_size > 0:
            raise ConfigError(f"grid_size must be > 0, got {self.grid_size!r}")
        if self.max_scene_points < 1:
            raise ConfigError(f"max_scene_points must be >= 1, got {self.max_scene_points!r}")
        if self.voxel_ties not in ("official", "stable"):
            raise ConfigError(f"voxel_ties must be 'official' or 'stable', got {self.voxel_ties!r}")
        for name in ("eval_cameras", "train_cameras"):
            lo, hi = getattr(self, name)
            if not 1 <= lo <= hi:
                raise ConfigError(f"{name} must satisfy 1 <= min <= max, got {(lo, hi)!r}")


# ----------------------------------------------------------------------------- decoding
def decode_sample(raw: dict, *, domain: str | None = None) -> dict:
    """The official decode step: float16 to float32, normals / 127, depth mm to m, RGB bytes to
    arrays, DROID wrist pose to TCP pose (+0.15 m along the wrist z axis), BEHAVIOR per-mesh
    local points expanded to world flows. Returns a new dict (the input is not modified)."""
    from ._schema import detect_domain

    domain = domain or raw.get(K.DOMAIN) or detect_domain(raw)
    if domain not in DOMAINS:
        raise ConfigError(f"domain {domain!r} unknown; choose from {list(DOMAINS)}")
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if k.endswith("_" + K.INITIAL_RGB) and isinstance(v, (bytes, bytearray)):
            from ._io_wds import decode_rgb_image

            v = decode_rgb_image(bytes(v), where=f"{raw.get(K.KEY)!r} {k}")
        elif isinstance(v, np.ndarray):
            if v.dtype == np.float16:
                v = v.astype(np.float32)
            if k.endswith("_" + K.SCENE_NORMALS):
                if v.dtype != np.int8:
                    raise ShapeError(f"{raw.get(K.KEY)!r}: {k} must be int8 (x127), got {v.dtype}")
                v = v.astype(np.float32) / np.float32(127.0)
            elif k.endswith("_" + K.INITIAL_DEPTH) and v.dtype == np.uint16:
                v = v.astype(np.float32) / np.float32(1000.0)
            else:
                v = v.copy()
        elif k.endswith("_" + K.LOCAL_SCENE_NORMALS) and isinstance(v, dict):
            v = {m: np.asarray(a).astype(np.float32) / np.float32(127.0) for m, a in v.items()}
        out[k] = v
    if domain == "droid" and K.GRIPPER_POSE in out:
        wrist = X.pose7_to_mat(out[K.GRIPPER_POSE].astype(np.float32))
        tcp = wrist @ np.linalg.inv(DROID_WRIST_TO_TCP)
        out[K.GRIPPER_POSE] = X.mat_to_pose7(tcp.astype(np.float32))
    if domain == "behavior":
        for k in [k for k in out if k.endswith(K.GRIPPER_POSE)]:
            M = X.pose7_to_mat(out[k].astype(np.float32)) @ BEHAVIOR_GRIPPER_TRANSFORM
            out[k] = X.mat_to_pose7(M)
        for cam in K.camera_names(out):
            pk = f"{cam}_{K.LOCAL_SCENE_POINTS}"
            if pk not in out:
                continue
            flows, cols, nrms = _expand_behavior_meshes(out, cam)
            T = flows.shape[0]
            out[f"{cam}_{K.SCENE_FLOWS}"] = flows
            out[f"{cam}_{K.SCENE_COLORS}"] = cols
            out[f"{cam}_{K.SCENE_NORMALS}"] = nrms
            out[f"{cam}_{K.SCENE_VISIBILITY}"] = np.ones((T, flows.shape[1]), bool)
            out[f"{cam}_{K.SCENE_DEPTH_VALID_MASK}"] = np.ones((T, flows.shape[1]), bool)
            for m in K.BEHAVIOR_SCENE_KEYS:
                out.pop(f"{cam}_{m}", None)
    out[K.DOMAIN] = domain
    return out


def _expand_behavior_meshes(s: dict, cam: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = s[f"{cam}_{K.LOCAL_SCENE_POINTS}"]
    cols = s[f"{cam}_{K.LOCAL_SCENE_COLORS}"]
    nrms = s[f"{cam}_{K.LOCAL_SCENE_NORMALS}"]
    traj = s[f"{cam}_{K.SCENE_MESH_TRAJECTORIES}"]
    T = int(np.asarray(s[K.JOINT_POSITIONS]).shape[0]) if K.JOINT_POSITIONS in s else len(next(iter(traj.values())))
    F, C, N = [], [], []
    for mesh in pts:
        M = X.pose7_to_mat(np.asarray(traj[mesh], dtype=np.float32)[:T])  # (T, 4, 4)
        p = np.asarray(pts[mesh], dtype=np.float32)
        F.append(np.einsum("tij,nj->tni", M[:, :3, :3], p) + M[:, None, :3, 3])
        N.append(np.einsum("tij,nj->tni", M[:, :3, :3], np.asarray(nrms[mesh], dtype=np.float32)))
        C.append(np.repeat(np.asarray(cols[mesh], dtype=np.uint8)[None], T, 0))
    if not F:
        return np.zeros((T, 0, 3), np.float32), np.zeros((T, 0, 3), np.uint8), np.zeros((T, 0, 3), np.float32)
    return (np.concatenate(F, 1).astype(np.float32), np.concatenate(C, 1), np.concatenate(N, 1).astype(np.float32))


# ----------------------------------------------------------------------------- robot points
@functools.lru_cache(maxsize=8)
def _surface_samples(n: int, seed: int):
    from pwkit.robot import franka_robotiq_2f85

    return franka_robotiq_2f85().sample_surface(n, gripper_only=True, seed=seed)


def robot_points_from_embodiment(sample: dict, *, n: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(T, n, 3) points and normals on the Franka + Robotiq gripper from the clip's joints
    (``joint_positions`` (T, 7) and ``gripper_positions`` (T,) = ``finger_joint`` rad). The
    surface samples of a given ``(n, seed)`` are drawn once and cached."""
    from pwkit.robot import franka_robotiq_2f85

    emb = franka_robotiq_2f85()
    q = np.concatenate(
        [np.asarray(sample[K.JOINT_POSITIONS], np.float32), np.asarray(sample[K.GRIPPER_POSITIONS], np.float32).reshape(-1, 1)],
        axis=-1,
    )
    samples = _surface_samples(int(n), int(seed) if seed is not None else 0)
    pts, nrm = emb.robot_flows(q[None], samples=samples)
    return np.asarray(pts[0], np.float32), np.asarray(nrm[0], np.float32)


# ----------------------------------------------------------------------------- randomness
class _RandomStateLike:
    """RandomState-like ``randint`` / ``choice`` over a numpy Generator (train draws)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def randint(self, lo, hi):
        return int(self.rng.integers(lo, hi))

    def choice(self, a, size, replace=False):
        return self.rng.choice(a, size=size, replace=replace)


class SampleRandom:
    """Every random draw of one `prepare_sample` call, behind one object (one method per draw).

    Eval (``train=False``): the release's deterministic draws, each from its own source keyed by
    ``(seed, __key__, tag)`` — ``RandomState(md5(str(seed) + key + "cam"))`` for the cameras,
    ``... + "scene"`` for the point cap, the low bit of ``md5(str(seed) + key)`` for the BEHAVIOR
    gripper order and ``seed`` itself for the robot surface samples — so eval outputs do not
    depend on which draws came before. ``generator`` is None: eval has no augmentation.

    Train (``train=True``): one Generator seeded by ``(seed, md5(key))``; every method and
    every augmentation stage draws from it, in the pipeline's fixed stage order.
    """

    def __init__(self, seed: int, key: str, *, train: bool):
        self.seed, self.key, self.train = int(seed), str(key), bool(train)
        self.generator: np.random.Generator | None = (
            np.random.default_rng([self.seed & 0xFFFFFFFF, X.stable_seed(self.key)]) if train else None
        )

    @classmethod
    def from_generator(cls, rng: np.random.Generator, *, seed: int = 0, key: str = "") -> SampleRandom:
        """Train-style draws from an existing generator."""
        self = cls(seed, key, train=False)
        self.train, self.generator = True, rng
        return self

    def _state(self, *tag: str):
        if self.generator is not None:
            return _RandomStateLike(self.generator)
        return np.random.RandomState(X.stable_seed(self.seed, self.key, *tag))

    def left_gripper_first(self) -> bool:
        """BEHAVIOR: check the left gripper first (a coin flip)."""
        if self.generator is not None:
            return bool(self.generator.random() < 0.5)
        return (X.stable_seed(self.seed, self.key) & 1) == 0

    def surface_seed(self) -> int:
        """Seed of the robot surface samples."""
        if self.generator is not None:
            return int(self.generator.integers(2**31))
        return self.seed

    def cameras(self):
        """RandomState-like source (``randint``, ``choice``) of the camera selection."""
        return self._state("cam")

    def scene_cap(self):
        """RandomState-like source (``choice``) of the scene point cap."""
        return self._state("scene")


# ----------------------------------------------------------------------------- BEHAVIOR grippers
def behavior_gripper_filter(sample: dict, *, seed: int, rng: np.random.Generator | None) -> str:
    """Which BEHAVIOR grippers to keep: ``"both"``, ``"left"`` or ``"right"`` (the official rule).

    A gripper is dropped when it has no finger collision and stays more than 0.2 m from every
    object (``clip_attributes``); which side is checked first is a coin flip, drawn from
    ``md5(str(seed) + key)`` in eval (``rng is None``) or from ``rng`` in train. Without clip
    attributes both are kept.
    """
    key = str(sample.get(K.KEY, ""))
    rnd = SampleRandom(seed, key, train=False) if rng is None else SampleRandom.from_generator(rng, seed=seed, key=key)
    return _gripper_filter(sample, rnd)


def _gripper_filter(sample: dict, rnd: SampleRandom) -> str:
    attrs = sample.get(K.CLIP_ATTRIBUTES)
    if not isinstance(attrs, dict):
        return "both"
    try:
        left = (not attrs["has_left_gripper_finger_collision"]) and attrs["left_min_distance_to_all_objects"] > 0.2
        right = (not attrs["has_right_gripper_finger_collision"]) and attrs["right_min_distance_to_all_objects"] > 0.2
    except KeyError:
        return "both"
    left_first = rnd.left_gripper_first()
    for side, skip in ((("left", left), ("right", right)) if left_first else (("right", right), ("left", left))):
        if skip:
            return "right" if side == "left" else "left"
    return "both"


def _stage_grippers(s: dict, rnd: SampleRandom) -> str:
    """BEHAVIOR: pick the grippers to keep and delete the other one's keys (in place)."""
    if s[K.DOMAIN] != "behavior":
        return "both"
    kept = _gripper_filter(s, rnd)
    if kept != "both":
        dropped = "right" if kept == "left" else "left"
        for k in [k for k in s if k.startswith(f"{dropped}_gripper")]:
            del s[k]
    return kept


# ----------------------------------------------------------------------------- robot points
def _call_surface(fn, raw: dict, gripper_filter: str):
    import inspect

    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        params = {}
    if "gripper_filter" in params or any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return fn(raw, gripper_filter=gripper_filter)
    return fn(raw)


def _stage_robot_points(raw: dict, s: dict, robot_surface, gripper_filter: str, cfg: PipelineConfig,
                        rnd: SampleRandom) -> tuple[np.ndarray, np.ndarray]:
    """(T, Nr, 3) robot points and normals, world frame: given, from a callable, or sampled on
    the Franka + Robotiq embodiment (DROID)."""
    if callable(robot_surface):
        robot_surface = _call_surface(robot_surface, raw, gripper_filter)
    if robot_surface is not None:
        rp, rn = (np.array(a, dtype=np.float32, copy=True) for a in robot_surface)
        if rp.ndim != 3 or rp.shape[-1] != 3 or rp.shape != rn.shape:
            raise ShapeError(
                f"robot_surface: expected (points, normals) each (T, Nr, 3), got {rp.shape} and {rn.shape}"
            )
        return rp, rn
    if s[K.DOMAIN] == "droid":
        return robot_points_from_embodiment(s, n=cfg.max_robot_points, seed=rnd.surface_seed())
    raise ConfigError("behavior samples need robot_surface=(points, normals): pwkit has no R1Pro embodiment yet")


# ----------------------------------------------------------------------------- cameras
def select_cameras(sample: dict, *, lo: int, hi: int, rs) -> list[str]:
    """Pick between ``lo`` and ``hi`` cameras of the sample (``rs.randint`` then ``rs.choice``
    over the sorted camera names, as the official sampler)."""
    names = sorted(
        k[: -len("_" + K.SCENE_FLOWS)] for k in sample if k.endswith("_" + K.SCENE_FLOWS) and k.startswith(K.CAMERA_PREFIX)
    )
    if not names:
        raise FormatError(f"sample {sample.get(K.KEY)!r}: no {K.CAMERA_PREFIX}*_{K.SCENE_FLOWS} keys")
    n = len(names)
    lo = min(max(int(lo), 1), n)
    hi = max(min(max(int(hi), 1), n), lo)
    k = rs.randint(lo, hi + 1)
    return [str(c) for c in rs.choice(names, size=k, replace=False)]


_IDENTITY_POSE7 = np.array([0, 0, 0, 0, 0, 0, 1], np.float32)


def _stage_merge(s: dict, cams: list[str], rp: np.ndarray, rn: np.ndarray) -> dict:
    """The working dict: the selected cameras' scene arrays concatenated along points, robot
    points, ``cam{i}_*`` image payloads, canonical right / left gripper keys, joints."""
    key, dom = str(s.get(K.KEY, "")), s[K.DOMAIN]
    ws: dict[str, Any] = {K.KEY: key}
    for mod in K.DROID_SCENE_KEYS:
        ws[mod] = np.concatenate([s[f"{c}_{mod}"] for c in cams], axis=1)
    T = ws[K.SCENE_FLOWS].shape[0]
    if rp.shape[0] != T:
        raise ShapeError(f"robot_surface: T = {rp.shape[0]}, the clip has T = {T}")
    ws[K.ROBOT_FLOWS], ws[K.ROBOT_NORMALS] = rp, rn
    for i, c in enumerate(cams):
        for mod in K.IMAGE_KEYS:
            k = f"{c}_{mod}"
            if k not in s:
                raise FormatError(f"sample {key!r}: missing key {k!r}")
            ws[K.model_camera_key(i, mod)] = np.array(s[k], copy=True)
    if dom == "droid":  # the single DROID gripper is the right one
        ws[K.RIGHT_GRIPPER_POSE] = s[K.GRIPPER_POSE].astype(np.float32).reshape(T, 7)
        ws[K.RIGHT_GRIPPER_OPEN] = np.asarray(s[K.GRIPPER_OPEN]).reshape(T, 1)
        ws[K.LEFT_GRIPPER_POSE] = np.tile(_IDENTITY_POSE7, (T, 1))
        ws[K.LEFT_GRIPPER_OPEN] = np.zeros((T, 1), np.float32)
    else:
        for pk, ok in ((K.RIGHT_GRIPPER_POSE, K.RIGHT_GRIPPER_OPEN), (K.LEFT_GRIPPER_POSE, K.LEFT_GRIPPER_OPEN)):
            ws[pk] = s[pk].astype(np.float32).reshape(T, 7) if pk in s else np.tile(_IDENTITY_POSE7, (T, 1))
            ws[ok] = np.asarray(s[ok]).reshape(T, 1) if ok in s else np.zeros((T, 1), np.float32)
        for k in (K.JOINT_NAMES, K.BASE_POSE):
            if k in s:
                ws[k] = s[k]
    for k in (K.JOINT_POSITIONS, K.GRIPPER_POSITIONS):
        if k in s:
            ws[k] = np.asarray(s[k])
    return ws


# ----------------------------------------------------------------------------- geometry stages
def _stage_center_and_bound(ws: dict, cfg: PipelineConfig, rec: dict) -> None:
    """First centre shift, then drop scene points outside the +-bound box at any step."""
    rec["shift_1"] = X.center_shift(ws).copy()
    rec["n_before_bounds"] = int(ws[K.SCENE_FLOWS].shape[1])
    rec["n_after_bounds"] = X.filter_within_bounds(ws, cfg.bound)


def _stage_voxelize(ws: dict, cfg: PipelineConfig, rnd: SampleRandom, voxel_indices, rec: dict) -> None:
    """One point per 1.5 cm voxel (scene and robot): the official first point in eval (or a
    replayed selection), a random one in train."""
    if rnd.generator is None:
        idx_s, idx_r = X.grid_sample(ws, cfg.grid_size, rng=None, indices=voxel_indices, ties=cfg.voxel_ties)
    else:
        idx_s, idx_r = X.grid_sample(ws, cfg.grid_size, rng=rnd.generator)
    rec["grid_sample_scene_indices"] = idx_s
    rec["grid_sample_robot_indices"] = idx_r


def _stage_crop_and_cap(ws: dict, cfg: PipelineConfig, rnd: SampleRandom, rec: dict) -> None:
    """Train: random sphere crop. Both: cap the scene at ``max_scene_points``."""
    if rnd.generator is not None:
        X.sphere_crop(
            ws, rnd.generator, prob=cfg.sphere_crop_prob, min_radius=cfg.sphere_crop_radius[0],
            max_radius=cfg.sphere_crop_radius[1], buffer=cfg.sphere_crop_buffer,
            num_candidates=cfg.sphere_crop_candidates, max_num_spheres=cfg.sphere_crop_max_spheres,
            max_scene_points=cfg.max_scene_points,
        )  # fmt: skip
    rec["enforce_max_indices"] = X.enforce_max_points(ws, cfg.max_scene_points, rs=rnd.scene_cap())


def _stage_augment_geometry(ws: dict, cfg: PipelineConfig, rnd: SampleRandom) -> None:
    """Train: random yaw, scale and x / y reflection (when ``cfg.augment_geometry``)."""
    rng = rnd.generator
    if rng is None or not cfg.augment_geometry:
        return
    X.rotate_z(ws, float(rng.uniform(-np.pi, np.pi)))
    X.scale(ws, float(rng.uniform(*cfg.scale_range)))
    if rng.random() <= cfg.flip_prob:
        X.reflect(ws, int(rng.integers(0, 2)))


def _stage_colors(ws: dict, cfg: PipelineConfig, rnd: SampleRandom) -> None:
    """Train: chromatic auto-contrast, translation and jitter. Both: colours / 255, float32."""
    colors = ws[K.SCENE_COLORS]
    rng = rnd.generator
    if rng is not None:
        colors = colors.astype(np.float32)
        colors = X.chromatic_auto_contrast(colors, rng, p=cfg.auto_contrast_prob, blend=cfg.auto_contrast_blend)
        colors = X.chromatic_translation(colors, rng, p=cfg.color_translation_prob, ratio=cfg.color_translation_ratio)
        colors = X.chromatic_jitter(colors, rng, p=cfg.color_jitter_prob, std=cfg.color_jitter_std)
    ws[K.SCENE_COLORS] = colors.astype(np.float32) / np.float32(255.0)


# ----------------------------------------------------------------------------- targets and features
def _stage_gt_and_context(ws: dict) -> None:
    """Copy the scene flows to the GT, add the context mask, and fill every step after the
    context with the context step's flows, colours and normals (what the model may see)."""
    flows = ws[K.SCENE_FLOWS]
    T, Ns = flows.shape[:2]
    ws[K.GT_SCENE_FLOWS] = flows.copy()
    ctx = np.zeros((T, Ns, 1), np.float32)
    ctx[:CONTEXT_HORIZON] = 1
    ws[K.SCENE_CONTEXT_MASK] = ctx
    for k in (K.SCENE_FLOWS, K.SCENE_COLORS, K.SCENE_NORMALS):
        v = ws[k]
        v[CONTEXT_HORIZON:] = v[CONTEXT_HORIZON - 1 : CONTEXT_HORIZON]


def _stage_features(ws: dict, *, bimanual: bool) -> None:
    """Robot (T, Nr, 15 + G) and scene (1, Ns, 9 + (G + 1) T) features (`pwkit.data._contract`)."""
    rf, rnrm = ws[K.ROBOT_FLOWS], ws[K.ROBOT_NORMALS]
    opens = [ws[K.RIGHT_GRIPPER_OPEN], ws[K.LEFT_GRIPPER_OPEN]] if bimanual else [ws[K.RIGHT_GRIPPER_OPEN]]
    g = np.concatenate(opens, axis=-1).astype(np.float32)  # (T, G)
    ws[K.ROBOT_FEATURES] = C.robot_features(rf, rnrm, g).astype(np.float32)
    p0 = ws[K.SCENE_FLOWS][0]
    dists = C.robot_distances(p0, rf)  # (Ns, T)
    ws[K.SCENE_FEATURES] = C.scene_features(p0, ws[K.SCENE_COLORS][0], ws[K.SCENE_NORMALS][0], g, dists).astype(np.float32)


def _stage_targets(ws: dict) -> dict:
    """Loss helpers from the GT: per-step deltas and their norms, displacement from t = 0
    (clipped), soft moved selector, moved / static / supervised masks."""
    gt = ws[K.GT_SCENE_FLOWS]
    delta = np.concatenate([np.zeros_like(gt[:1]), gt[1:] - gt[:-1]], axis=0)
    rel = gt - gt[0:1]
    dn = np.linalg.norm(delta, axis=-1)
    kk = SOFT_SELECTOR_TEMP_SCALE / SOFT_SELECTOR_TAU
    sel = 1.0 / (1.0 + np.exp(-kk * (dn - SOFT_SELECTOR_TAU)))
    if ws[K.DOMAIN] == "droid":
        sup = ws[K.SCENE_VISIBILITY].astype(bool) & ws[K.SCENE_DEPTH_VALID_MASK].astype(bool)
    else:
        sup = np.ones(gt.shape[:2], bool)
    return {
        K.GT_SCENE_FLOWS_DELTA: delta,
        K.GT_SCENE_FLOWS_DELTA_NORM: dn,
        K.GT_SCENE_FLOWS_RELATIVE: np.clip(rel, -MAX_RELATIVE_MOVEMENT, MAX_RELATIVE_MOVEMENT),
        K.SCENE_SELECTOR_GT: sel,
        K.SCENE_MOVED_MASK: sel > 0.5,
        K.SCENE_STATIC_MASK: ~(sel > 0.5),
        K.SCENE_SUPERVISED_MASK: sup,
    }


def _stage_outputs(ws: dict, targets: dict, *, num_cameras: int, bimanual: bool, train: bool) -> dict:
    """The model-input fields, in the official order."""
    out: dict[str, Any] = {
        K.SCENE_FLOWS_IN: ws[K.SCENE_FLOWS],
        K.SCENE_FEATURES: ws[K.SCENE_FEATURES],
        K.SCENE_VISIBILITY: ws[K.SCENE_VISIBILITY].astype(bool),
        K.SCENE_DEPTH_VALID_MASK: ws[K.SCENE_DEPTH_VALID_MASK].astype(bool),
        K.ROBOT_FLOWS: ws[K.ROBOT_FLOWS],
        K.ROBOT_FEATURES: ws[K.ROBOT_FEATURES],
    }
    for k in (K.JOINT_POSITIONS, K.GRIPPER_POSITIONS):
        if k in ws:
            out[k] = ws[k]
    for k in (K.GT_SCENE_FLOWS, K.SCENE_CONTEXT_MASK, K.KEY, K.DOMAIN, K.OUT_OF_BOUNDS, K.SCENE_EXCEEDS_MAX,
              K.RIGHT_GRIPPER_POSE, K.RIGHT_GRIPPER_OPEN):
        out[k] = ws[k]
    if bimanual:
        out[K.LEFT_GRIPPER_POSE] = ws[K.LEFT_GRIPPER_POSE]
        out[K.LEFT_GRIPPER_OPEN] = ws[K.LEFT_GRIPPER_OPEN]
        for k in (K.JOINT_NAMES, K.BASE_POSE):
            if k in ws:
                out[k] = ws[k]
    if not train:
        out[K.SHIFT_AMOUNT] = ws[K.SHIFT_AMOUNT]
    for i in range(num_cameras):
        for mod in K.IMAGE_KEYS:
            mk = K.model_camera_key(i, mod)
            out[mk] = ws[mk]
    out.update(targets)
    return out


def _stage_tensors(out: dict) -> dict:
    """numpy arrays -> torch tensors (floats as float32); other values unchanged."""
    import torch

    res: dict[str, Any] = {}
    for k, v in out.items():
        if isinstance(v, np.ndarray):
            t = torch.from_numpy(np.ascontiguousarray(v))
            if v.dtype in (np.float64, np.float32, np.float16):
                t = t.float()
            res[k] = t
        else:
            res[k] = v
    return res


# ----------------------------------------------------------------------------- main entry
def prepare_sample(
    raw: dict,
    *,
    train: bool,
    seed: int,
    domains: Sequence[str] = ("droid",),
    robot_surface: tuple[np.ndarray, np.ndarray] | Any | None = None,
    config: PipelineConfig | None = None,
    domain: str | None = None,
    return_record: bool = False,
    voxel_indices: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """Turn one stored clip into the official per-sample model inputs.

    Args:
        raw: a raw sample (the flat dict of arrays as stored in a shard, e.g. from
            `pwkit.data.iter_wds_samples`); not modified.
        train: the training pipeline (random augmentation) instead of the deterministic eval one.
        seed: the pipeline seed (the official ``args.seed + rank``); every draw comes from one
            `SampleRandom` made from ``(seed, __key__)``: eval draws use
            ``RandomState(md5(str(seed) + key + tag))``, train draws a Generator seeded by
            ``(seed, md5(key))`` — vary ``seed`` per epoch for new augmentations.
        domains: the model's domains; when ``"behavior"`` is among them the bimanual layouts
            (robot 17, scene 42 features) are used.
        robot_surface: optional ``(points, normals)``, each (T, Nr, 3) float32 in the world
            frame, instead of sampling 500 points on `pwkit.robot.franka_robotiq_2f85`; or a
            callable ``raw -> (points, normals)`` (given ``gripper_filter="both"|"left"|"right"``
            too when it takes that keyword: BEHAVIOR clips may keep one gripper only).
        config: pipeline knobs (default: the released values).
        domain: the sample's domain (default: ``raw["__domain__"]`` or detected).
        return_record: also return intermediate values (``out["__record__"]``) for debugging.
        voxel_indices: replay a recorded voxel selection ``(scene, robot)`` (eval only).

    Returns:
        dict with ``scene_flows`` (T, Ns, 3), ``scene_features`` (1, Ns, Ds), ``robot_flows``
        (T, Nr, 3), ``robot_features`` (T, Nr, Fr), GT fields, masks, ``cam{i}_*`` camera
        payloads, ``right_gripper_pose`` (T, 7) TCP, ``__key__``, ``__domain__``, ... as torch
        tensors (see the golden ``pipeline.pt`` description).

    Raises:
        FormatError / ShapeError: malformed sample. ConfigError: bad domain or options.
    """
    cfg = config or PipelineConfig()
    domains = list(domains)
    for d in domains:
        if d not in DOMAINS:
            raise ConfigError(f"domains: {d!r} unknown; choose from {list(DOMAINS)}")
    bimanual = C.num_grippers_for(domains) == 2
    rnd = SampleRandom(seed, str(raw.get(K.KEY, "")), train=train)
    rec: dict[str, Any] = {}

    s = decode_sample(raw, domain=domain)
    rec["gripper_filter"] = gripper_filter = _stage_grippers(s, rnd)
    rp, rn = _stage_robot_points(raw, s, robot_surface, gripper_filter, cfg, rnd)
    lo, hi = cfg.train_cameras if train else cfg.eval_cameras
    rec["camera_selection"] = cams = select_cameras(s, lo=lo, hi=hi, rs=rnd.cameras())
    ws = _stage_merge(s, cams, rp, rn)
    _stage_center_and_bound(ws, cfg, rec)
    _stage_voxelize(ws, cfg, rnd, voxel_indices, rec)
    _stage_crop_and_cap(ws, cfg, rnd, rec)
    _stage_augment_geometry(ws, cfg, rnd)
    rec["shift_2"] = X.center_shift(ws).copy()
    _stage_colors(ws, cfg, rnd)
    _stage_gt_and_context(ws)
    _stage_features(ws, bimanual=bimanual)
    ws[K.DOMAIN] = s[K.DOMAIN]
    out = _stage_outputs(ws, _stage_targets(ws), num_cameras=len(cams), bimanual=bimanual, train=train)
    res = _stage_tensors(out)
    if return_record:
        res["__record__"] = rec
    return res
