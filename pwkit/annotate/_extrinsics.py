"""External-camera extrinsics: initialisation (metadata or VGGT) and robot refinement.

Refinement moves every external camera by a small SE(3) correction applied in its camera frame
(``E = exp(delta) @ E_init``, E world-to-camera) and minimises, over a few frames spread across
the episode, the mean L1 gap between the observed stereo depth and the depth of robot surface
points projected through the current extrinsics. Only robot points that are the front surface
in a coarse z-buffer count (self-occlusion), only observed depth within the trusted range
0.3-2.0 m counts, only depth at pixels with image texture counts when the images are given
(stereo fills flat-coloured surfaces in from their edges, with a bias), and camera-frames with
fewer than ``min_robot_points`` such points are left out.

With the images, an outline term is added (:mod:`pwkit.annotate._outline`): the robot's
silhouette contour at the frame's joints against the image edges (Canny per colour channel),
a truncated distance in pixels weighted by ``outline_weight`` m/px. Stereo depth alone cannot
resolve 1 cm here (on a tuning camera a fit started at the truth drifted to 1.6 cm / 1.6 degrees
at an equal depth loss); the outline pins the image-plane position to about a pixel. The first
stage runs from the initial extrinsics and from ``restarts - 1`` starts rotated 5 degrees
about the camera, and keeps, per camera, a restart only when its objective is clearly lower
(a fit can settle in a wrong basin, a rotation about the camera, whose outline is 3 px off
while the truth's is 0.6 px). A polishing stage follows. With two or more cameras it adds the
static scene (:mod:`pwkit.annotate._scene_term`, ``scene_weight``): every camera's still depth,
carried through its extrinsics into each other camera, must land on that camera's still depth.
A camera that sees a few hundred robot points can slide sideways and turn back at almost no
cost in depth or outline (seen on seed 114: 0.94 cm of its 1.01 cm error was that slide); the
table and the still objects, seen by both cameras at many depths, do not allow it. The scene
term also ties the cameras to each other, so one camera that the first stage left in a wrong
basin drags the others into it (tuning seed 126: one camera 1.1 degrees off and the other right
after the first stage; after the polish both 1.4 degrees off, turned about the same axis). So
the polish also runs *anchored* on each camera in turn: that camera held at its first-stage
pose while the others are fitted to it, then all together; the run with the lowest objective,
lower by more than ``restart_margin``, is kept (``anchored_polish``; two extra polishes per
camera, about 17 s more per two-camera episode). The optimiser is Adam on parameters scaled to
1 cm / 1 degree.

Episodes whose final depth loss is 0.10 m or more are rejected, as the release does. Cameras
whose result is doubtful are *flagged* in the result (``RefinementResult.flagged``, reported per
episode): their own depth loss is at or above ``flag_loss``, most frames show too few robot
points, the robot outline ends ``flag_outline`` px or more from the image edges, a restart
1 cm / 1 degree away ends elsewhere (the objective is flat there), or an anchored polish ends
more than ``stability_tolerance`` away at an objective within ``restart_margin`` (ambiguous:
the objective cannot tell the two apart).

Measured (``benchmarks/extrinsics_unseen.py``: simulated episodes, SGBM depth at 640x360, 10
frames, metadata off by 3 cm / 3 degrees; a seed passes when both cameras are within 1 cm and
1 degree, unrounded). Tuning seeds: 100-109 (outline, restarts), 110-119 (scene term), 120-129
(the sub-pixel stereo refinement of :mod:`pwkit.annotate._depth`, tried after its misses; the
anchored polish, after seed 126). Seeds passing with SGBM's own sub-pixel disparity (raw), with
a first refinement that moved each pixel by its window's Lucas-Kanade shift (box, not kept),
with the shipped one (the window's mean disparity plus that shift: mean) and with that plus the
anchored polish (the default):

=========  ===========  ================  ===============  ===========
seeds      raw          box               mean             default
=========  ===========  ================  ===============  ===========
100-109    10/10        9/10 (106)        -                10/10
110-119    9/10 (115)   9/10 (115)        -                9/10 (115)
120-129    7/10         10/10             9/10 (126)       10/10
130-139    10/10        9/10 (133)        9/10 (133)       9/10 (133)
140-149    8/10         8/10 (143, 146)   8/10 (143, 146)  9/10 (143)
150-159    9/10 (156)   9/10 (156)        9/10 (156)       9/10 (156)
160-169    -            8/10 (165, 167)   9/10 (165)       10/10
170-179    -            10/10             9/10 (176)       9/10 (176)
180-189    -            -                 9/10 (181)       -
190-199    -            -                 9/10 (199)       -
200-209    -            -                 -                9/10 (203)
210-219    -            -                 -                9/10 (219)
220-229    -            -                 -                10/10
=========  ===========  ================  ===============  ===========

Seeds 130-229 were never tuned on; 200-229 were made after the default was fixed and run once.
The default passes 74 of the 80 never-tuned seeds it ran on (every set of ten at 9 or 10; fresh
200-229: 28/30); the mean column, without the anchored polish, passed 62 of 70 (one set at 8).
At 9 passes in 10 per set the target holds with little room. The misses left: a camera that
sees little of the robot (156: the gripper cut by the top of the image; flagged) and, mostly, a
pair of cameras turned together by about a degree against the robot, just outside the limit
(115, 133, 143, 176, 203, 219: 1.04-1.25 cm or 0.98-1.07 degrees), where the objective is
flat: on tuning seed 115 the polish from the truth ends at an objective only 0.0002 m lower
than the result's, below ``restart_margin``. All of them but 133 are flagged (unstable, loss,
or ambiguous; the ambiguity flag, checked on 115, 133, 143, 219 and the passing seeds 100-108
and 126 with its tolerances untuned, catches 3 of the 4 and adds flags to 2 of the 10 passes:
``extrinsics_anchored_ambiguity_flag.jsonl``). With it, the fresh seeds 200-229 again pass 28
of 30, both misses flagged, and 16 of the 30 carry some flag (``..._final_seeds200-229.jsonl``):
a flag says "look at this camera", not "it is wrong". Results:
``benchmarks/results/extrinsics_{rawsgbm,lkbox,subpixel,anchored}_seeds*.jsonl``. Cost on
one thread (two cameras; 4 restarts, the depth-only guard, the outline term, the anchored
polish, the stability check): median 66 s per episode, 59-87 s for 80 % of them (49 s before
the anchored polish, same bench, both cores busy); ``restarts=1`` saves most of it, at the cost
of seed 109's wrong basin.

Conventions: world = robot base, metres, extrinsics world-to-camera 4x4 (OpenCV axes).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwkit.errors import ConfigError, FormatError, ShapeError
from pwkit.geometry import (
    invert_transform,
    project_points,
    quat_to_matrix,
    rotation_angle,
    so3_exp,
    unproject_pixels,
)

from ._depth import TRUSTED_DEPTH_M, _import_object, load_torch_checkpoint
from ._outline import edge_distance_maps, outline_points, sample_map, sample_map_corners

REJECT_LOSS_M = 0.10


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the robot-depth extrinsics refinement."""

    num_frames: int = 10
    """Frames used, spread evenly over the episode (the release uses 10)."""
    iterations: int = 300
    """Optimiser steps."""
    lr: float = 0.1
    """Adam learning rate in scaled units (1 = 1 cm / 1 degree), cosine-decayed to 0."""
    trans_scale: float = 0.01
    """Metres per unit of the translation parameters."""
    rot_scale_deg: float = 1.0
    """Degrees per unit of the rotation parameters."""
    trusted_depth: tuple[float, float] = TRUSTED_DEPTH_M
    """Observed depth range that counts, m."""
    min_robot_points: int = 150
    """Camera-frames with fewer visible robot points with trusted depth are left out."""
    robot_points: int = 20000
    """Surface samples on the whole robot (dense enough that every z-buffer cell on the robot's
    front holds a front sample, so back-facing samples are told apart)."""
    zbuffer_cell: int = 3
    """Z-buffer cell size in pixels (robot samples are sparse; a cell collects several)."""
    zbuffer_tolerance: float = 0.005
    """A point is visible when within this distance of its cell's nearest point, m."""
    zbuffer_every: int = 20
    """Recompute visibility every this many steps."""
    truncation: float | None = 0.05
    truncation_start: float | None = 0.15
    """When set, the truncation anneals geometrically from this to ``truncation`` (wider basin first), m."""
    """The optimised objective truncates each point's L1 at this and charges it to points without
    trusted depth (robust to silhouettes and missing stereo; the reported loss stays the plain
    mean L1 over trusted points, as in the release), m. None: optimise the plain loss."""
    polish_iterations: int = 200
    """A second Adam run from the result (fresh moments) with a tighter truncation and a lower rate."""
    polish_lr: float = 0.03
    polish_truncation: float = 0.03
    """Truncation of the polishing stage, m."""
    polish_edge_jump: float | None = None
    """The polishing stage (and the stability check) leaves out observed depth within
    ``polish_edge_window`` px of a depth jump larger than this, m: stereo smears depth across
    silhouettes, which biases a fit that starts close enough not to need those pixels
    (None: keep them; off by default: on tuning seeds 101-102 it moved errors by under 0.4 cm /
    0.4 degrees either way)."""
    polish_edge_window: int = 5
    occluder_margin: float | None = 0.05
    """Leave out points whose observed depth is this much in front of them (scene occluders)."""
    icp_iterations: int = 0
    """Trimmed point-to-point ICP steps (robot front surface vs observed points) before the L1
    stage, widening the basin for lateral offsets (0 turns it off; not in the release)."""
    icp_radius: tuple[float, float] = (0.08, 0.01)
    """ICP inlier radius, shrinking geometrically from the first to the second value, m."""
    icp_static_tolerance: float | None = None
    """ICP targets leave out pixels within this of their temporal median depth (static scene), m."""
    texture_threshold: float | None = 4.0
    """With ``images``: observed depth counts only where the left image has horizontal texture,
    the mean absolute horizontal Sobel response over a ``texture_window`` box being above this
    (grey levels per pixel; the idea of StereoBM's ``textureThreshold``). Stereo matching has no
    signal on flat-coloured surfaces (a white robot link), where its depth is filled in by the
    smoothness prior and biases the fit. None: use all depth."""
    texture_window: int = 5
    outline_weight: float | None = 0.002
    """With ``images``: weight (m per px) of the outline term, the mean truncated distance from
    the robot's outline samples to the nearest image edge (:mod:`pwkit.annotate._outline`),
    added to the optimised depth objective (the reported and rejection loss stays the depth
    loss). None or 0: depth only."""
    outline_truncation: float = 6.0
    """Edge distance at which an outline sample's cost stops growing, px."""
    outline_truncation_start: float | None = 15.0
    """When set, the outline truncation anneals from this to ``outline_truncation`` like the depth
    truncation, px."""
    outline_points: int = 60000
    """Dense surface samples used for the outline (a separate draw from ``robot_points``)."""
    outline_grazing: float = 0.5
    """Outline samples have |normal . viewing ray| below this (contour points)."""
    outline_tolerance: float = 0.02
    """Outline samples lie within this of the nearest robot depth around their pixel, m."""
    outline_min_points: int = 30
    """Camera-frames with fewer outline samples have no outline term."""
    canny: tuple[float, float] = (40.0, 120.0)
    """Canny thresholds (grey levels) of the image edges, after a 1-px Gaussian blur."""
    scene_weight: float | None = 1.0
    """Weight of the cross-camera static-scene term in the polishing stage and its stability
    check (:mod:`pwkit.annotate._scene_term`; m per m of depth loss; None or 0: off; it needs two
    or more cameras)."""
    scene_tolerance: float = 0.01
    """A pixel is static scene when its depth at every refinement frame is this close to their median, m."""
    scene_truncation: float = 0.03
    """Each static point's cross-camera depth gap is clipped at this, m."""
    scene_points: int = 4000
    """Static points per camera (a random subset of a 4 px grid)."""
    scene_min_points: int = 200
    """Camera pairs that share fewer static points are left out."""
    flag_outline: float | None = 3.0
    """Flag a camera whose final mean (truncated) outline-to-edge distance is at or above this, px."""
    restarts: int = 4
    """The first stage runs from the initial extrinsics and from ``restarts - 1`` starts moved by
    ``restart_offset`` in fixed random directions; per camera a restart replaces the run from
    the initial extrinsics when its final objective (depth L1 + ``outline_weight`` x outline
    distance, m) is lower by more than ``restart_margin``, and the lowest such run goes on to
    the polish. The outline separates the runs clearly where the depth loss does not (1 = no
    restarts)."""
    restart_offset: tuple[float, float] = (0.0, 5.0)
    """(m, degrees) of the restart offsets from the initial extrinsics (tuning seeds 100-109: a
    wrong basin was a rotation about the camera; 3 cm / 3 degree restarts did not leave it)."""
    anchored_polish: bool = True
    """With the scene term: the polish also runs once per camera held at its first-stage pose
    (the others fitted to it first), and the run with the lowest objective, by more than
    ``restart_margin``, is kept (see ``_anchored_polish``)."""
    restart_margin: float = 0.001
    """Objective gain a restart needs to replace the run from the initial extrinsics, m (the
    outline term's 0.5 px; smaller differences are noise)."""
    reject_loss: float = REJECT_LOSS_M
    """Reject the episode when the final loss is at or above this, m."""
    flag_loss: float = 0.02
    """Flag a camera whose own final loss is at or above this, m (the episode is still kept
    unless ``reject_loss`` rejects it; flags go into the report)."""
    stability_check: bool = True
    """Re-fit every camera from its result moved by ``stability_offset`` and flag the cameras
    whose second fit lands more than ``stability_tolerance`` away (a flat or multi-modal fit)."""
    stability_offset: tuple[float, float] = (0.01, 1.0)
    """(m, degrees) of the restart offset, in a fixed random direction per camera."""
    stability_tolerance: tuple[float, float] = (0.005, 0.5)
    """(m, degrees) above which the two fits disagree."""
    seed: int = 0
    threads: int = 1
    """Torch threads while optimising (small tensors: more threads only spin on shared cores)."""

    def __post_init__(self) -> None:
        if self.num_frames < 1 or self.iterations < 0:
            raise ConfigError(
                f"RefineConfig: num_frames >= 1 and iterations >= 0 expected, got {self.num_frames!r}/{self.iterations!r}"
            )
        if self.scene_weight and not (self.scene_tolerance > 0 and self.scene_truncation > 0
                                      and self.scene_points >= 1 and self.scene_min_points >= 1):
            raise ConfigError(
                "RefineConfig: the scene term needs scene_tolerance > 0, scene_truncation > 0, scene_points >= 1 "
                f"and scene_min_points >= 1, got {self.scene_tolerance!r}/{self.scene_truncation!r}/"
                f"{self.scene_points!r}/{self.scene_min_points!r}")
        lo, hi = self.trusted_depth
        if not 0 <= lo < hi:
            raise ConfigError(
                f"RefineConfig.trusted_depth: expected (lo, hi) with 0 <= lo < hi, got {self.trusted_depth!r}"
            )


@dataclass
class RefinementResult:
    """Outcome of :func:`refine_extrinsics`.

    extrinsics: serial -> (4, 4) refined world-to-camera. initial_loss / final_loss: mean L1
    robot-depth gap, m. per_camera_loss: serial -> (initial, final). points: serial -> visible
    robot points per used frame at the end. accepted: final_loss < reject_loss.
    """

    extrinsics: dict[str, np.ndarray]
    initial: dict[str, np.ndarray]
    initial_loss: float
    final_loss: float
    per_camera_loss: dict[str, tuple[float, float]]
    points: dict[str, list[int]]
    frames: list[int]
    accepted: bool
    history: list[float] = field(default_factory=list)
    skipped: dict[str, list[int]] = field(default_factory=dict)
    flagged: dict[str, list[str]] = field(default_factory=dict)
    """serial -> reasons why that camera's result is doubtful (empty: none)."""
    outline_px: dict[str, tuple[float, float]] = field(default_factory=dict)
    """serial -> (initial, final) mean truncated outline-to-edge distance, px (empty: no outline
    term)."""
    scene_loss: float | None = None
    """Final cross-camera static-scene gap, m (None: the scene term was not used)."""

    def summary(self) -> dict:
        return {
            "initial_loss_m": self.initial_loss,
            "final_loss_m": self.final_loss,
            "accepted": self.accepted,
            "flagged": self.flagged,
            "frames": self.frames,
            "scene_gap_m": self.scene_loss,
            "per_camera": {
                s: {
                    "initial_loss_m": a,
                    "final_loss_m": b,
                    "robot_points": self.points.get(s, []),
                    "frames_skipped": self.skipped.get(s, []),
                    "outline_px": list(self.outline_px[s]) if s in self.outline_px else None,
                }
                for s, (a, b) in self.per_camera_loss.items()
            },
        }


def pose_error(E_est: np.ndarray, E_true: np.ndarray) -> tuple[float, float]:
    """Camera-centre distance (m) and rotation angle (deg) between two world-to-camera extrinsics."""
    E_est = np.asarray(E_est, dtype=np.float64)
    E_true = np.asarray(E_true, dtype=np.float64)
    c1 = -E_est[:3, :3].T @ E_est[:3, 3]
    c2 = -E_true[:3, :3].T @ E_true[:3, 3]
    R = E_est[:3, :3] @ E_true[:3, :3].T
    ang = math.degrees(float(rotation_angle(R)))
    return float(np.linalg.norm(c1 - c2)), ang


def perturb_extrinsic(
    E: np.ndarray, *, translation_m: float, rotation_deg: float, rng
) -> np.ndarray:
    """``E`` (world-to-camera) with its camera centre moved by exactly ``translation_m`` and its
    orientation turned by exactly ``rotation_deg``, both in random directions."""
    rng = np.random.default_rng(rng)
    E = np.asarray(E, dtype=np.float64)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dirn = rng.normal(size=3)
    dirn /= np.linalg.norm(dirn)
    R_wc = E[:3, :3].T
    c = -R_wc @ E[:3, 3]
    R_wc2 = so3_exp(axis * math.radians(rotation_deg)) @ R_wc
    c2 = c + dirn * translation_m
    out = np.eye(4)
    out[:3, :3] = R_wc2.T
    out[:3, 3] = -R_wc2.T @ c2
    return out


def robot_points_world(q: np.ndarray, *, n: int = 6000, seed: int = 0) -> np.ndarray:
    """Surface samples of the whole DROID robot at joint configurations.

    Args:
        q: (F, 8) joint vectors (7 arm + finger_joint), rad.

    Returns:
        (F, n, 3) float32 points, m, world (robot base) frame.
    """
    from pwkit.robot import franka_robotiq_2f85

    robot = franka_robotiq_2f85()
    samples = _surface(robot, n, seed)
    pts, _ = robot.robot_flows(np.asarray(q, dtype=np.float64), samples=samples)
    return np.asarray(pts, dtype=np.float32)


_SURFACE_CACHE: dict = {}


def _surface(robot, n: int, seed: int):
    key = (robot.name, n, seed)
    if key not in _SURFACE_CACHE:
        _SURFACE_CACHE[key] = robot.sample_surface(n, gripper_only=False, seed=seed)
    return _SURFACE_CACHE[key]


def _sample_depth(depth_t, uv, H: int, W: int):
    """Bilinear depth at pixel positions; valid only where all four neighbours are valid."""
    import torch

    gx = uv[..., 0] / (W - 1) * 2 - 1
    gy = uv[..., 1] / (H - 1) * 2 - 1
    grid = torch.stack([gx, gy], -1)[:, None]  # (B, 1, N, 2)
    val = torch.nn.functional.grid_sample(depth_t, grid, mode="bilinear", align_corners=True)[
        :, 0, 0
    ]
    ok = torch.nn.functional.grid_sample(
        (depth_t > 0).to(depth_t.dtype), grid, mode="bilinear", align_corners=True
    )[:, 0, 0]
    return val, ok > 0.999


def _procrustes(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rigid 4x4 ``T`` minimising ``|T src - dst|^2`` (Kabsch)."""
    ms, md = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.sign(np.linalg.det(U @ Vt))
    R = U @ np.diag([1, 1, d]) @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = md - R @ ms
    return T


def _front_points(
    pc: np.ndarray, K: np.ndarray, H: int, W: int, cell: int, tol: float
) -> np.ndarray:
    """Mask (N,) of camera-frame points that are in view and in front in a coarse z-buffer."""
    uv, z = project_points(pc, np.asarray(K, np.float64))
    u, v = uv[:, 0], uv[:, 1]
    inside = (z > 0.05) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    gw = (W + cell - 1) // cell
    c = (np.clip(v, 0, H - 1) // cell).astype(np.int64) * gw + (
        np.clip(u, 0, W - 1) // cell
    ).astype(np.int64)
    zb = np.full(gw * ((H + cell - 1) // cell), np.inf)
    np.minimum.at(zb, c[inside], z[inside])
    return inside & (z <= zb[c] + tol)


def icp_prealign(
    E: np.ndarray, depth: np.ndarray, K: np.ndarray, pts_world: np.ndarray, *, config: RefineConfig
) -> np.ndarray:
    """Trimmed ICP of the robot's front surface onto the observed points of one camera.

    Args:
        E: (4, 4) initial world-to-camera. depth: (F, H, W) m. K: (3, 3). pts_world: (F, N, 3).

    Returns:
        (4, 4) corrected world-to-camera.
    """
    from scipy.spatial import cKDTree

    cfg = config
    F, H, W = depth.shape
    lo, hi = cfg.trusted_depth
    trees = []
    vv, uu = np.mgrid[0:H:2, 0:W:2]
    sub = depth[:, ::2, ::2]
    # the robot moves, the background does not: drop pixels that match the temporal median
    med = None
    if F >= 3 and cfg.icp_static_tolerance is not None:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(np.where(sub > 0, sub, np.nan), axis=0)
    for f in range(F):
        d = sub[f]
        m = (d >= lo) & (d <= hi)
        if med is not None:
            m &= ~(np.abs(d - med) < cfg.icp_static_tolerance)
        z = d[m]
        P = unproject_pixels(
            np.stack([uu[m], vv[m]], 1).astype(np.float64),
            z.astype(np.float64),
            np.asarray(K, np.float64),
        )
        trees.append((cKDTree(P), P) if len(P) else None)
    E = np.asarray(E, dtype=np.float64).copy()
    n_it = cfg.icp_iterations
    r0, r1 = cfg.icp_radius
    for k in range(n_it):
        tau = r0 * (r1 / r0) ** (k / max(1, n_it - 1))
        src, dst = [], []
        for f in range(F):
            if trees[f] is None:
                continue
            pc = pts_world[f] @ E[:3, :3].T + E[:3, 3]
            pc = pc[_front_points(pc, K, H, W, cfg.zbuffer_cell, cfg.zbuffer_tolerance)]
            if len(pc) == 0:
                continue
            dist, idx = trees[f][0].query(pc, distance_upper_bound=tau)
            ok = np.isfinite(dist)
            src.append(pc[ok])
            dst.append(trees[f][1][idx[ok]])
        if not src or sum(len(a) for a in src) < 20:
            break
        E = _procrustes(np.concatenate(src), np.concatenate(dst)) @ E
    return E


def edge_filtered(depth: np.ndarray, *, jump: float, window: int = 5) -> np.ndarray:
    """(F, H, W) depth with pixels zeroed where the valid depth within a ``window`` box spans
    more than ``jump`` m (silhouettes, where stereo smears foreground and background)."""
    import cv2

    k = np.ones((window, window), np.uint8)
    out = np.empty(depth.shape, np.float32)
    for i, d in enumerate(np.asarray(depth, dtype=np.float32)):
        hi = cv2.dilate(np.where(d > 0, d, 0).astype(np.float32), k)
        lo = cv2.erode(np.where(d > 0, d, np.float32(1e3)).astype(np.float32), k)
        out[i] = np.where(hi - lo < jump, d, 0)
    return out


def textured(image: np.ndarray, *, threshold: float, window: int = 5) -> np.ndarray:
    """(H, W) bool: pixels of an RGB ``image`` whose mean absolute horizontal Sobel response over
    a ``window`` box exceeds ``threshold`` (grey levels / px) - where stereo has a signal."""
    import cv2

    g = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32)
    gx = np.abs(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3))
    return cv2.blur(gx, (window, window)) > threshold


def _check_images(images: dict, serial: str, depth_shape: tuple, what: str) -> None:
    """Raise unless ``images`` holds camera ``serial``'s frames (F, H, W, 3) matching its depth."""
    if serial not in images:
        raise ConfigError(f"refine_extrinsics: camera {serial!r} lacks images for {what}")
    if images[serial].shape[:3] != depth_shape:
        raise ShapeError(
            f"images[{serial!r}]: expected {depth_shape} + (3,), got {images[serial].shape}"
        )


def refine_extrinsics(
    initial: dict[str, np.ndarray],
    depth: dict[str, np.ndarray],
    K: dict[str, np.ndarray],
    q: np.ndarray,
    *,
    config: RefineConfig | None = None,
    images: dict[str, np.ndarray] | None = None,
) -> RefinementResult:
    """Refine the external cameras jointly against robot depth.

    Args:
        initial: serial -> (4, 4) world-to-camera initial extrinsics.
        depth: serial -> (F, H, W) observed depth, m, 0 = invalid, at the F refinement frames.
        K: serial -> (3, 3) intrinsics at (W, H).
        q: (F, 8) joint vectors at those frames.
        config: :class:`RefineConfig`.
        images: serial -> (F, H, W, 3) uint8 left images at those frames (for
            ``config.texture_threshold``).

    Returns:
        :class:`RefinementResult`.

    Raises:
        ShapeError: inconsistent frame counts or shapes.
    """
    import torch

    cfg = config or RefineConfig()
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(max(1, cfg.threads))
    try:
        raw = depth
        if images is not None and cfg.texture_threshold is not None:
            depth = dict(depth)
            for s_ in initial:
                _check_images(images, s_, depth[s_].shape, "the texture mask")
                m = np.stack(
                    [
                        textured(im, threshold=cfg.texture_threshold, window=cfg.texture_window)
                        for im in images[s_]
                    ]
                )
                depth[s_] = np.where(m, depth[s_], 0).astype(np.float32)
        edges = None
        if images is not None and cfg.outline_weight:
            edges = {}
            for s_ in initial:
                _check_images(images, s_, depth[s_].shape, "the outline term")
                edges[s_] = edge_distance_maps(images[s_], canny=cfg.canny)
        try:
            res = _multistart(initial, depth, K, q, cfg, edges)
        except FormatError:
            if depth is raw:
                raise
            depth = raw  # too little texture on the robot: fall back to all depth
            res = _multistart(initial, depth, K, q, cfg, edges)
        polish_depth = depth
        if cfg.polish_edge_jump is not None:
            polish_depth = {s_: edge_filtered(d_, jump=cfg.polish_edge_jump, window=cfg.polish_edge_window)
                            for s_, d_ in depth.items()}  # fmt: skip
        scene = None
        ambiguous: dict[str, str] = {}  # serial -> why the anchored polish finds it ambiguous
        if cfg.scene_weight and len(initial) >= 2:
            from ._scene_term import static_depth

            scene = {s_: static_depth(depth[s_], tolerance=cfg.scene_tolerance, trusted=cfg.trusted_depth)
                     for s_ in initial}  # fmt: skip
        if cfg.polish_iterations > 0 and cfg.iterations > 0:
            pc = _polish_config(cfg)
            try:
                res2 = _refine(res.extrinsics, polish_depth, K, q, pc, edges, scene)
            except FormatError:  # too few robot points left by the edge filter
                polish_depth = depth
                res2 = _refine(res.extrinsics, depth, K, q, pc, edges, scene)
            if cfg.anchored_polish and scene is not None:
                res2, ambiguous = _anchored_polish(res.extrinsics, res2, polish_depth, K, q, pc, edges, scene)
            res2.initial, res2.initial_loss = res.initial, res.initial_loss
            res2.outline_px = {
                s: (res.outline_px[s][0], res2.outline_px[s][1]) for s in res2.outline_px
            }
            res2.per_camera_loss = {
                s: (res.per_camera_loss[s][0], res2.per_camera_loss[s][1])
                for s in res2.per_camera_loss
            }
            res2.history = res.history + res2.history[1:]
            res = res2
        if depth is not raw:
            # report the release's loss: mean L1 over all trusted robot depth, textured or not
            ev = dataclasses.replace(cfg, iterations=0, icp_iterations=0)
            r0 = _refine(initial, raw, K, q, ev)
            rF = _refine(res.extrinsics, raw, K, q, ev)
            res.initial_loss, res.final_loss = r0.initial_loss, rF.initial_loss
            res.per_camera_loss = {
                s_: (r0.per_camera_loss[s_][0], rF.per_camera_loss[s_][0])
                for s_ in res.per_camera_loss
            }
            res.points, res.skipped = rF.points, rF.skipped
            res.accepted = bool(res.final_loss < cfg.reject_loss)
        res.flagged = _flags(res, polish_depth, K, q, cfg, edges, scene)
        for s_, why in ambiguous.items():
            res.flagged.setdefault(s_, []).append(why)
        return res
    finally:
        torch.set_num_threads(prev_threads)


def _refine(initial, depth, K, q, cfg: RefineConfig, edges=None, scene=None,
            fixed: frozenset = frozenset()) -> RefinementResult:
    """One Adam fit of all cameras; ``edges``: serial -> (F, H, W) edge distance maps (px) for the
    outline term (None or ``cfg.outline_weight`` 0: depth only); ``scene``: serial -> (H, W)
    static depth for the cross-camera scene term (None: off; the cameras must be distinct);
    ``fixed``: serials held at their initial extrinsics (they still enter the scene term)."""
    import torch

    serials = list(initial)
    if not serials:
        raise ConfigError("refine_extrinsics: no cameras given")
    q = np.asarray(q, dtype=np.float64)
    F = q.shape[0]
    for s in serials:
        if s not in depth or s not in K:
            raise ConfigError(f"refine_extrinsics: camera {s!r} lacks depth or intrinsics")
        if depth[s].ndim != 3 or depth[s].shape[0] != F:
            raise ShapeError(f"depth[{s!r}]: expected shape ({F}, H, W), got {depth[s].shape}")
    pts_np = robot_points_world(q, n=cfg.robot_points, seed=cfg.seed)
    pts = torch.as_tensor(pts_np, dtype=torch.float32)  # (F, N, 3)
    C = len(serials)
    start = {s: np.asarray(initial[s], dtype=np.float64) for s in serials}
    if cfg.icp_iterations > 0:
        start = {
            s: icp_prealign(
                start[s],
                np.asarray(depth[s], dtype=np.float64),
                np.asarray(K[s], dtype=np.float64),
                pts_np.astype(np.float64),
                config=cfg,
            )
            for s in serials
        }
    E0 = torch.as_tensor(np.stack([np.asarray(initial[s], dtype=np.float32) for s in serials]))
    Ks = torch.as_tensor(np.stack([np.asarray(K[s], dtype=np.float32) for s in serials]))
    D = {s: torch.as_tensor(np.asarray(depth[s], dtype=np.float32))[:, None] for s in serials}
    params = torch.zeros(C, 6, dtype=torch.float32, requires_grad=True)
    rot_scale = math.radians(cfg.rot_scale_deg)
    lo, hi = cfg.trusted_depth

    def extrinsics(p):
        R = so3_exp(p[:, 3:] * rot_scale)
        t = p[:, :3] * cfg.trans_scale
        dR = torch.zeros(C, 4, 4, dtype=p.dtype)
        dR[:, :3, :3] = R
        dR[:, :3, 3] = t
        dR[:, 3, 3] = 1
        return dR @ E0

    def project(E, ci):
        return project_points(pts, Ks[ci], E[ci])  # (F, N, 2), (F, N)

    def visibility(E):
        """Per camera: indices (flat over F*N) of the front-surface robot points in view."""
        vis = []
        with torch.no_grad():
            for ci, s in enumerate(serials):
                H, W = D[s].shape[-2:]
                uv, z = project(E, ci)
                inside = (
                    (z > 0.05)
                    & (uv[..., 0] >= 0)
                    & (uv[..., 0] <= W - 1)
                    & (uv[..., 1] >= 0)
                    & (uv[..., 1] <= H - 1)
                )
                cs = cfg.zbuffer_cell
                gw, gh = (W + cs - 1) // cs, (H + cs - 1) // cs
                cell = (uv[..., 1].clamp(0, H - 1) // cs).long() * gw + (
                    uv[..., 0].clamp(0, W - 1) // cs
                ).long()
                zb = torch.full((F, gw * gh), float("inf"), dtype=z.dtype)
                zz = torch.where(inside, z, torch.full_like(z, float("inf")))
                zb.scatter_reduce_(1, cell, zz, reduce="amin")
                front = zz <= torch.gather(zb, 1, cell) + cfg.zbuffer_tolerance
                vis.append(torch.nonzero((inside & front).reshape(-1)).squeeze(1))
        return vis

    flat_pts = pts.reshape(-1, 3)
    frame_of = torch.arange(F).repeat_interleave(pts.shape[1])
    flat_D = {s: D[s].reshape(-1) for s in serials}

    use_outline = bool(edges) and bool(cfg.outline_weight)
    if use_outline:
        for s in serials:
            if s not in edges or tuple(edges[s].shape) != tuple(depth[s].shape):
                raise ShapeError(f"edge maps of camera {s!r}: expected {tuple(depth[s].shape)}, got "
                                 f"{None if s not in edges else tuple(edges[s].shape)}")  # fmt: skip
        from pwkit.robot import franka_robotiq_2f85

        robot = franka_robotiq_2f85()
        o_pts, o_nrm = robot.robot_flows(torch.as_tensor(q, dtype=torch.float32),
                                         samples=_surface(robot, cfg.outline_points, cfg.seed + 1))  # fmt: skip
        o_flat = o_pts.reshape(-1, 3)
        o_frame = torch.arange(F).repeat_interleave(o_pts.shape[1])
        flat_edges = {
            s: torch.as_tensor(np.asarray(edges[s], dtype=np.float32)).reshape(-1) for s in serials
        }

    def outline_vis(E):
        """Per camera: indices (flat over F*M) of the outline samples (see ``_outline``)."""
        if not use_outline:
            return None
        out = []
        with torch.no_grad():
            for ci, s in enumerate(serials):
                R, t = E[ci, :3, :3], E[ci, :3, 3]
                sel = outline_points(o_pts @ R.T + t, o_nrm @ R.T, Ks[ci], tuple(D[s].shape[-2:]),
                                     grazing=cfg.outline_grazing, tolerance=cfg.outline_tolerance)  # fmt: skip
                out.append(torch.nonzero(sel.reshape(-1)).squeeze(1))
        return out

    def outline_terms(E, ovis, tau):
        """Mean truncated edge distance (px) of the outline samples: over every used
        camera-frame, and per camera (None where no frame has ``outline_min_points``)."""
        if ovis is None:
            return None, [None] * C
        terms, per_cam = [], []
        for ci, s in enumerate(serials):
            sel = ovis[ci]
            f = o_frame[sel]
            uv, _ = project_points(o_flat[sel], Ks[ci], E[ci])
            cost = sample_map(flat_edges[s], f, uv, tuple(D[s].shape[-2:])).clamp(max=tau)
            n = torch.zeros(F, dtype=cost.dtype).index_add_(0, f, torch.ones_like(cost))
            per_frame = torch.zeros(F, dtype=cost.dtype).index_add_(0, f, cost) / n.clamp_min(1)
            use = n >= cfg.outline_min_points
            per_cam.append(per_frame[use].mean() if bool(use.any()) else None)
            if bool(use.any()):
                terms.append(per_frame[use])
        return (torch.cat(terms).mean() if terms else None), per_cam

    use_scene = bool(scene) and bool(cfg.scene_weight) and C >= 2
    if use_scene:
        from ._scene_term import scene_disagreement, static_points

        s_static = [torch.as_tensor(np.asarray(scene[s], dtype=np.float32)) for s in serials]
        s_points = [torch.as_tensor(static_points(np.asarray(scene[s]), np.asarray(K[s]), stride=4,
                                                  max_points=cfg.scene_points, seed=cfg.seed + ci))
                    for ci, s in enumerate(serials)]  # fmt: skip

    def scene_term(E):
        if not use_scene:
            return None
        return scene_disagreement(E, Ks, s_points, s_static, truncation=cfg.scene_truncation,
                                  occluder_margin=cfg.occluder_margin or cfg.scene_truncation,
                                  min_points=cfg.scene_min_points)  # fmt: skip

    def loss_terms(E, vis, robust=False, tau=None):
        per_cam, counts, terms = [], [], []
        for ci, s in enumerate(serials):
            H, W = D[s].shape[-2:]
            sel = vis[ci]
            f = frame_of[sel]
            uv, z = project_points(flat_pts[sel], Ks[ci], E[ci])  # in view: z > 0.05 when selected
            d_obs, lowest = sample_map_corners(flat_D[s], f, uv, (H, W))
            ok = lowest > 0
            m = ok & (d_obs >= lo) & (d_obs <= hi)
            if cfg.occluder_margin is not None:
                m = m & ~(d_obs < z.detach() - cfg.occluder_margin)
            mf = m.to(z.dtype)
            res = (z - d_obs).abs()
            n = torch.zeros(F, dtype=z.dtype).index_add_(0, f, mf)
            tot = torch.zeros(F, dtype=z.dtype).index_add_(0, f, res * mf)
            per_frame = tot / n.clamp_min(1)  # the release's loss: mean L1 over trusted points
            use = n >= cfg.min_robot_points
            if robust and cfg.truncation is not None:
                # optimised objective: every visible point costs min(L1, tau), tau where no trusted
                # depth is seen, so the optimiser gains nothing by pushing points off the data
                occl = (
                    torch.zeros_like(m)
                    if cfg.occluder_margin is None
                    else (ok & (d_obs < z.detach() - cfg.occluder_margin))
                )
                tau = cfg.truncation if tau is None else tau
                cost = torch.where(m, res.clamp(max=tau), torch.full_like(res, tau))
                cost = torch.where(occl, torch.zeros_like(cost), cost)
                cnt = torch.zeros(F, dtype=z.dtype).index_add_(0, f, (~occl).to(z.dtype))
                per_frame = torch.zeros(F, dtype=z.dtype).index_add_(0, f, cost) / cnt.clamp_min(1)
            counts.append([int(v) for v in n])
            per_cam.append(per_frame[use].mean() if bool(use.any()) else None)
            if bool(use.any()):
                terms.append(per_frame[use])
        total = torch.cat(terms).mean() if terms else None
        return total, per_cam, counts

    with torch.no_grad():
        E = extrinsics(params)
        loss0, per0, _ = loss_terms(E, visibility(E))
        _, oper0 = outline_terms(E, outline_vis(E), cfg.outline_truncation)
    E0 = torch.as_tensor(np.stack([start[s].astype(np.float32) for s in serials]))
    vis = visibility(extrinsics(params.detach()))
    ovis = outline_vis(extrinsics(params.detach()))
    if loss0 is None:
        raise FormatError(
            f"extrinsics refinement: no camera-frame shows >= {cfg.min_robot_points} robot points with "
            f"trusted depth {cfg.trusted_depth} m (check the depth and the initial extrinsics)"
        )
    frozen_rows = [ci for ci, s in enumerate(serials) if s in fixed]
    opt = torch.optim.Adam([params], lr=cfg.lr, eps=1e-6)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: 0.5 * (1 + math.cos(math.pi * k / max(1, cfg.iterations)))
    )
    history = [float(loss0.detach())]
    for it in range(cfg.iterations):
        if it % cfg.zbuffer_every == 0 and it > 0:
            vis = visibility(extrinsics(params.detach()))
            ovis = outline_vis(extrinsics(params.detach()))
        opt.zero_grad()
        tau = None
        frac = min(1.0, it / max(1, 0.7 * cfg.iterations))
        if cfg.truncation_start is not None and cfg.truncation is not None:
            tau = cfg.truncation_start * (cfg.truncation / cfg.truncation_start) ** frac
        E = extrinsics(params)
        loss, _, _ = loss_terms(E, vis, robust=True, tau=tau)
        if loss is None or not torch.isfinite(loss):
            break
        if use_outline:
            o_tau = cfg.outline_truncation
            if cfg.outline_truncation_start is not None:
                o_tau = (
                    cfg.outline_truncation_start
                    * (cfg.outline_truncation / cfg.outline_truncation_start) ** frac
                )
            o_loss, _ = outline_terms(E, ovis, o_tau)
            if o_loss is not None:
                loss = loss + cfg.outline_weight * o_loss
        s_loss = scene_term(E)
        if s_loss is not None:
            loss = loss + cfg.scene_weight * s_loss
        loss.backward()
        if frozen_rows:
            params.grad[frozen_rows] = 0  # zero gradient from the start: Adam never moves them
        opt.step()
        sched.step()
        history.append(float(loss.detach()))
    with torch.no_grad():
        E = extrinsics(params)
        vis = visibility(E)
        lossF, perF, counts = loss_terms(E, vis)
        _, operF = outline_terms(E, outline_vis(E), cfg.outline_truncation)
        sF = scene_term(E)
    final = float(lossF) if lossF is not None else float("inf")
    out = {s: E[ci].numpy().astype(np.float64) for ci, s in enumerate(serials)}
    per_camera = {
        s: (
            float(per0[ci]) if per0[ci] is not None else float("nan"),
            float(perF[ci]) if perF[ci] is not None else float("nan"),
        )
        for ci, s in enumerate(serials)
    }
    skipped = {
        s: [f for f in range(F) if counts[ci][f] < cfg.min_robot_points]
        for ci, s in enumerate(serials)
    }
    outline = {}
    if use_outline:
        outline = {s: (float(oper0[ci]) if oper0[ci] is not None else float("nan"),
                       float(operF[ci]) if operF[ci] is not None else float("nan")) for ci, s in enumerate(serials)}  # fmt: skip
    return RefinementResult(
        extrinsics=out,
        initial={s: np.asarray(initial[s], dtype=np.float64) for s in serials},
        initial_loss=float(loss0),
        final_loss=final,
        per_camera_loss=per_camera,
        points={s: counts[ci] for ci, s in enumerate(serials)},
        frames=list(range(F)),
        accepted=bool(final < cfg.reject_loss),
        history=history,
        skipped=skipped,
        outline_px=outline,
        scene_loss=None if sF is None else float(sF),
    )


def _multistart(initial, depth, K, q, cfg: RefineConfig, edges) -> RefinementResult:
    """The first stage from ``cfg.restarts`` starts per camera (all fitted in one call) and, with
    the outline term, once more on depth alone from the initial extrinsics (a guard: the outline
    can pull a camera that sees little of the robot onto wrong edges). Per camera the run from
    the initial extrinsics is kept unless another run's objective is lower by more than
    ``restart_margin`` (its loss, points and outline go into the result)."""
    n = max(1, cfg.restarts) if cfg.iterations > 0 else 1
    guard = bool(edges) and bool(cfg.outline_weight) and cfg.iterations > 0
    if n == 1 and not guard:
        return _refine(initial, depth, K, q, cfg, edges)
    rng = np.random.default_rng(cfg.seed + 2)
    dt, dr = cfg.restart_offset
    starts, dup = {}, {}
    for s in initial:
        for k in range(n):
            E = np.asarray(initial[s], dtype=np.float64)
            if k > 0:
                E = perturb_extrinsic(E, translation_m=dt, rotation_deg=dr, rng=rng)
            starts[f"{s}#{k}"] = E
            dup[f"{s}#{k}"] = s

    def pick(d, keys):
        return None if d is None else {key: d[dup[key]] for key in keys}

    r = _refine(starts, pick(depth, starts), pick(K, starts), q, cfg, pick(edges, starts))
    cands = dict(r.extrinsics)
    if guard:
        rd = _refine(initial, depth, K, q, dataclasses.replace(cfg, outline_weight=None), None)
        for s in initial:
            cands[f"{s}#d"] = rd.extrinsics[s]
            dup[f"{s}#d"] = s
    # every candidate scored the same way: plain depth L1 + weight x outline distance
    ev = dataclasses.replace(cfg, iterations=0, icp_iterations=0)
    sc = _refine(cands, pick(depth, cands), pick(K, cands), q, ev, pick(edges, cands))

    def score(key):
        return _camera_score(sc, key, cfg)

    best = {}
    for s in initial:
        others = [key for key in cands if dup[key] == s and key != f"{s}#0"]
        alt = min(others, key=score)
        best[s] = alt if score(alt) < score(f"{s}#0") - cfg.restart_margin else f"{s}#0"
    # losses of the initial and of the chosen extrinsics, evaluated over these cameras alone
    r0 = _refine(initial, depth, K, q, ev, edges)
    res = _refine({s: cands[b] for s, b in best.items()}, depth, K, q, ev, edges)
    res.initial, res.initial_loss = r0.initial, r0.initial_loss
    res.per_camera_loss = {
        s: (r0.per_camera_loss[s][0], res.per_camera_loss[s][0]) for s in initial
    }
    res.outline_px = {s: (r0.outline_px[s][0], res.outline_px[s][0]) for s in res.outline_px}
    res.history = [r0.initial_loss] + r.history[1:]
    return res


def _camera_score(r: RefinementResult, serial: str, cfg: RefineConfig) -> float:
    """One camera's objective at a result, untruncated: its final depth L1 + weight x outline
    distance (the outline truncation where it has none), m; inf without a finite depth loss."""
    loss = r.per_camera_loss[serial][1]
    if not np.isfinite(loss):
        return math.inf
    px = r.outline_px.get(serial, (0.0, 0.0))[1]
    return loss + (cfg.outline_weight or 0.0) * (px if np.isfinite(px) else cfg.outline_truncation)


def _polish_score(r: RefinementResult, cfg: RefineConfig) -> float:
    """The polish's objective at a result: mean over cameras of :func:`_camera_score`, plus
    weight x scene gap, m."""
    cams = [_camera_score(r, s, cfg) for s in r.per_camera_loss]
    return float(np.mean(cams)) + (cfg.scene_weight or 0.0) * (r.scene_loss or 0.0)


def _anchored_polish(stage1, plain, depth, K, q, pc: RefineConfig, edges, scene
                     ) -> tuple[RefinementResult, dict[str, str]]:
    """``plain`` (the polish from the first stage's ``stage1`` extrinsics) or, when its objective
    is lower, a polish anchored on one camera: that camera held at its first-stage pose while
    the others are fitted to it (their robot terms and the scene term), then all together.
    Also returns, per camera, why it is ambiguous: a run within ``restart_margin`` of the kept
    one's objective ends more than ``stability_tolerance`` away from it (the objective cannot
    tell the two apart).

    Why: the scene term ties the cameras to each other, so one camera left in a wrong basin
    by the first stage drags the others into it (tuning seed 126: one camera 1.1 degrees off,
    the other right; after the plain polish both 1.4 degrees off about the same axis). Anchored
    on the right camera, the wrong one is pulled out by the scene instead."""
    runs = [(plain, _polish_score(plain, pc))]
    for anchor in stage1:
        try:
            fitted = _refine(stage1, depth, K, q, pc, edges, scene, fixed=frozenset({anchor}))
            r = _refine(fitted.extrinsics, depth, K, q, pc, edges, scene)
        except FormatError:
            continue
        runs.append((r, _polish_score(r, pc)))
    best, best_score = runs[0]
    for r, score in runs[1:]:
        if score < best_score - pc.restart_margin:
            best, best_score = r, score
    tt, tr = pc.stability_tolerance
    ambiguous = {}
    for r, score in runs:
        if r is best or score > best_score + pc.restart_margin:
            continue
        for s in best.extrinsics:
            et, er = pose_error(r.extrinsics[s], best.extrinsics[s])
            if (et > tt or er > tr) and s not in ambiguous:
                ambiguous[s] = (f"ambiguous: an anchored polish ends {et * 100:.2f} cm / {er:.2f} deg away "
                                f"at an objective within {pc.restart_margin * 1000:.0f} mm of this result's")
    return best, ambiguous


def _polish_config(cfg: RefineConfig) -> RefineConfig:
    """The polishing stage's settings: fresh Adam at ``polish_lr``, fixed tighter truncations."""
    return dataclasses.replace(
        cfg,
        iterations=cfg.polish_iterations,
        lr=cfg.polish_lr,
        truncation_start=None,
        truncation=cfg.polish_truncation,
        outline_truncation_start=None,
        icp_iterations=0,
    )


def _flags(
    res: RefinementResult, depth, K, q, cfg: RefineConfig, edges=None, scene=None
) -> dict[str, list[str]]:
    """Per camera the reasons its refined extrinsics are doubtful (see ``RefineConfig``)."""
    F = len(res.frames)
    flags: dict[str, list[str]] = {}
    for s, (_, final) in res.per_camera_loss.items():
        why = []
        if not np.isfinite(final) or final >= cfg.flag_loss:
            why.append(f"final robot-depth loss {final:.4f} m >= {cfg.flag_loss} m")
        if len(res.skipped.get(s, [])) > F // 2:
            why.append(
                f"{len(res.skipped[s])} of {F} frames show < {cfg.min_robot_points} robot points"
            )
        if edges is not None and cfg.flag_outline is not None and s in res.outline_px:
            px = res.outline_px[s][1]
            if not np.isfinite(px):
                why.append(f"no frame shows >= {cfg.outline_min_points} robot outline samples")
            elif px >= cfg.flag_outline:
                why.append(
                    f"robot outline {px:.2f} px from the image edges >= {cfg.flag_outline} px"
                )
        flags[s] = why
    if cfg.stability_check and cfg.iterations > 0:
        rng = np.random.default_rng(cfg.seed + 1)
        dt, dr = cfg.stability_offset
        moved = {
            s: perturb_extrinsic(E, translation_m=dt, rotation_deg=dr, rng=rng)
            for s, E in res.extrinsics.items()
        }
        pc = _polish_config(cfg)
        if not cfg.polish_iterations:
            pc = dataclasses.replace(pc, iterations=cfg.iterations)
        try:
            again = _refine(moved, depth, K, q, pc, edges, scene).extrinsics
        except FormatError:
            again = {}
        tt, tr = cfg.stability_tolerance
        for s, E in again.items():
            et, er = pose_error(E, res.extrinsics[s])
            if et > tt or er > tr:
                flags[s].append(f"unstable: a restart {dt * 100:.0f} cm / {dr:.0f} deg away ends "
                                f"{et * 100:.2f} cm / {er:.2f} deg from this result")  # fmt: skip
    return {s: v for s, v in flags.items() if v}


def refinement_frames(n_frames: int, num: int) -> np.ndarray:
    """``num`` frame indices spread evenly over ``n_frames`` (all when fewer)."""
    if n_frames <= num:
        return np.arange(n_frames)
    return np.unique(np.linspace(0, n_frames - 1, num).round().astype(int))


# ---------------------------------------------------------------------------------------------
# VGGT initialiser


def decode_vggt_pose_encoding(
    pose_enc: np.ndarray, image_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """VGGT's ``absT_quaR_FoV`` pose encoding (S, 9) -> extrinsics (S, 4, 4) world-to-camera in the
    first camera's frame, and intrinsics (S, 3, 3) at ``image_hw``.

    Layout per row: translation (3), rotation quaternion xyzw (4), field of view height, width (rad).
    """
    pe = np.asarray(pose_enc, dtype=np.float64)
    if pe.ndim != 2 or pe.shape[1] != 9:
        raise ShapeError(f"pose_enc: expected shape (S, 9), got {pe.shape}")
    H, W = image_hw
    S = pe.shape[0]
    E = np.tile(np.eye(4), (S, 1, 1))
    E[:, :3, :3] = quat_to_matrix(np.asarray(pe[:, 3:7], dtype=np.float64))
    E[:, :3, 3] = pe[:, :3]
    Kmat = np.tile(np.eye(3), (S, 1, 1))
    Kmat[:, 1, 1] = (H / 2) / np.tan(pe[:, 7] / 2)
    Kmat[:, 0, 0] = (W / 2) / np.tan(pe[:, 8] / 2)
    Kmat[:, 0, 2], Kmat[:, 1, 2] = W / 2, H / 2
    return E, Kmat


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ~ s R src + t`` (least squares)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1, 1, d])
    R = U @ D @ Vt
    var = (a * a).sum() / len(src)
    s = float((S * np.diag(D)).sum() / var) if var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


@dataclass(frozen=True)
class VGGTConfig:
    """Where the VGGT code and weights live (nothing is downloaded)."""

    weights: str
    """A local ``model.pt`` state dict (the release loads ``torch.load`` into ``VGGT()``)."""
    model_factory: str = "vggt.models.vggt:VGGT"
    """``module:Name`` called without arguments to build the network."""
    image_size: tuple[int, int] = (294, 518)
    """(H, W) the images are resized to (VGGT takes multiples of 14)."""
    device: str = "cpu"


class VGGTInitializer:
    """Initial external extrinsics from VGGT: images of the first external camera, the wrist
    camera (whose base-frame pose is known from the gripper) and the other external cameras go
    through the network together; its camera poses, relative to the first image, are carried
    into the robot base frame through the wrist poses (a similarity fit over the wrist camera
    centres fixes the scale when the wrist moves, otherwise scale 1).

    The network is called as ``model(images)`` with (S, 3, H, W) float images in [0, 1] and must
    return a dict holding ``"pose_enc"`` (1, S, 9) (see :func:`decode_vggt_pose_encoding`).
    """

    name = "vggt"

    def __init__(self, config: VGGTConfig, model=None) -> None:
        import torch

        self.config = config
        p = Path(config.weights)
        if not p.is_file():
            raise FormatError(
                f"VGGT weights {p}: file not found (set VGGTConfig.weights to a local model.pt)"
            )
        if model is None:
            factory = _import_object(
                config.model_factory,
                hint="install VGGT (github.com/facebookresearch/vggt) or set model_factory",
            )
            model = factory()
        state = load_torch_checkpoint(p, what="VGGT")
        try:
            model.load_state_dict(state)
        except RuntimeError as e:
            raise FormatError(f"VGGT weights {p}: do not fit the model ({e})") from e
        self.model = model.to(config.device).eval()
        self._torch = torch

    def __call__(
        self,
        ext_images: dict[str, np.ndarray],
        wrist_images: np.ndarray,
        T_world_wrist: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """Extrinsics (serial -> (4, 4) world-to-camera) of the external cameras.

        Args:
            ext_images: serial -> (F, H, W, 3) uint8 frames (first serial is the anchor).
            wrist_images: (F, H, W, 3) uint8 wrist frames at the same instants.
            T_world_wrist: (F, 4, 4) wrist-camera-to-world poses (from FK and the mount).
        """
        import cv2

        torch = self._torch
        serials = list(ext_images)
        order = [(serials[0], i) for i in range(len(ext_images[serials[0]]))]
        order += [("wrist", i) for i in range(len(wrist_images))]
        for s in serials[1:]:
            order += [(s, i) for i in range(len(ext_images[s]))]
        H, W = self.config.image_size
        imgs = []
        for s, i in order:
            im = wrist_images[i] if s == "wrist" else ext_images[s][i]
            imgs.append(cv2.resize(im, (W, H), interpolation=cv2.INTER_AREA))
        x = torch.as_tensor(np.stack(imgs)).float().permute(0, 3, 1, 2) / 255.0
        with torch.inference_mode():
            out = self.model(x.to(self.config.device))
        if not isinstance(out, dict) or "pose_enc" not in out:
            raise FormatError("VGGT model output: expected a dict with 'pose_enc'")
        pe = out["pose_enc"].detach().cpu().numpy().reshape(-1, 9)
        if pe.shape[0] != len(order):
            raise ShapeError(f"VGGT pose_enc: expected {len(order)} poses, got {pe.shape[0]}")
        E, _ = decode_vggt_pose_encoding(pe, (H, W))  # world(=first image camera) -> camera
        wi = [k for k, (s, _) in enumerate(order) if s == "wrist"]
        T_ww = np.asarray(T_world_wrist, dtype=np.float64)
        # wrist camera centres in the VGGT frame and in the base frame
        c_v = np.stack([-E[k, :3, :3].T @ E[k, :3, 3] for k in wi])
        c_b = T_ww[:, :3, 3]
        scale = 1.0
        if len(wi) >= 3 and np.linalg.norm(c_b - c_b.mean(0), axis=1).max() > 0.05:
            scale, _, _ = _umeyama(c_v, c_b)
        Es = E.copy()
        Es[:, :3, 3] *= scale
        # T_base<-vggt: for each wrist frame, (world-to-ext0) = E_wrist^-1 @ (world-to-wrist)
        ests = []
        for k, f in zip(wi, range(len(wi)), strict=True):
            E_wrist_base = invert_transform(np.asarray(T_ww[f], np.float64))
            ests.append(invert_transform(np.asarray(Es[k], np.float64)) @ E_wrist_base)
        E_anchor = _average_poses(ests)
        result = {serials[0]: E_anchor}
        for s in serials[1:]:
            ks = [k for k, (ss, _) in enumerate(order) if ss == s]
            result[s] = _average_poses([Es[k] for k in ks]) @ E_anchor
        return result


def _average_poses(Ts: list[np.ndarray]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    Ts = np.asarray(Ts, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(Ts[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = Ts[:, :3, 3].mean(0)
    return out


__all__ = [
    "REJECT_LOSS_M",
    "RefineConfig",
    "RefinementResult",
    "VGGTConfig",
    "VGGTInitializer",
    "decode_vggt_pose_encoding",
    "perturb_extrinsic",
    "pose_error",
    "refine_extrinsics",
    "refinement_frames",
    "robot_points_world",
]
