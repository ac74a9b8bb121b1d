"""Clip slicing / keep rules, 2D tracking, lifting and clean-up, metrics."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.annotate import (
    ClipConfig,
    CoTrackerAdapter,
    CoTrackerConfig,
    FlowTracker,
    TrackConfig,
    slice_clips,
)
from pwkit.annotate._clips import clip_starts
from pwkit.annotate._lift import (
    dbscan_noise,
    dbscan_noise_multi,
    dbscan_outliers,
    estimate_normals,
    lift_tracks,
    relaxed_workspace_keep,
    workspace_mask,
)
from pwkit.annotate._metrics import depth_abs_rel, track_errors_vs_truth, two_view_f1
from pwkit.annotate._tracking import grid_queries
from pwkit.errors import ConfigError, FormatError

from .conftest import K_matrix, _texture, look_at


def _ee(T, step=(0.0, 0.0, 0.0)):
    P = np.tile(np.eye(4), (T, 1, 1))
    P[:, :3, 3] = np.arange(T)[:, None] * np.asarray(step)
    return P


def test_clip_starts_and_keys():
    assert clip_starts(30) == [0, 5, 10, 15]
    assert clip_starts(11) == [0] and clip_starts(5) == [0]
    specs = slice_clips(_ee(8), np.zeros(8), config=ClipConfig(keep_all=True))
    assert [s.key for s in specs] == ["0:8"] and specs[0].frames.tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 7, 7, 7]


def test_keep_rules():
    g = np.zeros(30)
    static = slice_clips(_ee(30), g)
    assert not any(s.kept for s in static)
    moving = slice_clips(_ee(30, np.array([0.025, 0, 0])), g)  # 10 steps x 2.5 cm = 0.25 m
    assert all(s.kept and s.reason == "ee_motion" for s in moving)
    slow = slice_clips(_ee(30, np.array([0.012, 0, 0])), g)  # 0.12 m: below 0.20 open ...
    assert not any(s.kept for s in slow)
    closed = slice_clips(_ee(30, np.array([0.012, 0, 0])), np.full(30, 0.7))  # ... above 0.10 closed
    assert all(s.kept and s.reason == "closed_ee_motion" for s in closed)
    g2 = g.copy()
    g2[7:] = 0.7
    change = slice_clips(_ee(30), g2)
    assert [s.reason for s in change][:2] == ["gripper_change", "gripper_change"] and not change[2].kept


def _video(shift=(1.5, 0.5), T=6, occlude=False):
    import cv2

    rng = np.random.default_rng(1)
    base = _texture(rng, 200, 300)
    frames = []
    for t in range(T):
        M = np.float32([[1, 0, shift[0] * t], [0, 1, shift[1] * t]])
        f = cv2.warpAffine(base, M, (300, 200), borderMode=cv2.BORDER_REFLECT)
        if occlude and t >= 3:
            f[80:120, 120:180] = 255 - f[80:120, 120:180]
        frames.append(f)
    return np.stack(frames)


@pytest.mark.parametrize("method", ["dis", "lk"])
def test_flow_tracker_follows_translation(method):
    v = _video()
    q = grid_queries((300, 200), 10)
    q = q[(q[:, 0] > 30) & (q[:, 0] < 260) & (q[:, 1] > 30) & (q[:, 1] < 170)]
    tr, vis = FlowTracker(TrackConfig(method=method))(v, q)
    want = q + np.array([1.5, 0.5]) * 5
    ok = vis[-1]
    assert ok.mean() > 0.9
    assert np.median(np.linalg.norm(tr[-1, ok] - want[ok], axis=1)) < 0.35  # 5 chained steps


def test_forward_backward_check_flags_occlusion():
    v = _video(shift=(0, 0), occlude=True)
    q = np.array([[150.0, 100.0], [50.0, 50.0]], np.float32)
    _, vis = FlowTracker(TrackConfig(method="lk"))(v, q)
    assert vis[:3].all() and not vis[-1, 0] and vis[-1, 1]


def test_grid_queries_mask_and_step():
    m = np.zeros((10, 20), bool)
    m[:, :10] = True
    q = grid_queries((20, 10), 2, m)
    assert len(q) == 25 and q[:, 0].max() < 10 and np.all(q % 2 == 0)
    with pytest.raises(ConfigError):
        grid_queries((20, 10), 0)


class _StandInPredictor:
    """Shaped like CoTrackerPredictor: a wrapper with a `.model` holding the weights."""

    def __init__(self, checkpoint=None):
        import torch

        self.model = torch.nn.Linear(2, 2, bias=True)

    def to(self, device):
        self.model.to(device)
        return self

    def eval(self):
        return self

    def __call__(self, video, queries):
        import torch

        xy = self.model(queries[..., 1:])
        T = video.shape[1]
        return xy[:, None].expand(1, T, *xy.shape[1:]), torch.full((1, T, xy.shape[1]), 0.9)


def test_cotracker_adapter_through_loading_code(tmp_path):
    import torch

    ck = tmp_path / "scaled_offline.pth"
    torch.save({"model": {"weight": torch.eye(2), "bias": torch.tensor([1.0, 2.0])}}, ck)
    tr = CoTrackerAdapter(CoTrackerConfig(checkpoint=str(ck)), model=_StandInPredictor())
    v = np.zeros((4, 20, 30, 3), np.uint8)
    t, vis = tr(v, np.array([[3.0, 4.0]], np.float32))
    assert t.shape == (4, 1, 2) and np.allclose(t[-1, 0], [4, 6]) and vis.all()
    with pytest.raises(FormatError, match="file not found"):
        CoTrackerAdapter(CoTrackerConfig(checkpoint=str(tmp_path / "none.pth")), model=_StandInPredictor())
    ck.write_bytes(b"\x00garbage")
    with pytest.raises(FormatError, match="not a readable"):
        CoTrackerAdapter(CoTrackerConfig(checkpoint=str(ck)), model=_StandInPredictor())


def test_lift_roundtrip_and_invalid_depth():
    K = K_matrix()
    E = look_at((0.3, 0.8, 0.7), (0.45, 0.0, 0.0))
    rng = np.random.default_rng(0)
    P = rng.uniform([0.2, -0.2, 0.0], [0.6, 0.2, 0.2], (50, 3))
    pc = P @ E[:3, :3].T + E[:3, 3]
    u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
    v = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
    tracks = np.stack([np.rint(u), np.rint(v)], 1)[None].repeat(2, 0)
    depth = np.zeros((2, 180, 320), np.float32)
    depth[0, tracks[0, :, 1].astype(int), tracks[0, :, 0].astype(int)] = pc[:, 2]
    depth[1] = depth[0]
    depth[1, int(tracks[0, 0, 1]), int(tracks[0, 0, 0])] = 5.0  # beyond 4 m: invalid
    pts, valid, inside = lift_tracks(tracks, depth, K, E)
    assert inside.all() and valid[0].all() and not valid[1, 0] and valid[1, 1:].all()
    assert np.abs(pts[0] - P).max() < 0.01  # rounding to integer pixels only
    cam = -E[:3, :3].T @ E[:3, 3]
    assert np.allclose(pts[1, 0], cam, atol=1e-5)  # invalid depth lifts to the camera centre


def test_normals_face_camera_and_workspace_filters():
    xs, ys = np.meshgrid(np.linspace(0.2, 0.6, 30), np.linspace(-0.2, 0.2, 30))
    P = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)[None]
    E = look_at((0.4, -0.2, 1.0), (0.4, 0.0, 0.0))
    n = estimate_normals(P, E)
    assert np.allclose(n[0, :, 2], 1.0, atol=1e-3)
    flows = np.concatenate([P, P + [0, 0, 3.0]], 0)  # second frame far above the relaxed box
    keep = relaxed_workspace_keep(flows)
    assert not keep.any() and relaxed_workspace_keep(P).all()
    K = K_matrix()
    m = workspace_mask(K, look_at((0.35, 0.9, 0.75), (0.45, 0.0, 0.0)), (320, 180))
    assert 0.2 < m.mean() < 1.0 and m[90, 160]


def test_dbscan_noise_matches_definition_and_outlier_ratio():
    rng = np.random.default_rng(0)
    blob = rng.normal(0, 0.005, (200, 3))
    lone = np.array([[1.0, 1.0, 1.0], [1.001, 1.0, 1.0]])
    P = np.concatenate([blob, lone])
    noise = dbscan_noise(P, 0.02, 5)
    assert noise[-2:].all() and not noise[:-2].any()
    flows = np.stack([P, P, P])
    valid = np.ones((3, len(P)), bool)
    assert dbscan_outliers(flows, valid, frames_ratio=0.2)[-2:].all()
    valid[:, -1] = False
    valid[0, -1] = True
    assert dbscan_outliers(flows, valid)[-1]


def _dbscan_noise_brute(P, eps, min_points):
    d = np.linalg.norm(P[:, None] - P[None], axis=-1)
    core = (d <= eps).sum(1) >= min_points
    reach = ((d <= eps) & core[None]).any(1)
    return ~core & ~reach


def test_dbscan_noise_multi_is_exact():
    """The voxel shortcut and the shared k-NN query give DBSCAN's noise exactly, at every radius:
    dense blobs (whole voxels core), a sparse shell (border points), lone points and duplicates."""
    rng = np.random.default_rng(1)
    P = np.concatenate([rng.normal(0, 0.004, (300, 3)), rng.uniform(-0.2, 0.2, (400, 3)),
                        rng.uniform(1.0, 1.1, (5, 3)), np.zeros((4, 3)) + 2.0])
    for eps in [(0.02, 0.05), (0.01,), (0.05, 0.02, 0.1)]:
        got = dbscan_noise_multi(P, eps, 5)
        for e, g in zip(eps, got, strict=True):
            assert np.array_equal(g, _dbscan_noise_brute(P, e, 5)), e
    assert np.array_equal(dbscan_noise(P, 0.03, 4), _dbscan_noise_brute(P, 0.03, 4))
    assert dbscan_noise_multi(P[:3], (0.02,), 5)[0].all() and dbscan_noise_multi(P[:0], (0.02,), 5)[0].size == 0


def test_metrics_on_consistent_views():
    from .conftest import render_plane_views

    K = K_matrix()
    Ea = look_at((0.35, 0.9, 0.75), (0.45, 0.0, 0.0))
    Eb = look_at((0.35, -0.9, 0.75), (0.45, 0.0, 0.0))
    z = np.zeros((8, 8, 3), np.uint8)
    _, _, da = render_plane_views(Ea, K, z, None, None)
    _, _, db = render_plane_views(Eb, K, z, None, None)
    f = two_view_f1(da.astype(np.float32), K, Ea, db.astype(np.float32), K, Eb,
                    bounds=(np.array([0, -0.4, -0.3]), np.array([0.7, 0.4, 1.2])))
    assert f["f1@20mm"] > 0.99 and f["f1@5mm"] > 0.75  # 5 mm is near the pixel footprint here
    Eb2 = Eb.copy()
    Eb2[2, 3] += 0.03
    f2 = two_view_f1(da.astype(np.float32), K, Ea, db.astype(np.float32), K, Eb2)
    assert f2["f1@5mm"] < 0.2
    r = depth_abs_rel(da.astype(np.float32), K, da, K)
    assert r["abs_rel"] < 1e-6 and r["coverage"] > 0.5


def test_track_errors_vs_truth():
    K = K_matrix()
    E = look_at((0.4, -0.2, 1.0), (0.4, 0.0, 0.0))
    P = np.stack([np.linspace(0.3, 0.5, 10), np.zeros(10), np.zeros(10)], 1)
    gt = np.stack([P, P + [0.05, 0, 0]])  # all move 5 cm
    pc = P @ E[:3, :3].T + E[:3, 3]
    seeds = np.stack([K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2], K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]], 1)
    ours = gt + [0, 0, 0.01]
    ones = np.ones((2, 10), bool)
    m = track_errors_vs_truth(seeds, ours, ones, ones, np.ones(10, bool), gt, ones, K, E)
    assert m["epe_matched"] == 10 and abs(m["epe_last_median_m"] - 0.01) < 1e-9
    assert m["moving_points"] == 10 and m["moving_recall"] == 1.0
