"""Dataset-scale annotation (#19 item 7): a DROID tree on local processes and on Ray, a run
killed with SIGKILL and resumed with nothing lost or duplicated, and the WebDataset shards."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pwkit.annotate import load_episode

from .conftest import write_synthetic_episode

# the CLI options of a small, quick batch (these episodes have no rendered robot: no refinement)
FAST_ARGS = [
    "--no-refine",
    "--max-clips",
    "1",
    "--keep-all-clips",
    "--work-width",
    "320",
    "--quiet",
]
RUN_CLI = "import sys; from pwkit.cli import main; sys.exit(main(sys.argv[1:]))"


def _tree(root: Path, seeds, *, failure=()) -> dict[str, Path]:
    """Episodes in the DROID raw layout ``LAB/success|failure/DATE/EPISODE``; ``{uuid: dir}``."""
    eps = {}
    for i, seed in enumerate(seeds):
        outcome = "failure" if seed in failure else "success"
        d = write_synthetic_episode(
            root / "TEST" / outcome / f"2026-12-0{1 + i % 2}", seed=seed, T=22, moving=False
        )
        eps[load_episode(d).uuid] = d
    return eps


def _statuses(out: Path) -> dict[str, dict]:
    return {
        p.stem: json.loads(p.read_text())
        for p in (out / "episodes").glob("*.json")
        if not p.name.startswith(".")
    }


def _shard_keys(shards: Path) -> list[str]:
    from pwkit.data import iter_wds_samples

    return [s["__key__"] for s in iter_wds_samples(shards, decode_rgb=False)]


def _check_complete(out: Path, shards: Path, eps: dict[str, Path]) -> None:
    """Every episode done once, its clip written once, no temporaries, shards hold each clip once."""
    from pwkit.data import read_metadata
    from pwkit.data._io_h5 import iter_h5_clips

    st = _statuses(out)
    assert set(st) == set(eps)
    assert all(s["status"] == "done" and s["clips"] == ["0:11"] for s in st.values()), st
    rep = json.loads((out / "report.json").read_text())
    assert set(rep["episodes"]) == set(eps)
    assert rep["summary"]["done"] == len(eps) and rep["summary"]["clips"] == len(eps)
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert sorted(p.stem for p in out.glob("*.h5")) == sorted(eps)
    for u in eps:
        assert [c["__key__"] for c in iter_h5_clips(out / f"{u}.h5", decode_rgb=False)] == [
            f"{u}-0:11"
        ]
    keys = _shard_keys(shards)
    assert sorted(keys) == sorted(f"{u}-0:11" for u in eps)  # nothing lost, nothing twice
    m = json.loads((shards / "wds_manifest.json").read_text())
    assert m["schema_version"] == "wds_manifest.v1" and m["domain"] == "droid"
    assert m["include_clip_keys"] == sorted(keys) and m["test_clip_keys"] == []
    assert read_metadata(shards) == {"train": len(eps), "test": 0}


@pytest.mark.slow
def test_ray_run_killed_midway_resumes_without_loss_or_duplicates(tmp_path):
    pytest.importorskip("ray")
    eps = _tree(tmp_path / "droid", [11, 12, 13, 14], failure=(14,))
    out, shards = tmp_path / "out", tmp_path / "shards"
    args = ["annotate", str(tmp_path / "droid"), "--out", str(out), "--ray", "local", "--workers", "2",
            "--shards", str(shards), *FAST_ARGS]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-c", RUN_CLI, *args], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        deadline = time.monotonic() + 150
        while not _statuses(out) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert proc.poll() is None, (
            f"the batch ended before it could be killed: {proc.stdout.read().decode()[-2000:]}"
        )
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and everything it started in its session
        proc.wait(30)
    # finished when the driver died (a Ray worker of the killed run may still finish one)
    done_before = _statuses(out)
    assert 1 <= len(done_before) < len(eps)  # killed midway
    assert all(s["status"] == "done" for s in done_before.values())
    assert not (shards / "wds_manifest.json").exists()  # killed before the shards
    mtimes = {u: (out / "episodes" / f"{u}.json").stat().st_mtime_ns for u in done_before}
    from pwkit.cli import main

    assert main(args) == 0
    _check_complete(out, shards, eps)
    # what was done before the kill was skipped, not redone; the rest was annotated now
    assert {u: (out / "episodes" / f"{u}.json").stat().st_mtime_ns for u in done_before} == mtimes
    rep = json.loads((out / "report.json").read_text())
    # skipped: those, and any that a lingering worker finished
    assert rep["summary"]["this_batch"]["skipped"] >= len(done_before)
    assert all(e.get("skipped") for u, e in rep["episodes"].items() if u in done_before)
    assert rep["summary"]["this_batch"]["episodes"] == len(eps)


@pytest.mark.slow
def test_two_local_workers_record_failures_and_resume(tmp_path, capsys):
    from pwkit.cli import main

    eps = _tree(tmp_path / "droid", [21, 22, 23])
    bad = tmp_path / "droid" / "TEST" / "failure" / "2026-12-03" / "ep_bad"
    bad.mkdir(parents=True)
    src = next(iter(eps.values()))
    for f in src.iterdir():
        if f.is_file():
            (bad / f.name).write_bytes(f.read_bytes())
    (bad / "trajectory.h5").write_bytes(b"truncated")
    meta = next(bad.glob("metadata_*.json"))
    js = json.loads(meta.read_text())
    js["uuid"] = "bad-uuid"
    meta.unlink()
    (bad / "metadata_bad-uuid.json").write_text(json.dumps(js))
    out, shards = tmp_path / "out", tmp_path / "shards"
    args = ["annotate", str(tmp_path / "droid"), "--out", str(out), "--workers", "2", "--shards", str(shards),
            *FAST_ARGS]  # fmt: skip
    assert main(args) == 1  # one episode failed
    rep = json.loads((out / "report.json").read_text())
    assert (
        rep["episodes"]["bad-uuid"]["status"] == "failed"
        and "trajectory.h5" in rep["episodes"]["bad-uuid"]["error"]
    )
    assert rep["summary"]["this_batch"] == {"episodes": 4, "done": 3, "rejected": 0, "failed": 1, "skipped": 0,
                                            "clips": 3}  # fmt: skip
    assert _statuses(out)["bad-uuid"]["status"] == "failed"
    assert set(_statuses(out)) == {*eps, "bad-uuid"}
    import shutil

    shutil.rmtree(bad)
    capsys.readouterr()
    assert main([a for a in args if a != "--quiet"]) == 0  # the good ones are skipped
    err = capsys.readouterr().err
    assert "episodes: 100%" in err and "3/3" in err and "clips" in err  # the progress bars
    rep = json.loads((out / "report.json").read_text())
    assert (
        rep["summary"]["this_batch"]["skipped"] == 3
        and rep["summary"]["this_batch"]["episodes"] == 3
    )
    from pwkit.annotate import write_annotated_shards

    m = write_annotated_shards(out, shards)  # rewriting an earlier output: allowed
    assert sorted(m["pwkit"]["episodes"]) == sorted(eps)
    _check_complete_without_failed(out, shards, eps)


def _check_complete_without_failed(out: Path, shards: Path, eps: dict[str, Path]) -> None:
    keys = _shard_keys(shards)
    assert sorted(keys) == sorted(f"{u}-0:11" for u in eps)
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def test_shards_refuse_a_foreign_folder_and_bad_options(tmp_path, capsys):
    from pwkit.annotate import write_annotated_shards
    from pwkit.cli import main
    from pwkit.errors import ConfigError

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    (tmp_path / "out" / "episodes").mkdir(parents=True)
    with pytest.raises(ConfigError, match="not written by"):
        write_annotated_shards(tmp_path / "out", foreign)
    assert (foreign / "notes.txt").read_text() == "keep me"
    for bad, flag in ((["--workers", "0"], "--workers"), (["--format", "wds", "--shards", "x"], "--shards"),
                      (["--split-manifest", "m.json"], "--split-manifest")):  # fmt: skip
        assert main(["annotate", str(tmp_path), "--out", str(tmp_path / "o"), *bad]) == 1
        err = capsys.readouterr().err
        assert err.startswith("pwkit annotate: error: ") and flag in err


def test_one_batch_per_output_folder(tmp_path):
    from pwkit.annotate._batch import batch_lock
    from pwkit.errors import ConfigError

    with batch_lock(tmp_path):
        probe = subprocess.run(
            [sys.executable, "-c", "import sys; from pwkit.annotate._batch import batch_lock\n"
             "try:\n    batch_lock(sys.argv[1]).__enter__()\nexcept Exception as e:\n    print(type(e).__name__, e)",
             str(tmp_path)], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})  # fmt: skip
        assert "ConfigError" in probe.stdout and "another 'pwkit annotate' batch" in probe.stdout
    with (
        batch_lock(tmp_path),
        pytest.raises(ConfigError, match="another"),
    ):  # released, then held again
        with batch_lock(tmp_path):
            pass


def test_a_worker_waits_for_the_episode_lock_then_skips_what_was_finished(tmp_path):
    """A re-run's worker never interleaves with a lingering worker of a killed batch."""
    import threading

    from pwkit.annotate import annotate_episode
    from pwkit.annotate._pipeline import _episode_lock, run_batch_episode

    from .test_pipeline import FAST

    d = write_synthetic_episode(tmp_path / "eps", seed=31, T=22, moving=False)
    out = tmp_path / "out"
    uuid = load_episode(d).uuid
    got = {}
    with _episode_lock(out, uuid):  # "a lingering worker" holds the episode ...
        t = threading.Thread(target=lambda: got.update(r=run_batch_episode(d, out, FAST)))
        t.start()
        time.sleep(0.5)
        assert (
            t.is_alive() and not (out / "episodes" / f"{uuid}.json").exists()
        )  # ... so this one waits
        annotate_episode(d, out, config=FAST)  # ... and finishes it
    t.join(120)
    entry, result = got["r"]
    assert entry["skipped"] is True and entry["status"] == "done" and result is None
