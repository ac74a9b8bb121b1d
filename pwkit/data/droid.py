"""DROID raw episode layout: writer and reader, ZED ``.conf`` calibration files.

Layout of one episode directory (as in DROID's raw release, SVO files omitted)::

    <episode>/
      metadata_<uuid>.json          uuid, camera serials, ext1/ext2/wrist extrinsics (6-vectors), paths
      trajectory.h5                 observation/robot_state/..., observation/camera_extrinsics/..., action/...
      recordings/MP4/<serial>.mp4          left eye
      recordings/MP4/<serial>-stereo.mp4   left | right side by side
      calibration/SN<serial>.conf   ZED-style intrinsics per resolution + baseline (pwkit addition)
      ground_truth.json             simulated episodes only: true extrinsics / intrinsics per serial
      ground_truth.npz              simulated episodes only: larger truth arrays

Conventions:
    - ``cartesian_position`` is the ``panda_link8`` pose in the robot base frame as a DROID
      6-vector ``[x, y, z, rx, ry, rz]`` (extrinsic "xyz" Euler angles, see `pwkit.geometry`).
    - ``gripper_position`` is in [0, 1] (0 open); ``finger_joint = 0.725 * gripper_position``.
    - Camera extrinsics in ``trajectory.h5`` and the metadata are camera-to-base poses of the
      OpenCV camera frame (x right, y down, z forward) as 6-vectors, like DROID's calibration.
      ``ground_truth.json`` instead stores ``extrinsic`` as the 4x4 WORLD-TO-CAMERA matrix (the
      pwkit / PointWorld convention) and ``intrinsic`` as 3x3 at the stored video resolution.
    - Timestamps (``observation/timestamp/robot_state/read_end``) are integer milliseconds.
    - DROID itself stores no intrinsics. The reader takes them from ``SN<serial>.conf`` (the ZED
      SDK format: ``[LEFT_CAM_HD]`` fx, fy, cx, cy, distortion; ``[STEREO]`` Baseline in mm),
      found in the episode's ``calibration/`` folder (which wins) or in ``conf_dirs`` (e.g. a ZED
      settings folder for real DROID cameras), scaled to the video resolution when no section
      matches, and rectified the way the ZED SDK rectifies (see :mod:`pwkit.data._zed`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwkit._io import atomic_path, atomic_write_json, atomic_write_text
from pwkit.data._zed import ZED_RESOLUTIONS
from pwkit.errors import ConfigError, FormatError, ShapeError
from pwkit.robot import DROID_GRIPPER_TO_FINGER_JOINT

CAMERA_ROLES = ("ext1", "ext2", "wrist")
#: DROID gripper_position -> Robotiq finger_joint (pwkit.robot's constant).
FINGER_JOINT_PER_GRIPPER = DROID_GRIPPER_TO_FINGER_JOINT

H5_JOINT_POSITIONS = "observation/robot_state/joint_positions"
H5_CARTESIAN_POSITION = "observation/robot_state/cartesian_position"
H5_GRIPPER_POSITION = "observation/robot_state/gripper_position"
H5_JOINT_VELOCITIES = "observation/robot_state/joint_velocities"
H5_READ_START = "observation/timestamp/robot_state/read_start"
H5_READ_END = "observation/timestamp/robot_state/read_end"
H5_EXTRINSICS = "observation/camera_extrinsics"
H5_CAMERA_TYPE = "observation/camera_type"
H5_CAMERA_TIMESTAMPS = "observation/timestamp/cameras"
H5_CONTROLLER = "observation/controller_info"
H5_ACTION = "action"


@dataclass
class DroidCamera:
    """One ZED stereo camera of an episode.

    left / right: (T, H, W, 3) uint8 RGB video frames (None when not loaded).
    K_left / K_right: (3, 3) at the video resolution. baseline: m (right eye at +x of left).
    extrinsics_left / extrinsics_right: (T, 6) camera-to-base DROID 6-vectors (as calibrated).
    """

    serial: str
    role: str
    extrinsics_left: np.ndarray
    extrinsics_right: np.ndarray
    K_left: np.ndarray | None = None
    K_right: np.ndarray | None = None
    baseline: float = 0.12
    left: np.ndarray | None = None
    right: np.ndarray | None = None
    video_size: tuple[int, int] | None = None
    capture_timestamps_ms: np.ndarray | None = None
    """(N,) capture time of each of the N video frames on the camera's clock (written as
    ``<serial>_estimated_capture``; None: the robot timestamps, one frame per row)."""
    conf_text: str | None = None
    """A real ZED ``.conf`` to write as ``calibration/SN<serial>.conf`` instead of one made from
    ``K_left`` / ``K_right`` (which then hold the rectified pinhole of that file)."""


@dataclass
class DroidEpisode:
    """A DROID raw episode in memory. T frames at ``hz``.

    joint_positions (T, 7) rad; gripper_position (T,) in [0, 1]; cartesian_position (T, 6)
    panda_link8 pose; timestamps_ms (T,) int64; action_* arrays (T, ...) when present.
    """

    uuid: str
    joint_positions: np.ndarray
    gripper_position: np.ndarray
    cartesian_position: np.ndarray
    timestamps_ms: np.ndarray
    cameras: dict[str, DroidCamera]
    action_joint_position: np.ndarray | None = None
    action_gripper_position: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    hz: float = 15.0
    path: Path | None = None

    @property
    def n_frames(self) -> int:
        return int(self.joint_positions.shape[0])

    def camera(self, role: str) -> DroidCamera:
        """The camera with role ``"ext1"``, ``"ext2"`` or ``"wrist"``."""
        for c in self.cameras.values():
            if c.role == role:
                return c
        raise ConfigError(f"no camera with role {role!r}; have {[c.role for c in self.cameras.values()]}")


# ---------------------------------------------------------------------------------------------
# small helpers


def _write_json(path: Path, obj) -> None:
    atomic_write_json(path, obj, indent=2, sort_keys=False)


def _check(name: str, x: np.ndarray, shape: tuple) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape, strict=True)):
        want = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {x.shape}")
    return x


def _droid6_to_T(x: np.ndarray) -> np.ndarray:
    from pwkit.geometry import droid6_to_matrix

    return np.asarray(droid6_to_matrix(np.asarray(x, dtype=np.float64)))


def _T_to_droid6(T: np.ndarray) -> np.ndarray:
    from pwkit.geometry import matrix_to_droid6

    return np.asarray(matrix_to_droid6(np.asarray(T, dtype=np.float64)))


# ---------------------------------------------------------------------------------------------
# ZED .conf


def write_zed_conf(path: str | os.PathLike, K_left: np.ndarray, K_right: np.ndarray, baseline: float,
                   size: tuple[int, int]) -> Path:
    """Write a ZED-style ``SN<serial>.conf`` for a pinhole pair known at ``size`` (W, H).

    Every ZED resolution section is filled by scaling the given intrinsics (pixel-centre
    convention: ``c' = (c + 0.5) * s - 0.5``); distortion is zero; ``Baseline`` is in mm.
    """
    path = Path(path)
    W, H = size
    lines = []
    for res, (w, h) in ZED_RESOLUTIONS.items():
        sx, sy = w / W, h / H
        for eye, K in (("LEFT", K_left), ("RIGHT", K_right)):
            lines += [
                f"[{eye}_CAM_{res}]",
                f"fx={K[0, 0] * sx:.6f}",
                f"fy={K[1, 1] * sy:.6f}",
                f"cx={(K[0, 2] + 0.5) * sx - 0.5:.6f}",
                f"cy={(K[1, 2] + 0.5) * sy - 0.5:.6f}",
                "k1=0", "k2=0", "p1=0", "p2=0", "k3=0", "",
            ]
    lines += ["[STEREO]", f"Baseline={baseline * 1000.0:.6f}"]
    for res in ZED_RESOLUTIONS:
        lines += [f"TY_{res}=0", f"TZ_{res}=0", f"CV_{res}=0", f"RX_{res}=0", f"RZ_{res}=0"]
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def read_zed_conf(path: str | os.PathLike, size: tuple[int, int], *,
                  rectified: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Intrinsics of a ZED ``.conf`` at video ``size`` (W, H).

    Uses the section of that exact resolution when the file has one; otherwise scales the
    section with the same aspect ratio (HD preferred), so a 640x360 video reads ``*_CAM_HD`` at
    half scale.

    Args:
        rectified: return the rectified pair the ZED SDK serves (both eyes one pinhole, the
            rectified baseline; see :mod:`pwkit.data._zed` for the rule), which is what DROID's
            MP4s show. False: the raw factory pinholes and ``Baseline`` as written (distortion
            ignored).

    Returns:
        ``(K_left (3, 3), K_right (3, 3), baseline m)``.

    Raises:
        FormatError: missing sections/keys, or no section with a compatible aspect ratio.
    """
    from pwkit.data._zed import read_zed_calibration, rectify_zed

    calib = read_zed_calibration(path, size)
    if rectified:
        r = rectify_zed(calib)
        return r.K.copy(), r.K.copy(), float(r.baseline)
    return calib.left.K, calib.right.K, float(-calib.T[0])


# ---------------------------------------------------------------------------------------------
# video


def write_mp4(path: str | os.PathLike, frames: np.ndarray, *, fps: float = 15.0) -> Path:
    """Write (T, H, W, 3) uint8 RGB frames as MPEG-4 (OpenCV ``mp4v``), via a temp file."""
    import cv2

    path = Path(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ShapeError(f"{path.name}: expected (T, H, W, 3) uint8 frames, got {frames.shape} {frames.dtype}")
    T, H, W, _ = frames.shape
    with atomic_path(path, keep_suffix=True) as tmp:
        w = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (W, H))
        if not w.isOpened():
            raise FormatError(f"{path}: OpenCV cannot open an mp4v writer")
        for f in frames:
            w.write(np.ascontiguousarray(f[..., ::-1]))
        w.release()
    return path


def read_mp4(path: str | os.PathLike) -> np.ndarray:
    """Decode an MP4 to (T, H, W, 3) uint8 RGB."""
    import cv2

    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: video file missing")
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f[..., ::-1])
    cap.release()
    if not frames:
        raise FormatError(f"{path}: no decodable frames")
    return np.ascontiguousarray(np.stack(frames))


def probe_video(path: str | os.PathLike) -> tuple[int, int, int]:
    """``(width, height, frames)`` of a video file without decoding it (container metadata).

    Raises:
        FormatError: the file is missing or not a video OpenCV can open.
    """
    import cv2

    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: video file missing")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise FormatError(f"{path}: not a video OpenCV can open")
        W = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        H = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if W <= 0 or H <= 0:
        raise FormatError(f"{path}: the container reports no frame size")
    return W, H, n


def iter_video(path: str | os.PathLike, *, keep=None, size: tuple[int, int] | None = None, stereo: bool = False):
    """Decode a video as a stream: yields ``(index, left, right)`` uint8 RGB frames.

    Only frames whose index is in ``keep`` (None: all) are converted; each is resized to
    ``size`` (W, H) per eye right away (``INTER_AREA`` when shrinking), so memory holds one
    full-size frame at a time. With ``stereo`` the frame is a side-by-side ``left | right``
    pair and is split first; otherwise ``right`` is None.

    Raises:
        FormatError: the file is missing, or not a single frame decodes.
    """
    import cv2

    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: video file missing")
    keep = None if keep is None else {int(k) for k in keep}
    last = max(keep) if keep else None
    cap = cv2.VideoCapture(str(path))
    i = 0

    def fit(img):
        if size is None or (img.shape[1], img.shape[0]) == tuple(size):
            return np.ascontiguousarray(img[..., ::-1])
        interp = cv2.INTER_AREA if size[0] < img.shape[1] else cv2.INTER_LINEAR
        return cv2.resize(img, tuple(size), interpolation=interp)[..., ::-1].copy()

    try:
        while last is None or i <= last:
            if keep is not None and i not in keep:
                if not cap.grab():
                    break
                i += 1
                continue
            ok, f = cap.read()
            if not ok:
                break
            if stereo:
                w = f.shape[1] // 2
                yield i, fit(f[:, :w]), fit(f[:, w:])
            else:
                yield i, fit(f), None
            i += 1
    finally:
        cap.release()
    if i == 0:
        raise FormatError(f"{path}: no decodable frames")


# ---------------------------------------------------------------------------------------------
# writer


def write_droid_episode(
    episode_dir: str | os.PathLike,
    episode: DroidEpisode,
    *,
    ground_truth: dict | None = None,
    ground_truth_arrays: dict[str, np.ndarray] | None = None,
    video: bool = True,
) -> Path:
    """Write ``episode`` in DROID's raw layout under ``episode_dir`` (created).

    Args:
        episode_dir: the episode folder (DROID: ``<lab>/success/<date>/<timestamp>``).
        episode: robot states, camera extrinsics (as calibrated), intrinsics and video frames.
        ground_truth: JSON-able dict for ``ground_truth.json`` (simulated episodes); per serial
            at least ``extrinsic`` (4x4 world-to-camera) and ``intrinsic`` (3x3).
        ground_truth_arrays: arrays for ``ground_truth.npz`` (compressed).
        video: write the MP4s (needs ``left``/``right`` frames on every camera).

    Returns:
        The path of ``metadata_<uuid>.json``.
    """
    import h5py

    root = Path(episode_dir)
    root.mkdir(parents=True, exist_ok=True)
    T = episode.n_frames
    jp = _check("joint_positions", episode.joint_positions, (T, 7))
    gp = _check("gripper_position", episode.gripper_position, (T,))
    cp = _check("cartesian_position", episode.cartesian_position, (T, 6))
    ts = _check("timestamps_ms", episode.timestamps_ms, (T,)).astype(np.int64)
    if np.any((gp < 0) | (gp > 1)):
        raise ConfigError(f"gripper_position: expected values in [0, 1], got [{gp.min()}, {gp.max()}]")
    roles = {c.role for c in episode.cameras.values()}
    if not roles <= set(CAMERA_ROLES):
        raise ConfigError(f"camera roles {sorted(roles)}: expected a subset of {list(CAMERA_ROLES)}")

    # trajectory.h5
    h5_path = root / "trajectory.h5"
    with atomic_path(h5_path) as tmp, h5py.File(tmp, "w") as f:
        f[H5_JOINT_POSITIONS] = jp.astype(np.float64)
        f[H5_CARTESIAN_POSITION] = cp.astype(np.float64)
        f[H5_GRIPPER_POSITION] = gp.astype(np.float64)
        f[H5_JOINT_VELOCITIES] = np.gradient(jp, 1.0 / episode.hz, axis=0) if T > 1 else np.zeros_like(jp)
        f[H5_READ_START] = ts - 1
        f[H5_READ_END] = ts
        f["observation/timestamp/robot_state/robot_timestamp_seconds"] = ts // 1000
        f["observation/timestamp/robot_state/robot_timestamp_nanos"] = (ts % 1000) * 1_000_000
        for c in episode.cameras.values():
            f[f"{H5_EXTRINSICS}/{c.serial}_left"] = _check(f"{c.serial} extrinsics_left", c.extrinsics_left, (T, 6))
            f[f"{H5_EXTRINSICS}/{c.serial}_right"] = _check(f"{c.serial} extrinsics_right", c.extrinsics_right, (T, 6))
            f[f"{H5_CAMERA_TYPE}/{c.serial}"] = np.full(T, 0 if c.role == "wrist" else 1, dtype=np.int64)
            cts = ts if c.capture_timestamps_ms is None else np.asarray(c.capture_timestamps_ms, dtype=np.int64)
            f[f"{H5_CAMERA_TIMESTAMPS}/{c.serial}_estimated_capture"] = cts
        for k in ("controller_on", "movement_enabled"):
            f[f"{H5_CONTROLLER}/{k}"] = np.ones(T, dtype=bool)
        for k in ("failure", "success"):
            f[f"{H5_CONTROLLER}/{k}"] = np.zeros(T, dtype=bool)
        aj = episode.action_joint_position if episode.action_joint_position is not None else jp
        ag = episode.action_gripper_position if episode.action_gripper_position is not None else gp
        f[f"{H5_ACTION}/joint_position"] = _check("action_joint_position", aj, (T, 7)).astype(np.float64)
        f[f"{H5_ACTION}/gripper_position"] = _check("action_gripper_position", ag, (T,)).astype(np.float64)
        f[f"{H5_ACTION}/cartesian_position"] = cp.astype(np.float64)
        f[f"{H5_ACTION}/target_cartesian_position"] = cp.astype(np.float64)
        f[f"{H5_ACTION}/target_gripper_position"] = ag.astype(np.float64)
        f.attrs["pwkit_hz"] = float(episode.hz)

    # videos and calibration
    mp4 = root / "recordings" / "MP4"
    conf_paths = {}
    for c in episode.cameras.values():
        if video:
            if c.left is None or c.right is None:
                raise ConfigError(f"camera {c.serial}: left/right frames are needed to write video")
            write_mp4(mp4 / f"{c.serial}.mp4", c.left, fps=episode.hz)
            write_mp4(mp4 / f"{c.serial}-stereo.mp4", np.concatenate([c.left, c.right], axis=2), fps=episode.hz)
        if c.conf_text is not None:
            conf_paths[c.serial] = root / "calibration" / f"SN{c.serial}.conf"
            atomic_write_text(conf_paths[c.serial], c.conf_text)
        elif c.K_left is not None:
            size = c.video_size or (c.left.shape[2], c.left.shape[1])
            K_r = c.K_right if c.K_right is not None else c.K_left
            conf_paths[c.serial] = write_zed_conf(root / "calibration" / f"SN{c.serial}.conf", c.K_left, K_r, c.baseline, size)

    # metadata last but one (the sidecar after it), so a complete metadata file means complete data
    meta = dict(episode.metadata)
    meta.update(
        uuid=episode.uuid,
        hdf5_path="trajectory.h5",
        trajectory_length=T,
    )
    for c in episode.cameras.values():
        meta[f"{c.role}_cam_serial"] = c.serial
        meta[f"{c.role}_cam_extrinsics"] = [float(v) for v in np.asarray(c.extrinsics_left)[0]]
        meta[f"{c.role}_mp4_path"] = f"recordings/MP4/{c.serial}.mp4"
        meta[f"{c.role}_svo_path"] = f"recordings/SVO/{c.serial}.svo"
    meta.setdefault("pwkit", {})
    meta["pwkit"]["calibration_files"] = {s: str(p.relative_to(root)) for s, p in conf_paths.items()}
    meta["pwkit"]["hz"] = float(episode.hz)
    meta_path = root / f"metadata_{episode.uuid}.json"
    _write_json(meta_path, meta)

    if ground_truth is not None:
        _write_json(root / "ground_truth.json", ground_truth)
    if ground_truth_arrays:
        npz = root / "ground_truth.npz"
        with atomic_path(npz, keep_suffix=True) as tmp:
            np.savez_compressed(tmp, **ground_truth_arrays)
    return meta_path


# ---------------------------------------------------------------------------------------------
# reader


def find_droid_episodes(root: str | os.PathLike) -> list[Path]:
    """Episode folders (those holding a ``metadata_*.json``) under ``root``, sorted."""
    root = Path(root)
    return sorted({p.parent for p in root.rglob("metadata_*.json")})


def conf_candidates(serial: str, episode_dir: str | os.PathLike, meta: dict | None = None,
                    conf_dirs=()) -> list[Path]:
    """Where ``SN<serial>.conf`` is looked for, in order: the file the metadata names, the
    episode's own ``calibration/`` folder (these two win), then each of ``conf_dirs``."""
    ep = Path(episode_dir)
    rel = (meta or {}).get("pwkit", {}).get("calibration_files", {}).get(serial)
    cands = [ep / rel] if rel else []
    cands += [ep / "calibration" / f"SN{serial}.conf"]
    cands += [Path(d) / f"SN{serial}.conf" for d in conf_dirs]
    return cands


def _find_conf(serial: str, ep: Path, meta: dict, conf_dirs) -> Path | None:
    for c in conf_candidates(serial, ep, meta, conf_dirs):
        if c.exists():
            return c
    return None


def read_droid_episode(
    episode_dir: str | os.PathLike,
    *,
    load_video: bool = True,
    conf_dirs: tuple[str | os.PathLike, ...] = (),
    video_size: tuple[int, int] | None = None,
) -> DroidEpisode:
    """Read an episode written by :func:`write_droid_episode` or a real DROID raw episode.

    Args:
        episode_dir: the folder holding ``metadata_<uuid>.json`` and ``trajectory.h5``.
        load_video: decode the MP4s into ``left`` / ``right`` (from ``<serial>-stereo.mp4``,
            else the left-only ``<serial>.mp4``).
        conf_dirs: extra folders searched for ``SN<serial>.conf`` (real DROID cameras).
        video_size: (W, H) of the videos when ``load_video`` is False (for the intrinsics);
            otherwise read from the video.

    Raises:
        FormatError: no metadata file, missing trajectory keys, unreadable video.
    """
    import h5py

    ep = Path(episode_dir)
    metas = sorted(ep.glob("metadata_*.json"))
    if len(metas) != 1:
        raise FormatError(f"{ep}: expected exactly one metadata_<uuid>.json, found {[m.name for m in metas]}")
    meta = json.loads(metas[0].read_text())
    uuid = meta.get("uuid") or metas[0].stem[len("metadata_"):]
    h5_path = ep / "trajectory.h5"
    if not h5_path.exists():
        raise FormatError(f"{ep}: trajectory.h5 missing")
    with h5py.File(h5_path, "r") as f:
        def need(k):
            if k not in f:
                raise FormatError(f"{h5_path}: key {k!r} missing")
            return np.asarray(f[k])

        jp = need(H5_JOINT_POSITIONS)
        gp = need(H5_GRIPPER_POSITION)
        cpos = need(H5_CARTESIAN_POSITION)
        ts = need(H5_READ_END).astype(np.int64)
        hz = float(f.attrs.get("pwkit_hz", meta.get("pwkit", {}).get("hz", 15.0)))
        aj = np.asarray(f[f"{H5_ACTION}/joint_position"]) if f"{H5_ACTION}/joint_position" in f else None
        ag = np.asarray(f[f"{H5_ACTION}/gripper_position"]) if f"{H5_ACTION}/gripper_position" in f else None
        cams = {}
        for role in CAMERA_ROLES:
            serial = meta.get(f"{role}_cam_serial")
            if not serial:
                continue
            serial = str(serial)
            el = need(f"{H5_EXTRINSICS}/{serial}_left")
            er = np.asarray(f[f"{H5_EXTRINSICS}/{serial}_right"]) if f"{H5_EXTRINSICS}/{serial}_right" in f else el
            cams[serial] = DroidCamera(serial=serial, role=role, extrinsics_left=el, extrinsics_right=er)
    mp4 = ep / "recordings" / "MP4"
    for c in cams.values():
        size = video_size
        if load_video:
            stereo = mp4 / f"{c.serial}-stereo.mp4"
            if stereo.exists():
                sbs = read_mp4(stereo)
                w = sbs.shape[2] // 2
                c.left, c.right = sbs[:, :, :w], sbs[:, :, w:]
            else:
                c.left = read_mp4(mp4 / f"{c.serial}.mp4")
            size = (c.left.shape[2], c.left.shape[1])
        c.video_size = size
        conf = _find_conf(c.serial, ep, meta, conf_dirs)
        if conf is not None and size is not None:
            c.K_left, c.K_right, c.baseline = read_zed_conf(conf, size)
    return DroidEpisode(
        uuid=str(uuid), joint_positions=jp, gripper_position=gp, cartesian_position=cpos,
        timestamps_ms=ts, cameras=cams, action_joint_position=aj, action_gripper_position=ag,
        metadata=meta, hz=hz, path=ep,
    )


def read_droid_ground_truth(episode_dir: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
    """The simulator's truth sidecar: ``(ground_truth.json as dict, ground_truth.npz arrays)``.

    Raises:
        FormatError: the episode has no ``ground_truth.json`` (e.g. a real recording).
    """
    ep = Path(episode_dir)
    js = ep / "ground_truth.json"
    if not js.exists():
        raise FormatError(f"{ep}: no ground_truth.json (only simulated episodes carry one)")
    gt = json.loads(js.read_text())
    arrays = {}
    npz = ep / "ground_truth.npz"
    if npz.exists():
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files}
    return gt, arrays


def camera_T_world_cam(extrinsics6: np.ndarray) -> np.ndarray:
    """(..., 6) DROID camera-to-base 6-vectors -> (..., 4, 4) ``T_world_cam``."""
    return _droid6_to_T(extrinsics6)


def camera_extrinsic(extrinsics6: np.ndarray) -> np.ndarray:
    """(..., 6) DROID camera-to-base 6-vectors -> (..., 4, 4) world-to-camera (pwkit extrinsic)."""
    T = _droid6_to_T(extrinsics6)
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R, T[..., :3, 3])
    out[..., 3, 3] = 1
    return out


def pose_to_droid6(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 6) DROID 6-vectors."""
    return _T_to_droid6(T)


__all__ = [
    "CAMERA_ROLES",
    "DroidCamera",
    "DroidEpisode",
    "ZED_RESOLUTIONS",
    "camera_T_world_cam",
    "camera_extrinsic",
    "conf_candidates",
    "find_droid_episodes",
    "iter_video",
    "probe_video",
    "pose_to_droid6",
    "read_droid_episode",
    "read_droid_ground_truth",
    "read_mp4",
    "read_zed_conf",
    "write_droid_episode",
    "write_mp4",
    "write_zed_conf",
]
