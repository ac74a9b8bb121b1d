"""Calibration lookup: ``calibration=DIR`` / ``--calibration DIR``; the episode's own folder wins."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pwkit.annotate import AnnotateConfig, load_episode
from pwkit.data.droid import write_zed_conf
from pwkit.errors import ConfigError, FormatError

SERIALS = ("11111111", "22222222")


@pytest.fixture()
def bare_episode(synthetic_episode, tmp_path):
    """The synthetic episode without its calibration/ folder, and a folder holding its files."""
    ep = tmp_path / "ep"
    shutil.copytree(synthetic_episode, ep)
    calib = tmp_path / "zed_settings"
    shutil.move(ep / "calibration", calib)
    return ep, calib


def test_missing_serial_names_the_serial_and_every_place(bare_episode, tmp_path):
    ep, calib = bare_episode
    with pytest.raises(FormatError) as e:
        load_episode(ep, work_width=320, max_frames=2)
    msg = str(e.value)
    assert (
        "11111111" in msg
        and str(ep / "calibration" / "SN11111111.conf") in msg
        and "--calibration" in msg
    )
    other = tmp_path / "other"
    other.mkdir()
    (calib / "SN22222222.conf").unlink()
    with pytest.raises(FormatError) as e:
        load_episode(ep, work_width=320, max_frames=2, calibration=calib, conf_dirs=(other,))
    msg = str(e.value)
    assert "camera 22222222" in msg and "11111111" not in msg  # ext1 was found in calib
    for d in (ep / "calibration", calib, other):
        assert str(d / "SN22222222.conf") in msg
    with pytest.raises(ConfigError, match="not a folder"):
        load_episode(ep, work_width=320, calibration=tmp_path / "nope")


def test_calibration_folder_is_used_and_the_episode_folder_wins(bare_episode, synthetic_episode):
    ep, calib = bare_episode
    want = load_episode(synthetic_episode, work_width=320, max_frames=2)
    got = load_episode(ep, work_width=320, max_frames=2, calibration=calib)
    for s in SERIALS:
        np.testing.assert_allclose(got.cameras[s].K, want.cameras[s].K)
    # a different file in the episode's own calibration/ folder wins over the folder given
    K = np.array([[150.0, 0, 159.5], [0, 150.0, 89.5], [0, 0, 1]])
    write_zed_conf(ep / "calibration" / "SN11111111.conf", K, K, 0.12, (320, 180))
    mixed = load_episode(ep, work_width=320, max_frames=2, calibration=calib)
    assert mixed.cameras["11111111"].K[0, 0] == pytest.approx(150.0)
    np.testing.assert_allclose(mixed.cameras["22222222"].K, want.cameras["22222222"].K)


def test_config_and_cli_pass_the_folder_through(bare_episode, tmp_path):
    from pwkit.cli import main

    ep, calib = bare_episode
    assert AnnotateConfig(calibration=str(calib)).to_dict()["calibration"] == str(calib)
    out = tmp_path / "out"
    rc = main(
        [
            "annotate",
            str(ep),
            "--out",
            str(out),
            "--calibration",
            str(calib),
            "--no-refine",
            "--max-clips",
            "1",
            "--quiet",
        ]
    )
    import json

    rep = json.loads((out / "report.json").read_text())
    (e,) = rep["episodes"].values()
    assert rc == 0 and e["status"] == "done", e.get("error")
    assert rep["config"]["calibration"] == str(calib)
    rc = main(["annotate", str(ep), "--out", str(tmp_path / "out2"), "--no-refine", "--quiet"])
    rep = json.loads((tmp_path / "out2" / "report.json").read_text())
    (e,) = rep["episodes"].values()
    assert rc == 1 and e["status"] == "failed" and "SN11111111.conf" in e["error"]
