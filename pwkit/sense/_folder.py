"""A folder of RGB-D frames: PNG colour, PNG uint16 depth in millimetres, JSON calibration.

Layout::

    folder/camera.json        pwkit camera file: K, T_cam_world, serial, name, width, height
    folder/frames.json        pwkit frames file: index, timestamp, joints, rgb / depth file names
    folder/000000_rgb.png     (H, W, 3) 8-bit colour
    folder/000000_depth.png   (H, W) 16-bit depth, mm, 0 = invalid

``pwkit calibrate`` writes the calibration into ``camera.json``, where the source reads it.
"""

from __future__ import annotations

import shutil
import uuid
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from pwkit.errors import ConfigError, FormatError
from pwkit.utils import atomic_write_bytes

from ._files import read_camera_file, read_frames_file, write_camera_file, write_frames_file
from ._frame import CameraSource, RGBDFrame

MM = 1000.0


def _depth_to_mm(depth: np.ndarray) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float64)
    if np.nanmax(d, initial=0.0) * MM > 65535:
        raise ConfigError(
            f"depth: values up to {np.nanmax(d):.2f} m do not fit uint16 millimetres (max 65.535 m)"
        )
    return np.where(np.isfinite(d) & (d > 0), np.rint(d * MM), 0).astype(np.uint16)


def write_rgbd_folder(
    frames: Iterable[RGBDFrame], path: str | Path, *, overwrite: bool = False
) -> Path:
    """Write frames of one camera as an RGB-D folder (built beside ``path``, renamed when done).

    Args:
        frames: frames of one camera (one size and intrinsics); the first frame's extrinsics go
            to ``camera.json``.
        path: the folder to create.
        overwrite: replace an existing folder.

    Returns:
        ``path``.

    Raises:
        ConfigError: ``path`` exists (without ``overwrite``), no frames, or frames that differ in
            size or intrinsics.
    """
    import cv2

    path = Path(path)
    if path.exists() and not overwrite:
        raise ConfigError(f"{path}: exists; pass overwrite=True to replace it")
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    try:
        recs, first = [], None
        for i, f in enumerate(frames):
            if first is None:
                first = f
            elif f.depth.shape != first.depth.shape or not np.allclose(f.K, first.K):
                raise ConfigError(
                    f"frame {i}: size {f.depth.shape} / intrinsics differ from frame 0's; one camera per folder"
                )
            rgb_name, depth_name = f"{i:06d}_rgb.png", f"{i:06d}_depth.png"
            ok1, rgb_png = cv2.imencode(".png", np.ascontiguousarray(f.rgb[..., ::-1]))
            ok2, depth_png = cv2.imencode(".png", _depth_to_mm(f.depth))
            if not (ok1 and ok2):
                raise FormatError(f"frame {i}: OpenCV could not encode PNG")
            atomic_write_bytes(tmp / rgb_name, rgb_png.tobytes())
            atomic_write_bytes(tmp / depth_name, depth_png.tobytes())
            recs.append({"index": i, "timestamp": float(f.timestamp), "joints": f.joints, "rgb": rgb_name,
                         "depth": depth_name})  # fmt: skip
        if first is None:
            raise ConfigError("write_rgbd_folder: no frames given")
        write_camera_file(tmp / "camera.json", T_cam_world=first.T_cam_world, serial=first.serial, name=first.name,
                          K=first.K, size=(first.width, first.height))  # fmt: skip
        write_frames_file(tmp / "frames.json", recs)
        if path.exists():
            shutil.rmtree(path)
        tmp.rename(path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


class RGBDFolderSource(CameraSource):
    """Frames of an RGB-D folder (see the module docstring), in order.

    The extrinsics come from ``camera.json`` (re-read on :meth:`reload_calibration`).

    Args:
        path: the folder.

    Raises:
        FileNotFoundError: no folder, or ``camera.json`` / ``frames.json`` missing.
        FormatError: malformed JSON or images.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"RGB-D folder {self.path}: not a folder")
        self.camera_file = self.path / "camera.json"
        self.reload_calibration()
        if "K" not in self._camera:
            raise FormatError(
                f"{self.camera_file}: key 'K' missing (a folder carries its intrinsics)"
            )
        self.records = read_frames_file(self.path / "frames.json")
        self._i = 0

    def reload_calibration(self) -> None:
        """Re-read ``camera.json`` (after ``pwkit calibrate`` wrote it)."""
        self._camera = read_camera_file(self.camera_file)
        self.serial = str(self._camera.get("serial", ""))
        self.name = str(self._camera.get("name", ""))

    def __len__(self) -> int:
        return len(self.records)

    def frame(self, i: int) -> RGBDFrame:
        """Frame ``i`` (0-based)."""
        import cv2

        if not 0 <= i < len(self.records):
            raise IndexError(f"{self.path}: frame {i} out of range [0, {len(self.records)})")
        r = self.records[i]
        for key in ("rgb", "depth"):
            if key not in r:
                raise FormatError(f"{self.path / 'frames.json'}: frames[{i}]: key {key!r} missing")
        rgb = cv2.imread(str(self.path / r["rgb"]), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(self.path / r["depth"]), cv2.IMREAD_UNCHANGED)
        if rgb is None or depth is None:
            raise FormatError(f"{self.path}: frame {i}: cannot read {r['rgb']!r} or {r['depth']!r}")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise FormatError(
                f"{self.path / r['depth']}: expected a 16-bit single-channel PNG (mm), got {depth.dtype} {depth.shape}"
            )
        return RGBDFrame(rgb[..., ::-1].copy(), depth.astype(np.float32) / MM, self._camera["K"],
                         self._extrinsic(self._camera["T_cam_world"]), timestamp=float(r["timestamp"]),
                         serial=self.serial, name=self.name, joints=r.get("joints"), index=int(r.get("index", i)))  # fmt: skip

    def read(self) -> RGBDFrame:
        if self._i >= len(self.records):
            raise StopIteration
        f = self.frame(self._i)
        self._i += 1
        return f


__all__ = ["RGBDFolderSource", "write_rgbd_folder"]
