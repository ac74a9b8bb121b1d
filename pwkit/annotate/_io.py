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


def _resize(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    W, H = size
    if frames.shape[2] == W and frames.shape[1] == H:
        return frames
    interp = cv2.INTER_AREA if W < frames.shape[2] else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (W, H), interpolation=interp) for f in frames])


def _camera_timestamps(h5_path: Path, serial: str, n: int, fallback: np.ndarray) -> np.ndarray:
    import h5py

    key = H5_CAMERA_CAPTURE.format(serial=serial)
    with h5py.File(h5_path, "r") as f:
        if key in f:
            ts = np.asarray(f[key], dtype=np.int64)
        else:
            ts = np.asarray(fallback, dtype=np.int64)
    return ts[:n] if ts.shape[0] >= n else np.concatenate([ts, ts[-1:] + np.arange(1, n - ts.shape[0] + 1)])


def load_episode(
    episode_dir: str | os.PathLike,
    *,
    work_width: int = 640,
    conf_dirs: tuple[str | os.PathLike, ...] = (),
    calibration: str | os.PathLike | None = None,
    max_frames: int | None = None,
    include_wrist: bool = False,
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

    Returns:
        The aligned :class:`AnnotationEpisode`.

    Raises:
        FormatError: missing or unreadable files (named in the message), missing stereo video,
            missing intrinsics, or no external camera.
    """
    from pwkit.data.droid import camera_extrinsic, read_droid_episode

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
        ep = read_droid_episode(ep_dir, load_video=True, conf_dirs=conf_dirs)
    except OSError as e:  # h5py raises OSError on a truncated file
        raise FormatError(f"{ep_dir}: unreadable episode ({e})") from e
    ext = [c for c in ep.cameras.values() if c.role != "wrist"]
    if not ext:
        raise FormatError(f"{ep_dir}: metadata names no external camera (ext1_cam_serial / ext2_cam_serial)")
    h5_path = ep_dir / "trajectory.h5"
    T_rec = ep.n_frames
    stride = max(1, int(round(ep.hz / ANNOTATION_HZ)))

    def stream(c) -> tuple[np.ndarray, np.ndarray]:
        if c.left is None:
            raise FormatError(f"{ep_dir}: camera {c.serial}: no video decoded")
        if c.right is None:
            raise FormatError(
                f"{ep_dir / 'recordings' / 'MP4' / (c.serial + '-stereo.mp4')}: stereo video missing "
                "(annotation needs the side-by-side left|right MP4)"
            )
        if c.K_left is None:
            from pwkit.data.droid import conf_candidates

            looked = [str(p) for p in conf_candidates(c.serial, ep_dir, ep.metadata, conf_dirs)]
            hint = "" if conf_dirs else " (pass calibration=DIR / --calibration DIR for a folder of ZED .conf files)"
            raise FormatError(
                f"{ep_dir}: camera {c.serial} ({c.role}): no intrinsics; SN{c.serial}.conf is in none of "
                f"{looked}{hint}"
            )
        ts = _camera_timestamps(h5_path, c.serial, c.left.shape[0], ep.timestamps_ms)
        return ts, np.arange(c.left.shape[0])

    first = ext[0]
    cam_ts0, _ = stream(first)
    canon = cam_ts0[::stride]
    if max_frames is not None:
        canon = canon[: int(max_frames)]
    rec_idx = nearest_indices(ep.timestamps_ms, canon)

    def make(c) -> CameraStream:
        ts, _ = stream(c)
        idx = nearest_indices(ts, canon)
        vw, vh = c.left.shape[2], c.left.shape[1]
        s = work_width / vw
        size = (int(work_width), int(round(vh * s)))
        K = np.asarray(c.K_left, dtype=np.float64).copy()
        K = scale_intrinsics(K, (vw, vh), size)
        meta6 = ep.metadata.get(f"{c.role}_cam_extrinsics")
        if meta6 is not None and np.shape(meta6) == (6,):
            E = camera_extrinsic(np.asarray(meta6, dtype=np.float64))
        else:
            E = camera_extrinsic(np.asarray(c.extrinsics_left)[min(int(rec_idx[0]), T_rec - 1)])
        return CameraStream(
            serial=c.serial, role=c.role,
            left=_resize(c.left[idx], size), right=_resize(c.right[idx], size),
            K=K, baseline=float(c.baseline), extrinsic_init=E, frame_index=idx,
            video_size=(vw, vh),
        )

    cams = {c.serial: make(c) for c in ext}
    wrist = None
    if include_wrist:
        w = [c for c in ep.cameras.values() if c.role == "wrist"]
        if w and w[0].left is not None and w[0].K_left is not None:
            if w[0].right is None:
                w[0].right = w[0].left
            wrist = make(w[0])
    return AnnotationEpisode(
        uuid=ep.uuid, path=ep_dir, timestamps_ms=np.asarray(canon, dtype=np.int64),
        joint_positions=np.asarray(ep.joint_positions, dtype=np.float64)[rec_idx],
        gripper_position=np.asarray(ep.gripper_position, dtype=np.float64)[rec_idx],
        cartesian_position=np.asarray(ep.cartesian_position, dtype=np.float64)[rec_idx],
        recording_index=rec_idx, cameras=cams, wrist=wrist, metadata=dict(ep.metadata),
        hz=ep.hz / stride,
    )


__all__ = ["ANNOTATION_HZ", "AnnotationEpisode", "CameraStream", "load_episode", "nearest_indices", "scale_intrinsics"]
