"""The sample data set: simulated DROID-format episodes and ground-truth training clips.

``generate_samples(out, seed=N)`` writes, deterministically from the seed:

- ``out/droid/<lab>/success/<date>/<stamp>/``: K DROID raw episodes (two external ZED stereo
  cameras + wrist, 15 Hz, MP4 left and side-by-side stereo, ZED ``.conf`` per serial, metadata
  extrinsics with seeded calibration noise, ``ground_truth.json`` + ``ground_truth.npz``);
- ``out/wds/{train,test}/``: M PointWorld training clips as WebDataset shards (released naming,
  ``metadata_rank0.json``), split by scene so no scene is in both;
- ``out/h5/{train,test}/<uuid>.h5`` (with ``h5=True``): the same clips in the released H5 layout;
- ``out/MANIFEST.json``: what was generated, from which seed, sizes and timings, and every file
  under ``droid/``, ``wds/``, ``h5/`` with its size and SHA-256. It is written last: a folder
  without it (or whose files differ from it, see :func:`check_samples`) is not a finished set.

Nothing else in ``out`` is touched (the committed ``data/samples`` keeps ``checkpoints/`` and
``README.md`` beside the generated folders), and existing ``droid/``, ``wds/``, ``h5/`` are
replaced only when the manifest of an earlier run vouches for their content (else ``force=True``).
"""

from __future__ import annotations

import datetime
import json
import os
import time
import uuid as _uuid
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pwkit._io import atomic_write_json
from pwkit.data import keys as K
from pwkit.errors import ConfigError
from pwkit.geometry import axis_angle_to_matrix, invert_transform, make_transform
from pwkit.sim._scene import SceneConfig

#: Default skill mix for training clips: each scene draws among the skills it allows (a drawer
#: skill needs a drawer, ``push_door`` a door, ``tool_sweep`` the stick and puck), so the
#: family skills weigh more to make up for the scenes without their objects; ``cloth_drag``
#: brings its own cloth (:func:`pwkit.sim.scene_with_cloth`), so every scene allows it.
SKILL_WEIGHTS = {"push": 0.2, "grasp_lift": 0.16, "drag": 0.1, "sweep": 0.1, "open_drawer": 0.12,
                 "close_drawer": 0.12, "push_door": 0.3, "tool_sweep": 0.3, "reach": 0.06,
                 "cloth_drag": 0.15}  # fmt: skip
#: Scenes of the training clips: the task families' objects (doors, the stick and puck, slabs)
#: beside the default boxes, cylinders and drawers.
SAMPLE_SCENES = SceneConfig(door_prob=0.25, tool_prob=0.25, slab_prob=0.3)


@dataclass(frozen=True)
class SampleConfig:
    """Sizes of a generated sample set."""

    episodes: int = 1
    """DROID-format episodes under ``droid/``."""
    clips: int = 48
    """Training clips under ``wds/`` (train + test)."""
    test_fraction: float = 0.25
    """Share of scenes whose clips go to ``test``."""
    clips_per_scene: int = 4
    """At most this many clips per simulated scene (one every ``clip_every`` frames)."""
    clip_every: int = 10
    """Frames between clip starts within one recording (15 Hz frames)."""
    max_points: int = 1024
    """Tracks per camera and clip (after the 1 cm voxel pick)."""
    voxel: float = 0.01
    """Voxel size of the per-camera track subsampling, m."""
    video_size: tuple[int, int] = (640, 360)
    """(W, H) of the DROID MP4s."""
    calib_noise_m: float = 0.03
    """Translation error of the metadata calibration, m (exact norm, random direction)."""
    calib_noise_deg: float = 3.0
    """Rotation error of the metadata calibration, degrees (exact angle, random axis)."""
    samples_per_shard: int = 64
    """Clips per WDS tar."""
    episode_skills: tuple[str, ...] = ("grasp_lift",)
    """Skills run in sequence in each DROID episode (3-5 s each)."""
    h5: bool = False
    """Also write every clip as H5, one ``<uuid>.h5`` per scene under ``h5/{train,test}/``
    (doubles the size; off for the committed set)."""
    clip_cameras: tuple[str, ...] = ("ext1_left", "ext2_left")
    """Cameras of each training clip, stored as camera_0, camera_1, ... (add "wrist_left" for a
    moving third camera; each camera adds ~300 KB per clip)."""
    skill_weights: tuple[tuple[str, float], ...] | None = None
    """``(skill, weight)`` pairs: the skill mix of the training clips, exactly these skills
    (None: :data:`SKILL_WEIGHTS`)."""
    scene: SceneConfig = SAMPLE_SCENES
    """How the training clips' scenes are drawn."""

    def __post_init__(self) -> None:
        from pwkit.sim._skills import SKILLS

        if self.skill_weights is not None:
            w = dict(self.skill_weights)
            bad = sorted(set(w) - set(SKILLS))
            if bad or len(w) != len(self.skill_weights):
                raise ConfigError(f"SampleConfig.skill_weights: unknown or repeated skills {bad!r}; "
                                  f"choose from {list(SKILLS)}")  # fmt: skip
            if any(not np.isfinite(x) or x < 0 for x in w.values()) or sum(w.values()) <= 0:
                raise ConfigError(f"SampleConfig.skill_weights: weights must be >= 0 with a positive sum, got {w}")
        known = ("ext1_left", "ext1_right", "ext2_left", "ext2_right", "wrist_left", "wrist_right")
        bad = [c for c in self.clip_cameras if c not in known]
        if bad or not self.clip_cameras:
            raise ConfigError(f"SampleConfig.clip_cameras: unknown {bad!r} or empty; choose from {list(known)}")
        if self.episodes < 0 or self.clips < 0:
            raise ConfigError(f"SampleConfig: episodes/clips must be >= 0, got {self.episodes!r}/{self.clips!r}")
        if not 0.0 <= self.test_fraction < 1.0:
            raise ConfigError(f"SampleConfig.test_fraction: expected in [0, 1), got {self.test_fraction!r}")


def _uuid_from(rng: np.random.Generator) -> str:
    return str(_uuid.UUID(bytes=rng.bytes(16), version=4))


def _noisy(T: np.ndarray, rng: np.random.Generator, m: float, deg: float) -> np.ndarray:
    """``T`` with a rotation error of exactly ``deg`` and a translation error of exactly ``m``."""
    axis = rng.normal(size=3)
    dirn = rng.normal(size=3)
    R = axis_angle_to_matrix(axis, np.deg2rad(deg)) @ T[:3, :3]
    t = T[:3, 3] + dirn / np.linalg.norm(dirn) * m
    return make_transform(R, t)


def _pick_skill(env, rng: np.random.Generator, weights: dict[str, float] = SKILL_WEIGHTS) -> str | None:
    """A skill drawn from ``weights`` among those the scene allows; None if it allows none."""
    from pwkit.sim._skills import scene_allows

    names = [k for k, x in weights.items() if x > 0 and scene_allows(env, k)]
    if not names:  # e.g. only open_drawer asked for, and this scene has no drawer
        return None
    w = np.array([weights[k] for k in names])
    return str(rng.choice(names, p=w / w.sum()))


def _plan(env, skill: str, rng: np.random.Generator):
    from pwkit.sim._skills import make_skill_plan, prepare_skill

    prepare_skill(env, skill, rng)
    plan = make_skill_plan(env, skill, rng)
    if plan.ik_error > 0.01:
        return None
    return plan


# ---------------------------------------------------------------------------------------------
# training clips


def generate_clips(n_clips: int, *, seed: int, config: SampleConfig = SampleConfig(), log=None):
    """Yield ``(split, raw_sample)`` for ``n_clips`` clips over freshly sampled scenes."""
    from pwkit.sim._clips import build_clips, clip_frames, motion_starts
    from pwkit.sim._env import SimConfig, TabletopEnv
    from pwkit.sim._record import record_episode

    rng = np.random.default_rng([seed, 1])
    weights = SKILL_WEIGHTS if config.skill_weights is None else dict(config.skill_weights)
    env = None
    made = 0
    scene_i = 0
    unusable = 0  # scenes in a row where no asked-for skill applies
    test_every = int(round(1 / config.test_fraction)) if config.test_fraction > 0 else 0
    try:
        while made < n_clips:
            if unusable >= 200:
                raise ConfigError(f"skill weights {weights}: none of these skills applied to 200 "
                                  "scenes in a row (open_drawer needs a drawer in the scene)")  # fmt: skip
            scene_seed = int(rng.integers(2**31))
            srng = np.random.default_rng(scene_seed)
            if env is None:
                env = TabletopEnv(seed=scene_seed, config=SimConfig(scene=config.scene))
            else:
                env.reset(scene_seed)
            skill = _pick_skill(env, srng, weights)
            unusable = unusable + 1 if skill is None else 0
            if skill == "cloth_drag":
                from pwkit.sim._skills import scene_with_cloth

                env.reset(scene=scene_with_cloth(env.scene, srng))
            plan = None if skill is None else _plan(env, skill, srng)
            scene_i += 1
            if plan is None:
                continue
            k = min(config.clips_per_scene, n_clips - made)
            chosen: list[int] = []

            def pick(rec, k=k, chosen=chosen):
                chosen[:] = motion_starts(rec, k, min_gap=config.clip_every // 2 + 1)
                return chosen

            def depth_at(rec, chosen=chosen):
                return sorted({int(f) for s in chosen for f in clip_frames(s)})

            rec = record_episode(env, plan.q_targets, cameras=config.clip_cameras, rgb_frames=pick,
                                 depth_frames=depth_at)
            starts = list(chosen)
            if not starts:
                continue
            split = "test" if test_every and scene_i % test_every == 0 else "train"
            uid = _uuid_from(np.random.default_rng([scene_seed, 7]))  # stable across code changes
            for s in build_clips(rec, starts, uuid=uid, rng=srng, voxel=config.voxel,
                                 max_points=config.max_points, cameras=config.clip_cameras):
                made += 1
                yield split, s
            if log:
                log(f"scene {scene_i}: {skill} -> {made}/{n_clips} clips")
    finally:
        if env is not None:
            env.close()


# ---------------------------------------------------------------------------------------------
# DROID episodes


def simulate_droid_episode(seed: int, *, config: SampleConfig = SampleConfig(), calibrations: dict | None = None):
    """Simulate one DROID episode; returns ``(DroidEpisode, ground_truth, arrays, lab_path)``.

    Args:
        calibrations: optional ``{"ext1": path, "ext2": path}`` of real ZED ``SN<serial>.conf``
            files. Such a camera takes the file's serial, its right eye moves to the file's
            stereo baseline, and its video is rendered as the raw distorted camera and then
            rectified the way the ZED SDK does (:mod:`pwkit.sim._zed_render`); its intrinsics
            (and the ground truth's) are the rectified pinhole, and the episode's
            ``calibration/SN<serial>.conf`` is the real file, unchanged.
    """
    from pwkit.data._zed import read_zed_calibration, rectify_zed
    from pwkit.data.droid import DroidCamera, DroidEpisode, pose_to_droid6
    from pwkit.robot import DROID_GRIPPER_TO_FINGER_JOINT
    from pwkit.sim._env import TabletopEnv
    from pwkit.sim._gt import compute_tracks
    from pwkit.sim._record import record_episode
    from pwkit.sim._zed_render import ZedEyeRenderer, render_video_through, set_stereo_baseline

    rng = np.random.default_rng([seed, 2])
    vw, vh = config.video_size
    calibrations = dict(calibrations or {})
    bad = sorted(set(calibrations) - {"ext1", "ext2"})
    if bad:
        raise ConfigError(f"calibrations: only the external cameras 'ext1', 'ext2' take a real calibration, got {bad}")
    rects = {role: rectify_zed(read_zed_calibration(p, (vw, vh))) for role, p in calibrations.items()}
    with TabletopEnv(seed=int(rng.integers(2**31))) as env:
        for role, r in rects.items():
            set_stereo_baseline(env, role, r.baseline)
        q_all = []
        plans = []
        start = env.get_state() if len(config.episode_skills) > 1 else None
        for skill in config.episode_skills:
            if skill == "open_drawer" and env.info.drawer_joint_qpos is None:
                skill = "push"
            plan = _plan(env, skill, rng)
            if plan is None:
                raise ConfigError(f"episode skill {skill!r} has no IK solution in scene seed {seed}")
            plans.append(plan)
            q_all.append(plan.q_targets)
            if len(plans) < len(config.episode_skills):
                env.apply_joint_targets(plan.q_targets)  # the next skill starts where this ends
        if start is not None:
            env.set_state(start)  # deterministic physics: the recording replays the planned motion
        q_targets = np.concatenate(q_all)
        gt_cams = ("ext1_left", "ext2_left", "wrist_left")
        eyes = [f"{c}_{e}" for c in ("ext1", "ext2", "wrist") for e in ("left", "right") if c not in rects]
        rec = record_episode(env, q_targets, cameras=gt_cams, rgb_frames=[0], video_eyes=eyes,
                             video_size=config.video_size)
        scene = env.scene
        serial = {c.name: c.serial for c in scene.cameras}
        baseline = {c.name: c.baseline for c in scene.cameras}
        for role, r in rects.items():
            zed = render_video_through(env, rec, role, {e: ZedEyeRenderer(r, e) for e in ("left", "right")})
            for e in ("left", "right"):
                rec.video[f"{role}_{e}"] = zed[e]
                rec.video_K[f"{role}_{e}"] = r.K.copy()
                rec.video_T_cam_world[f"{role}_{e}"] = np.broadcast_to(
                    env.extrinsic(f"{role}_{e}"), (rec.n_frames, 4, 4)).copy()
            serial[role] = Path(calibrations[role]).stem.removeprefix("SN")
            baseline[role] = r.baseline
        T_l8_wrist = invert_transform(rec.T_world_link8[0]) @ invert_transform(rec.video_T_cam_world["wrist_left"][0])
        T = rec.n_frames
        cams = {}
        truth_cams = {}
        arrays: dict[str, np.ndarray] = {}
        for role in ("ext1", "ext2", "wrist"):
            s = serial[role]
            T_wc_true = invert_transform(rec.video_T_cam_world[f"{role}_left"])  # (T, 4, 4)
            offset = make_transform(np.eye(3), [baseline[role], 0, 0])
            if role == "wrist":
                noisy_off = _noisy(T_l8_wrist, rng, config.calib_noise_m, config.calib_noise_deg)
                T_wc_noisy = rec.T_world_link8 @ noisy_off
            else:
                T_wc_noisy = np.broadcast_to(
                    _noisy(T_wc_true[0], rng, config.calib_noise_m, config.calib_noise_deg), (T, 4, 4)
                ).copy()
            K = rec.video_K[f"{role}_left"]
            cams[s] = DroidCamera(
                serial=s, role=role,
                extrinsics_left=pose_to_droid6(T_wc_noisy),
                extrinsics_right=pose_to_droid6(T_wc_noisy @ offset),
                K_left=K, K_right=rec.video_K[f"{role}_right"], baseline=baseline[role],
                left=rec.video[f"{role}_left"], right=rec.video[f"{role}_right"],
                video_size=(vw, vh),
                conf_text=Path(calibrations[role]).read_text() if role in rects else None,
            )
            truth_cams[s] = {
                "role": role,
                "extrinsic": rec.video_T_cam_world[f"{role}_left"][0].tolist(),
                "intrinsic": K.tolist(),
                "right_extrinsic": rec.video_T_cam_world[f"{role}_right"][0].tolist(),
                "baseline": baseline[role],
                "video_size": [vw, vh],
                "static": role != "wrist",
                "calibration_error": {
                    "translation_m": config.calib_noise_m, "rotation_deg": config.calib_noise_deg,
                },
            }
            cam = f"{role}_left"
            arrays[f"{s}_extrinsic"] = rec.video_T_cam_world[cam].astype(np.float64)
            arrays[f"{s}_depth_mm"] = np.clip(np.rint(rec.depth[cam] * 1000), 0, 65535).astype(np.uint16)
            arrays[f"{s}_depth_intrinsic"] = rec.K[cam]
            if role != "wrist":
                gt = compute_tracks(rec, cam, np.arange(T), voxel=0.015, max_points=1500, rng=rng)
                arrays[f"{s}_track_points"] = gt.points.astype(np.float32)
                arrays[f"{s}_track_visibility"] = gt.visibility
                arrays[f"{s}_track_depth_valid"] = gt.depth_valid
                arrays[f"{s}_track_pixels"] = gt.pixels.astype(np.int32)
        arrays["object_poses"] = rec.object_poses.astype(np.float32)
        arrays["joint_positions"] = rec.q.astype(np.float64)
        arrays["T_world_link8"] = rec.T_world_link8
        finger = rec.q[:, 7]
        g = np.clip(finger / DROID_GRIPPER_TO_FINGER_JOINT, 0.0, 1.0)
        ts = (1_700_000_000_000 + int(seed) * 1000 + np.rint(rec.times * 1000)).astype(np.int64)
        uid = _uuid_from(np.random.default_rng([seed, 7]))
        date = datetime.date(2026, 1, 1) + datetime.timedelta(days=int(seed) % 365)
        ep = DroidEpisode(
            uuid=uid,
            joint_positions=rec.q[:, :7],
            gripper_position=g,
            cartesian_position=pose_to_droid6(rec.T_world_link8),
            timestamps_ms=ts,
            cameras=cams,
            action_joint_position=rec.q_target[:, :7],
            action_gripper_position=np.clip(rec.q_target[:, 7] / DROID_GRIPPER_TO_FINGER_JOINT, 0, 1),
            hz=rec.hz,
            metadata={
                "lab": "PWKIT-SIM",
                "user": "pwkit",
                "date": date.isoformat(),
                "building": "sim",
                "scene_id": int(seed),
                "success": True,
                "robot_serial": "sim-panda",
                "current_task": " then ".join(p.skill.replace("_", " ") for p in plans),
                "pwkit": {
                    "simulated": True,
                    "seed": int(seed),
                    "calibration_noise": {"translation_m": config.calib_noise_m, "rotation_deg": config.calib_noise_deg},
                    "skills": [{"skill": p.skill, "target": p.target} for p in plans],
                },
            },
        )
        truth = {
            "note": "simulator ground truth; never read by annotation or training code",
            "world_frame": "robot base (panda_link0)",
            "cameras": truth_cams,
            "objects": [asdict(o) for o in scene.objects],
            "object_names": rec.object_names,
            "arrays": "ground_truth.npz: <serial>_extrinsic (T,4,4) world-to-camera per frame at "
                      "video res; <serial>_depth_mm (T,H,W) uint16 at 320x180 with "
                      "<serial>_depth_intrinsic; <serial>_track_* (T,N,...) tracks of the first "
                      "frame; object_poses (T,n,7); joint_positions (T,8); T_world_link8 (T,4,4)",
        }
        stamp = f"{date.strftime('%a_%b_%d')}_{uid[:8]}"
        lab_path = Path("PWKIT-SIM") / "success" / date.isoformat() / stamp
        return ep, truth, arrays, lab_path


# ---------------------------------------------------------------------------------------------
# everything


def _dir_size(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


#: The folders ``pwkit samples`` writes (and may replace); nothing else in ``out`` is touched.
SAMPLE_DIRS = ("droid", "wds", "h5")
MANIFEST = "MANIFEST.json"
_TMP_PREFIX = ".pwkit-samples-"


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _list_files(root: Path, subs=SAMPLE_DIRS) -> dict[str, dict]:
    """``{relative path: {"bytes": n, "sha256": hex}}`` of every file under ``root/<sub>``."""
    out: dict[str, dict] = {}
    for sub in subs:
        d = root / sub
        if d.is_dir():
            for f in sorted(q for q in d.rglob("*") if q.is_file()):
                out[f.relative_to(root).as_posix()] = {"bytes": f.stat().st_size, "sha256": _sha256(f)}
    return out


def _read_manifest(out: Path) -> dict | None:
    try:
        m = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("generator") == "pwkit samples" else None


def check_samples(out: str | os.PathLike, *, hashes: bool = True) -> list[str]:
    """What is wrong with the sample set in ``out`` (an empty list: complete and unchanged).

    A finished ``pwkit samples`` run leaves ``MANIFEST.json`` (written last) listing every file
    under ``droid/``, ``wds/`` and ``h5/`` with its size and SHA-256; this compares the folder
    with it: a missing, unreadable or foreign manifest, missing, changed or extra files, or an
    unfinished run's leftovers are reported. A manifest of an earlier pwkit (no file list) is
    checked by its per-folder byte totals and shard list instead.

    Args:
        out: the sample folder.
        hashes: also compare SHA-256 (else sizes only).
    """
    root = Path(out)
    if not root.is_dir():
        return [f"{root}: no such folder"]
    m = _read_manifest(root)
    if m is None:
        why = "missing" if not (root / MANIFEST).exists() else "unreadable or not written by 'pwkit samples'"
        return [f"{root / MANIFEST}: {why} (an unfinished or foreign run)"]
    problems: list[str] = []
    files = m.get("files")
    if isinstance(files, dict):
        have = {f.relative_to(root).as_posix(): f for sub in SAMPLE_DIRS if (root / sub).is_dir()
                for f in (root / sub).rglob("*") if f.is_file()}  # fmt: skip
        for rel, info in sorted(files.items()):
            f = have.pop(rel, None)
            if f is None:
                problems.append(f"{root / rel}: listed in {MANIFEST} but missing")
            elif f.stat().st_size != info.get("bytes"):
                problems.append(f"{f}: {f.stat().st_size} bytes, {MANIFEST} says {info.get('bytes')}")
            elif hashes and _sha256(f) != info.get("sha256"):
                problems.append(f"{f}: content differs from {MANIFEST} (sha256)")
        problems += [f"{f}: not listed in {MANIFEST}" for _, f in sorted(have.items())]
    else:  # an earlier pwkit's manifest: per-folder byte totals and the shard list
        for sub, n in dict(m.get("bytes", {})).items():
            got = _dir_size(root / sub) if (root / sub).is_dir() else None
            if got != n:
                problems.append(f"{root / sub}: {got} bytes, {MANIFEST} says {n}")
        for shards in dict(m.get("shards", {})).values():
            problems += [f"{root / rel}: listed in {MANIFEST} but missing" for rel in shards if not (root / rel).is_file()]
    problems += [f"{p}: left by an unfinished 'pwkit samples' run" for p in sorted(root.glob(_TMP_PREFIX + "*"))]
    return problems


def _replaceable(out: Path, force: bool) -> None:
    """Raise unless every file in the existing ``droid/``, ``wds/``, ``h5/`` of ``out`` was
    written by an earlier run, or ``force``.

    A file counts as written by pwkit samples when ``MANIFEST.json`` lists it, or the manifest
    a killed run left in ``out/.pwkit-samples-*/`` does; a folder of an earlier pwkit's manifest
    (no file list) counts when its byte total matches the manifest's.
    """
    present = [sub for sub in SAMPLE_DIRS if (out / sub).exists()]
    if force or not present:
        return
    manifests = [m for m in [_read_manifest(out), *(_read_manifest(d) for d in sorted(out.glob(_TMP_PREFIX + "*"))
                                                    if d.is_dir())] if m is not None]  # fmt: skip
    if not manifests:
        raise ConfigError(
            f"{out}: holds {', '.join(s + '/' for s in present)} but no 'pwkit samples' {MANIFEST}, so they were "
            "not written by pwkit samples: choose an empty --out, move them away, or pass --force to replace them"
        )
    listed = {rel for m in manifests if isinstance(m.get("files"), dict) for rel in m["files"]}
    for sub in present:
        d = out / sub
        files = sorted(f.relative_to(out).as_posix() for f in d.rglob("*") if f.is_file()) if d.is_dir() else [sub]
        foreign = [rel for rel in files if rel not in listed]
        if not foreign:
            continue
        if any(not isinstance(m.get("files"), dict) and dict(m.get("bytes", {})).get(sub) == _dir_size(d)
               for m in manifests):  # an earlier pwkit's manifest, and nothing added since
            continue
        raise ConfigError(
            f"{out / foreign[0]}: not written by pwkit samples (not in {MANIFEST}"
            f"{f'; {len(foreign) - 1} more such files in {sub}/' if len(foreign) > 1 else ''}); replacing {sub}/ "
            "would delete it: move it away or pass --force"
        )


def _swap_in(out: Path, new: Path, manifest: dict) -> None:
    """Move ``new/<sub>`` into ``out`` in place of ``out/<sub>``, then write the manifest last.

    The old manifest goes first, so a run killed during the swap leaves no ``MANIFEST.json``
    (and ``check_samples`` says so); the replaced folders wait in ``out/.pwkit-samples-old-*``
    until the new manifest is written.
    """
    import shutil
    import tempfile

    # the new set's manifest waits beside it: a run killed during the swap leaves it, so the next
    # run knows the moved-in files are its own
    (new / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    old = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + "old-", dir=out))
    if (out / MANIFEST).exists():
        os.replace(out / MANIFEST, old / MANIFEST)
    for sub in SAMPLE_DIRS:
        if (out / sub).exists():
            os.replace(out / sub, old / sub)
        if (new / sub).exists():
            os.replace(new / sub, out / sub)
    atomic_write_json(out / MANIFEST, manifest, indent=2)
    shutil.rmtree(old, ignore_errors=True)


def generate_samples(
    out: str | os.PathLike,
    *,
    seed: int = 0,
    episodes: int | None = None,
    clips: int | None = None,
    config: SampleConfig | None = None,
    log=print,
    force: bool = False,
) -> dict:
    """Regenerate the sample set under ``out`` (see module docstring); return the manifest.

    Everything is written to ``out/.pwkit-samples-new-*`` first; only a finished run moves its
    ``droid/``, ``wds/`` (and ``h5/``) into place and then writes ``MANIFEST.json`` (last, with
    the size and SHA-256 of every file), so a killed run leaves the previous set intact or no
    manifest at all (see :func:`check_samples`). Other files in ``out`` are never touched.

    Args:
        out: output folder (created).
        seed: everything is drawn from this seed.
        episodes: DROID episodes (overrides ``config.episodes``).
        clips: training clips (overrides ``config.clips``).
        config: sizes; defaults to :class:`SampleConfig`.
        log: progress printer (None for quiet).
        force: replace existing ``droid/``, ``wds/``, ``h5/`` even when they are not exactly
            an earlier run's output (user files inside them are then deleted).

    Raises:
        ConfigError: ``out`` holds ``droid/``, ``wds/`` or ``h5/`` that an earlier run's
            manifest does not vouch for, and not ``force``.
    """
    import shutil
    import tempfile

    cfg = config or SampleConfig()
    if episodes is not None or clips is not None:
        import dataclasses

        cfg = dataclasses.replace(cfg, episodes=cfg.episodes if episodes is None else episodes,
                                  clips=cfg.clips if clips is None else clips)
    final = Path(out)
    if final.exists() and not final.is_dir():
        raise ConfigError(f"--out {final}: exists and is not a folder")
    final.mkdir(parents=True, exist_ok=True)
    _replaceable(final, force)
    for left in final.glob(_TMP_PREFIX + "*"):  # an earlier killed run's leftovers (only ever ours)
        shutil.rmtree(left, ignore_errors=True)
    work = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + "new-", dir=final))
    try:
        manifest = _generate_into(work, cfg, seed, log)
        manifest["files"] = _list_files(work)
        _swap_in(final, work, manifest)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if log:
        log(f"[samples] done: {manifest['clips']} clips, {len(manifest['droid_episodes'])} episodes, "
            f"{sum(manifest['bytes'].values()) / 1e6:.1f} MB in {sum(manifest['seconds'].values()):.0f} s -> {final}")
    return manifest


def _generate_into(out: Path, cfg: SampleConfig, seed: int, log) -> dict:
    """Write the sample set into the (empty, temporary) folder ``out``; return the manifest
    without its file list."""
    from pwkit.data import write_h5_clips, write_wds_shards
    from pwkit.data.droid import write_droid_episode
    from pwkit.sim._backend import render_backend

    t0 = time.perf_counter()
    eps = []
    for k in range(cfg.episodes):
        ep, truth, arrays, rel = simulate_droid_episode(seed * 1000 + k, config=cfg)
        write_droid_episode(out / "droid" / rel, ep, ground_truth=truth, ground_truth_arrays=arrays)
        eps.append({"uuid": ep.uuid, "path": str(Path("droid") / rel), "frames": ep.n_frames,
                    "seconds": ep.n_frames / ep.hz, "task": ep.metadata["current_task"]})
        if log:
            log(f"[samples] droid episode {k + 1}/{cfg.episodes}: {ep.n_frames} frames")
    t_eps = time.perf_counter() - t0
    t1 = time.perf_counter()
    by_split: dict[str, list[dict]] = {"train": [], "test": []}
    for split, s in generate_clips(cfg.clips, seed=seed, config=cfg, log=None):
        by_split[split].append(s)
        n = sum(len(v) for v in by_split.values())
        if log and n % 16 == 0:
            log(f"[samples] clips {n}/{cfg.clips} ({time.perf_counter() - t1:.0f} s)")
    shards = {}
    for split, samples in by_split.items():
        if samples:
            paths = write_wds_shards(samples, out / "wds", samples_per_shard=cfg.samples_per_shard,
                                     rank=0, split=split)
            shards[split] = [str(p.relative_to(out)) for p in paths]
            if cfg.h5:
                by_uuid: dict[str, list[dict]] = {}
                for smp in samples:
                    by_uuid.setdefault(smp[K.KEY].rsplit("-", 1)[0], []).append(smp)
                for uid, group in by_uuid.items():
                    write_h5_clips(group, out / "h5" / split / f"{uid}.h5", uuid=uid)
    t_clips = time.perf_counter() - t1
    manifest = {
        "generator": "pwkit samples",
        "seed": int(seed),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "render_backend": render_backend(),
        "droid_episodes": eps,
        "clips": {k: len(v) for k, v in by_split.items()},
        "shards": shards,
        "bytes": {k: _dir_size(out / k) for k in ("droid", "wds", "h5") if (out / k).exists()},
        "seconds": {"droid": round(t_eps, 1), "clips": round(t_clips, 1)},
    }
    return manifest
