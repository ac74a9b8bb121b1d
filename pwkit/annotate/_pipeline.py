"""The annotation pipeline: one DROID episode -> PointWorld clips, and resumable batches.

``annotate_episode(dir, out)`` runs the stages (load, clips, depth, extrinsics, tracking,
lifting, clean-up, write, metrics), timing each, and writes ``<out>/<uuid>.h5`` (the released
H5 layout, one group per kept clip, cameras ``camera_<serial>_ext`` with the refined
``extrinsic``) plus ``<out>/episodes/<uuid>.json`` (status, timings, metrics).
``annotate_batch(dirs, out)`` skips episodes already done, records a failing episode and goes on,
and writes ``<out>/report.json`` (atomic writes throughout); with ``workers=N`` or
``ray_address`` its episodes run in parallel (`pwkit.annotate._batch`), each through
:func:`run_batch_episode`.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pwkit._io import atomic_write_json
from pwkit.data import keys as K
from pwkit.errors import ConfigError, FormatError, PwkitError

from ._clips import ClipConfig, slice_clips
from ._depth import make_depth_estimator
from ._extrinsics import (
    RefineConfig,
    perturb_extrinsic,
    pose_error,
    refine_extrinsics,
    refinement_frames,
    robot_points_world,
)
from ._io import AnnotationEpisode, load_episode, scale_intrinsics
from ._lift import (
    LiftConfig,
    dbscan_outliers,
    estimate_normals,
    lift_tracks,
    relaxed_workspace_keep,
    robot_pixels,
    workspace_mask,
)
from ._tracking import grid_queries, make_tracker

OUT_SIZE = (320, 180)
STATUS_DIR = "episodes"


@dataclass(frozen=True)
class AnnotateConfig:
    """Everything the pipeline needs; every stage has a weight-free default."""

    work_width: int = 640
    """Working image width (DROID's 1280x720 is halved, as in the release)."""
    calibration: str | None = None
    """A folder of ZED ``SN<serial>.conf`` files (real DROID cameras); an episode's own
    ``calibration/`` folder wins over it."""
    depth: str = "sgbm"
    """``"sgbm"`` or ``"foundation_stereo"`` (needs ``depth_options={"checkpoint": ...}``)."""
    depth_options: dict = field(default_factory=dict)
    extrinsics_init: str = "metadata"
    """``"metadata"`` or ``"vggt"`` (needs ``vggt_options={"weights": ...}``)."""
    vggt_options: dict = field(default_factory=dict)
    refine: RefineConfig = field(default_factory=RefineConfig)
    refine_enabled: bool = True
    perturb_translation_m: float = 0.0
    """Extra calibration error applied to the initial extrinsics (tests and targets), m."""
    perturb_rotation_deg: float = 0.0
    perturb_seed: int = 0
    clips: ClipConfig = field(default_factory=ClipConfig)
    max_clips: int | None = None
    """Annotate at most this many kept clips per episode."""
    tracker: str = "dis"
    """``"dis"``, ``"lk"`` or ``"cotracker3"`` (needs ``tracker_options={"checkpoint": ...}``)."""
    tracker_options: dict = field(default_factory=dict)
    lift: LiftConfig = field(default_factory=LiftConfig)
    write_rejected: bool = False
    """Write clips even when the refinement is rejected (loss >= 0.10 m)."""
    threads: int = 1
    """Torch / OpenCV threads (small work items on shared cores: 1 is fastest)."""

    def __post_init__(self) -> None:
        if self.depth not in ("sgbm", "foundation_stereo"):
            raise ConfigError(
                f"AnnotateConfig.depth: unknown {self.depth!r}; choose from ['foundation_stereo', 'sgbm']"
            )
        if self.extrinsics_init not in ("metadata", "vggt"):
            raise ConfigError(
                f"AnnotateConfig.extrinsics_init: unknown {self.extrinsics_init!r}; choose from ['metadata', 'vggt']"
            )
        if self.tracker not in ("dis", "lk", "cotracker3"):
            raise ConfigError(
                f"AnnotateConfig.tracker: unknown {self.tracker!r}; choose from ['cotracker3', 'dis', 'lk']"
            )

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self), default=str))


class Timings:
    """Wall-clock seconds per stage (summed over repeated entries)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t

    def as_dict(self) -> dict[str, float]:
        d = {k: round(v, 3) for k, v in self.seconds.items()}
        d["total"] = round(sum(self.seconds.values()), 3)
        return d


def resume_key(episode_dir: str | os.PathLike, config: AnnotateConfig, output_format: str) -> dict:
    """What an episode's recorded result depends on: the source folder (resolved), the options
    and the pwkit version. `annotate_batch` skips an episode only when its status file carries
    the same key (and its output still exists)."""
    from pwkit import __version__

    return {
        "source": str(Path(episode_dir).resolve()),
        "config": config.to_dict(),
        "output_format": output_format,
        "pwkit": __version__,
    }


def _remove_output(path: Path) -> None:
    """Remove an earlier run's output of this episode (``<uuid>.h5`` or ``wds/<uuid>/``)."""
    import shutil

    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def _write_json(path: Path, obj: Any) -> None:
    atomic_write_json(path, obj, indent=2, default=_json_default)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def _nanmean(xs) -> float:
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


@dataclass
class EpisodeResult:
    """What :func:`annotate_episode` did: status ``"done"``, ``"rejected"`` or ``"failed"``."""

    uuid: str
    path: str
    status: str
    h5: str | None
    clips: list[str]
    timings: dict
    metrics: dict
    extrinsics: dict
    error: str | None = None
    resume_key: dict | None = None
    samples: list[dict] | None = None  # in memory only (never serialised)

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "samples"}
        return d


class _DepthCache:
    def __init__(self, ep: AnnotationEpisode, estimator) -> None:
        self.ep, self.est, self.cache = ep, estimator, {}

    def get(self, serial: str, i: int) -> np.ndarray:
        key = (serial, int(i))
        if key not in self.cache:
            c = self.ep.cameras[serial]
            self.cache[key] = self.est(c.left[i], c.right[i], c.K, c.baseline)
        return self.cache[key]

    def stack(self, serial: str, idx) -> np.ndarray:
        return np.stack([self.get(serial, i) for i in idx])


def _ee_poses(ep: AnnotationEpisode) -> np.ndarray:
    from pwkit.data.droid import camera_T_world_cam

    return camera_T_world_cam(ep.cartesian_position)  # the same 6-vector convention


def _pose7(T: np.ndarray) -> np.ndarray:
    from pwkit.geometry import matrix_to_pose7

    return np.asarray(matrix_to_pose7(np.asarray(T, dtype=np.float64)), dtype=np.float32)


def _initial_extrinsics(ep: AnnotationEpisode, cfg: AnnotateConfig) -> dict[str, np.ndarray]:
    if cfg.extrinsics_init == "metadata":
        init = {s: c.extrinsic_init.copy() for s, c in ep.cameras.items()}
    else:
        from ._extrinsics import VGGTConfig, VGGTInitializer

        if ep.wrist is None:
            raise FormatError(
                f"{ep.path}: the VGGT initialiser needs the wrist camera (video + calibration)"
            )
        vggt = VGGTInitializer(VGGTConfig(**cfg.vggt_options))
        fr = refinement_frames(ep.n_frames, 4)
        T_wrist = _wrist_poses(ep, fr)
        init = vggt({s: c.left[fr] for s, c in ep.cameras.items()}, ep.wrist.left[fr], T_wrist)
    if cfg.perturb_translation_m > 0 or cfg.perturb_rotation_deg > 0:
        rng = np.random.default_rng(cfg.perturb_seed)
        init = {
            s: perturb_extrinsic(
                E,
                translation_m=cfg.perturb_translation_m,
                rotation_deg=cfg.perturb_rotation_deg,
                rng=rng,
            )
            for s, E in init.items()
        }
    return init


def _wrist_poses(ep: AnnotationEpisode, fr) -> np.ndarray:
    """(F, 4, 4) wrist-camera-to-world from the recorded wrist extrinsics (DROID stores them per step)."""
    import h5py

    from pwkit.data.droid import camera_T_world_cam

    with h5py.File(ep.path / "trajectory.h5", "r") as f:
        key = f"observation/camera_extrinsics/{ep.wrist.serial}_left"
        if key not in f:
            raise FormatError(
                f"{ep.path / 'trajectory.h5'}: key {key!r} missing (wrist camera poses)"
            )
        six = np.asarray(f[key])[ep.recording_index[fr]]
    return camera_T_world_cam(six)


def annotate_episode(
    episode_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    config: AnnotateConfig | None = None,
    ground_truth: bool = True,
    keep_samples: bool = False,
    progress: bool = False,
    output_format: str = "h5",
) -> EpisodeResult:
    """Annotate one episode (see module docstring).

    Args:
        episode_dir: a DROID raw episode folder.
        out_dir: where ``<uuid>.h5`` (or ``wds/``) and ``episodes/<uuid>.json`` go.
        config: :class:`AnnotateConfig`.
        ground_truth: compute errors against ``ground_truth.json`` / ``.npz`` when present.
        keep_samples: also return the raw samples in memory (``EpisodeResult.samples``).
        progress: show tqdm bars.
        output_format: ``"h5"`` (one file per episode) or ``"wds"`` (shards under ``wds/train``).

    Returns:
        :class:`EpisodeResult` (``status`` "done" or "rejected"); errors propagate.
    """
    import cv2
    import torch

    cfg = config or AnnotateConfig()
    if output_format not in ("h5", "wds"):
        raise ConfigError(f"output_format: unknown {output_format!r}; choose from ['h5', 'wds']")
    out = Path(out_dir)
    tm = Timings()
    prev_threads = torch.get_num_threads()
    prev_cv = cv2.getNumThreads()
    torch.set_num_threads(max(1, cfg.threads))
    cv2.setNumThreads(max(1, cfg.threads))
    try:
        with tm("load"):
            ep = load_episode(
                episode_dir,
                work_width=cfg.work_width,
                calibration=cfg.calibration,
                include_wrist=cfg.extrinsics_init == "vggt",
            )
        with tm("clips"):
            specs = slice_clips(_ee_poses(ep), ep.finger_joint, config=cfg.clips)
            kept = [c for c in specs if c.kept]
            if cfg.max_clips is not None:
                kept = kept[: cfg.max_clips]
        est = make_depth_estimator(cfg.depth, **cfg.depth_options)
        depth = _DepthCache(ep, est)
        serials = list(ep.cameras)
        with tm("extrinsics_init"):
            init = _initial_extrinsics(ep, cfg)
        fr = refinement_frames(ep.n_frames, cfg.refine.num_frames)
        with tm("depth"):
            for s in serials:
                for i in fr:
                    depth.get(s, i)
        refine_summary: dict = {}
        accepted = True
        if cfg.refine_enabled:
            with tm("extrinsics_refine"):
                res = refine_extrinsics(
                    init,
                    {s: depth.stack(s, fr) for s in serials},
                    {s: ep.cameras[s].K for s in serials},
                    ep.q[fr],
                    config=cfg.refine,
                    images={s: ep.cameras[s].left[fr] for s in serials},
                )
            extr = res.extrinsics
            refine_summary = res.summary()
            accepted = res.accepted
        else:
            extr = init
        status = "done" if accepted else "rejected"
        tracker = make_tracker(cfg.tracker, **cfg.tracker_options)
        samples, clip_meta = [], {}
        if accepted or cfg.write_rejected:
            bar = kept
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(kept, desc=f"{ep.uuid[:8]} clips", leave=False)
            for spec in bar:
                s_out, meta = _annotate_clip(ep, spec, extr, depth, tracker, cfg, tm)
                samples.append(s_out)
                clip_meta[spec.key] = meta
        h5_path = None
        with tm("write"):
            # this episode's output of an earlier run (same format) is replaced or, with no clips
            # now, removed: never a stale file beside a status that says 0 clips
            h5_target, wds_target = out / f"{ep.uuid}.h5", out / "wds" / ep.uuid
            if samples and output_format == "h5":
                from pwkit.data import write_h5_clips

                h5_path = str(write_h5_clips(samples, h5_target, uuid=ep.uuid, domain="droid"))
            elif samples:
                import shutil

                from pwkit.data import write_wds_shards

                wds_target.parent.mkdir(parents=True, exist_ok=True)
                tmp_dir = Path(
                    tempfile.mkdtemp(prefix=f".{ep.uuid}.", suffix=".tmp", dir=wds_target.parent)
                )
                try:
                    paths = write_wds_shards(samples, tmp_dir, split="train", warn_small=False)
                    _remove_output(wds_target)
                    os.replace(tmp_dir, wds_target)
                finally:
                    shutil.rmtree(tmp_dir, ignore_errors=True)
                h5_path = str(wds_target / paths[0].parent.name) if paths else None
            if h5_path is None:  # no clips this time (rejected, or none kept)
                _remove_output(h5_target if output_format == "h5" else wds_target)
        with tm("metrics"):
            metrics = _episode_metrics(
                ep, init, extr, depth, clip_meta, refine_summary, ground_truth, fr
            )
        metrics["alignment"] = ep.alignment
        metrics["clips"] = {
            "total": len(specs),
            "kept": len(kept),
            "reasons": {c.key: c.reason for c in specs},
        }
        result = EpisodeResult(
            uuid=ep.uuid,
            path=str(ep.path),
            status=status,
            h5=h5_path,
            clips=[c.key for c in kept] if samples else [],
            timings=tm.as_dict(),
            metrics=metrics,
            extrinsics={
                s: {"initial": init[s].tolist(), "refined": np.asarray(extr[s]).tolist()}
                for s in serials
            },
            resume_key=resume_key(episode_dir, cfg, output_format),
            samples=samples if keep_samples else None,
        )
        _write_json(out / STATUS_DIR / f"{ep.uuid}.json", result.to_dict())
        return result
    finally:
        torch.set_num_threads(prev_threads)
        cv2.setNumThreads(prev_cv)


def _annotate_clip(ep, spec, extr, depth: _DepthCache, tracker, cfg: AnnotateConfig, tm: Timings):
    import cv2

    from pwkit.data import depth_to_mm, quantize_normals

    lc = cfg.lift
    fidx = spec.frames
    s: dict = {K.KEY: f"{ep.uuid}-{spec.key}"}
    per_cam = {}
    meta: dict = {"frames": fidx.tolist(), "cameras": {}}
    q = ep.q[fidx]
    for serial, cam in ep.cameras.items():
        E = np.asarray(extr[serial], dtype=np.float64)
        W, H = cam.size
        with tm("depth"):
            D = depth.stack(serial, fidx)
        with tm("masks"):
            ws = workspace_mask(
                cam.K, E, (W, H), bounds_min=lc.workspace_min, bounds_max=lc.workspace_max
            )
            rm = robot_pixels(
                q[0], cam.K, E, (W, H), n=lc.robot_mask_points, dilate_px=lc.robot_mask_dilate_px
            )
            seeds = grid_queries((W, H), lc.grid_step, ws & ~rm)
        with tm("tracking"):
            tracks, vis = tracker(cam.left[fidx], seeds)
        with tm("lifting"):
            pts, dvalid, inside = lift_tracks(tracks, D, cam.K, E, max_depth=lc.max_depth)
            vis = vis & inside
            if lc.robot_occlusion:
                from pwkit.robot import robot_mask

                rp = robot_points_world(q, n=lc.robot_occlusion_points, seed=1)
                for t in range(1, len(fidx)):
                    rmt = robot_mask(rp[t], cam.K, E, (H, W), dilate_px=1, scene_depth=D[t])
                    xi = np.clip(np.rint(tracks[t, :, 0]).astype(int), 0, W - 1)
                    yi = np.clip(np.rint(tracks[t, :, 1]).astype(int), 0, H - 1)
                    hit = rmt[yi, xi]
                    vis[t:] &= ~hit[None]
        xi0 = np.clip(np.rint(seeds[:, 0]).astype(int), 0, W - 1)
        yi0 = np.clip(np.rint(seeds[:, 1]).astype(int), 0, H - 1)
        colors = cam.left[fidx[0]][yi0, xi0]
        per_cam[serial] = dict(pts=pts, vis=vis, dv=dvalid, colors=colors, seeds=seeds, E=E)
    with tm("cleanup"):
        for d in per_cam.values():
            d["keep"] = relaxed_workspace_keep(
                d["pts"],
                bounds_min=lc.workspace_min,
                bounds_max=lc.workspace_max,
                margin=lc.relaxed_margin,
            )
        if lc.outlier_scope == "global":
            order = list(per_cam)
            cat = np.concatenate([per_cam[k]["pts"][:, per_cam[k]["keep"]] for k in order], 1)
            valid = np.concatenate(
                [(per_cam[k]["vis"] & per_cam[k]["dv"])[:, per_cam[k]["keep"]] for k in order], 1
            )
            out = dbscan_outliers(
                cat,
                valid,
                eps=lc.dbscan_eps,
                min_points=lc.dbscan_min_points,
                frames_ratio=lc.outlier_frames_ratio,
            )
            o = 0
            for k in order:
                idx = np.nonzero(per_cam[k]["keep"])[0]
                per_cam[k]["keep"][idx[out[o : o + len(idx)]]] = False
                o += len(idx)
        elif lc.outlier_scope == "per_camera":
            for d in per_cam.values():
                idx = np.nonzero(d["keep"])[0]
                out = dbscan_outliers(
                    d["pts"][:, idx],
                    (d["vis"] & d["dv"])[:, idx],
                    eps=lc.dbscan_eps,
                    min_points=lc.dbscan_min_points,
                    frames_ratio=lc.outlier_frames_ratio,
                )
                d["keep"][idx[out]] = False
    with tm(
        "normals"
    ):  # only the kept tracks are written (and the dropped outliers are no neighbours)
        for d in per_cam.values():
            d["normals"] = estimate_normals(
                d["pts"],
                d["E"],
                radius=lc.normal_radius,
                max_nn=lc.normal_max_nn,
                valid=d["dv"] & d["keep"][None],
            )
    for serial, d in per_cam.items():
        cam = ep.cameras[serial]
        k = d["keep"]
        p = f"camera_{serial}_ext_"
        T = len(fidx)
        s[p + K.SCENE_FLOWS] = d["pts"][:, k].astype(np.float16)
        s[p + K.SCENE_COLORS] = np.ascontiguousarray(
            np.broadcast_to(d["colors"][k], (T, int(k.sum()), 3))
        ).astype(np.uint8)
        s[p + K.SCENE_NORMALS] = quantize_normals(d["normals"][:, k])
        s[p + K.SCENE_VISIBILITY] = d["vis"][:, k].astype(bool)
        s[p + K.SCENE_DEPTH_VALID_MASK] = d["dv"][:, k].astype(bool)
        rgb0 = cam.left[fidx[0]]
        s[p + K.INITIAL_RGB] = cv2.resize(rgb0, OUT_SIZE, interpolation=cv2.INTER_AREA)
        d0 = depth.get(serial, int(fidx[0]))
        s[p + K.INITIAL_DEPTH] = depth_to_mm(
            cv2.resize(d0, OUT_SIZE, interpolation=cv2.INTER_NEAREST)
        )
        s[p + K.INTRINSIC] = scale_intrinsics(cam.K, cam.size, OUT_SIZE).astype(np.float32)
        s[p + K.EXTRINSIC] = d["E"].astype(np.float32)
        meta["cameras"][serial] = {"seeds": int(len(k)), "kept": int(k.sum()), "_d": d}
    s[K.JOINT_POSITIONS] = ep.joint_positions[fidx].astype(np.float32)
    s[K.GRIPPER_POSITIONS] = ep.finger_joint[fidx].astype(np.float32)
    s[K.GRIPPER_OPEN] = (ep.finger_joint[fidx] < cfg.clips.gripper_open_below)[:, None]
    s[K.GRIPPER_POSE] = _pose7(_ee_poses(ep)[fidx])
    return s, meta


def _episode_metrics(
    ep, init, extr, depth: _DepthCache, clip_meta, refine_summary, use_truth: bool, fr
) -> dict:
    from ._lift import WORKSPACE_BOUNDS_MAX, WORKSPACE_BOUNDS_MIN
    from ._metrics import depth_abs_rel, track_errors_vs_truth, two_view_f1

    m: dict = {"refinement": refine_summary}
    if refine_summary:
        m["robot_depth_l1_m"] = refine_summary["final_loss_m"]
        m["robot_depth_l1_initial_m"] = refine_summary["initial_loss_m"]
    serials = list(ep.cameras)
    if len(serials) >= 2:
        a, b = serials[:2]
        f1s = []
        for i in fr[:: max(1, len(fr) // 3)]:
            f1s.append(
                two_view_f1(
                    depth.get(a, i),
                    ep.cameras[a].K,
                    extr[a],
                    depth.get(b, i),
                    ep.cameras[b].K,
                    extr[b],
                    bounds=(WORKSPACE_BOUNDS_MIN, WORKSPACE_BOUNDS_MAX),
                )
            )
        m["two_view_f1@5mm"] = _nanmean([f.get("f1@5mm") for f in f1s])
        m["two_view_f1@20mm"] = _nanmean([f.get("f1@20mm") for f in f1s])
    m["kept_points"] = {
        k: {s: v["kept"] for s, v in cm["cameras"].items()} for k, cm in clip_meta.items()
    }
    gt_json = ep.path / "ground_truth.json"
    if not (use_truth and gt_json.exists()):
        return m
    from pwkit.data.droid import read_droid_ground_truth

    gt, arrays = read_droid_ground_truth(ep.path)
    truth: dict = {"extrinsics": {}, "depth": {}, "tracks": {}}
    for s in serials:
        g = gt.get("cameras", {}).get(s)
        if g is None:
            continue
        E_true = np.asarray(g["extrinsic"], dtype=np.float64)
        ti, ri = pose_error(init[s], E_true)
        tf, rf = pose_error(extr[s], E_true)
        truth["extrinsics"][s] = {
            "initial_translation_m": ti,
            "initial_rotation_deg": ri,
            "translation_m": tf,
            "rotation_deg": rf,
        }
        dk, kk = f"{s}_depth_mm", f"{s}_depth_intrinsic"
        if dk in arrays and kk in arrays:
            rel = [
                depth_abs_rel(
                    depth.get(s, i),
                    ep.cameras[s].K,
                    arrays[dk][ep.recording_index[i]] / 1000.0,
                    arrays[kk],
                )
                for i in fr
            ]
            truth["depth"][s] = {
                "abs_rel": _nanmean([r["abs_rel"] for r in rel]),
                "median_abs_m": _nanmean([r["median_abs_m"] for r in rel]),
                "coverage": _nanmean([r["coverage"] for r in rel]),
            }
        pk, vk = f"{s}_track_points", f"{s}_track_visibility"
        if pk in arrays and vk in arrays:
            per_clip = {}
            for key, cm in clip_meta.items():
                d = cm["cameras"][s]["_d"]
                rec = ep.recording_index[np.asarray(cm["frames"])]
                per_clip[key] = track_errors_vs_truth(
                    d["seeds"],
                    d["pts"],
                    d["vis"],
                    d["dv"],
                    d["keep"],
                    arrays[pk][rec].astype(np.float64),
                    arrays[vk][rec],
                    ep.cameras[s].K,
                    arrays[f"{s}_extrinsic"][rec[0]] if f"{s}_extrinsic" in arrays else E_true,
                )
            truth["tracks"][s] = per_clip
    ex = list(truth["extrinsics"].values())
    if ex:
        truth["extrinsic_translation_m_max"] = max(e["translation_m"] for e in ex)
        truth["extrinsic_rotation_deg_max"] = max(e["rotation_deg"] for e in ex)
    if truth["depth"]:
        truth["depth_abs_rel"] = _nanmean([d["abs_rel"] for d in truth["depth"].values()])
    tr = [c for cams in truth["tracks"].values() for c in cams.values()]
    if tr:
        truth["epe_last_median_m"] = _nanmean([c["epe_last_median_m"] for c in tr])
        w = np.array([c["moving_points"] for c in tr], float)
        r = np.array([c["moving_recall"] if np.isfinite(c["moving_recall"]) else 0.0 for c in tr])
        truth["moving_recall"] = float((w * r).sum() / w.sum()) if w.sum() > 0 else float("nan")
    m["truth"] = truth
    for cm in clip_meta.values():
        for c in cm["cameras"].values():
            c.pop("_d", None)
    return m


# ---------------------------------------------------------------------------------------------
# batches


def _episode_uuid(episode_dir: Path) -> str:
    metas = sorted(episode_dir.glob("metadata_*.json"))
    if len(metas) != 1:
        raise FormatError(
            f"{episode_dir}: expected exactly one metadata_<uuid>.json, found {[m.name for m in metas]}"
        )
    try:
        meta = json.loads(metas[0].read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise FormatError(f"{metas[0]}: not readable JSON ({e})") from e
    return str(meta.get("uuid") or metas[0].stem[len("metadata_") :])


def _earlier_episodes(path: Path) -> dict:
    """The episodes of an existing ``report.json`` (their ``skipped`` marks dropped)."""
    if not path.exists():
        return {}
    try:
        eps = json.loads(path.read_text()).get("episodes", {})
    except (OSError, ValueError, AttributeError) as e:
        raise FormatError(
            f"{path}: unreadable report of an earlier batch ({e}); move it away to start a new one"
        ) from e
    if not isinstance(eps, dict):
        raise FormatError(
            f"{path}: 'episodes' is not a mapping; move the file away to start a new report"
        )
    return {
        k: {f: v for f, v in e.items() if f != "skipped"}
        for k, e in eps.items()
        if isinstance(e, dict)
    }


def episode_status(out_dir: str | os.PathLike, uuid: str) -> dict | None:
    """The recorded status of an episode in ``out_dir`` (None when never finished)."""
    p = Path(out_dir) / STATUS_DIR / f"{uuid}.json"
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _skip_entry(
    d: Path, out: Path, cfg: AnnotateConfig, *, resume: bool, retry_failed: bool, output_format: str
) -> dict | None:
    """The recorded entry of an episode a batch need not run again (None: run it)."""
    prev = episode_status(out, _episode_uuid(d)) if resume else None
    same = prev is not None and prev.get("resume_key") == resume_key(d, cfg, output_format)
    if (same and prev.get("status") in ("done", "rejected")
            and (prev.get("h5") is None or Path(prev["h5"]).exists())):  # fmt: skip
        prev["skipped"] = True
        return prev
    if same and prev.get("status") == "failed" and not retry_failed:
        return prev
    return None


def _remove_stale_temporaries(out: Path, uuid: str) -> None:
    """Temporary files a killed run left for this episode (``.<name>.<random>.tmp``, see
    `pwkit._io.atomic_path`): its output file or folder and its status file."""
    import shutil

    for pattern in (f".{uuid}.h5.*.tmp", f"{STATUS_DIR}/.{uuid}.json.*.tmp", f"wds/.{uuid}.*.tmp"):
        for p in out.glob(pattern):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


@contextmanager
def _episode_lock(out: Path, uuid: str):
    """Hold ``<out>/episodes/.<uuid>.lock`` (an ``flock``) while this process works on the episode.

    Waits while another process holds it: a worker of a killed earlier batch can outlive its
    driver for a few seconds (Ray reaps a dead driver's workers with a delay), and two writers
    of one episode must never interleave. The lock goes with its holder, killed or not."""
    import fcntl

    path = out / STATUS_DIR / f".{uuid}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def run_batch_episode(
    episode_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    config: AnnotateConfig,
    *,
    output_format: str = "h5",
    progress: bool = False,
    resume: bool = True,
) -> tuple[dict, EpisodeResult | None]:
    """Annotate one episode of a batch, recording a failure instead of raising.

    The unit of work that :func:`annotate_batch` runs, in this process or in a worker (a local
    process or a Ray task). Under the episode's lock file it checks the status file again (with
    ``resume``, an episode that a still-running worker of a killed earlier batch finished
    meanwhile is skipped, not redone), removes the temporaries a killed earlier run left for
    this episode, runs :func:`annotate_episode` (which writes the output and then the status
    file, each atomically) and, when that raises, writes a ``failed`` status file with the error
    and removes the episode's earlier output. Returns ``(status entry, result or None)``.
    """
    d, out = Path(episode_dir), Path(out_dir)
    uuid = _episode_uuid(d)
    with _episode_lock(out, uuid):
        if resume:
            prev = _skip_entry(
                d, out, config, resume=True, retry_failed=True, output_format=output_format
            )
            if prev is not None:
                return prev, None
        _remove_stale_temporaries(out, uuid)
        try:
            r = annotate_episode(
                d, out, config=config, progress=progress, output_format=output_format
            )
            return r.to_dict(), r
        except Exception as e:  # noqa: BLE001 - one bad episode must not stop the batch
            rd = {
                "uuid": uuid,
                "path": str(d),
                "status": "failed",
                "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=5),
                "resume_key": resume_key(d, config, output_format),
            }
            # an earlier run's clips came from other options or code: never leave them beside "failed"
            _remove_output(out / f"{uuid}.h5" if output_format == "h5" else out / "wds" / uuid)
            _write_json(out / STATUS_DIR / f"{uuid}.json", rd)
            return rd, None


def _counts(eps) -> dict:
    eps = list(eps)
    return {"episodes": len(eps),
            "done": sum(e.get("status") == "done" for e in eps),
            "rejected": sum(e.get("status") == "rejected" for e in eps),
            "failed": sum(e.get("status") == "failed" for e in eps),
            "skipped": sum(bool(e.get("skipped")) for e in eps),
            "clips": sum(len(e.get("clips", [])) for e in eps)}  # fmt: skip


def annotate_batch(
    episode_dirs: Iterable[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    config: AnnotateConfig | None = None,
    resume: bool = True,
    retry_failed: bool = True,
    progress: bool = True,
    output_format: str = "h5",
    on_episode: Callable[[EpisodeResult], None] | None = None,
    workers: int = 1,
    ray_address: str | None = None,
    report_every_s: float = 30.0,
) -> dict:
    """Annotate many episodes; returns (and writes to ``<out>/report.json``) the batch report.

    Episodes whose status file says ``done`` or ``rejected``, was written for the same source
    folder, options and pwkit version (:func:`resume_key`), and whose output exists are skipped
    when ``resume``; any other is annotated again. A failing episode is recorded with its error
    and the batch goes on. ``report.json`` accumulates: episodes of earlier batches into the same
    ``out_dir`` stay in it (this batch's entries replace theirs) and the summary counts them all.

    Episodes run one after another in this process (``workers=1``), on ``workers`` local
    processes, or as Ray tasks (``ray_address``: ``"local"`` starts a local instance with
    ``workers`` CPUs, anything else is passed to ``ray.init(address=...)``, e.g. ``"auto"``
    or ``"host:port"``; every node must see ``out_dir`` and the episodes at the same paths). See
    `pwkit.annotate._batch`. Each episode's output and status file are written atomically by
    the worker that ran it, so a batch killed at any moment loses at most the episodes then
    running, and a re-run into the same ``out_dir`` redoes exactly those. ``report.json`` is
    rewritten at most every ``report_every_s`` seconds while the batch runs, and at its end.
    Only one batch may write into an ``out_dir`` at a time (a lock file says so).

    ``on_episode`` is called in this process with each finished episode's result (serial runs
    only; a parallel run has no in-memory results to hand back).
    """
    from ._batch import batch_lock, iter_parallel

    cfg = config or AnnotateConfig()
    if output_format not in ("h5", "wds"):
        raise ConfigError(f"output_format: unknown {output_format!r}; choose from ['h5', 'wds']")
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: expected an int >= 1, got {workers!r}")
    parallel = workers > 1 or ray_address is not None
    if parallel and on_episode is not None:
        raise ConfigError("on_episode: only a serial batch (workers=1, no ray_address) can call it")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dirs = [Path(d) for d in episode_dirs]
    with batch_lock(out):
        for p in out.glob(".report.json.*.tmp"):
            p.unlink(missing_ok=True)
        report: dict = {
            "config": cfg.to_dict(),
            "episodes": _earlier_episodes(out / "report.json"),
            "summary": {},
        }
        t0 = time.perf_counter()
        this_batch: list[str] = []
        todo: list[tuple[str, Path]] = []
        first_dir: dict[str, Path] = {}
        for d in dirs:
            try:
                uuid = _episode_uuid(d)
                if uuid in first_dir:
                    raise FormatError(f"{d}: episode uuid {uuid!r} is also that of {first_dir[uuid]}; "
                                      "annotate each episode once (remove the copy)")  # fmt: skip
                first_dir[uuid] = d
                entry = _skip_entry(
                    d,
                    out,
                    cfg,
                    resume=resume,
                    retry_failed=retry_failed,
                    output_format=output_format,
                )
            except PwkitError as e:
                report["episodes"][str(d)] = {"status": "failed", "path": str(d), "error": str(e)}
                this_batch.append(str(d))
                continue
            this_batch.append(uuid)
            if entry is not None:
                report["episodes"][uuid] = entry
            else:
                todo.append((uuid, d))

        def summarise() -> None:
            report["summary"] = {**_counts(report["episodes"].values()), "seconds": round(time.perf_counter() - t0, 2),
                                 "this_batch": _counts(report["episodes"][k] for k in this_batch
                                                       if k in report["episodes"])}  # fmt: skip

        bars = _BatchBars(len(dirs), len(dirs) - len(todo), progress)
        last_write = time.perf_counter()
        if parallel:
            results = iter_parallel(
                [str(d) for _, d in todo],
                str(out),
                cfg,
                output_format=output_format,
                workers=workers,
                ray_address=ray_address,
                resume=resume,
            )
        else:
            results = (
                (
                    u,
                    *run_batch_episode(
                        d, out, cfg, output_format=output_format, progress=progress, resume=resume
                    ),
                )
                for u, d in todo
            )
        try:
            for uuid, rd, r in results:
                report["episodes"][uuid] = rd
                bars.update(rd)
                if on_episode is not None and r is not None:
                    on_episode(r)
                if time.perf_counter() - last_write > report_every_s:
                    summarise()
                    _write_json(out / "report.json", report)
                    last_write = time.perf_counter()
        finally:
            bars.close()
            if hasattr(results, "close"):
                results.close()
        summarise()
        _write_json(out / "report.json", report)
    return report


class _BatchBars:
    """Two tqdm bars: episodes (finished of all, skipped ones counted at once) and clips written."""

    def __init__(self, total: int, already: int, enabled: bool) -> None:
        self.ep = self.clips = None
        if enabled:
            from tqdm.auto import tqdm

            self.ep = tqdm(total=total, initial=already, desc="episodes", unit="ep", position=0)
            self.clips = tqdm(desc="clips", unit="clip", position=1)
        self.failed = 0

    def update(self, entry: dict) -> None:
        self.failed += entry.get("status") == "failed"
        if self.ep is not None:
            self.ep.update(1)
            self.ep.set_postfix(failed=self.failed, refresh=False)
            self.clips.update(len(entry.get("clips") or []))

    def close(self) -> None:
        if self.ep is not None:
            self.ep.close()
            self.clips.close()


__all__ = [
    "AnnotateConfig",
    "EpisodeResult",
    "Timings",
    "annotate_batch",
    "annotate_episode",
    "episode_status",
    "resume_key",
    "run_batch_episode",
]
