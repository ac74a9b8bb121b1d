"""End to end: annotate an episode into released-format clips, batches, resumption, bad files."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from pwkit.annotate import (
    AnnotateConfig,
    ClipConfig,
    LiftConfig,
    annotate_batch,
    annotate_episode,
    load_episode,
)
from pwkit.errors import FormatError

from .conftest import write_synthetic_episode

# small and quick: no refinement (the synthetic robot is not rendered), coarse grid, one clip
FAST = AnnotateConfig(
    work_width=320,
    refine_enabled=False,
    max_clips=1,
    clips=ClipConfig(keep_all=True),
    lift=dataclasses.replace(LiftConfig(), grid_step=2, robot_occlusion=False),
)


def test_load_episode_aligns_to_7_5_hz(synthetic_episode):
    ep = load_episode(synthetic_episode, work_width=160)
    assert ep.n_frames == 12 and ep.hz == 7.5
    assert ep.recording_index.tolist() == list(range(0, 24, 2))
    c = next(iter(ep.cameras.values()))
    assert (
        c.left.shape == (12, 90, 160, 3)
        and np.isclose(c.K[0, 0], 96.5)
        and np.isclose(c.K[0, 2], 79.5)
    )


def test_annotate_episode_writes_released_clips(synthetic_episode, tmp_path):
    from pwkit.data import read_clip_h5, validate_sample

    r = annotate_episode(synthetic_episode, tmp_path, config=FAST, keep_samples=True)
    assert r.status == "done" and r.clips == ["0:11"]
    s = read_clip_h5(r.h5)
    assert validate_sample(s) == "droid"
    cams = sorted(k[: -len("_scene_flows")] for k in s if k.endswith("_scene_flows"))
    assert cams == ["camera_11111111_ext", "camera_22222222_ext"]
    flows = s["camera_11111111_ext_scene_flows"].astype(np.float32)
    assert flows.shape[0] == 11 and flows.shape[1] > 200
    valid = s["camera_11111111_ext_scene_depth_valid_mask"][0]
    assert np.abs(flows[0, valid, 2]).max() < 0.03  # everything lies on the table plane z = 0
    assert s["camera_11111111_ext_initial_rgb"].shape == (180, 320, 3)
    assert s["camera_11111111_ext_intrinsic"][0, 0] == pytest.approx(193.0)
    gt = json.loads((synthetic_episode / "ground_truth.json").read_text())["cameras"]["11111111"]
    assert np.allclose(s["camera_11111111_ext_extrinsic"], gt["extrinsic"], atol=1e-5)
    st = json.loads((tmp_path / "episodes" / f"{r.uuid}.json").read_text())
    assert st["status"] == "done" and {
        "load",
        "depth",
        "tracking",
        "lifting",
        "cleanup",
        "total",
    } <= set(st["timings"])
    assert st["metrics"]["two_view_f1@20mm"] > 0.5
    assert st["metrics"]["truth"]["extrinsic_translation_m_max"] < 1e-6


def test_batch_resumes_and_records_failures(tmp_path):
    root = tmp_path / "eps"
    a = write_synthetic_episode(root, seed=1, T=22, moving=False)
    b = write_synthetic_episode(root, seed=2, T=22, moving=False)
    bad = root / "ep_bad"
    shutil.copytree(a, bad)
    (bad / "trajectory.h5").write_bytes(b"truncated")
    meta = next(bad.glob("metadata_*.json"))
    js = json.loads(meta.read_text())
    js["uuid"] = "bad-uuid"
    meta.write_text(json.dumps(js))
    out = tmp_path / "out"

    class Interrupt(Exception):
        pass

    def stop(res):
        raise Interrupt

    with pytest.raises(Interrupt):  # interrupted right after the first episode finished
        annotate_batch([a, bad, b], out, config=FAST, progress=False, on_episode=stop)
    assert len(list(out.glob("*.h5"))) == 1 and not (out / "report.json").exists()
    rep = annotate_batch([a, bad, b], out, config=FAST, progress=False)
    eps = rep["episodes"]
    assert eps[load_episode(a).uuid]["skipped"] is True
    assert eps["bad-uuid"]["status"] == "failed" and "trajectory.h5" in eps["bad-uuid"]["error"]
    assert eps[load_episode(b).uuid]["status"] == "done"
    assert rep["summary"] == {
        **rep["summary"],
        "done": 2,
        "failed": 1,
        "skipped": 1,
    }  # done includes skipped
    assert json.loads((out / "report.json").read_text())["summary"]["failed"] == 1
    assert not list(out.rglob("*.tmp"))


def test_missing_files_give_clear_errors(synthetic_episode, tmp_path):
    ep = tmp_path / "ep"
    shutil.copytree(synthetic_episode, ep)
    serial = "11111111"
    (ep / "calibration" / f"SN{serial}.conf").unlink()
    with pytest.raises(FormatError, match=f"SN{serial}.conf"):
        load_episode(ep)
    shutil.rmtree(ep)
    shutil.copytree(synthetic_episode, ep)
    (ep / "recordings" / "MP4" / f"{serial}-stereo.mp4").unlink()
    with pytest.raises(FormatError, match="stereo"):
        load_episode(ep)
    (ep / "trajectory.h5").unlink()
    with pytest.raises(FormatError, match="trajectory.h5"):
        load_episode(ep)
    with pytest.raises(FormatError, match="does not exist"):
        load_episode(tmp_path / "nowhere")


def test_cli_annotate_end_to_end(synthetic_episode, tmp_path, capsys):
    from pwkit.cli import main

    out = tmp_path / "cli"
    rc = main(
        [
            "annotate",
            str(synthetic_episode.parent),
            "--out",
            str(out),
            "--no-refine",
            "--max-clips",
            "1",
            "--keep-all-clips",
            "--quiet",
        ]
    )
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    (e,) = rep["episodes"].values()
    assert e["status"] == "done" and e["h5"].endswith(".h5") and "timings" in e and "metrics" in e
    rc = main(["annotate", str(tmp_path / "missing"), "--out", str(out)])
    assert rc == 1 and "no such episode folder" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sample_run(sample_episode, tmp_path_factory):
    return annotate_episode(
        sample_episode, tmp_path_factory.mktemp("sample"), config=AnnotateConfig(max_clips=1)
    )


@pytest.mark.slow
def test_sample_episode_end_to_end(sample_run):
    """The sample episode from `pwkit samples`, default settings, errors against its truth."""
    r = sample_run
    assert r.status in ("done", "rejected")
    t = r.metrics["truth"]
    assert t["depth_abs_rel"] < 0.05
    assert r.metrics["robot_depth_l1_m"] < 0.5 * r.metrics["robot_depth_l1_initial_m"]
    assert t["extrinsic_rotation_deg_max"] < 1.0, t["extrinsics"]


@pytest.mark.slow
def test_sample_episode_extrinsics_meet_the_target(sample_run):
    """The issue's target for the metadata's 3 cm / 3 degree calibration error (measured with the
    outline term: 0.35 cm / 0.33 deg and 0.59 cm / 0.45 deg; before it, one camera sat on the 1 cm
    edge and the test was an expected failure)."""
    t = sample_run.metrics["truth"]
    assert t["extrinsic_translation_m_max"] < 0.01 and t["extrinsic_rotation_deg_max"] < 1.0, t[
        "extrinsics"
    ]
