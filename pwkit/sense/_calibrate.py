"""Camera-to-robot calibration: the camera's pose in the robot base from depth of the arm.

From a few frames of the arm at known joint configurations and a rough starting pose, the pose
is refined by aligning the observed depth to the robot's surface rendered through the camera:
optionally trimmed ICP of the robot's front surface onto the observed points, then the
annotation's robot-depth refinement (``pwkit.annotate.refine_extrinsics``: truncated L1 between
observed depth and robot surface depth, Adam in 1 cm / 1 degree units, a polishing stage).

Conventions: world = robot base, metres; extrinsics world-to-camera (4, 4), OpenCV axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pwkit.errors import ConfigError, ShapeError

from ._frame import RGBDFrame


@dataclass(frozen=True)
class CalibrationConfig:
    """Settings of :func:`calibrate_camera` (the refinement's, chosen for a single camera)."""

    icp_iterations: int = 0
    """Trimmed ICP steps before the depth alignment (0: none; on the simulated rigs ICP onto
    the whole scene pulled the robot toward the table and did worse than the depth alignment)."""
    icp_radius: tuple[float, float] = (0.08, 0.01)
    """ICP inlier radius, shrinking from the first to the second value, m."""
    iterations: int = 300
    """Depth-alignment optimiser steps."""
    polish_iterations: int = 200
    """Steps of the tighter polishing stage."""
    robot_points: int = 20000
    """Robot surface samples per frame."""
    min_robot_points: int = 150
    """Frames showing fewer robot points with trusted depth are left out."""
    texture_threshold: float | None = None
    """Count only depth at textured pixels (for stereo depth; None: all depth)."""
    max_loss_m: float = 0.02
    """A calibration whose final mean robot-depth gap is at or above this is reported as failed."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.icp_iterations < 0 or self.iterations < 0 or self.polish_iterations < 0:
            raise ConfigError(f"CalibrationConfig: iteration counts must be >= 0, got {self.icp_iterations!r}/"
                              f"{self.iterations!r}/{self.polish_iterations!r}")  # fmt: skip
        if not self.max_loss_m > 0:
            raise ConfigError(
                f"CalibrationConfig.max_loss_m: expected > 0, got {self.max_loss_m!r}"
            )


@dataclass
class CalibrationResult:
    """Outcome of :func:`calibrate_camera`.

    Attributes:
        T_cam_world: (4, 4) estimated world-to-camera.
        initial: (4, 4) the starting guess.
        initial_loss_m, final_loss_m: mean L1 gap between observed and robot depth, m.
        robot_points: visible robot points with trusted depth per frame at the end.
        ok: ``final_loss_m < config.max_loss_m``.
    """

    T_cam_world: np.ndarray
    initial: np.ndarray
    initial_loss_m: float
    final_loss_m: float
    robot_points: list[int]
    ok: bool
    serial: str = ""
    extras: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-friendly report (what ``pwkit calibrate`` stores in the camera file)."""
        from pwkit.annotate import pose_error

        dt, dr = pose_error(self.T_cam_world, self.initial)
        return {"method": "robot depth alignment (pwkit.sense.calibrate_camera)", "ok": self.ok,
                "initial_loss_m": self.initial_loss_m, "final_loss_m": self.final_loss_m,
                "robot_points": self.robot_points, "moved_from_guess_m": dt, "turned_from_guess_deg": dr,
                "initial_T_cam_world": self.initial.tolist()}  # fmt: skip


def calibrate_camera(frames: list[RGBDFrame], *, initial: np.ndarray | None = None,
                     config: CalibrationConfig | None = None) -> CalibrationResult:  # fmt: skip
    """Estimate one camera's pose in the robot base from frames of the arm at known joints.

    Args:
        frames: frames of one camera (same intrinsics and size), each with ``joints`` (8,); the
            arm should take a few different configurations (3-6 frames are enough).
        initial: (4, 4) world-to-camera starting guess (default: the first frame's
            ``T_cam_world``), within a few centimetres and degrees.
        config: :class:`CalibrationConfig`.

    Returns:
        :class:`CalibrationResult`.

    Raises:
        ConfigError: no frames, frames without joints, or frames of different cameras.
        FormatError: no frame shows enough of the robot with valid depth (from the refinement).
    """
    from pwkit.annotate import RefineConfig, refine_extrinsics

    cfg = config or CalibrationConfig()
    frames = list(frames)
    if not frames:
        raise ConfigError("calibrate_camera: no frames given")
    f0 = frames[0]
    for i, f in enumerate(frames):
        if f.joints is None:
            raise ConfigError(f"calibrate_camera: frame {i} (index {f.index}) has no robot joints; the source must "
                              "know them (a frames file with 'joints', or a simulated camera)")  # fmt: skip
        if f.depth.shape != f0.depth.shape or not np.allclose(f.K, f0.K):
            raise ConfigError(
                f"calibrate_camera: frame {i} has another size or intrinsics than frame 0; one camera at a time"
            )
    E0 = np.asarray(f0.T_cam_world if initial is None else initial, dtype=np.float64)
    if E0.shape != (4, 4):
        raise ShapeError(f"initial: expected (4, 4), got {E0.shape}")
    key = f0.serial or "camera"
    rc = RefineConfig(num_frames=len(frames), iterations=cfg.iterations, polish_iterations=cfg.polish_iterations,
                      robot_points=cfg.robot_points, min_robot_points=cfg.min_robot_points,
                      icp_iterations=cfg.icp_iterations, icp_radius=cfg.icp_radius,
                      texture_threshold=cfg.texture_threshold, seed=cfg.seed,
                      outline_weight=None, restarts=1)  # fmt: skip  # the depth fit its benchmark measured
    depth = np.stack([f.depth for f in frames]).astype(np.float32)
    q = np.stack([f.joints for f in frames])
    images = {key: np.stack([f.rgb for f in frames])} if cfg.texture_threshold is not None else None
    res = refine_extrinsics({key: E0}, {key: depth}, {key: f0.K}, q, config=rc, images=images)
    T = np.asarray(res.extrinsics[key], dtype=np.float64)
    # orthonormalise (the optimiser works in float32)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    T[3] = [0, 0, 0, 1]
    lo, hi = res.per_camera_loss[key]
    return CalibrationResult(T_cam_world=T, initial=E0, initial_loss_m=float(lo), final_loss_m=float(hi),
                             robot_points=list(res.points.get(key, [])), ok=bool(hi < cfg.max_loss_m), serial=f0.serial,
                             extras={"frames_skipped": res.skipped.get(key, [])})  # fmt: skip


def calibration_poses(n: int, *, rng: np.random.Generator | int | None = 0, ik=None,
                      box=((0.4, 0.65), (-0.15, 0.15), (0.08, 0.2))) -> np.ndarray:  # fmt: skip
    """``n`` arm configurations (n, 8) that put the gripper over the table, for calibration frames.

    Tool positions are drawn in ``box`` ((x lo, hi), (y lo, hi), (z lo, hi)), m, robot base,
    pointing down with a random turn about the vertical of up to 0.6 rad; joints by
    :class:`pwkit.robot.IKSolver` from the home pose, gripper open. The arm then fills a good
    part of the view of cameras that look at the table (the simulated rig sees up to ~0.25 m above it).
    """
    import torch

    from pwkit.geometry import so3_exp
    from pwkit.robot import PANDA_HOME, IKSolver

    if n < 1:
        raise ConfigError(f"n: expected >= 1 configuration, got {n!r}")
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    ik = ik or IKSolver()
    q0 = np.array([*PANDA_HOME, 0.0])
    T0 = ik.fk(torch.as_tensor(q0)).numpy().astype(np.float64)
    b = np.asarray(box, dtype=np.float64)
    T = np.repeat(T0[None], n, 0)
    T[:, :3, 3] = g.uniform(b[:, 0], b[:, 1], (n, 3))
    yaw = g.uniform(-0.6, 0.6, n)
    T[:, :3, :3] = np.asarray(so3_exp(np.stack([np.zeros(n), np.zeros(n), yaw], 1))) @ T0[:3, :3]
    q = ik.solve(torch.as_tensor(T), torch.as_tensor(q0), iters=100).q.numpy().astype(np.float64)
    q = np.broadcast_to(q, (n, q.shape[-1])).copy() if q.ndim == 1 else q
    q[:, 7] = 0.0
    return q


def sim_calibration_frames(env, camera: str, joints: np.ndarray, *, depth: str = "sensor",
                           T_cam_world: np.ndarray | None = None) -> list[RGBDFrame]:  # fmt: skip
    """Frames of a simulated camera with the arm teleported to each of ``joints`` (F, 8).

    ``T_cam_world`` is the pose the frames carry (e.g. a rough guess); the simulated truth is
    ``SimCameraSource(env, camera).true_extrinsic()``.
    """
    from ._sim import SimCameraSource

    src = SimCameraSource(env, camera, depth=depth, T_cam_world=T_cam_world)
    out = []
    for q in np.asarray(joints, dtype=np.float64):
        env.set_joint_positions(q)
        out.append(src.read())
    return out


def save_calibration(result: CalibrationResult, camera_file: str | Path) -> Path:
    """Write ``result`` into a camera file (``camera.json`` of a folder, ``<name>.camera.json``
    beside a recording), keeping its other keys; the sources read ``T_cam_world`` from there."""
    from ._files import write_camera_file

    return write_camera_file(camera_file, T_cam_world=result.T_cam_world, serial=result.serial,
                             calibration=result.summary())  # fmt: skip


__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "calibrate_camera",
    "calibration_poses",
    "save_calibration",
    "sim_calibration_frames",
]
