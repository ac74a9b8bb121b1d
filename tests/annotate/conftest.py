"""Fixtures for the annotation tests: small synthetic DROID episodes written with pwkit.data.droid.

A synthetic episode shows a textured table plane seen by two rectified stereo cameras (the right
image is the left one warped by the plane's true disparity), a textured box sliding across it,
and the robot at rest at its home pose (not rendered: these episodes test IO, slicing, tracking,
lifting and batching, not the refinement, which has its own rendered fixture).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

W, H = 320, 180
FX = 193.0
BASELINE = 0.12


def look_at(eye, target) -> np.ndarray:
    """World-to-camera (OpenCV axes) of a camera at ``eye`` looking at ``target`` (world z up)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_wc = np.stack([x, y, z], 1)
    E = np.eye(4)
    E[:3, :3] = R_wc.T
    E[:3, 3] = -R_wc.T @ eye
    return E


def K_matrix(fx=FX, w=W, h=H) -> np.ndarray:
    return np.array([[fx, 0, (w - 1) / 2], [0, fx, (h - 1) / 2], [0, 0, 1.0]])


def _texture(rng, h, w):
    import cv2

    t = rng.integers(0, 255, (h // 4, w // 4, 3), dtype=np.uint8)
    return cv2.resize(t, (w, h), interpolation=cv2.INTER_CUBIC)


def render_plane_views(E: np.ndarray, K: np.ndarray, tex: np.ndarray, box: tuple[float, float, float] | None,
                       box_tex: np.ndarray, baseline: float = BASELINE):
    """Left/right RGB and left depth of the plane z = 0 (texture over x, y in [-0.5, 1.0]) and a
    flat textured square patch lying on it at ``box = (cx, cy, half)``."""
    import cv2

    def view(Ecam):
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        R_wc = Ecam[:3, :3].T
        c = -R_wc @ Ecam[:3, 3]
        d = rays @ R_wc.T
        s = -c[2] / d[..., 2]
        P = c + s[..., None] * d
        tx = ((P[..., 0] + 0.5) / 1.5 * (tex.shape[1] - 1)).astype(np.float32)
        ty = ((P[..., 1] + 0.75) / 1.5 * (tex.shape[0] - 1)).astype(np.float32)
        img = cv2.remap(tex, tx, ty, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if box is not None:
            bx, by, hb = box
            inb = (np.abs(P[..., 0] - bx) < hb) & (np.abs(P[..., 1] - by) < hb)
            bu = ((P[..., 0] - bx + hb) / (2 * hb) * (box_tex.shape[1] - 1)).astype(np.float32)
            bv = ((P[..., 1] - by + hb) / (2 * hb) * (box_tex.shape[0] - 1)).astype(np.float32)
            bimg = cv2.remap(box_tex, bu, bv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            img[inb] = bimg[inb]
        depth = s * 1.0  # rays have z = 1: s is the depth
        return img, depth

    left, depth = view(E)
    Er = E.copy()
    Er[0, 3] -= baseline  # right eye at +x of the left one: x_r = x_l - b
    right, _ = view(Er)
    return left, right, depth


def write_synthetic_episode(root: Path, *, seed: int = 0, T: int = 24, moving: bool = True) -> Path:
    """A DROID raw episode (15 Hz, 2 external stereo cameras, no wrist) under ``root``."""
    from pwkit.data.droid import DroidCamera, DroidEpisode, pose_to_droid6, write_droid_episode
    from pwkit.robot import PANDA_HOME

    rng = np.random.default_rng(seed)
    tex = _texture(rng, 480, 480)
    box_tex = _texture(rng, 64, 64)
    K = K_matrix()
    cams = {}
    extr = {}
    for role, serial, eye in (("ext1", "11111111", (0.35, 0.9, 0.75)), ("ext2", "22222222", (0.35, -0.9, 0.75))):
        E = look_at(eye, (0.45, 0.0, 0.0))
        extr[serial] = E
        L, R = [], []
        for t in range(T):
            box = (0.35 + (0.01 * t if moving else 0.0), 0.0, 0.06)
            left, right, _ = render_plane_views(E, K, tex, box, box_tex)
            L.append(left)
            R.append(right)
        T_wc = np.linalg.inv(E)
        six = np.broadcast_to(pose_to_droid6(T_wc), (T, 6)).copy()
        Tr = T_wc.copy()
        Tr[:3, 3] += T_wc[:3, 0] * BASELINE
        cams[serial] = DroidCamera(serial=serial, role=role, extrinsics_left=six,
                                   extrinsics_right=np.broadcast_to(pose_to_droid6(Tr), (T, 6)).copy(),
                                   K_left=K, K_right=K, baseline=BASELINE, left=np.stack(L), right=np.stack(R),
                                   video_size=(W, H))
    q = np.broadcast_to(np.asarray(PANDA_HOME), (T, 7)).copy()
    from pwkit.robot import franka_robotiq_2f85

    T_l8 = franka_robotiq_2f85().link_pose(np.concatenate([q, np.zeros((T, 1))], 1), "panda_link8")
    uuid = f"00000000-0000-4000-8000-{seed:012d}"
    ep = DroidEpisode(uuid=uuid, joint_positions=q, gripper_position=np.zeros(T),
                      cartesian_position=pose_to_droid6(T_l8), timestamps_ms=1000 + np.arange(T) * 67,
                      cameras=cams, hz=15.0, metadata={"lab": "TEST"})
    d = root / f"ep{seed}"
    gt = {"cameras": {s: {"extrinsic": E.tolist(), "intrinsic": K.tolist()} for s, E in extr.items()}}
    write_droid_episode(d, ep, ground_truth=gt)
    return d


@pytest.fixture(scope="session")
def synthetic_episode(tmp_path_factory) -> Path:
    return write_synthetic_episode(tmp_path_factory.mktemp("droid"), seed=0)


@pytest.fixture(scope="session")
def sample_episode() -> Path:
    """The committed sample episode (``pwkit samples``), skipping when it is absent."""
    from pwkit.data.droid import find_droid_episodes

    root = Path(__file__).resolve().parents[2] / "data" / "samples" / "droid"
    eps = find_droid_episodes(root) if root.is_dir() else []
    if not eps:
        pytest.skip(f"no sample episode under {root} (run `pwkit samples --out data/samples`)")
    return eps[0]
