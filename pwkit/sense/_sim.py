"""The simulated cameras of :class:`pwkit.sim.TabletopEnv` as a :class:`CameraSource`.

Each simulated camera is a rectified stereo pair (``<name>_left``, ``<name>_right``); the left
eye is the colour camera. Depth is the renderer's (``depth="sensor"``) or the pair's through the
stereo stage (``depth="stereo"``). Frames carry the env's joints and simulation time.
"""

from __future__ import annotations

import numpy as np

from pwkit.errors import ConfigError, UnknownNameError

from ._frame import CameraSource, DepthSource, RGBDFrame, _as_rgb3, stereo_depth_estimator


class SimCameraSource(CameraSource):
    """One camera of a running :class:`pwkit.sim.TabletopEnv`.

    Every :meth:`read` renders the env's current state (the caller steps the simulation).

    Args:
        env: the environment.
        camera: a camera pair name (``"ext1"``; ``"ext1_left"`` is accepted too).
        depth: ``"sensor"`` (rendered depth) or ``"stereo"`` (left/right pair through
            ``estimator``, SGBM by default).
        estimator: a stereo depth estimator (``pwkit.annotate.make_depth_estimator``).
        width, height: image size, px (default the env's model resolution).
        T_cam_world: the extrinsics the frames carry (default the simulator's true pose; pass a
            calibration to see the scene as a calibrated real camera would).
    """

    def __init__(self, env, camera: str = "ext1", *, depth: DepthSource = "sensor", estimator=None,
                 width: int | None = None, height: int | None = None,
                 T_cam_world: np.ndarray | None = None) -> None:  # fmt: skip
        if depth not in ("sensor", "stereo"):
            raise ConfigError(f"depth: unknown {depth!r}; choose from ['sensor', 'stereo']")
        base = camera[: -len("_left")] if camera.endswith("_left") else camera
        names = env.camera_names()
        if f"{base}_left" not in names:
            pairs = sorted({n.rsplit("_", 1)[0] for n in names})
            raise UnknownNameError(f"unknown simulated camera {camera!r}; choose from {pairs}")
        self.env, self.name, self.depth_mode = env, base, depth
        self.width, self.height = width, height
        spec = {c.name: c for c in env.scene.cameras}.get(base)
        self.serial = str(spec.serial) if spec is not None else base
        self.estimator = stereo_depth_estimator(estimator) if depth == "stereo" else None
        self._index = 0
        if T_cam_world is not None:
            self.set_extrinsic(T_cam_world)

    def true_extrinsic(self) -> np.ndarray:
        """(4, 4) the simulator's world-to-camera of the colour (left) eye now."""
        return self.env.extrinsic(f"{self.name}_left")

    def read(self) -> RGBDFrame:
        left = self.env.render(
            f"{self.name}_left",
            width=self.width,
            height=self.height,
            depth=self.depth_mode == "sensor",
        )
        extras = {}
        if self.depth_mode == "stereo":
            right = self.env.render(
                f"{self.name}_right", width=self.width, height=self.height, depth=False
            )
            c_l = -left.T_cam_world[:3, :3].T @ left.T_cam_world[:3, 3]
            c_r = -right.T_cam_world[:3, :3].T @ right.T_cam_world[:3, 3]
            baseline = float(np.linalg.norm(c_r - c_l))
            depth = self.estimator(_as_rgb3(left.rgb), _as_rgb3(right.rgb), left.K, baseline)
            extras = {"right": right.rgb, "baseline": baseline}
        else:
            depth = left.depth
        f = RGBDFrame(left.rgb, depth, left.K, self._extrinsic(left.T_cam_world), timestamp=self.env.time,
                      serial=self.serial, name=self.name, joints=self.env.joint_positions(), index=self._index,
                      extras=extras)  # fmt: skip
        self._index += 1
        return f


__all__ = ["SimCameraSource"]
