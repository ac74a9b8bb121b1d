"""Episode loading for annotation: a DROID raw episode aligned to the 7.5 Hz annotation timeline.

Conventions:
    - The canonical timeline is the first external camera's capture timestamps (DROID's
      ``observation/timestamp/cameras/<serial>_estimated_capture``, falling back to the robot's
      ``read_end``), subsampled by ``round(hz / 7.5)`` (15 Hz -> every second frame).
    - Every camera stream and the robot state are aligned to that timeline by nearest timestamp.
    - Images are resized to the working width (default 640, i.e. half of DROID's 1280x720) and
      intrinsics scaled with them (pixel centres at integers, see :func:`scale_intrinsics`).
    - Extrinsics are world-to-camera 4x4 (OpenCV axes), world = robot base.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwkit.errors import ConfigError, FormatError

ANNOTATION_HZ = 7.5
H5_CAMERA_CAPTURE = "observation/timestamp/cameras/{serial}_estimated_capture"


@dataclass
class CameraStream:
    """One stereo camera on the canonical timeline. T frames at the working resolution.

    left / right: (T, H, W, 3) uint8 RGB. K: (3, 3) left intrinsics at (W, H); baseline: m.
    extrinsic_init: (4, 4) world-to-camera from the episode's calibration (metadata).
    frame_index: (T,) index of each frame in the recording.
    """

    serial: str
    role: str
    left: np.ndarray
    right: np.ndarray | None
    K: np.ndarray
    baseline: float
    extrinsic_init: np.ndarray
    frame_index: np.ndarray
    video_size: tuple[int, int]

    @property
    def size(self) -> tuple[int, int]:
        """(W, H) of the working images."""
        return int(self.left.shape[2]), int(self.left.shape[1])


@dataclass
class AnnotationEpisode:
    """A DROID episode on the 7.5 Hz annotation timeline.

    timestamps_ms: (T,) int64. joint_positions: (T, 7) rad. gripper_position: (T,) DROID [0, 1].
    cartesian_position: (T, 6) panda_link8 pose (DROID 6-vector). recording_index: (T,) index
    of each canonical frame in the robot-state stream. cameras: the external cameras by serial.
    """

    uuid: str
    path: Path
    timestamps_ms: np.ndarray
    joint_positions: np.ndarray
    gripper_position: np.ndarray
    cartesian_position: np.ndarray
    recording_index: np.ndarray
    cameras: dict[str, CameraStream]
    wrist: CameraStream | None = None
    metadata: dict = field(default_factory=dict)
    hz: float = ANNOTATION_HZ
    alignment: dict = field(default_factory=dict)
    """How frames were matched to trajectory rows: per camera video frames, timestamp rows,
    duplicated and dropped frames, the estimated clock offset (ms) and whether it was applied."""

    @property
    def n_frames(self) -> int:
        return int(self.timestamps_ms.shape[0])

    @property
    def finger_joint(self) -> np.ndarray:
        """(T,) Robotiq ``finger_joint`` rad (= 0.725 * DROID gripper position)."""
        from pwkit.robot import DROID_GRIPPER_TO_FINGER_JOINT

        return (self.gripper_position * DROID_GRIPPER_TO_FINGER_JOINT).astype(np.float64)

    @property
    def q(self) -> np.ndarray:
        """(T, 8) joint vector of ``pwkit.robot.franka_robotiq_2f85()`` (7 arm + finger_joint)."""
        return np.concatenate([self.joint_positions, self.finger_joint[:, None]], axis=1)


def nearest_indices(source_ts: np.ndarray, target_ts: np.ndarray) -> np.ndarray:
    """For each target timestamp the index of the nearest source timestamp (ties: earlier).

    Args:
        source_ts: (S,) sorted timestamps. target_ts: (T,) timestamps.

    Returns:
        (T,) int64 indices into ``source_ts``.
    """
    s = np.asarray(source_ts, dtype=np.float64)
    t = np.asarray(target_ts, dtype=np.float64)
    if s.ndim != 1 or s.size == 0:
        raise FormatError(f"timestamps: expected a non-empty 1-D array, got shape {s.shape}")
    j = np.clip(np.searchsorted(s, t), 1, max(1, s.size - 1))
    if s.size == 1:
        return np.zeros(t.shape, dtype=np.int64)
    left = s[j - 1]
    right = s[j]
    pick = np.where(np.abs(t - left) <= np.abs(right - t), j - 1, j)
    return pick.astype(np.int64)


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics (3, 3) of an image resized from ``src_size`` to ``dst_size`` (W, H), pixel
    centres at integers: ``f' = f s``, ``c' = (c + 0.5) s - 0.5`` (what ``cv2.resize`` samples)."""
    sx = dst_size[0] / src_size[0]
    sy = dst_size[1] / src_size[1]
    K2 = np.asarray(K, dtype=np.float64).copy()
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5
    return K2


def _camera_timestamps(h5_path: Path, serial: str, n: int, fallback: np.ndarray) -> tuple[np.ndarray, int]:
    """(n,) capture times (ms) of a camera's n video frames and how many rows the file had.

    DROID's ``<serial>_estimated_capture`` (else the robot's ``read_end``); a shorter array is
    extended at its median interval, a longer one cut (both show in the alignment report)."""
    import h5py

    key = H5_CAMERA_CAPTURE.format(serial=serial)
    with h5py.File(h5_path, "r") as f:
        ts = np.asarray(f[key] if key in f else fallback, dtype=np.int64)
    rows = int(ts.shape[0])
    if rows >= n:
        return ts[:n], rows
    step = int(np.median(np.diff(ts))) if rows > 1 else 67
    return np.concatenate([ts, ts[-1] + step * np.arange(1, n - rows + 1)]), rows


def load_episode(
    episode_dir: str | os.PathLike,
    *,
    work_width: int = 640,
    conf_dirs: tuple[str | os.PathLike, ...] = (),
    calibration: str | os.PathLike | None = None,
    max_frames: int | None = None,
    include_wrist: bool = False,
    min_offset_correlation: float = 0.6,
) -> AnnotationEpisode:
    """Read a DROID raw episode and align it to the 7.5 Hz annotation timeline.

    Args:
        episode_dir: folder with ``metadata_<uuid>.json``, ``trajectory.h5`` and
            ``recordings/MP4/<serial>-stereo.mp4``.
        work_width: width of the working images (height follows the aspect ratio).
        conf_dirs: extra folders holding ZED ``SN<serial>.conf`` calibration files.
        calibration: one more such folder, searched first among them (``pwkit annotate
            --calibration DIR``). The episode's own ``calibration/`` folder always wins.
        max_frames: keep at most this many canonical frames (None: all).
        include_wrist: also load the wrist camera (needed by the VGGT initialiser only).
        min_offset_correlation: apply a camera's estimated clock offset only when its image
            motion correlates at least this well with the robot's joint speed.

    Returns:
        The aligned :class:`AnnotationEpisode`.

    Raises:
        FormatError: missing or unreadable files (named in the message), missing stereo video,
            missing intrinsics, or no external camera.
    """
    from pwkit.data.droid import (
        camera_extrinsic,
        conf_candidates,
        iter_video,
        probe_video,
        read_droid_episode,
        read_zed_conf,
    )

    ep_dir = Path(episode_dir)
    if not ep_dir.is_dir():
        raise FormatError(f"{ep_dir}: episode folder does not exist")
    if work_width < 64:
        raise ConfigError(f"work_width: expected >= 64, got {work_width!r}")
    h5 = ep_dir / "trajectory.h5"
    if h5.exists():
        import h5py

        try:
            with h5py.File(h5, "r"):
                pass
        except OSError as e:
            raise FormatError(f"{h5}: not a readable HDF5 file ({e}); expected DROID's trajectory.h5") from e
    if calibration is not None:
        if not Path(calibration).is_dir():
            raise ConfigError(f"calibration: {calibration} is not a folder (expected one holding SN<serial>.conf files)")
        conf_dirs = (calibration, *conf_dirs)
    try:
        ep = read_droid_episode(ep_dir, load_video=False, conf_dirs=conf_dirs)
    except OSError as e:  # h5py raises OSError on a truncated file
        raise FormatError(f"{ep_dir}: unreadable episode ({e})") from e
    ext = [c for c in ep.cameras.values() if c.role != "wrist"]
    if not ext:
        raise FormatError(f"{ep_dir}: metadata names no external camera (ext1_cam_serial / ext2_cam_serial)")
    h5_path = ep_dir / "trajectory.h5"
    T_rec = ep.n_frames
    stride = max(1, int(round(ep.hz / ANNOTATION_HZ)))
    mp4 = ep_dir / "recordings" / "MP4"

    def prepare(c, need_stereo: bool = True) -> dict:
        """Video geometry, intrinsics and the de-duplicated capture timeline of one camera."""
        stereo = mp4 / f"{c.serial}-stereo.mp4"
        if not stereo.exists():
            if need_stereo:
                raise FormatError(f"{stereo}: stereo video missing (annotation needs the side-by-side left|right MP4)")
            stereo = mp4 / f"{c.serial}.mp4"
        Wv, Hv, n_video = probe_video(stereo)
        is_sbs = stereo.name.endswith("-stereo.mp4")
        vw, vh = (Wv // 2 if is_sbs else Wv), Hv
        conf = next((p for p in conf_candidates(c.serial, ep_dir, ep.metadata, conf_dirs) if p.exists()), None)
        if conf is None:
            looked = [str(p) for p in conf_candidates(c.serial, ep_dir, ep.metadata, conf_dirs)]
            hint = "" if conf_dirs else " (pass calibration=DIR / --calibration DIR for a folder of ZED .conf files)"
            raise FormatError(
                f"{ep_dir}: camera {c.serial} ({c.role}): no intrinsics; SN{c.serial}.conf is in none of "
                f"{looked}{hint}"
            )
        K_video, _, baseline = read_zed_conf(conf, (vw, vh))
        ts, ts_rows = _camera_timestamps(h5_path, c.serial, n_video, ep.timestamps_ms)
        uniq = np.concatenate([[True], np.diff(ts) > 0])  # a repeated capture time: a duplicated frame
        step = float(np.median(np.diff(ts[uniq]))) if uniq.sum() > 1 else 1000.0 / ep.hz
        gaps = np.diff(ts[uniq]) / step if uniq.sum() > 1 else np.zeros(0)
        return {"path": stereo, "stereo": is_sbs, "video_size": (vw, vh), "K_video": K_video, "baseline": baseline,
                "frames": np.nonzero(uniq)[0], "ts": ts[uniq].astype(np.float64), "conf": str(conf),
                "report": {"video_frames": int(n_video), "timestamp_rows": int(ts_rows),
                           "duplicated_frames": int((~uniq).sum()),
                           "dropped_frames": int(np.clip(np.rint(gaps) - 1, 0, None).sum()),
                           "frame_interval_ms": round(step, 2), "calibration": str(conf)}}  # fmt: skip

    preps = {c.serial: prepare(c) for c in ext}
    # per-camera clock offsets against the robot, from image motion vs joint speed
    offsets = {}
    for c in ext:
        pr = preps[c.serial]
        meta6 = ep.metadata.get(f"{c.role}_cam_extrinsics")
        E0 = camera_extrinsic(np.asarray(meta6 if meta6 is not None else c.extrinsics_left[0], dtype=np.float64))
        q8 = np.concatenate([ep.joint_positions, ep.gripper_position[:, None] * 0.725], 1)
        off, corr = estimate_clock_offset(pr["path"], pr["frames"], pr["ts"], ep.timestamps_ms, q8,
                                          K=pr["K_video"], extrinsic=E0, stereo=pr["stereo"])  # fmt: skip
        use = bool(np.isfinite(off) and corr >= min_offset_correlation)
        offsets[c.serial] = off if use else 0.0
        pr["report"].update(clock_offset_ms=None if not np.isfinite(off) else round(float(off), 1),
                            clock_offset_correlation=round(float(corr), 3), clock_offset_applied=use)  # fmt: skip
        pr["ts"] = pr["ts"] - offsets[c.serial]
    first = preps[ext[0].serial]
    canon = first["ts"][::stride]
    if max_frames is not None:
        canon = canon[: int(max_frames)]
    rec_idx = nearest_indices(ep.timestamps_ms, canon)

    def make(c, pr) -> CameraStream:
        j = nearest_indices(pr["ts"], canon)
        idx = pr["frames"][j]  # video frame of each canonical frame
        vw, vh = pr["video_size"]
        size = (int(work_width), int(round(vh * work_width / vw)))
        K = scale_intrinsics(np.asarray(pr["K_video"], dtype=np.float64), (vw, vh), size)
        left = np.zeros((len(idx), size[1], size[0], 3), np.uint8)
        right = np.zeros_like(left) if pr["stereo"] else None
        where: dict[int, list[int]] = {}
        for k, i in enumerate(idx):
            where.setdefault(int(i), []).append(k)
        seen = set()
        for i, lf, rf in iter_video(pr["path"], keep=where, size=size, stereo=pr["stereo"]):
            seen.add(i)
            left[where[i]] = lf
            if right is not None:
                right[where[i]] = rf
        missing = sorted(set(where) - seen)
        if missing:
            raise FormatError(f"{pr['path']}: frames {missing[:5]} (of {len(missing)}) do not decode; the container "
                              f"reports {pr['report']['video_frames']} frames")  # fmt: skip
        meta6 = ep.metadata.get(f"{c.role}_cam_extrinsics")
        if meta6 is not None and np.shape(meta6) == (6,):
            E = camera_extrinsic(np.asarray(meta6, dtype=np.float64))
        else:
            E = camera_extrinsic(np.asarray(c.extrinsics_left)[min(int(rec_idx[0]), T_rec - 1)])
        gap = np.abs(pr["ts"][j] - canon)
        pr["report"].update(matched_frames=int(len(idx)), max_match_gap_ms=round(float(gap.max()), 1) if len(gap) else 0.0)
        return CameraStream(serial=c.serial, role=c.role, left=left, right=right if right is not None else left,
                            K=K, baseline=float(pr["baseline"]), extrinsic_init=E, frame_index=idx,
                            video_size=(vw, vh))  # fmt: skip

    cams = {c.serial: make(c, preps[c.serial]) for c in ext}
    wrist = None
    if include_wrist:
        w = [c for c in ep.cameras.values() if c.role == "wrist"]
        if w:
            try:
                pw = prepare(w[0], need_stereo=False)
            except FormatError:
                pw = None
            if pw is not None:
                wrist = make(w[0], pw)
    robot_gap = np.abs(np.asarray(ep.timestamps_ms, np.float64)[rec_idx] - canon)
    alignment = {"cameras": {s: p["report"] for s, p in preps.items()}, "timeline_camera": ext[0].serial,
                 "robot_rows": int(T_rec), "max_robot_gap_ms": round(float(robot_gap.max()), 1) if len(robot_gap) else 0.0}  # fmt: skip
    return AnnotationEpisode(
        uuid=ep.uuid, path=ep_dir, timestamps_ms=np.rint(canon).astype(np.int64),
        joint_positions=np.asarray(ep.joint_positions, dtype=np.float64)[rec_idx],
        gripper_position=np.asarray(ep.gripper_position, dtype=np.float64)[rec_idx],
        cartesian_position=np.asarray(ep.cartesian_position, dtype=np.float64)[rec_idx],
        recording_index=rec_idx, cameras=cams, wrist=wrist, metadata=dict(ep.metadata),
        hz=ep.hz / stride, alignment=alignment,
    )


def estimate_clock_offset(video, frames, ts_ms, robot_ts_ms, joint_positions, *, K=None, extrinsic=None,
                          stereo: bool = True, max_offset_ms: float = 400.0, step_ms: float = 2.0,
                          thumb_width: int = 160, change_threshold: float = 10.0):
    """Offset (ms) of a camera's capture clock against the robot's, and how well it is determined.

    Two motion signals are correlated over candidate lags: the camera's (the share of pixels
    of consecutive grey thumbnails of the left view that change by more than
    ``change_threshold`` grey levels, per ms, at the midpoints of their capture times) and the
    robot's (with ``K`` and ``extrinsic``: the mean image speed of robot surface points
    projected through them, and the camera signal counted only inside the robot's image region
    over the episode; without: the joint speed ``|dq/dt|``). The lag with the highest Pearson
    correlation is the offset: ``camera time = robot time + offset``. A static episode gives no
    signal (correlation near 0); callers apply the offset only above a correlation threshold.

    Args:
        video: the camera's MP4. frames: (N,) video frame indices with (N,) capture ``ts_ms``.
        robot_ts_ms: (T,) robot timestamps; joint_positions: (T, 7) (or (T, 8) with the finger).
        K: (3, 3) at the video size; extrinsic: (4, 4) world-to-camera (an initial one will do).

    Returns:
        ``(offset_ms, peak_correlation)``; ``(nan, 0.0)`` when there is too little signal.
    """
    import cv2

    from pwkit.data.droid import iter_video, probe_video

    frames = np.asarray(frames)
    ts = np.asarray(ts_ms, dtype=np.float64)
    if len(frames) < 8:
        return float("nan"), 0.0
    Wv, Hv, _ = probe_video(video)
    vw = Wv // 2 if stereo else Wv
    tw, th = int(thumb_width), max(8, int(round(Hv * thumb_width / vw)))
    g = np.zeros((len(frames), th, tw), np.float32)
    pos = {int(f): k for k, f in enumerate(frames)}
    for i, lf, _ in iter_video(video, keep=pos, size=(tw, th), stereo=stereo):
        g[pos[i]] = cv2.cvtColor(lf, cv2.COLOR_RGB2GRAY)
    changed = np.abs(np.diff(g, axis=0)) > change_threshold  # (N-1, th, tw)
    rt = np.asarray(robot_ts_ms, dtype=np.float64)
    q = np.asarray(joint_positions, dtype=np.float64)
    if K is not None and extrinsic is not None:
        from pwkit.geometry import project_points

        from ._extrinsics import robot_points_world

        q8 = q if q.shape[1] == 8 else np.concatenate([q, np.zeros((len(q), 1))], 1)
        Ks = scale_intrinsics(K, (vw, Hv), (tw, th))
        pts = robot_points_world(q8, n=400, seed=3).astype(np.float64)  # (T, n, 3)
        uv, z = project_points(pts.reshape(-1, 3), Ks, np.asarray(extrinsic, dtype=np.float64))
        uv, z = uv.reshape(len(q), -1, 2), z.reshape(len(q), -1)
        ok = (z > 0.05) & (uv[..., 0] >= 0) & (uv[..., 0] < tw) & (uv[..., 1] >= 0) & (uv[..., 1] < th)
        region = np.zeros((th, tw), np.uint8)
        region[uv[..., 1][ok].astype(int), uv[..., 0][ok].astype(int)] = 1
        region = cv2.dilate(region, np.ones((9, 9), np.uint8)).astype(bool)
        if region.sum() < 20:
            return float("nan"), 0.0
        cam_sig = changed[:, region].mean(1)
        both = ok[1:] & ok[:-1]
        step = np.linalg.norm(np.diff(uv, axis=0), axis=-1)
        rob_sig = np.where(both, step, 0).sum(1) / np.maximum(both.sum(1), 1)
    else:
        cam_sig = changed.mean(axis=(1, 2))
        rob_sig = np.linalg.norm(np.diff(q, axis=0), axis=1)
    cam_sig = cam_sig / np.maximum(np.diff(ts), 1e-3)
    rob_sig = rob_sig / np.maximum(np.diff(rt), 1e-3)
    cam_t = 0.5 * (ts[1:] + ts[:-1])
    rob_t = 0.5 * (rt[1:] + rt[:-1])
    if rob_sig.std() <= 0 or cam_sig.std() <= 0:
        return float("nan"), 0.0
    lags = np.arange(-max_offset_ms, max_offset_ms + step_ms / 2, step_ms)
    lo = max(cam_t[0] - lags.min(), rob_t[0])
    hi = min(cam_t[-1] - lags.max(), rob_t[-1])
    grid = np.arange(lo, hi, step_ms * 5)
    if len(grid) < 10:
        return float("nan"), 0.0
    a = np.interp(grid[None, :] + lags[:, None], cam_t, cam_sig)  # camera signal at robot time + lag
    b = np.interp(grid, rob_t, rob_sig)[None, :]
    a = a - a.mean(1, keepdims=True)
    b = b - b.mean(1, keepdims=True)
    corr = (a * b).sum(1) / np.maximum(np.sqrt((a * a).sum(1) * (b * b).sum(1)), 1e-12)
    k = int(np.argmax(corr))
    return float(lags[k]), float(corr[k])


__all__ = ["ANNOTATION_HZ", "AnnotationEpisode", "CameraStream", "estimate_clock_offset", "load_episode", "nearest_indices",
           "scale_intrinsics"]
