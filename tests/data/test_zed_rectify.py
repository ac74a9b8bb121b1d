"""ZED ``.conf`` rectification over the 49 real DROID calibrations in ``../shared/golden``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pwkit.data import read_zed_calibration, rectify_zed
from pwkit.errors import FormatError

CALIB = Path(__file__).resolve().parents[3] / "shared" / "golden" / "droid_zed_calibrations"
FILES = sorted(CALIB.glob("SN*.conf")) if CALIB.is_dir() else []
needs_golden = pytest.mark.skipif(not FILES, reason=f"{CALIB} absent (the shared golden fixtures)")


def _epipolar(path: Path, size=(1280, 720), n=4000):
    """Rectified row gap (px) of points seen by both raw eyes, plus the disparity model error."""
    c = read_zed_calibration(path, size)
    r = rectify_zed(c)
    rng = np.random.default_rng(0)
    W, H = size
    # points on rays of the rectified left view at 0.3-3 m
    uv = rng.uniform([0, 0], [W - 1, H - 1], (n, 2))
    z = rng.uniform(0.3, 3.0, n)
    X_rect = np.stack(
        [(uv[:, 0] - r.K[0, 2]) / r.K[0, 0] * z, (uv[:, 1] - r.K[1, 2]) / r.K[1, 1] * z, z], 1
    )
    X_rawl = X_rect @ r.rect_from_raw_left  # rect -> raw left: R1^T x
    X_rawr = X_rawl @ c.R.T + c.T
    X_rectr = X_rawr @ r.rect_from_raw_right.T
    pl = r.raw_points("left", X_rect)
    pr = r.raw_points("right", X_rectr)
    # points of the rectified pair: inside both rectified images (their raw pixels are then valid)
    u_r = uv[:, 0] - r.K[0, 0] * r.baseline / z
    inside = (u_r >= 0) & np.all(
        (pl >= 0) & (pl <= [W - 1, H - 1]) & (pr >= 0) & (pr <= [W - 1, H - 1]), 1
    )
    ql = r.rectify_points("left", pl[inside])
    qr = r.rectify_points("right", pr[inside])
    row_gap = np.abs(ql[:, 1] - qr[:, 1])
    disp_err = np.abs((ql[:, 0] - qr[:, 0]) - r.K[0, 0] * r.baseline / z[inside])
    back_err = np.linalg.norm(ql - uv[inside], axis=1)
    return c, r, row_gap, disp_err, back_err, inside.mean()


@needs_golden
def test_all_49_calibrations_rectify_row_aligned():
    assert len(FILES) == 49
    worst = []
    for f in FILES:
        c, r, gap, disp, back, frac = _epipolar(f)
        assert frac > 0.5, f"{f.name}: only {frac:.0%} of test points seen by both eyes"
        worst.append(gap.max())
        assert gap.max() < 0.1, f"{f.name}: rectified rows differ by {gap.max():.3f} px"
        assert disp.max() < 0.1, f"{f.name}: disparity off f B / z by {disp.max():.3f} px"
        assert back.max() < 0.05, (
            f"{f.name}: raw -> rectified round trip off by {back.max():.3f} px"
        )
        assert r.K[0, 0] == r.K[1, 1]
        assert r.baseline == pytest.approx(c.baseline)
        assert 0.055 < r.baseline < 0.125
        # the rectified pinhole differs from the raw one (the issue: cx up to 34 px apart)
        assert abs(r.K[0, 2] - c.left.K[0, 2]) < 40 and 0.8 < r.K[0, 0] / c.left.K[0, 0] < 1.1
    assert max(worst) < 0.1


@needs_golden
def test_alpha0_every_rectified_pixel_is_valid_in_both_eyes():
    for f in FILES[::8]:
        c = read_zed_calibration(f, (640, 360))
        r = rectify_zed(c)
        for eye in ("left", "right"):
            mx, my = r.maps(eye)
            assert mx.shape == (360, 640)
            border = (
                np.concatenate([mx[[0, -1]].ravel(), mx[:, [0, -1]].ravel()]),
                np.concatenate([my[[0, -1]].ravel(), my[:, [0, -1]].ravel()]),
            )
            # the rectified image border samples the raw image (up to interpolation slack)
            assert border[0].min() > -1.0 and border[0].max() < 640.0, f"{f.name} {eye}"
            assert border[1].min() > -1.0 and border[1].max() < 360.0, f"{f.name} {eye}"


@needs_golden
def test_models_and_scaling():
    mini = next(f for f in FILES if "k4=" in f.read_text())
    zed2 = next(f for f in FILES if "p1=" in f.read_text() and "Baseline=12" in f.read_text())
    assert read_zed_calibration(mini, (1280, 720)).left.model == "fisheye"
    assert read_zed_calibration(zed2, (1280, 720)).left.model == "brown"
    hd = rectify_zed(read_zed_calibration(zed2, (1280, 720)))
    half = rectify_zed(read_zed_calibration(zed2, (640, 360)))
    assert half.K[0, 0] == pytest.approx(hd.K[0, 0] / 2, rel=2e-3)
    assert half.K[0, 2] == pytest.approx((hd.K[0, 2] + 0.5) / 2 - 0.5, abs=0.5)


def test_no_distortion_keeps_the_pinhole(tmp_path):
    conf = tmp_path / "SN1.conf"
    conf.write_text(
        "[LEFT_CAM_HD]\nfx=530\nfy=530\ncx=639.5\ncy=359.5\n\n[RIGHT_CAM_HD]\nfx=530\nfy=530\n"
        "cx=639.5\ncy=359.5\n\n[STEREO]\nBaseline=120\n"
    )
    r = rectify_zed(read_zed_calibration(conf, (1280, 720)))
    np.testing.assert_allclose(r.K, [[530, 0, 639.5], [0, 530, 359.5], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(r.rect_from_raw_left, np.eye(3), atol=1e-12)
    assert r.baseline == pytest.approx(0.12)


def test_errors_name_file_and_key(tmp_path):
    conf = tmp_path / "SN2.conf"
    conf.write_text("[LEFT_CAM_HD]\nfx=530\nfy=530\ncx=639.5\n\n[STEREO]\nBaseline=120\n")
    with pytest.raises(FormatError, match=r"SN2.conf.*LEFT_CAM_HD.*'cy'"):
        read_zed_calibration(conf, (1280, 720))
    conf.write_text("[LEFT_CAM_HD]\nfx=530\nfy=530\ncx=639.5\ncy=359.5\n")
    with pytest.raises(FormatError, match="Baseline"):
        read_zed_calibration(conf, (1280, 720))
