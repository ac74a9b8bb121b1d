"""Intel RealSense through ``pyrealsense2``: a live camera, or a recording played back by the SDK.

A recording is the SDK's own rosbag2 file (``.db3``) with two pwkit JSON files beside it:
``<name>.camera.json`` (the camera's pose in the robot base, written by ``pwkit calibrate``)
and ``<name>.frames.json`` (timestamps and, when known, the robot joints of each frame).
:func:`record_realsense` writes such a recording from any :class:`RGBDFrame` s (simulated ones
included) through the SDK's software device and recorder, so no camera is needed to make one.

Depth is registered to the colour image: the sensor's depth is aligned with ``rs.align``; with
``depth="stereo"`` the infrared pair (streams 1 and 2) goes through pwkit's stereo stage (SGBM
by default, FoundationStereo when its weights are given) and is re-rendered in the colour camera
through the SDK's infrared-to-colour extrinsics.

Conventions: the SDK's extrinsics ``A -> B`` map points ``p_B = R p_A + t`` (R stored
column-major); metres; the SDK's timestamps are milliseconds, pwkit's seconds.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from pwkit.errors import ConfigError, FormatError, OptionalDependencyError

from ._files import read_camera_file, read_frames_file, write_camera_file, write_frames_file
from ._frame import (
    CameraSource,
    DepthSource,
    RGBDFrame,
    _as_rgb3,
    reproject_depth,
    stereo_depth_estimator,
)

INSTALL_HINT = "pip install pyrealsense2==2.59.1.11053  (or pip install 'pwkit[realsense]')"


def import_realsense():
    """``pyrealsense2``, or :class:`OptionalDependencyError` saying how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise OptionalDependencyError(
            f"RealSense cameras need the optional package 'pyrealsense2': {INSTALL_HINT} ({e})"
        ) from e
    return rs


def sidecar_paths(recording: str | Path) -> tuple[Path, Path]:
    """``(<name>.camera.json, <name>.frames.json)`` beside a recording ``<name>.db3``."""
    p = Path(recording)
    return p.with_suffix(".camera.json"), p.with_suffix(".frames.json")


def _rs_intrinsics(rs, K: np.ndarray, W: int, H: int):
    i = rs.intrinsics()
    i.width, i.height = int(W), int(H)
    i.fx, i.fy, i.ppx, i.ppy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _K_of(intr) -> np.ndarray:
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def _T_of(ext) -> np.ndarray:
    """4x4 of an SDK ``rs.extrinsics`` (rotation column-major)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(ext.rotation, dtype=np.float64).reshape(3, 3).T
    T[:3, 3] = np.asarray(ext.translation, dtype=np.float64)
    return T


def _rs_extrinsics(rs, T: np.ndarray):
    e = rs.extrinsics()
    e.rotation = [float(v) for v in np.asarray(T[:3, :3]).T.reshape(-1)]
    e.translation = [float(v) for v in T[:3, 3]]
    return e


def _same_camera(T: np.ndarray, K_a: np.ndarray, K_b: np.ndarray) -> bool:
    return bool(np.allclose(T, np.eye(4), atol=1e-9) and np.allclose(K_a, K_b))


def record_realsense(frames: Iterable[RGBDFrame], path: str | Path, *, infrared: bool = False,
                     fps: int = 15, overwrite: bool = False) -> Path:  # fmt: skip
    """Record frames of one camera into a RealSense SDK recording (software device + recorder).

    Writes ``path`` (rosbag2 ``.db3``: colour RGB8, depth Z16 in millimetres, and with
    ``infrared`` the Y8 infrared pair) and its two JSON files (:func:`sidecar_paths`). Colour,
    depth and the first infrared stream share one pinhole (the simulated left eye); the second
    infrared stream sits ``extras["baseline"]`` m along +x.

    Args:
        frames: frames of one camera; with ``infrared`` each needs ``extras["right"]`` (the
            right eye's (H, W, 3) image) and ``extras["baseline"]`` (m), as
            ``SimCameraSource(depth="stereo")`` gives.
        path: the recording, ending in ``.db3`` (the SDK writes rosbag2 only).
        infrared: also record the stereo pair as infrared streams 1 and 2.
        fps: the nominal stream rate stored in the file.
        overwrite: replace an existing recording.

    Returns:
        ``path``.
    """
    from pwkit.utils import atomic_path

    rs = import_realsense()
    path = Path(path)
    if path.suffix != ".db3":
        raise ConfigError(
            f"{path}: a RealSense recording must end in '.db3' (the SDK writes rosbag2 only)"
        )
    if path.exists() and not overwrite:
        raise ConfigError(f"{path}: exists; pass overwrite=True to replace it")
    frames = list(frames)
    if not frames:
        raise ConfigError("record_realsense: no frames given")
    f0 = frames[0]
    H, W = f0.depth.shape
    if infrared and not all("right" in f.extras and "baseline" in f.extras for f in frames):
        raise ConfigError(
            "record_realsense(infrared=True): every frame needs extras['right'] and extras['baseline'] "
            "(use SimCameraSource(..., depth='stereo'))"
        )
    for i, f in enumerate(frames):
        if f.depth.shape != (H, W) or not np.allclose(f.K, f0.K):
            raise ConfigError(
                f"frame {i}: size {f.depth.shape} / intrinsics differ from frame 0's; one camera per recording"
            )
    with atomic_path(path, keep_suffix=True) as tmp:
        dev = rs.software_device()
        dev.register_info(rs.camera_info.name, f"pwkit software camera {f0.name}".strip())
        dev.register_info(rs.camera_info.serial_number, f0.serial or "0")
        intr = _rs_intrinsics(rs, f0.K, W, H)
        depth_s, color_s = dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera")

        def stream(sensor, kind, index, uid, fmt, bpp):
            s = rs.video_stream()
            s.type, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.fmt = (
                kind,
                index,
                uid,
                W,
                H,
                fps,
                bpp,
                fmt,
            )
            s.intrinsics = intr
            return sensor.add_video_stream(s)

        prof = {
            "depth": stream(depth_s, rs.stream.depth, 0, 0, rs.format.z16, 2),
            "color": stream(color_s, rs.stream.color, 0, 1, rs.format.rgb8, 3),
        }
        if infrared:
            prof["ir1"] = stream(depth_s, rs.stream.infrared, 1, 2, rs.format.y8, 1)
            prof["ir2"] = stream(depth_s, rs.stream.infrared, 2, 3, rs.format.y8, 1)
        depth_s.add_read_only_option(rs.option.depth_units, 0.001)
        eye = np.eye(4)
        prof["depth"].register_extrinsics_to(prof["color"], _rs_extrinsics(rs, eye))
        if infrared:
            b = float(f0.extras["baseline"])
            T_r_l = eye.copy()
            T_r_l[0, 3] = -b  # a point in the left (ir1) frame seen from the right eye, b along +x
            prof["ir1"].register_extrinsics_to(prof["color"], _rs_extrinsics(rs, eye))
            prof["ir1"].register_extrinsics_to(prof["ir2"], _rs_extrinsics(rs, T_r_l))
            prof["depth"].register_extrinsics_to(prof["ir1"], _rs_extrinsics(rs, eye))
        rec = rs.recorder(str(tmp), dev)
        depth_profiles = [prof[k] for k in ("depth", "ir1", "ir2") if k in prof]
        depth_s.open(depth_profiles)
        color_s.open(prof["color"])
        depth_s.start(lambda fr: None)
        color_s.start(lambda fr: None)
        try:
            for i, f in enumerate(frames):
                depth_mm = np.where(f.depth > 0, np.rint(f.depth * 1000.0), 0)
                if depth_mm.max(initial=0) > 65535:
                    raise ConfigError(
                        f"frame {i}: depth beyond 65.535 m does not fit Z16 millimetres"
                    )
                images = [
                    (depth_s, prof["depth"], depth_mm.astype(np.uint16), 2),
                    (color_s, prof["color"], np.ascontiguousarray(f.rgb), 3),
                ]
                if infrared:
                    import cv2

                    grey = [
                        cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY)
                        for im in (f.rgb, f.extras["right"])
                    ]
                    images += [
                        (depth_s, prof["ir1"], grey[0], 1),
                        (depth_s, prof["ir2"], grey[1], 1),
                    ]
                for sensor, p, arr, bpp in images:
                    vf = rs.software_video_frame()
                    vf.pixels = np.ascontiguousarray(arr)
                    vf.bpp, vf.stride = bpp, W * bpp
                    vf.timestamp = float(f.timestamp) * 1000.0
                    vf.domain = rs.timestamp_domain.system_time
                    vf.frame_number = i
                    vf.profile = p.as_video_stream_profile()
                    if p is prof["depth"]:
                        vf.depth_units = 0.001
                    sensor.on_video_frame(vf)
        finally:
            for s in (depth_s, color_s):
                s.stop()
                s.close()
            del rec
            time.sleep(0.05)
    cam_file, frames_file = sidecar_paths(path)
    write_camera_file(cam_file, T_cam_world=f0.T_cam_world, serial=f0.serial, name=f0.name, size=(W, H),
                      calibration={"method": "given at recording"})  # fmt: skip
    write_frames_file(frames_file, [{"index": i, "timestamp": float(f.timestamp), "joints": f.joints}
                                    for i, f in enumerate(frames)])  # fmt: skip
    return path


class RealSenseSource(CameraSource):
    """A RealSense camera, live or played back from a recording, as calibrated RGB-D frames.

    Args:
        recording: a ``.db3`` recording to play back through the SDK (None: a live camera).
        serial: the live camera's serial number (None: the first one found).
        depth: ``"sensor"`` (the camera's depth, aligned to colour) or ``"stereo"`` (the infrared
            pair through ``estimator``; SGBM unless ``foundation_stereo`` names weights).
        camera_file: the camera file holding ``T_cam_world`` (default: ``<recording>.camera.json``).
        T_cam_world: (4, 4) world-to-camera to use instead of a camera file (e.g. the rough
            guess before ``pwkit calibrate``).
        width, height, fps: the live streams' mode.
        estimator, foundation_stereo: see :func:`stereo_depth_estimator`.
        timeout_s: how long :meth:`read` waits for a frame.

    Raises:
        OptionalDependencyError: ``pyrealsense2`` is not installed.
        FileNotFoundError: the recording is missing.
        ConfigError: no calibration (neither a camera file nor ``T_cam_world``), or the requested
            streams are not in the recording / camera.
    """

    def __init__(self, recording: str | Path | None = None, *, serial: str | None = None,
                 depth: DepthSource = "sensor", camera_file: str | Path | None = None,
                 T_cam_world: np.ndarray | None = None, width: int = 640, height: int = 480, fps: int = 30,
                 estimator=None, foundation_stereo: str | None = None, timeout_s: float = 5.0) -> None:  # fmt: skip
        rs = import_realsense()
        if depth not in ("sensor", "stereo"):
            raise ConfigError(f"depth: unknown {depth!r}; choose from ['sensor', 'stereo']")
        self._rs, self.depth_mode, self.timeout_ms = rs, depth, int(timeout_s * 1000)
        self.recording = Path(recording) if recording is not None else None
        if self.recording is not None and not self.recording.is_file():
            raise FileNotFoundError(f"RealSense recording {self.recording}: no such file")
        if camera_file is None and self.recording is not None:
            camera_file = sidecar_paths(self.recording)[0]
        self.camera_file = Path(camera_file) if camera_file is not None else None
        self._T = None
        self.calibration: dict = {}
        if T_cam_world is not None:
            self.set_extrinsic(T_cam_world)
        elif self.camera_file is not None and self.camera_file.exists():
            self.reload_calibration()
        else:
            raise ConfigError(
                f"RealSense camera: no calibration: {self.camera_file} is missing and no T_cam_world "
                "was given (pass a rough guess, then run `pwkit calibrate`)"
            )
        self.records = []
        if self.recording is not None and sidecar_paths(self.recording)[1].exists():
            self.records = read_frames_file(sidecar_paths(self.recording)[1])
        self._records_by_index = {
            int(r["index"]): r for r in self.records if isinstance(r.get("index"), int)
        }
        self.estimator = (
            stereo_depth_estimator(estimator, foundation_stereo=foundation_stereo)
            if depth == "stereo"
            else None
        )
        self._pipe = self._playback = None
        self._queue = None
        if self.recording is not None:
            streams, device = self._open_playback(rs)
        else:
            self._pipe = rs.pipeline()
            cfg = rs.config()
            if serial is not None:
                cfg.enable_device(str(serial))
            cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
            if depth == "sensor":
                cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            else:
                cfg.enable_stream(rs.stream.infrared, 1, width, height, rs.format.y8, fps)
                cfg.enable_stream(rs.stream.infrared, 2, width, height, rs.format.y8, fps)
            try:
                profile = self._pipe.start(cfg)
            except RuntimeError as e:
                raise ConfigError(
                    f"RealSense live camera {serial or '(first found)'}: cannot start streaming ({e})"
                ) from e
            self._running = True
            device = profile.get_device()
            streams = {
                (s.stream_type(), s.stream_index()): s.as_video_stream_profile()
                for s in profile.get_streams()
            }
        self.serial = (
            device.get_info(rs.camera_info.serial_number)
            if device.supports(rs.camera_info.serial_number)
            else ""
        )
        self.name = str(self.calibration.get("name", "")) or self.serial
        need = [(rs.stream.color, 0)] + (
            [(rs.stream.depth, 0)]
            if depth == "sensor"
            else [(rs.stream.infrared, 1), (rs.stream.infrared, 2)]
        )
        missing = [f"{k[0]}({k[1]})" for k in need if k not in streams]
        if missing:
            self.close()
            raise ConfigError(
                f"RealSense {self.recording or 'camera'}: streams {missing} missing for depth={depth!r} "
                f"(has {sorted(f'{k[0]}({k[1]})' for k in streams)})"
            )
        self._color = streams[(rs.stream.color, 0)]
        self.K = _K_of(self._color.get_intrinsics())
        self.size = (self._color.height(), self._color.width())
        self._need, self._pending, self._last = need, {}, -1
        if depth == "sensor":
            self._align = rs.align(rs.stream.color)
            dprof = streams[(rs.stream.depth, 0)]
            self.K_depth = _K_of(dprof.get_intrinsics())
            T = _T_of(dprof.get_extrinsics_to(self._color))
            same = (
                _same_camera(T, self.K_depth, self.K)
                and (dprof.height(), dprof.width()) == self.size
            )
            self._T_color_depth = None if same else T
        else:
            ir1, ir2 = streams[(rs.stream.infrared, 1)], streams[(rs.stream.infrared, 2)]
            self.K_ir = _K_of(ir1.get_intrinsics())
            self.baseline = float(np.linalg.norm(_T_of(ir1.get_extrinsics_to(ir2))[:3, 3]))
            self.T_color_ir = _T_of(ir1.get_extrinsics_to(self._color))
            if not self.baseline > 0:
                self.close()
                raise FormatError(
                    f"RealSense {self.recording or 'camera'}: infrared 1 -> 2 extrinsics give no baseline"
                )
        self._i = 0

    def _open_playback(self, rs):
        """Play the recording through the SDK's playback device, not as fast as the file allows but
        every frame: the playback is paused while its sensors start, so no stream loses its
        first frames, and frames are matched by frame number."""
        import queue

        try:
            device = rs.context().load_device(str(self.recording))
        except RuntimeError as e:
            raise FormatError(
                f"RealSense recording {self.recording}: the SDK cannot open it ({e})"
            ) from e
        pb = device.as_playback()
        pb.set_real_time(False)
        self._playback, self._queue, self._sensors = pb, queue.Queue(), []
        streams = {}
        for sensor in device.query_sensors():
            profiles = sensor.get_stream_profiles()
            for p in profiles:
                if p.is_video_stream_profile():
                    streams[(p.stream_type(), p.stream_index())] = p.as_video_stream_profile()
            self._sensors.append((sensor, profiles))
        q = self._queue

        def on_frame(fr):
            p = fr.get_profile()
            units = fr.as_depth_frame().get_units() if fr.is_depth_frame() else 1.0
            q.put(((p.stream_type(), p.stream_index()), np.asanyarray(fr.get_data()).copy(),
                   float(fr.get_timestamp()), float(units), int(fr.get_frame_number())))  # fmt: skip

        pb.pause()
        for sensor, profiles in self._sensors:
            sensor.open(profiles)
            sensor.start(on_frame)
        self._running = True
        pb.resume()
        return streams, device

    def reload_calibration(self) -> None:
        """Re-read the camera file (after ``pwkit calibrate`` wrote it)."""
        cam = read_camera_file(self.camera_file)
        self.calibration = cam
        self.set_extrinsic(cam["T_cam_world"])

    def _joints_at(self, t: float, number: int) -> np.ndarray | None:
        """Joints of the frame recorded as SDK frame ``number`` at time ``t`` (s): the frames
        file's record with that index (pwkit's recordings number frames so), else the record
        within half a frame period of ``t``; None when none matches."""
        if not self.records:
            return None
        by_index = self._records_by_index
        if number in by_index:
            return by_index[number].get("joints")
        ts = np.array([r["timestamp"] for r in self.records])
        k = int(np.argmin(np.abs(ts - t)))
        gaps = np.diff(np.sort(ts))
        gaps = gaps[gaps > 0]
        tol = 0.5 * float(gaps.min()) if len(gaps) else 1e-3  # half a frame period
        return self.records[k].get("joints") if abs(ts[k] - t) <= tol else None

    def _next_set(self) -> dict:
        """The next complete set of the needed streams: key -> (image, timestamp ms, depth units).

        A live camera's sets come matched by the SDK's syncer; a played-back recording's frames
        are matched by frame number (the pipeline's syncer drops or repeats frames in playback)."""
        if self._playback is not None:
            return self._next_played()
        while True:
            ok, fs = self._pipe.try_wait_for_frames(self.timeout_ms)
            if not ok:
                raise TimeoutError(
                    f"RealSense camera {self.serial}: no frames within {self.timeout_ms} ms"
                )
            if self.depth_mode == "sensor":
                fs = self._align.process(fs)
            got = {}
            for fr in fs:
                p = fr.get_profile()
                key = (p.stream_type(), p.stream_index())
                if key in self._need:
                    units = fr.as_depth_frame().get_units() if fr.is_depth_frame() else 1.0
                    got[key] = (np.asanyarray(fr.get_data()).copy(), float(fr.get_timestamp()), float(units),
                                int(fr.get_frame_number()))  # fmt: skip
            if all(k in got for k in self._need):
                return got

    def _next_played(self) -> dict:
        import queue

        rs = self._rs
        while True:
            try:
                key, img, t, units, n = self._queue.get(timeout=0.2)
            except queue.Empty:
                if (
                    self._playback.current_status() == rs.playback_status.stopped
                    and self._queue.empty()
                ):
                    raise StopIteration from None
                continue
            if key not in self._need or n <= self._last:
                continue
            d = self._pending.setdefault(n, {})
            d[key] = (img, t, units, n)
            if all(k in d for k in self._need):
                for m in [
                    m for m in self._pending if m < n
                ]:  # older incomplete sets never complete
                    del self._pending[m]
                self._last = n
                return self._pending.pop(n)

    def read(self) -> RGBDFrame:
        rs = self._rs
        if not getattr(self, "_running", False):
            raise StopIteration
        got = self._next_set()
        rgb, t_ms, _, number = got[(rs.stream.color, 0)]
        if self.depth_mode == "sensor":
            d, _, units, _ = got[(rs.stream.depth, 0)]
            depth = d.astype(np.float32) * np.float32(units)
            if self.recording is not None and self._T_color_depth is not None:
                depth = reproject_depth(depth, self.K_depth, self._T_color_depth, self.K, self.size)
        else:
            left = _as_rgb3(got[(rs.stream.infrared, 1)][0])
            right = _as_rgb3(got[(rs.stream.infrared, 2)][0])
            d_ir = np.asarray(
                self.estimator(left, right, self.K_ir, self.baseline), dtype=np.float32
            )
            if _same_camera(self.T_color_ir, self.K_ir, self.K) and d_ir.shape == self.size:
                depth = d_ir
            else:
                depth = reproject_depth(d_ir, self.K_ir, self.T_color_ir, self.K, self.size)
        t = t_ms / 1000.0
        f = RGBDFrame(rgb, depth, self.K, self._extrinsic(np.eye(4)), timestamp=t, serial=self.serial, name=self.name,
                      joints=self._joints_at(t, number if self.recording is not None else -1), index=self._i)  # fmt: skip
        self._i += 1
        return f

    def close(self) -> None:
        if getattr(self, "_running", False):
            self._running = False
            if self._pipe is not None:
                self._pipe.stop()
            for sensor, _ in getattr(self, "_sensors", []):
                sensor.stop()
                sensor.close()


__all__ = ["RealSenseSource", "import_realsense", "record_realsense", "sidecar_paths"]
