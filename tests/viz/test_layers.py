"""Layered clip views: ground truth / prediction / error as switchable layers (live) or side by
side (static embeds), framed on the scene, quiet, and `embedded_scene` reading a page back."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("viser")

from pwkit.viz import SceneContent, describe_value  # noqa: E402


@pytest.fixture(scope="module")
def content():
    rng = np.random.default_rng(0)
    T, N = 11, 240
    f = (rng.random((1, N, 3)) * [0.4, 0.6, 0.1] + [0.4, -0.3, 0.0]).repeat(T, 0).astype(np.float32)
    f[:, :60, 0] += np.linspace(0, 0.1, T, dtype=np.float32)[:, None]  # 60 points move 10 cm
    pred = f.copy()
    pred[:, :60, 0] -= np.linspace(0, 0.02, T, dtype=np.float32)[:, None]  # 2 cm short at the end
    robot = f[:, :20] + np.float32([0, 0, 0.3])
    return SceneContent("k-0:11", f, np.full((N, 3), 128, np.uint8), pred_flows=pred, robot=robot)


def test_static_embed_shows_all_layers_side_by_side(content, capsys):
    from pwkit.viz import clip_html, embedded_scene

    nodes = embedded_scene(clip_html(content))
    for layer in ("gt", "pred", "error"):
        node = nodes[f"/clip/{layer}/scene"]
        assert node == {"type": "PointCloudMessage", "points": 240, "visible": True}, (layer, node)
        assert nodes[f"/clip/{layer}/label"]["type"] == "LabelMessage"
    assert nodes["/clip/gt/flows"]["points"] > 0 and nodes["/clip/pred/flows"]["points"] > 0
    out = capsys.readouterr()
    assert "Server stopped" not in out.out + out.err and "http://" not in out.out + out.err


def test_static_embed_without_prediction_has_ground_truth_only(content):
    from pwkit.viz import clip_html, embedded_scene

    gt_only = SceneContent(content.key, content.flows, content.colors)
    nodes = embedded_scene(clip_html(gt_only, timeline=False))
    assert nodes["/clip/gt/scene"]["points"] == 240
    assert not any(k.startswith(("/clip/pred", "/clip/error")) for k in nodes)


def test_layers_switch_and_offsets(content):
    from pwkit.viz import ClipScene, quiet_viser_server, stop_quietly

    server = quiet_viser_server()
    try:
        scene = ClipScene(server, content)  # live: overlay, GT and prediction on
        assert scene.layers == {"gt": True, "pred": True, "error": False}
        gt, _ = scene.layer_points("gt", 10)
        pred, _ = scene.layer_points("pred", 10)
        np.testing.assert_allclose(
            np.linalg.norm(gt - pred, axis=1)[:60], 0.02, atol=1e-5
        )  # overlay: no offset
        _, col = scene.layer_points("error", 10)
        assert (col[:60, 0] > col[:60, 2]).all() and (
            col[60:, 2] > col[60:, 0]
        ).all()  # red wrong, blue right
        scene._gui["layers"]["error"].value = True  # the GUI checkbox
        assert scene.layers["error"] and scene._nodes["error/points"].visible
        scene.set_mode("gt")
        assert scene.mode == "gt" and not scene._nodes["pred/points"].visible
        assert not scene._gui["layers"]["pred"].value
        with pytest.raises(ValueError, match="layer 'bogus' unknown"):
            scene.set_layers(["bogus"])
        scene.remove()
        side = ClipScene(server, content, layout="side_by_side", gui=False, prefix="/side")
        a, _ = side.layer_points("gt", 0)
        b, _ = side.layer_points("pred", 0)
        assert (b[:, 1] - a[:, 1]).min() > 0.6  # shifted by more than the scene's width
        side.remove()
        plain = ClipScene(
            server, SceneContent("g", content.flows, content.colors), gui=False, prefix="/g"
        )
        with pytest.raises(ValueError, match="needs a prediction"):
            plain.set_mode("pred")
    finally:
        stop_quietly(server)


def test_frame_camera_looks_at_the_scene(content):
    from pwkit.viz import frame_camera, quiet_viser_server, stop_quietly

    server = quiet_viser_server()
    try:
        pos, look = frame_camera(server, content.flows[0])
        P = content.flows[0]
        assert np.allclose(look, (P.min(0) + P.max(0)) / 2)
        dist = np.linalg.norm(pos - look)
        assert 0.3 < dist < 3.0  # near enough to fill the view with a 0.6 m wide scene
        np.testing.assert_allclose(server.initial_camera.look_at, look)
    finally:
        stop_quietly(server)


def test_embedded_scene_rejects_other_pages():
    from pwkit.errors import FormatError
    from pwkit.viz import embedded_scene

    with pytest.raises(FormatError, match="not a viser static embed"):
        embedded_scene("<html></html>")


def test_describe_value_explains_undefined():
    assert (
        describe_value(float("nan"), undefined="undefined (no moving points)")
        == "undefined (no moving points)"
    )
    assert describe_value(None) == "undefined"
    assert describe_value(0.1234, scale=100, unit="cm") == "12.34 cm"
    assert describe_value(np.float32(0.5), fmt=".0%") == "50%"


def test_focus_points_frame_the_action_not_the_floor(content):
    from pwkit.viz import focus_points

    floor = (
        np.random.default_rng(1)
        .uniform([-2, -2, -0.75], [3, 3, -0.75], (400, 3))
        .astype(np.float32)
    )
    flows = np.concatenate([content.flows, np.broadcast_to(floor, (11, 400, 3))], 1)
    c = SceneContent("f", flows, np.zeros((flows.shape[1], 3), np.uint8), robot=content.robot)
    P = focus_points(c)
    lo, hi = P.min(0), P.max(0)
    assert (
        lo[2] > -0.5 and (hi - lo)[:2].max() < 1.0
    )  # the moving points and the robot, not the floor
    assert ((hi - lo) >= [0.5, 0.5, 0.25]).all()
