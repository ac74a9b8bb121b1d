"""Widgets build, take a .value and fire on_change (the math is tested in pwkit.viz)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ipywidgets")

from pwkit.data import (  # noqa: E402
    collate,
    prepare_sample,
    synthetic_clip,
    synthetic_robot_surface,
    write_wds_shards,
)


@pytest.fixture(scope="module")
def clips():
    return [synthetic_clip(key=f"ep{i}-0:11", points_per_camera=80, num_cameras=2 + i, rng=i) for i in range(2)]


def test_clip_browser(clips, tmp_path):
    from widgets.clip_browser import ClipBrowser

    write_wds_shards(clips, tmp_path)
    w = ClipBrowser({"sim": tmp_path, "mem": clips}, robot_surface=synthetic_robot_surface)
    seen = []
    w.on_change(lambda b: seen.append(b.value))
    assert w.value["dataset"] == "sim" and w.value["clip"] == "ep0-0:11"
    assert "<iframe" in w.w_view.value and len(w.w_images.children) == 2
    w.value = {"dataset": "mem", "clip": "ep1-0:11", "cameras": ["camera_0", "camera_2"], "frame": 6}
    assert seen and seen[-1] == {"dataset": "mem", "clip": "ep1-0:11", "cameras": ["camera_0", "camera_2"], "frame": 6}
    assert len(w.w_images.children) == 2 and len(w.content().cameras) == 2
    w.close()


def test_clip_browser_live(clips):
    from widgets.clip_browser import ClipBrowser

    w = ClipBrowser(clips, live=True, robot_surface=synthetic_robot_surface)
    try:
        assert "127.0.0.1" in w.w_view.value
        w.w_frame.value = 4
        assert w._scene.frame == 4
    finally:
        w.close()
    assert w._server is None


def test_rollout_viewer(clips):
    from widgets.clip_browser import RolloutViewer

    batch = collate([prepare_sample(c, train=False, seed=0, robot_surface=synthetic_robot_surface) for c in clips])
    pred = batch["gt_scene_flows"].clone()
    pred[:, 1:] += 0.002
    w = RolloutViewer(batch, pred, render_3d=True)
    fired = []
    w.on_change(lambda v: fired.append(v.value))
    w.value = {"index": 1, "mode": "pred", "frame": 3}
    assert fired[-1] == {"index": 1, "mode": "pred", "frame": 3}
    err = w.errors()
    assert err.shape == (11,) and err[0] == 0 and np.allclose(err[1:], 0.002 * np.sqrt(3), atol=1e-5)
    assert "mm" in w.w_stats.value
    w.close()
