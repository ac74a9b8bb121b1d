"""benchmarks/gpu_check.py: its CPU smoke mode runs end to end and writes the documented report.

The smoke run is the exact command the GPU machine runs without ``--cpu-smoke`` (a subprocess,
so its whole-run watchdog and global torch settings stay out of this process). The quick checks
(missing golden fixtures, a failing section, packing and merging) call ``main`` in-process.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
GOLDEN = Path(os.environ.get("PWKIT_GOLDEN", REPO.parent / "shared" / "golden"))  # as tests/conftest.py
SCRIPT = REPO / "benchmarks" / "gpu_check.py"
SECTIONS = ["parity", "latency", "plan", "train"]


def _module():
    spec = importlib.util.spec_from_file_location("pwkit_bench_gpu_check", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up while the file executes
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def gc():
    return _module()


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """(exit code, stdout, report) of ``gpu_check.py --cpu-smoke --out OUT``."""
    out = tmp_path_factory.mktemp("gpu_check")
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--cpu-smoke", "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300, check=False)
    report = out / "gpu_check.json"
    assert report.is_file(), f"no report written; stderr:\n{proc.stderr[-3000:]}"
    return proc.returncode, proc.stdout, json.loads(report.read_text()), out


@pytest.mark.slow
def test_smoke_writes_the_report_schema(smoke):
    rc, stdout, doc, out = smoke
    assert rc == 0, stdout[-3000:]
    assert doc["schema"] == "pwkit-gpu-check/1" and doc["mode"] == "cpu-smoke" and doc["device"] == "cpu"
    for key in ("torch", "torch_cuda", "cuda_available", "device_name", "python", "pwkit", "spconv"):
        assert key in doc["env"], key
    assert list(doc["sections"]) == SECTIONS
    for name, sec in doc["sections"].items():
        assert sec["status"] in ("ok", "skipped"), (name, sec.get("error"))
        assert sec["seconds"] <= sec["budget_s"] + 30, name
        assert sec["rows"], name
        for row in sec["rows"]:
            assert row["device"] in ("cpu", "meta") and isinstance(row["status"], str), (name, row)
    assert doc["total_s"] < 120
    assert "section" in stdout and "status" in stdout  # the printed table
    assert (out / "gpu_check.md").read_text().count("\n| ") >= 8


@pytest.mark.slow
def test_smoke_parity_rows_match_golden_on_cpu(smoke):
    _, _, doc, _ = smoke
    rows = doc["sections"]["parity"]["rows"]
    assert {(r["component"], r["backend"], r["precision"]) for r in rows} == {
        (c, b, p) for c in ("ptv3", "pointworld") for b in ("torch", "spconv") for p in ("fp32", "bf16")
    } | {("dinov3", "n/a", p) for p in ("fp32", "bf16")}
    if not GOLDEN.is_dir():
        assert all(r["status"].startswith("skipped: golden not found") for r in rows)
        pytest.skip(f"golden fixtures not found at {GOLDEN}")
    measured = [r for r in rows if r["precision"] == "fp32" and r["backend"] in ("torch", "n/a")]
    assert len(measured) == 3
    for r in measured:
        assert r["status"] == "ok" and r["passed"] is True, r
        assert r["max_abs_diff"] <= 1e-4, r
    for r in rows:
        if r["precision"] == "bf16" and r["backend"] != "spconv":  # measured, no tolerance
            assert r["tolerance"] is None and r["max_abs_diff"] < r["max_abs_ref"], r
    layout = [r for r in doc["sections"]["latency"]["rows"] if "what" in r]
    assert layout and layout[0]["layout_matches_manifest"] is True


@pytest.mark.slow
def test_smoke_latency_plan_and_train_rows_hold_numbers(smoke):
    _, _, doc, _ = smoke
    lat = [r for r in doc["sections"]["latency"]["rows"] if "what" not in r]
    assert [(r["preset"], r["precision"]) for r in lat] == [("tiny", "fp32"), ("tiny", "bf16 autocast")]
    for r in lat:
        assert r["status"] == "ok", r
        assert 0 < r["full_min_ms"] <= r["full_median_ms"] and r["dynamics_median_ms"] > 0
        assert r["peak_mem_mib"] > 0 and r["timer"] == "perf_counter"
        assert r["source"] == "released-format file (random weights)" and r["file_load_s"] >= 0
    (plan,) = doc["sections"]["plan"]["rows"]
    assert plan["status"] == "ok" and plan["plan_s"] > 0, plan
    assert (plan["num_samples"], plan["num_iterations"], plan["chunks"]) == (2, 2, 3)
    (train,) = doc["sections"]["train"]["rows"]
    assert train["status"] == "ok" and train["steps_done"] == 2 and train["samples_per_s"] > 0, train


def test_missing_golden_skips_parity_with_a_reason(gc, tmp_path):
    rc = gc.main(["--cpu-smoke", "--out", str(tmp_path), "--golden", str(tmp_path / "nowhere"),
                  "--sections", "parity"], watchdog=False)
    doc = json.loads((tmp_path / "gpu_check.json").read_text())
    sec = doc["sections"]["parity"]
    assert rc == 0 and sec["status"] == "skipped" and "golden not found" in sec["error"]
    assert len(sec["rows"]) == 10
    assert all(r["status"].startswith("skipped: golden not found") and "--golden" in r["status"] for r in sec["rows"])


def test_a_failing_section_is_recorded_and_the_rest_still_runs(gc, tmp_path, monkeypatch):
    def boom(ctx, rows):
        rows.append({"preset": "tiny", "device": "cpu"})
        raise RuntimeError("boom")

    monkeypatch.setitem(gc.RUNNERS, "latency", boom)
    rc = gc.main(["--cpu-smoke", "--out", str(tmp_path), "--golden", str(tmp_path / "nowhere"),
                  "--sections", "latency,parity"], watchdog=False)
    doc = json.loads((tmp_path / "gpu_check.json").read_text())
    assert rc == 1
    lat = doc["sections"]["latency"]
    assert lat["status"] == "error" and lat["error"] == "RuntimeError: boom" and "boom" in lat["traceback"]
    assert lat["rows"][0]["status"] == "error: RuntimeError: boom"
    assert doc["sections"]["parity"]["status"] == "skipped"


def test_pack_golden_and_merge(gc, golden_dir, tmp_path):
    pack = tmp_path / "pack"
    assert gc.main(["--out", str(tmp_path), "--golden", str(golden_dir), "--pack-golden", str(pack),
                    "--pack-parts", "ptv3,manifest"]) == 0
    assert sorted(p.name for p in pack.rglob("*") if p.is_file()) == [
        "README.txt", "large-droid+behavior.json", "ptv3_tiny.pt"]
    assert (pack / "ptv3_tiny.pt").stat().st_size < (golden_dir / "ptv3_tiny.pt").stat().st_size / 2
    run = tmp_path / "run"
    assert gc.main(["--cpu-smoke", "--out", str(run), "--golden", str(pack), "--sections", "parity"],
                   watchdog=False) == 0
    rows = json.loads((run / "gpu_check.json").read_text())["sections"]["parity"]["rows"]
    ptv3 = next(r for r in rows if r["component"] == "ptv3" and r["backend"] == "torch" and r["precision"] == "fp32")
    assert ptv3["status"] == "ok" and ptv3["max_abs_diff"] <= 1e-4  # the pack reproduces the golden check
    dino = next(r for r in rows if r["component"] == "dinov3" and r["precision"] == "fp32")
    assert dino["status"].startswith("skipped: golden file dinov3_tiny.pt not found")
    # a second run (here: faked from the first) that measured dinov3 fills the skipped rows in
    other = json.loads((run / "gpu_check.json").read_text())
    for r in other["sections"]["parity"]["rows"]:
        if r["component"] == "dinov3":
            r.update(status="ok", max_abs_diff=0.0)
    (tmp_path / "other.json").write_text(json.dumps(other))
    merged_dir = tmp_path / "merged"
    assert gc.main(["--out", str(merged_dir), "--merge", str(run / "gpu_check.json"), str(tmp_path / "other.json")]) == 0
    merged = json.loads((merged_dir / "gpu_check.json").read_text())
    mrows = merged["sections"]["parity"]["rows"]
    assert len(mrows) == 10 and len(merged["merged_from"]) == 2
    assert all(r["status"] == "ok" for r in mrows if r["component"] == "dinov3")
