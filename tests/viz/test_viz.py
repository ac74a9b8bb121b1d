"""Viewer content, viser scenes (live and static), rerun logging, plots."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.data import collate, prepare_sample, synthetic_clip, synthetic_robot_surface
from pwkit.viz import content_from_prepared, content_from_sample, error_colors, flow_segments, turbo


@pytest.fixture(scope="module")
def clip():
    return synthetic_clip(points_per_camera=200)


@pytest.fixture(scope="module")
def content(clip):
    return content_from_sample(clip, robot_surface=synthetic_robot_surface(clip))


def test_flow_segments_time_colours():
    T, N = 11, 7
    f = np.cumsum(np.ones((T, N, 3), np.float32), 0)
    seg, col = flow_segments(f, upto=4, stride=2)
    assert seg.shape == (4 * 4, 2, 3) and col.shape == seg.shape and col.dtype == np.uint8
    np.testing.assert_array_equal(seg[0, 1], f[1, 0])
    tc = turbo(np.arange(T) / (T - 1))
    np.testing.assert_array_equal(col[0, 0], tc[0])
    np.testing.assert_array_equal(col[-1, 1], tc[4])
    assert flow_segments(f, upto=0)[0].shape == (0, 2, 3)
    seg, _ = flow_segments(f, mask=np.arange(N) < 2)
    assert seg.shape[0] == 2 * (T - 1)
    e = error_colors(np.array([0.0, 1.0]), vmax=1.0)
    assert e[0, 2] > e[0, 0] and e[1, 0] > e[1, 2]


def test_content_from_sample_and_moving(content, clip):
    assert content.flows.shape == (11, 400, 3) and content.colors.shape == (400, 3)
    assert len(content.cameras) == 2 and content.cameras[0].rgb.shape == (180, 320, 3)
    mv = content.moving()
    assert 0 < mv.sum() < 400  # the box moves, the table does not
    E = clip["camera_0_extrinsic"].astype(np.float64)
    np.testing.assert_allclose(content.cameras[0].T_world_cam @ E, np.eye(4), atol=1e-6)


def test_content_from_prepared_batch_drops_padding(clip):
    a = prepare_sample(clip, train=False, seed=0, robot_surface=synthetic_robot_surface)
    small = synthetic_clip(key="b-0:11", points_per_camera=60, rng=3)
    b = prepare_sample(small, train=False, seed=0, robot_surface=synthetic_robot_surface)
    batch = collate([a, b])
    pred = batch["gt_scene_flows"] + 0.01
    c = content_from_prepared(batch, pred_flows=pred, index=1)
    n = b["scene_flows"].shape[1]
    assert c.flows.shape == (11, n, 3) and c.pred_flows.shape == (11, n, 3)
    assert c.key == "b-0:11" and len(c.cameras) == 2


def test_viser_static_embed_and_live_server(content):
    from pwkit.viz import ClipScene, clip_html, serve_clip

    still = clip_html(content, timeline=False)
    anim = clip_html(content, timeline=True)
    assert still.lstrip().lower().startswith("<!doctype html") or "<html" in still[:500].lower()
    assert len(anim) > len(still)  # per-frame updates were recorded on the timeline
    server, scene = serve_clip(content)
    try:
        assert server.get_host() == "127.0.0.1"
        assert isinstance(scene, ClipScene)
        scene.set_frame(7)
        assert scene.frame == 7
        scene.set_display(point_size=0.01, flow_stride=1, moving_only=False)
        with pytest.raises(ValueError, match="mode"):
            scene.set_mode("bogus")
        scene._gui["frame"].value = 3
    finally:
        scene.remove()
        server.stop()


def test_rerun_rrd(content, tmp_path):
    from pwkit.viz import log_clip_rerun

    path = tmp_path / "clip.rrd"
    log_clip_rerun(content, path)
    assert path.exists() and path.stat().st_size > 10_000


def test_plots(content):
    from pwkit.viz import flow_magnitudes, plot_cameras, plot_flow_histogram

    assert flow_magnitudes(content).shape == (10, 400)
    fig = plot_flow_histogram(content)
    assert fig.axes and fig.axes[0].get_yscale() == "log"
    fig = plot_cameras(content)
    assert len(fig.axes) == 4
    import matplotlib.pyplot as plt

    plt.close("all")
