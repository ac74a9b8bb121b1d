"""Extrinsics: refinement recovers a known 3 cm / 3 degree error; VGGT adapter; helpers."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.annotate import (
    RefineConfig,
    VGGTConfig,
    VGGTInitializer,
    perturb_extrinsic,
    pose_error,
    refine_extrinsics,
)
from pwkit.annotate._extrinsics import decode_vggt_pose_encoding, robot_points_world
from pwkit.errors import ConfigError, FormatError, ShapeError

from .conftest import look_at

W, H = 320, 180
K = np.array([[193.0, 0, 159.5], [0, 193.0, 89.5], [0, 0, 1]])


def _poses(F):
    from pwkit.robot import PANDA_HOME

    rng = np.random.default_rng(3)
    q = np.zeros((F, 8))
    q[:, :7] = np.asarray(PANDA_HOME) + rng.uniform(-0.5, 0.5, (F, 7)) * [1, 0.5, 1, 0.5, 1, 0.5, 1]
    return q


def _observed_depth(E, q):
    """Robot (dense splats, holes closed) in front of a table plane at z = 0."""
    import cv2

    from pwkit.robot import render_point_depth

    pts = robot_points_world(q, n=100000, seed=5)
    out = []
    for f in range(len(q)):
        d = render_point_depth(pts[f].astype(np.float64), K, E, (H, W))
        d = np.where(d > 0, d, np.inf).astype(np.float32)
        d = np.where(np.isfinite(d), d, cv2.erode(d, np.ones((3, 3), np.uint8)))  # fill splat gaps
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        R_wc = E[:3, :3].T
        c = -R_wc @ E[:3, 3]
        ray = (
            np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            @ R_wc.T
        )
        s = -c[2] / ray[..., 2]
        plane = np.where(s > 0, s, np.inf)
        dd = np.minimum(d, plane)
        out.append(np.where(np.isfinite(dd), dd, 0).astype(np.float32))
    return np.stack(out)


@pytest.fixture(scope="module")
def scene():
    q = _poses(6)
    E1 = look_at((1.3, 0.7, 0.8), (0.35, 0.0, 0.35))
    E2 = look_at((1.3, -0.7, 0.8), (0.35, 0.0, 0.35))
    return q, {"a": E1, "b": E2}, {"a": _observed_depth(E1, q), "b": _observed_depth(E2, q)}


def test_refinement_recovers_3cm_3deg(scene):
    q, truth, depth = scene
    rng = np.random.default_rng(0)
    init = {
        s: perturb_extrinsic(E, translation_m=0.03, rotation_deg=3.0, rng=rng)
        for s, E in truth.items()
    }
    for s in truth:
        t, r = pose_error(init[s], truth[s])
        assert abs(t - 0.03) < 1e-9 and abs(r - 3.0) < 1e-6
    res = refine_extrinsics(
        init,
        depth,
        {"a": K, "b": K},
        q,
        config=RefineConfig(robot_points=4000, min_robot_points=50, restarts=1),
    )
    assert res.accepted and res.final_loss < res.initial_loss
    for s in truth:
        t, r = pose_error(res.extrinsics[s], truth[s])
        assert t < 0.01 and r < 1.0, (s, t, r)
    summ = res.summary()
    assert set(summ["per_camera"]) == {"a", "b"} and summ["final_loss_m"] == res.final_loss


def test_refinement_rejects_and_reports(scene):
    q, truth, depth = scene
    far = {
        s: perturb_extrinsic(E, translation_m=0.0, rotation_deg=0.0, rng=0)
        for s, E in truth.items()
    }
    res = refine_extrinsics(
        far,
        depth,
        {"a": K, "b": K},
        q,
        config=RefineConfig(
            iterations=0, icp_iterations=0, robot_points=2000, min_robot_points=50, reject_loss=1e-6
        ),
    )
    assert not res.accepted  # any loss is above a 1 micron threshold
    with pytest.raises(FormatError, match="robot points"):
        refine_extrinsics(
            far,
            {s: np.zeros_like(d) for s, d in depth.items()},
            {"a": K, "b": K},
            q,
            config=RefineConfig(iterations=1, robot_points=500),
        )


def test_texture_mask_and_textured_refinement(scene):
    from pwkit.annotate._extrinsics import textured

    from .conftest import _texture

    flat = np.full((H, W, 3), 200, np.uint8)
    tex = _texture(np.random.default_rng(0), H, W)
    assert not textured(flat, threshold=4.0).any() and textured(tex, threshold=4.0).mean() > 0.9
    q, truth, depth = scene
    rng = np.random.default_rng(0)
    init = {
        s: perturb_extrinsic(E, translation_m=0.03, rotation_deg=3.0, rng=rng)
        for s, E in truth.items()
    }
    cfg = RefineConfig(
        robot_points=4000,
        min_robot_points=50,
        iterations=60,
        polish_iterations=0,
        restarts=1,
        outline_weight=None,
    )  # the depth fit alone (the outline term is tested below)
    plain = refine_extrinsics(init, depth, {"a": K, "b": K}, q, config=cfg)
    # textured images: every depth pixel counts, the same result
    imgs = {s: np.stack([tex] * len(q)) for s in truth}
    same = refine_extrinsics(init, depth, {"a": K, "b": K}, q, config=cfg, images=imgs)
    for s in truth:
        assert np.allclose(same.extrinsics[s], plain.extrinsics[s], atol=1e-6)
    # flat images leave no depth to trust: it falls back to all depth; the reported losses are
    # always the release's (all trusted depth)
    flat_imgs = {s: np.stack([flat] * len(q)) for s in truth}
    fb = refine_extrinsics(init, depth, {"a": K, "b": K}, q, config=cfg, images=flat_imgs)
    assert np.isclose(fb.final_loss, plain.final_loss) and np.isclose(
        fb.initial_loss, plain.initial_loss
    )
    half = {
        s: np.stack([np.concatenate([tex[:, : W // 2], flat[:, W // 2 :]], 1)] * len(q))
        for s in truth
    }
    hm = refine_extrinsics(init, depth, {"a": K, "b": K}, q, config=cfg, images=half)
    assert np.isclose(hm.initial_loss, plain.initial_loss)
    with pytest.raises(ShapeError, match="images"):
        refine_extrinsics(
            init,
            depth,
            {"a": K, "b": K},
            q,
            config=cfg,
            images={s: im[:, :10] for s, im in imgs.items()},
        )


def test_vggt_pose_encoding_decodes():
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix()
    qx = Rotation.from_matrix(R).as_quat()
    pe = np.array([[0.1, 0.2, 0.3, *qx, 1.0, 1.5]])
    E, Km = decode_vggt_pose_encoding(pe, (100, 200))
    assert np.allclose(E[0, :3, :3], R) and np.allclose(E[0, :3, 3], [0.1, 0.2, 0.3])
    assert np.isclose(Km[0, 0, 0], 100 / np.tan(0.75)) and np.isclose(Km[0, 1, 1], 50 / np.tan(0.5))


class _StandInVGGT:
    """Built by the adapter like the real model; its poses are a loaded buffer."""

    def __new__(cls):
        import torch

        class M(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.register_buffer("poses", torch.zeros(1, 2, 9))

            def forward(self, images):
                return {"pose_enc": self.poses[:, : images.shape[0]]}

        return M()


def test_vggt_adapter_through_loading_code(tmp_path):
    import torch
    from scipy.spatial.transform import Rotation

    # truth: ext camera E_ext, wrist camera pose T_world_wrist; VGGT frame = ext camera
    E_ext = look_at((1.0, 0.5, 0.6), (0.4, 0.0, 0.2))
    T_ww = np.linalg.inv(look_at((0.5, 0.1, 0.5), (0.5, 0.0, 0.0)))
    E_wrist_in_vggt = np.linalg.inv(T_ww) @ np.linalg.inv(E_ext)  # ext-camera frame -> wrist camera
    rows = []
    for E in (np.eye(4), E_wrist_in_vggt):
        rows.append([*E[:3, 3], *Rotation.from_matrix(E[:3, :3]).as_quat(), 1.0, 1.2])
    enc = torch.tensor([rows[0], rows[1]], dtype=torch.float32)[None]
    model = _StandInVGGT()
    w = tmp_path / "model.pt"
    torch.save({"poses": enc}, w)
    init = VGGTInitializer(VGGTConfig(weights=str(w)), model=_StandInVGGT())
    img = np.zeros((1, 60, 80, 3), np.uint8)
    out = init({"ext": img}, img, T_ww[None])
    t, r = pose_error(out["ext"], E_ext)
    assert t < 1e-4 and r < 1e-2
    with pytest.raises(FormatError, match="file not found"):
        VGGTInitializer(VGGTConfig(weights=str(tmp_path / "none.pt")), model=model)
    bad = tmp_path / "bad.pt"
    torch.save({"other": torch.zeros(2)}, bad)
    with pytest.raises(FormatError, match="do not fit"):
        VGGTInitializer(VGGTConfig(weights=str(bad)), model=_StandInVGGT())


def test_doubtful_cameras_are_flagged_not_rejected(scene):
    """A camera whose depth disagrees with the robot model is flagged in the report (the
    episode's own acceptance still follows the release's 0.10 m rule)."""
    q, truth, depth = scene
    rng = np.random.default_rng(1)
    init = {
        s: perturb_extrinsic(E, translation_m=0.01, rotation_deg=1.0, rng=rng)
        for s, E in truth.items()
    }
    noisy = dict(depth)
    noise = np.random.default_rng(2).normal(0, 0.05, depth["b"].shape).astype(np.float32)
    noisy["b"] = np.where(depth["b"] > 0, depth["b"] + noise, 0).astype(
        np.float32
    )  # 5 cm depth noise
    cfg = RefineConfig(
        robot_points=3000,
        min_robot_points=50,
        iterations=60,
        polish_iterations=40,
        stability_check=False,
        restarts=1,
    )  # a short fit: the restart check needs the full one
    res = refine_extrinsics(init, noisy, {"a": K, "b": K}, q, config=cfg)
    assert "b" in res.flagged and any("loss" in w for w in res.flagged["b"]), res.flagged
    assert "a" not in res.flagged, res.flagged
    assert res.accepted == (res.final_loss < cfg.reject_loss)
    assert res.summary()["flagged"] == res.flagged


def _robot_images(E, q):
    """Left images of a white robot in front of a speckled dark-brown background."""
    from pwkit.robot import robot_mask

    rng = np.random.default_rng(7)
    pts = robot_points_world(q, n=100000, seed=5)
    out = []
    for f in range(len(q)):
        bg = np.clip(rng.normal(0, 1, (H, W, 1)) * 8 + [90, 60, 40], 0, 255).astype(np.uint8)
        m = robot_mask(pts[f].astype(np.float64), K, E, (H, W), dilate_px=1)
        out.append(np.where(m[..., None], np.uint8(235), bg))
    return np.stack(out)


def test_edge_distance_maps_find_isoluminant_edges():
    from pwkit.annotate._outline import edge_distance_maps

    im = np.zeros((60, 80, 3), np.uint8)
    im[:] = (200, 100, 100)  # grey level ~130
    im[:, 40:] = (100, 151, 100)  # grey level ~130 too: only the colour changes
    dt = edge_distance_maps(im[None])[0]
    assert dt.shape == (60, 80) and dt.dtype == np.float32
    assert dt[:, 38:42].min(1).max() == 0  # the edge is found on every row
    assert abs(dt[30, 10] - 29.5) < 2.0 and abs(dt[30, 70] - 30) < 2.0
    with pytest.raises(ShapeError, match="images"):
        edge_distance_maps(im)


def test_outline_term_recovers_pose_where_depth_is_noisy(scene):
    """With 1 cm depth noise, the fit with the robot's outline against the image edges brings
    both cameras from 3 cm / 3 degrees to within 1 cm and 1 degree, the outline onto the edges."""
    q, truth, depth = scene
    rng = np.random.default_rng(4)
    noisy = {
        s: np.where(d > 0, d + rng.normal(0, 0.01, d.shape), 0).astype(np.float32)
        for s, d in depth.items()
    }
    init = {
        s: perturb_extrinsic(E, translation_m=0.03, rotation_deg=3.0, rng=rng)
        for s, E in truth.items()
    }
    imgs = {s: _robot_images(E, q) for s, E in truth.items()}
    cfg = RefineConfig(
        robot_points=3000,
        min_robot_points=50,
        outline_points=20000,
        restarts=1,
        texture_threshold=None,
        stability_check=False,
    )
    res = refine_extrinsics(init, noisy, {"a": K, "b": K}, q, config=cfg, images=imgs)
    for s in truth:
        t, r = pose_error(res.extrinsics[s], truth[s])
        assert t < 0.01 and r < 1.0, (s, t, r)
        px0, px1 = res.outline_px[s]
        assert px1 < 2.5 and px1 < 0.6 * px0, res.outline_px
    assert res.summary()["per_camera"]["a"]["outline_px"] == list(res.outline_px["a"])
    assert not res.flagged, res.flagged


def test_restarts_and_outline_flag(scene):
    """Restarts keep the start's loss as the initial loss; a camera whose images show no
    robot outline is flagged (the episode's acceptance still follows the depth loss)."""
    q, truth, depth = scene
    rng = np.random.default_rng(5)
    init = {
        s: perturb_extrinsic(E, translation_m=0.01, rotation_deg=1.0, rng=rng)
        for s, E in truth.items()
    }
    imgs = {"a": _robot_images(truth["a"], q), "b": np.zeros((len(q), H, W, 3), np.uint8)}
    cfg = RefineConfig(
        robot_points=3000,
        min_robot_points=50,
        outline_points=20000,
        iterations=60,
        polish_iterations=20,
        restarts=2,
        texture_threshold=None,
        stability_check=False,
    )
    res = refine_extrinsics(init, depth, {"a": K, "b": K}, q, config=cfg, images=imgs)
    one = refine_extrinsics(
        init,
        depth,
        {"a": K, "b": K},
        q,
        config=RefineConfig(
            robot_points=3000,
            min_robot_points=50,
            iterations=0,
            texture_threshold=None,
            stability_check=False,
        ),
    )
    assert np.isclose(res.initial_loss, one.initial_loss)
    assert "b" in res.flagged and any("outline" in w for w in res.flagged["b"]), res.flagged
    assert "a" not in res.flagged, res.flagged
    assert res.accepted == (res.final_loss < cfg.reject_loss)


def test_static_depth_keeps_only_still_pixels(scene):
    """The moving robot drops out of the static depth; the table stays, at its depth."""
    from pwkit.annotate._scene_term import static_depth

    q, truth, depth = scene
    d = depth["a"]
    st = static_depth(d, tolerance=0.01, trusted=(0.3, 2.0))
    moving = (np.abs(d - d[0]).max(0) > 0.05) & (d > 0).all(0)
    assert moving.sum() > 500  # the robot moves in this fixture
    assert (st[moving] == 0).all()
    still = (np.abs(d - d[0]).max(0) == 0) & (d[0] > 0.3) & (d[0] < 2.0)
    assert np.allclose(st[still], d[0][still])
    # depth invalid in more than a fifth of the frames is not static
    d2 = d.copy()
    d2[:2] = 0
    assert not static_depth(d2, tolerance=0.01, trusted=(0.3, 2.0)).any()


def test_scene_term_is_small_at_truth_and_grows_off_it(scene):
    """Each camera's static table, projected into the other, lands on its depth at the true
    extrinsics (mm: interpolation), and a 2 degree tilt of one camera opens a cm-scale gap."""
    import torch

    from pwkit.annotate._scene_term import scene_disagreement, static_depth, static_points

    q, truth, depth = scene
    st = {s: static_depth(depth[s], tolerance=0.01, trusted=(0.3, 2.0)) for s in truth}
    pts = [torch.as_tensor(static_points(st[s], K, stride=4, max_points=3000)) for s in truth]
    maps = [torch.as_tensor(st[s]) for s in truth]
    Ks = torch.as_tensor(np.stack([K, K]), dtype=torch.float32)

    def gap(Eb):
        E = torch.as_tensor(np.stack([truth["a"], Eb]), dtype=torch.float32)
        return float(scene_disagreement(E, Ks, pts, maps, truncation=0.05, occluder_margin=0.05, min_points=100))

    at_truth = gap(truth["b"])
    rng = np.random.default_rng(0)
    tilted = gap(perturb_extrinsic(truth["b"], translation_m=0.0, rotation_deg=2.0, rng=rng))
    assert at_truth < 0.002, at_truth
    assert tilted > at_truth + 0.005, (at_truth, tilted)


def test_refinement_reports_the_scene_term(scene):
    """With two cameras the polishing stage adds the static-scene term (reported); with it off
    or with one camera there is none."""
    q, truth, depth = scene
    rng = np.random.default_rng(6)
    init = {s: perturb_extrinsic(E, translation_m=0.01, rotation_deg=1.0, rng=rng) for s, E in truth.items()}
    cfg = RefineConfig(robot_points=3000, min_robot_points=50, iterations=60, polish_iterations=40,
                       restarts=1, stability_check=False)  # fmt: skip
    res = refine_extrinsics(init, depth, {"a": K, "b": K}, q, config=cfg)
    off = refine_extrinsics(init, depth, {"a": K, "b": K}, q,
                            config=RefineConfig(**{**cfg.__dict__, "scene_weight": None}))  # fmt: skip
    assert off.scene_loss is None
    assert res.scene_loss is not None and res.scene_loss < 0.005, res.scene_loss
    for s in truth:  # a short fit (60 + 40 steps) from 1 cm / 1 deg: it stays close
        t, r = pose_error(res.extrinsics[s], truth[s])
        assert t < 0.015 and r < 1.0, (s, t, r)
    one = refine_extrinsics({"a": init["a"]}, {"a": depth["a"]}, {"a": K}, q, config=cfg)
    assert one.scene_loss is None
    assert res.summary()["scene_gap_m"] == res.scene_loss
    with pytest.raises(ConfigError, match="scene_truncation"):
        RefineConfig(scene_truncation=0.0)


def test_fixed_camera_stays_and_anchored_polish_pulls_the_other_out(scene):
    """A camera held fixed keeps its extrinsics exactly while the other is fitted to it; when
    the plain polish ends with one camera in a wrong pose, the polish anchored on the right
    camera has a lower objective and replaces it."""
    import dataclasses

    from pwkit.annotate._extrinsics import _anchored_polish, _polish_config, _polish_score, _refine
    from pwkit.annotate._scene_term import static_depth

    q, truth, depth = scene
    cfg = RefineConfig(robot_points=3000, min_robot_points=50, iterations=60, polish_iterations=150,
                       restarts=1, stability_check=False)  # fmt: skip
    pc = _polish_config(cfg)
    Ks = {"a": K, "b": K}
    st = {s: static_depth(depth[s], tolerance=cfg.scene_tolerance, trusted=cfg.trusted_depth) for s in truth}
    wrong = perturb_extrinsic(truth["b"], translation_m=0.015, rotation_deg=1.5, rng=np.random.default_rng(1))
    stage1 = {"a": truth["a"], "b": wrong}
    held = _refine(stage1, depth, Ks, q, pc, None, st, fixed=frozenset({"a"}))
    assert np.array_equal(held.extrinsics["a"], truth["a"].astype(np.float32).astype(np.float64))
    before, after = pose_error(wrong, truth["b"]), pose_error(held.extrinsics["b"], truth["b"])
    assert after[0] < before[0] and after[1] < before[1] / 2, (before, after)
    # a plain result left at the wrong pose (no steps): the anchored polish must beat it
    plain = _refine(stage1, depth, Ks, q, dataclasses.replace(pc, iterations=0), None, st)
    best, ambiguous = _anchored_polish(stage1, plain, depth, Ks, q, pc, None, st)
    assert isinstance(ambiguous, dict)
    assert best is not plain and _polish_score(best, pc) < _polish_score(plain, pc) - pc.restart_margin
    for s in truth:
        t, r = pose_error(best.extrinsics[s], truth[s])
        assert t < 0.01 and r < 1.0, (s, t, r)
