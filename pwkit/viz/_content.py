"""What a 3D view of a clip or a prediction shows, as plain arrays (no viewer imported).

Conventions: one `SceneContent` per view; positions in one frame (the clip's world for raw
samples, the pipeline's centred frame for prepared samples); cameras carry ``T_world_cam``
(camera-to-world, OpenCV axes). Flow polylines are coloured by time with the turbo colormap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pwkit.data import keys as K

MAGENTA = (255, 0, 255)


@dataclass
class CameraContent:
    """A camera to draw as a frustum with its image."""

    name: str
    K: np.ndarray
    """(3, 3) intrinsics at the image size."""
    T_world_cam: np.ndarray
    """(4, 4) camera-to-world."""
    rgb: np.ndarray | None = None
    """(H, W, 3) uint8."""
    depth: np.ndarray | None = None
    """(H, W) float32 m."""


@dataclass
class SceneContent:
    """Arrays for one view."""

    key: str
    flows: np.ndarray
    """(T, N, 3) float32 ground-truth (or observed) scene point positions."""
    colors: np.ndarray
    """(N, 3) uint8 point colours."""
    pred_flows: np.ndarray | None = None
    """(T, N, 3) float32 predicted positions, if any."""
    robot: np.ndarray | None = None
    """(T, Nr, 3) float32 robot surface points."""
    cameras: list[CameraContent] = field(default_factory=list)

    @property
    def num_steps(self) -> int:
        return int(self.flows.shape[0])

    def displacement(self, *, pred: bool = False) -> np.ndarray:
        """(N,) max distance from the t = 0 position over the clip, m."""
        f = self.pred_flows if pred and self.pred_flows is not None else self.flows
        return np.linalg.norm(f - f[:1], axis=-1).max(0)

    def moving(self, threshold: float = 0.01) -> np.ndarray:
        """(N,) bool: points that move more than ``threshold`` m at some step."""
        return self.displacement() > threshold


def turbo(values: np.ndarray) -> np.ndarray:
    """Values in [0, 1] to (..., 3) uint8 turbo colours (matplotlib's colormap)."""
    from matplotlib import colormaps

    rgba = colormaps["turbo"](np.clip(np.asarray(values, np.float64), 0, 1))
    return (rgba[..., :3] * 255).astype(np.uint8)


def error_colors(err: np.ndarray, *, vmax: float | None = None) -> np.ndarray:
    """(N,) errors to (N, 3) uint8 colours (turbo, 0 blue to ``vmax`` red)."""
    err = np.asarray(err, np.float64)
    vmax = float(np.percentile(err, 99)) if vmax is None and err.size else (vmax or 1.0)
    return turbo(err / max(vmax, 1e-9))


def flow_segments(
    flows: np.ndarray,
    *,
    upto: int | None = None,
    stride: int = 1,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Polyline segments of point tracks, coloured by time (turbo, t = 0 blue, last step red).

    Args:
        flows: (T, N, 3) positions.
        upto: draw steps ``0..upto`` (default: all).
        stride: keep every ``stride``-th point (flow density control).
        mask: (N,) bool, e.g. moving points only.

    Returns:
        ``(segments (M, 2, 3) float32, colors (M, 2, 3) uint8)``, M = kept points x steps.
    """
    T = flows.shape[0]
    upto = T - 1 if upto is None else int(np.clip(upto, 0, T - 1))
    idx = np.arange(flows.shape[1])
    if mask is not None:
        idx = idx[np.asarray(mask, bool)]
    idx = idx[:: max(int(stride), 1)]
    if upto < 1 or idx.size == 0:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    f = flows[: upto + 1, idx]  # (t, n, 3)
    seg = np.stack([f[:-1], f[1:]], axis=2)  # (t-1, n, 2, 3)
    tcol = turbo(np.arange(T) / max(T - 1, 1))
    col = np.stack([tcol[:upto], tcol[1 : upto + 1]], axis=1)  # (t-1, 2, 3)
    col = np.broadcast_to(col[:, None], seg.shape).astype(np.uint8)
    return seg.reshape(-1, 2, 3).astype(np.float32), col.reshape(-1, 2, 3).copy()


def content_from_sample(
    sample: dict,
    *,
    cameras: list[str] | None = None,
    robot_surface: tuple[np.ndarray, np.ndarray] | None = None,
    with_robot: bool = True,
) -> SceneContent:
    """View content of a raw (stored) sample, in its world frame.

    Robot points come from ``robot_surface`` or, when ``with_robot``, from
    `pwkit.robot.franka_robotiq_2f85` (skipped silently if that cannot be loaded: a view should
    not fail for a missing robot model).
    """

    names = cameras or [c for c in K.camera_names(sample) if f"{c}_{K.SCENE_FLOWS}" in sample]
    flows = np.concatenate(
        [np.asarray(sample[f"{c}_{K.SCENE_FLOWS}"], np.float32) for c in names], 1
    )
    colors = np.concatenate(
        [np.asarray(sample[f"{c}_{K.SCENE_COLORS}"])[0] for c in names], 0
    ).astype(np.uint8)
    robot = None
    if robot_surface is not None:
        robot = np.asarray(robot_surface[0], np.float32)
    elif with_robot and K.JOINT_POSITIONS in sample and K.GRIPPER_POSITIONS in sample:
        try:
            from pwkit.data import robot_points_from_embodiment

            robot = robot_points_from_embodiment(sample, n=500, seed=0)[0]
        except Exception:  # noqa: BLE001 - optional robot model
            robot = None
    cams = []
    for c in names:
        E = np.asarray(sample[f"{c}_{K.EXTRINSIC}"], np.float64)
        depth = sample.get(f"{c}_{K.INITIAL_DEPTH}")
        if depth is not None and np.asarray(depth).dtype == np.uint16:
            depth = np.asarray(depth, np.float32) / 1000.0
        rgb = sample.get(f"{c}_{K.INITIAL_RGB}")
        cams.append(CameraContent(c, np.asarray(sample[f"{c}_{K.INTRINSIC}"], np.float64), np.linalg.inv(E),
                                  rgb if isinstance(rgb, np.ndarray) else None, depth))  # fmt: skip
    return SceneContent(
        key=str(sample.get(K.KEY, "")), flows=flows, colors=colors, robot=robot, cameras=cams
    )


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def content_from_prepared(
    sample: dict,
    *,
    pred_flows=None,
    index: int | None = None,
) -> SceneContent:
    """View content of a `prepare_sample` output or one item of a collated batch.

    Args:
        sample: the prepared dict, or a batch (then ``index`` picks the item).
        pred_flows: (T, N, 3) (or (B, T, N, 3) with ``index``) predicted positions, e.g. the
            model output ``scene_flows``; shown with the ground truth for comparison.
        index: batch item.

    Returns:
        `SceneContent` in the pipeline's centred frame; padding removed.
    """

    def get(k):
        v = _np(sample[k])
        return v[index] if index is not None else v

    gt = get(K.GT_SCENE_FLOWS).astype(np.float32)
    n = gt.shape[1]
    if K.SCENE_EXISTS in sample and index is not None:
        n = int(get(K.SCENE_EXISTS)[0].sum())
    feats = get(K.SCENE_FEATURES)[0, :n]
    colors = np.clip(feats[:, 3:6] * 255, 0, 255).astype(np.uint8)
    robot = get(K.ROBOT_FLOWS)
    if K.ROBOT_EXISTS in sample and index is not None:
        robot = robot[:, : int(get(K.ROBOT_EXISTS)[0].sum())]
    pf = None
    if pred_flows is not None:
        pf = _np(pred_flows)
        pf = (pf[index] if index is not None else pf)[:, :n].astype(np.float32)
    cams = []
    i = 0
    while K.model_camera_key(i, K.EXTRINSIC) in sample:
        if f"cam{i}_exists" in sample and index is not None and not bool(get(f"cam{i}_exists")):
            i += 1
            continue
        E = get(K.model_camera_key(i, K.EXTRINSIC)).astype(np.float64)
        cams.append(CameraContent(f"cam{i}", get(K.model_camera_key(i, K.INTRINSIC)).astype(np.float64), np.linalg.inv(E),
                                  get(K.model_camera_key(i, K.INITIAL_RGB)), get(K.model_camera_key(i, K.INITIAL_DEPTH))))  # fmt: skip
        i += 1
    key = sample[K.KEY][index] if index is not None else sample[K.KEY]
    return SceneContent(
        key=str(key),
        flows=gt[:, :n],
        colors=colors,
        pred_flows=pf,
        robot=robot.astype(np.float32),
        cameras=cams,
    )
