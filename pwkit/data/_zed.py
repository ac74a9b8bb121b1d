"""ZED factory calibration (``SN<serial>.conf``) and the rectified stereo pair the ZED SDK serves.

A ZED ``.conf`` holds, per resolution, the *raw* (unrectified) pinhole and lens distortion of
each eye (``[LEFT_CAM_HD]`` ...) and, under ``[STEREO]``, the right eye's pose in the left eye's
frame: ``Baseline`` (mm), ``TY`` / ``TZ`` (mm; or per resolution ``TY_HD`` ...) and a rotation
vector ``RX_<res>``, ``CV_<res>``, ``RZ_<res>`` (rad). DROID's MP4s were exported from the SDK's
rectified views, so frames carry the *rectified* camera, not the raw one.

What is known (public sources):
    - The SDK's default views (``VIEW.LEFT`` / ``VIEW.RIGHT``) are rectified; after
      rectification both eyes share one ``fx, fy, cx, cy`` and have no distortion, and the SDK's
      ``raw`` calibration parameters are the factory values of the ``.conf``.
    - Stereolabs' own OpenCV sample (``zed-opencv-native``) rebuilds that rectification as
      ``R = Rodrigues([RX, CV, RZ])``, ``T = [-Baseline, TY, TZ]`` (the right eye's frame from the
      left's, ``x_r = R x_l + T``), OpenCV ``stereoRectify`` with ``CALIB_ZERO_DISPARITY`` and
      ``alpha = 0``, at the output size equal to the input size, with the Brown-Conrady
      coefficients ``k1, k2, p1, p2, k3``.

What is assumed here (not confirmed against the SDK's binary):
    - The rectifying rotations are those of ``stereoRectify`` with ``CALIB_ZERO_DISPARITY`` (the
      SDK sample's call), and the rectified baseline is ``|T|``.
    - The shared pinhole follows the ``alpha = 0`` idea (every output pixel valid in both eyes)
      by the explicit rule of :func:`alpha0_pinhole`, not by OpenCV's own ``alpha = 0`` search:
      measured on the 49 DROID files at HD, OpenCV's ``stereoRectify`` *with* the distortion
      terms returns absurd pinholes for some Brown-Conrady files (fx 7356, 2602, 859 px for a raw
      ~530 px; cx < 0), because it undistorts corner points through the ``k3`` polynomial where it
      folds over; on the well-behaved files it agrees with the rule here within a few pixels of
      focal. Which exact rule the SDK uses is not public; a few pixels of fx or cx is the residual
      uncertainty.
    - Files whose eyes carry ``k1, k2, k3, k4`` and no ``p1, p2`` (newer ZED Mini factory files)
      use the equidistant (Kannala-Brandt, OpenCV ``cv2.fisheye``) model. Inferred: a ray 35
      degrees off axis lands within 3 % of the same image radius under that reading as in a
      Brown-Conrady ZED Mini file of the same lens, while a Brown-Conrady reading of the same
      numbers is 20 % off.
    - A section of another resolution with the same aspect ratio is scaled with the pixel-centre
      rule ``c' = (c + 0.5) s - 0.5`` (the SDK ships exact sections for 2K, FHD, HD and VGA).

Conventions: pixels with centres at integers; ``rect_from_raw_left`` rotates raw-left camera
coordinates into the rectified left frame, the frame DROID's rectified images and extrinsics
refer to; metres throughout (the file's millimetres are converted).
"""

from __future__ import annotations

import configparser
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pwkit.errors import ConfigError, FormatError

#: ZED resolutions by conf section suffix (width, height).
ZED_RESOLUTIONS = {"2K": (2208, 1242), "FHD": (1920, 1080), "HD": (1280, 720), "VGA": (672, 376)}

BROWN = "brown"
FISHEYE = "fisheye"


@dataclass(frozen=True)
class ZedEye:
    """One raw eye: ``K`` (3, 3) at ``size``, ``dist`` coefficients and their ``model``.

    ``brown``: OpenCV order ``(k1, k2, p1, p2, k3)``; ``fisheye``: ``(k1, k2, k3, k4)``."""

    K: np.ndarray
    dist: np.ndarray
    model: str


@dataclass(frozen=True)
class ZedCalibration:
    """Raw factory calibration of one ZED at ``size`` (W, H).

    R: (3, 3) and T: (3,) m, the right eye's frame from the left's (``x_r = R x_l + T``)."""

    path: Path
    section: str
    size: tuple[int, int]
    left: ZedEye
    right: ZedEye
    R: np.ndarray
    T: np.ndarray

    @property
    def baseline(self) -> float:
        """Distance between the eyes, m."""
        return float(np.linalg.norm(self.T))


@dataclass(frozen=True)
class RectifiedStereo:
    """The rectified pair of :func:`rectify_zed`: both eyes share ``K`` (3, 3) at ``size``.

    rect_from_raw_left / rect_from_raw_right: (3, 3) rotations of raw-eye coordinates into the
    rectified frames (the rectified right frame is the rectified left one moved ``baseline``
    along +x). calibration: the raw calibration it came from."""

    K: np.ndarray
    baseline: float
    rect_from_raw_left: np.ndarray
    rect_from_raw_right: np.ndarray
    size: tuple[int, int]
    calibration: ZedCalibration

    def _eye(self, eye: str) -> tuple[ZedEye, np.ndarray]:
        if eye not in ("left", "right"):
            raise ConfigError(f"eye: expected 'left' or 'right', got {eye!r}")
        c = self.calibration
        return (
            (c.left, self.rect_from_raw_left)
            if eye == "left"
            else (c.right, self.rect_from_raw_right)
        )

    def rectify_points(self, eye: str, uv: np.ndarray) -> np.ndarray:
        """(N, 2) raw (distorted) pixels of ``eye`` -> (N, 2) rectified pixels."""
        import cv2

        e, R = self._eye(eye)
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if e.model == FISHEYE:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            out = cv2.fisheye.undistortPoints(pts, e.K, e.dist, R=R, P=self.K, criteria=crit)
        else:
            crit = (
                cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                100,
                1e-12,
            )  # converge, not 5 steps
            out = cv2.undistortPoints(pts, e.K, e.dist, R=R, P=self.K, criteria=crit)
        return out.reshape(-1, 2)

    def raw_points(self, eye: str, xyz_rect: np.ndarray) -> np.ndarray:
        """(N, 3) points in the rectified frame of ``eye`` -> (N, 2) raw (distorted) pixels."""
        import cv2

        e, R = self._eye(eye)
        p = np.asarray(xyz_rect, dtype=np.float64).reshape(-1, 3) @ R  # rect -> raw: R^T x
        rv = np.zeros(3)
        if e.model == FISHEYE:
            out, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), rv, rv, e.K, e.dist)
        else:
            out, _ = cv2.projectPoints(p, rv, rv, e.K, e.dist)
        return out.reshape(-1, 2)

    def maps(self, eye: str) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps (H, W) float32 from the raw image of ``eye`` to its rectified image."""
        import cv2

        e, R = self._eye(eye)
        if e.model == FISHEYE:
            return cv2.fisheye.initUndistortRectifyMap(
                e.K, e.dist, R, self.K, self.size, cv2.CV_32FC1
            )
        return cv2.initUndistortRectifyMap(e.K, e.dist, R, self.K, self.size, cv2.CV_32FC1)


def _read_conf(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser()
    try:
        with open(path) as f:
            cp.read_file(f)
    except (OSError, configparser.Error) as e:
        raise FormatError(f"{path}: not a readable ZED .conf ({e})") from e
    return cp


def pick_section(cp: configparser.ConfigParser, path: Path, size: tuple[int, int]) -> str:
    """The resolution suffix (``"HD"`` ...) to read for video ``size``: exact, else same aspect."""
    W, H = size
    cands = [r for r in ("HD", "FHD", "2K", "VGA") if f"LEFT_CAM_{r}" in cp]
    exact = [r for r in cands if ZED_RESOLUTIONS[r] == (W, H)]
    same = [
        r
        for r in cands
        if abs(ZED_RESOLUTIONS[r][0] / ZED_RESOLUTIONS[r][1] - W / H) < 0.01 * W / H
    ]
    pick = (exact or same or [None])[0]
    if pick is None:
        raise FormatError(f"{path}: no [LEFT_CAM_<res>] section matches video size {W}x{H} (sections: "
                          f"{cands}; resolutions {ZED_RESOLUTIONS})")  # fmt: skip
    return pick


def _scaled_K(fx, fy, cx, cy, sx, sy) -> np.ndarray:
    return np.array(
        [[fx * sx, 0, (cx + 0.5) * sx - 0.5], [0, fy * sy, (cy + 0.5) * sy - 0.5], [0, 0, 1.0]]
    )


def read_zed_calibration(path: str | os.PathLike, size: tuple[int, int]) -> ZedCalibration:
    """The raw calibration of a ZED ``.conf`` at video ``size`` (W, H).

    Raises:
        FormatError: unreadable file, no section for that size, a missing key (named).
    """
    path = Path(path)
    cp = _read_conf(path)
    res = pick_section(cp, path, size)
    w, h = ZED_RESOLUTIONS[res]
    sx, sy = size[0] / w, size[1] / h

    def num(sec: str, key: str, default: float | None = None) -> float:
        if sec in cp and key in cp[sec]:
            try:
                return float(cp[sec][key])
            except ValueError as e:
                raise FormatError(f"{path}: [{sec}] {key}={cp[sec][key]!r} is not a number") from e
        if default is None:
            raise FormatError(f"{path}: section [{sec}] lacks key {key!r}")
        return default

    def eye(name: str) -> ZedEye:
        sec = f"{name}_CAM_{res}"
        if sec not in cp:
            sec = f"LEFT_CAM_{res}"  # a file with one eye: both the same
        K = _scaled_K(*(num(sec, k) for k in ("fx", "fy", "cx", "cy")), sx, sy)
        keys = set(cp[sec])
        if "k4" in keys and not ({"p1", "p2"} & keys):
            return ZedEye(
                K, np.array([num(sec, k, 0.0) for k in ("k1", "k2", "k3", "k4")]), FISHEYE
            )
        return ZedEye(
            K, np.array([num(sec, k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")]), BROWN
        )

    import cv2

    st = "STEREO"
    if st not in cp or "Baseline" not in cp[st]:
        raise FormatError(f"{path}: [STEREO] Baseline (mm) missing")
    ty = num(st, f"TY_{res}", num(st, "TY", 0.0))
    tz = num(st, f"TZ_{res}", num(st, "TZ", 0.0))
    T = np.array([-num(st, "Baseline"), ty, tz]) / 1000.0
    rvec = np.array(
        [num(st, f"RX_{res}", 0.0), num(st, f"CV_{res}", 0.0), num(st, f"RZ_{res}", 0.0)]
    )
    R, _ = cv2.Rodrigues(rvec)
    return ZedCalibration(
        path=path,
        section=res,
        size=(int(size[0]), int(size[1])),
        left=eye("LEFT"),
        right=eye("RIGHT"),
        R=R,
        T=T,
    )


def _border(size: tuple[int, int], n: int = 32) -> np.ndarray:
    W, H = size
    xs, ys = np.linspace(0, W - 1, n), np.linspace(0, H - 1, n)
    return np.concatenate([np.stack([xs, np.zeros(n)], 1), np.stack([xs, np.full(n, H - 1.0)], 1),
                           np.stack([np.zeros(n), ys], 1), np.stack([np.full(n, W - 1.0), ys], 1)])  # fmt: skip


def rectify_zed(calib: ZedCalibration) -> RectifiedStereo:
    """The rectified pair the ZED SDK serves for ``calib`` (the rule in the module docstring).

    Rotations: OpenCV ``stereoRectify(..., flags=CALIB_ZERO_DISPARITY)`` of the raw pair (they
    do not depend on distortion). Shared pinhole: :func:`alpha0_pinhole`.

    Raises:
        FormatError: the rectified focal is implausible (outside 0.5-1.5x the raw focal).
    """
    import cv2

    c = calib
    z = np.zeros(5)
    R1, R2, *_ = cv2.stereoRectify(
        c.left.K,
        z,
        c.right.K,
        z,
        c.size,
        c.R,
        c.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0,
        newImageSize=c.size,
    )
    K = alpha0_pinhole(c, R1, R2)
    f_raw = min(c.left.K[1, 1], c.right.K[1, 1])
    if not 0.5 * f_raw < K[0, 0] < 1.5 * f_raw:
        raise FormatError(
            f"{c.path}: rectified focal {K[0, 0]:.1f} px is implausible for raw focal {f_raw:.1f} px "
            "(distortion coefficients that fold the image border?)"
        )
    return RectifiedStereo(
        K=K,
        baseline=c.baseline,
        rect_from_raw_left=R1,
        rect_from_raw_right=R2,
        size=c.size,
        calibration=c,
    )


def alpha0_pinhole(calib: ZedCalibration, R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """The shared rectified pinhole (3, 3) for rotations ``R1`` / ``R2`` by the ``alpha = 0`` rule.

    Each eye's raw image border, undistorted and rotated, bounds a region of the rectified
    normalised plane; the inner rectangle ``[a, b] x [c, d]`` is common to both eyes. The
    principal point keeps the mean image centre of the two eyes at the image centre
    (``c' = (W - 1) / 2 - f' m``, ``m`` the mean rectified normalised centre), and ``f'`` (= fx = fy)
    is the smallest focal for which the whole output image lies in that rectangle.
    """
    W, H = calib.size
    tmp = RectifiedStereo(
        K=np.eye(3),
        baseline=calib.baseline,
        rect_from_raw_left=R1,
        rect_from_raw_right=R2,
        size=calib.size,
        calibration=calib,
    )
    n = 64
    lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
    m = np.zeros(2)
    for e in ("left", "right"):
        b = tmp.rectify_points(e, _border(calib.size, n))
        top, bot, lft, rgt = b[:n, 1], b[n : 2 * n, 1], b[2 * n : 3 * n, 0], b[3 * n :, 0]
        lo = np.maximum(lo, [lft.max(), top.max()])
        hi = np.minimum(hi, [rgt.min(), bot.min()])
        m += tmp.rectify_points(e, np.array([[(W - 1) / 2, (H - 1) / 2]]))[0] / 2
    half = np.array([(W - 1) / 2, (H - 1) / 2])
    if np.any(m - lo <= 0) or np.any(hi - m <= 0):
        raise FormatError(
            f"{calib.path}: the rectified views share no region around the image centre"
        )
    f = float(max(np.max(half / (m - lo)), np.max(half / (hi - m))))
    cxy = half - f * m
    return np.array([[f, 0, cxy[0]], [0, f, cxy[1]], [0, 0, 1.0]])


__all__ = [
    "BROWN",
    "FISHEYE",
    "ZED_RESOLUTIONS",
    "RectifiedStereo",
    "ZedCalibration",
    "ZedEye",
    "alpha0_pinhole",
    "pick_section",
    "read_zed_calibration",
    "rectify_zed",
]
