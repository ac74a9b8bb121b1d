"""Simulated ZED video through a real factory calibration: raw camera with distortion, then rectified.

For one stereo eye with a real ``SN<serial>.conf`` (:mod:`pwkit.data._zed`):

1. a wide pinhole image is rendered at the eye's optical centre, oriented like the *rectified*
   eye (the simulator's camera), with a field of view that covers the raw eye's;
2. the raw (distorted) image is resampled from it: each raw pixel is undistorted with the
   factory model, turned from the raw eye's frame into the rectified one (a pure rotation about
   the same centre, which is exactly what rendering at the raw orientation would give) and
   projected into the wide image (``cv2.remap``);
3. the raw image is rectified as the ZED SDK does (:meth:`RectifiedStereo.maps`).

Step 3 output is what DROID's MP4s hold; its camera is the rectified pinhole ``rect.K`` at the
simulator camera's pose. The simulator's right eye must sit ``rect.baseline`` along +x of the
left one (:func:`set_stereo_baseline`). Two resamplings blur the image slightly (like the SDK's
own remap of a real sensor image).
"""

from __future__ import annotations

import numpy as np

from pwkit.errors import ConfigError


def wide_pinhole(
    rect, eye: str, *, margin: float = 1.15
) -> tuple[np.ndarray, tuple[int, int], float]:
    """Square-pixel pinhole covering every ray of the raw image of ``eye`` in the rectified frame.

    Returns:
        ``(K_wide (3, 3), (W, H), fovy_deg)``: centred principal point (MuJoCo's convention),
        the focal of ``rect.K``, and an image size large enough for the raw view's rays (times
        ``margin``).
    """
    W, H = rect.size
    e = rect.calibration.left if eye == "left" else rect.calibration.right
    xs, ys = np.linspace(0, W - 1, 33), np.linspace(0, H - 1, 33)
    border = np.concatenate([np.stack([xs, np.zeros_like(xs)], 1), np.stack([xs, np.full_like(xs, H - 1.0)], 1),
                             np.stack([np.zeros_like(ys), ys], 1), np.stack([np.full_like(ys, W - 1.0), ys], 1)])  # fmt: skip
    n = _raw_rays_in_rect(rect, eye, border, e)
    f = float(rect.K[0, 0])
    half_w = margin * f * float(np.abs(n[:, 0]).max())
    half_h = margin * f * float(np.abs(n[:, 1]).max())
    Ww, Hw = 2 * int(np.ceil(half_w)) + 1, 2 * int(np.ceil(half_h)) + 1
    K = np.array([[f, 0, (Ww - 1) / 2], [0, f, (Hw - 1) / 2], [0, 0, 1.0]])
    fovy = float(np.degrees(2 * np.arctan(0.5 * Hw / f)))
    return K, (Ww, Hw), fovy


def _raw_rays_in_rect(rect, eye: str, uv: np.ndarray, e) -> np.ndarray:
    """(N, 2) raw pixels -> (N, 2) normalised coordinates of their rays in the rectified frame."""
    import cv2

    R = rect.rect_from_raw_left if eye == "left" else rect.rect_from_raw_right
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if e.model == "fisheye":
        out = cv2.fisheye.undistortPoints(pts, e.K, e.dist, R=R, P=np.eye(3), criteria=crit)
    else:
        out = cv2.undistortPoints(pts, e.K, e.dist, R=R, P=np.eye(3), criteria=crit)
    return out.reshape(-1, 2)


def raw_from_wide_maps(rect, eye: str, K_wide: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps (H, W) float32 that build the raw distorted image of ``eye`` from a
    wide pinhole render ``K_wide`` oriented like the rectified eye."""
    W, H = rect.size
    e = rect.calibration.left if eye == "left" else rect.calibration.right
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    n = _raw_rays_in_rect(rect, eye, np.stack([u.ravel(), v.ravel()], 1), e)
    mx = (K_wide[0, 0] * n[:, 0] + K_wide[0, 2]).reshape(H, W).astype(np.float32)
    my = (K_wide[1, 1] * n[:, 1] + K_wide[1, 2]).reshape(H, W).astype(np.float32)
    return mx, my


class ZedEyeRenderer:
    """Turns wide pinhole renders of one eye into its raw and its rectified ZED image.

    Args:
        rect: the pair's :class:`pwkit.data._zed.RectifiedStereo` at the video size.
        eye: ``"left"`` or ``"right"``.
    """

    def __init__(self, rect, eye: str) -> None:
        if eye not in ("left", "right"):
            raise ConfigError(f"eye: expected 'left' or 'right', got {eye!r}")
        self.rect, self.eye = rect, eye
        self.K_wide, self.wide_size, self.fovy_deg = wide_pinhole(rect, eye)
        self._raw_maps = raw_from_wide_maps(rect, eye, self.K_wide)
        self._rect_maps = rect.maps(eye)

    def raw(self, wide: np.ndarray) -> np.ndarray:
        """(Hw, Ww, C) wide render -> (H, W, C) raw distorted image."""
        import cv2

        if wide.shape[1] != self.wide_size[0] or wide.shape[0] != self.wide_size[1]:
            raise ConfigError(f"wide render: expected {self.wide_size[0]}x{self.wide_size[1]}, got "
                              f"{wide.shape[1]}x{wide.shape[0]}")  # fmt: skip
        return cv2.remap(wide, *self._raw_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def rectified(self, raw: np.ndarray) -> np.ndarray:
        """(H, W, C) raw image -> (H, W, C) rectified image (the SDK's view)."""
        import cv2

        return cv2.remap(raw, *self._rect_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def __call__(self, wide: np.ndarray) -> np.ndarray:
        """Wide render -> rectified image."""
        return self.rectified(self.raw(wide))


def set_stereo_baseline(env, camera: str, baseline: float) -> None:
    """Move the simulator's ``<camera>_right`` eye to ``baseline`` m along +x of ``<camera>_left``
    (world-fixed cameras; same orientation)."""
    import mujoco

    m = env.model
    left = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"{camera}_left")
    right = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"{camera}_right")
    if left < 0 or right < 0:
        raise ConfigError(
            f"camera {camera!r}: the simulator has no {camera}_left / {camera}_right eyes"
        )
    if m.cam_bodyid[left] != 0:
        raise ConfigError(
            f"camera {camera!r}: only world-fixed cameras can take a real calibration here"
        )
    x_axis = env.extrinsic(f"{camera}_left")[0, :3]  # the camera's +x in world coordinates
    m.cam_pos[right] = m.cam_pos[left] + x_axis * float(baseline)
    mujoco.mj_kinematics(m, env.data)
    mujoco.mj_camlight(m, env.data)


def render_wide(env, eye_name: str, renderer: ZedEyeRenderer) -> np.ndarray:
    """Render simulator camera ``eye_name`` as the wide pinhole of ``renderer`` (RGB, uint8)."""
    import mujoco

    m = env.model
    c = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, eye_name)
    old = float(m.cam_fovy[c])
    m.cam_fovy[c] = renderer.fovy_deg
    try:
        Ww, Hw = renderer.wide_size
        return env.render(eye_name, width=Ww, height=Hw, rgb=True, depth=False).rgb
    finally:
        m.cam_fovy[c] = old


def render_video_through(
    env, rec, camera: str, renderers: dict[str, ZedEyeRenderer]
) -> dict[str, np.ndarray]:
    """Rectified ZED video (T, H, W, 3) uint8 per eye of ``camera`` over a recording's states.

    Args:
        env: the environment the recording ``rec`` (:class:`pwkit.sim._record.Recording`) came from.
        camera: ``"ext1"`` or ``"ext2"``.
        renderers: ``{"left": ZedEyeRenderer, "right": ZedEyeRenderer}``.
    """
    import mujoco

    m, d = env.model, env.data
    W, H = renderers["left"].rect.size
    out = {e: np.zeros((rec.n_frames, H, W, 3), np.uint8) for e in ("left", "right")}
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    saved = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, saved, spec)
    try:
        for t in range(rec.n_frames):
            d.qpos[:] = rec.qpos[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for e, r in renderers.items():
                out[e][t] = r(render_wide(env, f"{camera}_{e}", r))
    finally:
        mujoco.mj_setState(m, d, saved, spec)
        mujoco.mj_forward(m, d)
    return out


__all__ = [
    "ZedEyeRenderer",
    "raw_from_wide_maps",
    "render_video_through",
    "render_wide",
    "set_stereo_baseline",
    "wide_pinhole",
]
