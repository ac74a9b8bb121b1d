"""Simulated episodes through a real ZED calibration: raw distorted camera, then SDK rectification."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pwkit.data import read_zed_calibration, rectify_zed

CALIB = Path(__file__).resolve().parents[3] / "shared" / "golden" / "droid_zed_calibrations"
needs_golden = pytest.mark.skipif(
    not CALIB.is_dir(), reason=f"{CALIB} absent (the shared golden fixtures)"
)


def _plane_image(K, size):
    """Analytic render of a textured plane 1 m in front of the camera (any pinhole, exactly)."""
    import cv2

    W, H = size
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    P = rays / rays[..., 2:3]  # on the plane z = 1 of the rectified frame
    rng = np.random.default_rng(0)
    tex = cv2.resize(
        rng.integers(0, 255, (60, 60, 3), dtype=np.uint8), (600, 600), interpolation=cv2.INTER_CUBIC
    )
    tx = ((P[..., 0] + 1.5) / 3.0 * 599).astype(np.float32)
    ty = ((P[..., 1] + 1.5) / 3.0 * 599).astype(np.float32)
    return cv2.remap(tex, tx, ty, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@needs_golden
@pytest.mark.parametrize(
    "serial", ["20103212", "11744905"]
)  # a ZED 2 (Brown-Conrady), a ZED Mini (equidistant)
def test_wide_render_distorted_then_rectified_equals_the_rectified_pinhole(serial):
    from pwkit.sim._zed_render import ZedEyeRenderer

    rect = rectify_zed(read_zed_calibration(CALIB / f"SN{serial}.conf", (640, 360)))
    for eye in ("left", "right"):
        r = ZedEyeRenderer(rect, eye)
        wide = _plane_image(r.K_wide, r.wide_size)
        raw = r.raw(wide)
        out = r.rectified(raw).astype(np.float64)
        want = _plane_image(rect.K, rect.size).astype(np.float64)
        m = np.zeros(out.shape[:2], bool)
        m[4:-4, 4:-4] = True
        err = np.abs(out - want)[m].mean()
        # without rectification the raw image is off by many pixels: the chain must fix that
        raw_err = np.abs(raw.astype(np.float64) - want)[m].mean()
        assert err < 4.0, (
            f"{serial} {eye}: rectified differs from the ideal pinhole by {err:.2f} grey levels"
        )
        assert raw_err > 3 * err, (raw_err, err)


@needs_golden
@pytest.mark.slow
def test_episode_with_real_calibrations_annotates_end_to_end(tmp_path):
    """The issue's done-when: a simulated episode in the DROID layout with real calibrations
    annotates end to end through ``pwkit annotate --calibration``."""
    import dataclasses

    from pwkit.cli import main
    from pwkit.data import read_clip_h5
    from pwkit.data.droid import write_droid_episode
    from pwkit.sim._samples import SampleConfig, simulate_droid_episode

    cal = {"ext1": CALIB / "SN20103212.conf", "ext2": CALIB / "SN24400334.conf"}
    cfg = dataclasses.replace(SampleConfig(), video_size=(640, 360))
    ep, truth, arrays, _ = simulate_droid_episode(5, config=cfg, calibrations=cal)
    d = tmp_path / "ep"
    write_droid_episode(d, ep, ground_truth=truth, ground_truth_arrays=arrays)
    for s in ("20103212", "24400334"):
        assert (d / "calibration" / f"SN{s}.conf").read_text() == (
            CALIB / f"SN{s}.conf"
        ).read_text()
        (d / "calibration" / f"SN{s}.conf").unlink()  # as in a real DROID episode: only the folder
    out = tmp_path / "out"
    rc = main(
        [
            "annotate",
            str(d),
            "--out",
            str(out),
            "--calibration",
            str(CALIB),
            "--max-clips",
            "1",
            "--quiet",
        ]
    )
    (e,) = json.loads((out / "report.json").read_text())["episodes"].values()
    assert rc == 0 and e["status"] == "done", e.get("error")
    t = e["metrics"]["truth"]
    assert t["depth_abs_rel"] < 0.05, t["depth"]
    # the two cameras' reconstructions agree (0.68 measured; bounded by the extrinsics refinement,
    # whose 1 cm / 1 degree limit is documented in pwkit.annotate._extrinsics)
    assert e["metrics"]["two_view_f1@20mm"] > 0.5
    assert set(e["metrics"]["alignment"]["cameras"]) == {"20103212", "24400334"}
    # the clip carries the rectified pinhole of the real file (at the 320x180 output size)
    clip = read_clip_h5(e["h5"], decode_rgb=False)
    rect = rectify_zed(read_zed_calibration(CALIB / "SN20103212.conf", (320, 180)))
    np.testing.assert_allclose(clip["camera_20103212_ext_intrinsic"], rect.K, rtol=1e-4, atol=0.05)
    raw = read_zed_calibration(CALIB / "SN20103212.conf", (320, 180)).left.K
    assert np.abs(rect.K - raw).max() > 0.5  # and not the raw factory values
