"""Resumable annotation that never lies (#17): resume keyed on source, options and version;
report.json accumulating batches; no stale output beside a rejected episode's 0-clip status."""

from __future__ import annotations

import dataclasses
import json
import types

import numpy as np

from pwkit.annotate import _pipeline as P
from pwkit.annotate import annotate_batch, load_episode

from .conftest import write_synthetic_episode
from .test_pipeline import FAST


def test_resume_is_keyed_on_options_source_and_version(tmp_path, monkeypatch):
    a = write_synthetic_episode(tmp_path / "eps", seed=1, T=22, moving=False)
    out = tmp_path / "out"
    uuid = load_episode(a).uuid
    rep = annotate_batch([a], out, config=FAST, progress=False)
    assert rep["episodes"][uuid]["status"] == "done"
    key = json.loads((out / "episodes" / f"{uuid}.json").read_text())["resume_key"]
    assert key["source"] == str(a.resolve()) and key["pwkit"] and key["config"]["max_clips"] == 1
    assert annotate_batch([a], out, config=FAST, progress=False)["episodes"][uuid].get("skipped") is True
    # other options: annotated again, not silently skipped
    other = dataclasses.replace(FAST, lift=dataclasses.replace(FAST.lift, grid_step=3))
    e = annotate_batch([a], out, config=other, progress=False)["episodes"][uuid]
    assert not e.get("skipped") and e["resume_key"]["config"]["lift"]["grid_step"] == 3
    # another pwkit version: annotated again
    import pwkit

    monkeypatch.setattr(pwkit, "__version__", "99.0")
    e = annotate_batch([a], out, config=other, progress=False)["episodes"][uuid]
    assert not e.get("skipped") and e["resume_key"]["pwkit"] == "99.0"
    # the same episode from another folder: annotated again
    import shutil

    b = tmp_path / "moved" / "ep1"
    shutil.copytree(a, b)
    e = annotate_batch([b], out, config=other, progress=False)["episodes"][uuid]
    assert not e.get("skipped") and e["resume_key"]["source"] == str(b.resolve())


def test_report_accumulates_earlier_batches(tmp_path):
    a = write_synthetic_episode(tmp_path / "eps", seed=1, T=22, moving=False)
    b = write_synthetic_episode(tmp_path / "eps", seed=2, T=22, moving=False)
    out = tmp_path / "out"
    annotate_batch([a], out, config=FAST, progress=False)
    rep = annotate_batch([b], out, config=FAST, progress=False)
    ua, ub = load_episode(a).uuid, load_episode(b).uuid
    disk = json.loads((out / "report.json").read_text())
    assert set(disk["episodes"]) == {ua, ub} == set(rep["episodes"])
    assert disk["summary"]["episodes"] == 2 and disk["summary"]["clips"] == 2
    assert disk["summary"]["this_batch"]["episodes"] == 1
    assert "skipped" not in disk["episodes"][ua]  # carried over from the earlier batch, not skipped now


def _rejecting(monkeypatch):
    def refine(init, *a, **k):
        return types.SimpleNamespace(extrinsics=init, accepted=False, summary=lambda: {"accepted": False, "initial_loss_m": 0.2, "final_loss_m": 0.2})

    monkeypatch.setattr(P, "refine_extrinsics", refine)


def test_rejected_rerun_leaves_no_stale_output(tmp_path, monkeypatch):
    a = write_synthetic_episode(tmp_path / "eps", seed=1, T=22, moving=False)
    out = tmp_path / "out"
    uuid = load_episode(a).uuid
    annotate_batch([a], out, config=FAST, progress=False)
    assert (out / f"{uuid}.h5").exists()
    _rejecting(monkeypatch)
    rep = annotate_batch([a], out, config=dataclasses.replace(FAST, refine_enabled=True), resume=False, progress=False)
    e = rep["episodes"][uuid]
    assert e["status"] == "rejected" and e["clips"] == [] and e["h5"] is None
    assert not (out / f"{uuid}.h5").exists()
    assert rep["summary"]["clips"] == 0
    # the same for WDS output; fewer shards now never leaves old ones behind
    monkeypatch.undo()
    annotate_batch([a], out, config=FAST, progress=False, output_format="wds")
    assert list((out / "wds" / uuid).rglob("*.tar"))
    _rejecting(monkeypatch)
    annotate_batch([a], out, config=dataclasses.replace(FAST, refine_enabled=True), resume=False, progress=False,
                   output_format="wds")  # fmt: skip
    assert not (out / "wds" / uuid).exists()
    assert not list(out.rglob("*.tmp"))


def test_failed_rerun_leaves_no_stale_output(tmp_path, monkeypatch):
    import pwkit.annotate._pipeline as pipeline

    a = write_synthetic_episode(tmp_path / "eps", seed=1, T=22, moving=False)
    out = tmp_path / "out"
    uuid = load_episode(a).uuid
    annotate_batch([a], out, config=FAST, progress=False)
    assert (out / f"{uuid}.h5").exists()

    def broken(*args, **kwargs):
        raise RuntimeError("depth stage crashed")

    monkeypatch.setattr(pipeline, "annotate_episode", broken)
    rep = annotate_batch([a], out, config=FAST, resume=False, progress=False)
    e = rep["episodes"][uuid]
    assert e["status"] == "failed" and "depth stage crashed" in e["error"]
    assert not (out / f"{uuid}.h5").exists()


def test_cli_annotate_rejects_bad_values(tmp_path, capsys):
    from pwkit.cli import main

    for bad in (["--max-clips", "0"], ["--perturb-m", "nan"], ["--perturb-deg", "-1"]):
        assert main(["annotate", str(tmp_path), "--out", str(tmp_path / "o"), *bad]) == 1
        err = capsys.readouterr().err
        assert err.startswith("pwkit annotate: error: ") and bad[0] in err
    assert np.isfinite(0.0)
