"""One error style for every command (#17): any failure is one line `pwkit CMD: error: ...` and
exit code 1; `--debug` adds the traceback. And `pwkit convert` never overwrites foreign files."""

from __future__ import annotations

import types
from pathlib import Path

import pytest

from pwkit import cli

SAMPLE_CK = Path(__file__).resolve().parents[2] / "data" / "samples" / "checkpoints" / "tiny-droid-sim" / "model-last.pt"


def _fake(monkeypatch, exc: BaseException):
    def boom(args):
        raise exc

    fake = types.SimpleNamespace(NAME="boom", HELP="fails", add_arguments=lambda p: None, run=boom)
    monkeypatch.setattr(cli, "_commands", lambda: {"boom": fake})


def _one_error_line(err: str, cmd: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"pwkit {cmd}: error: "), err
    return lines[0]


@pytest.mark.parametrize("exc", [
    FileNotFoundError(2, "No such file or directory", "runs/x/model.pt"),
    RuntimeError("Error(s) in loading state_dict:\n\tsize mismatch for w: copying a param with shape [3]"),
    ValueError("multi\nline\nmessage"),
    KeyError("camera_0"),
])  # fmt: skip
def test_any_exception_is_one_line_and_exit_1(monkeypatch, capsys, exc):
    _fake(monkeypatch, exc)
    assert cli.main(["boom"]) == 1
    line = _one_error_line(capsys.readouterr().err, "boom")
    assert type(exc).__name__ in line and "--debug" in line
    assert "Traceback" not in line


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_flag_prints_the_traceback(monkeypatch, capsys, where):
    _fake(monkeypatch, FileNotFoundError(2, "No such file or directory", "x.pt"))
    argv = ["--debug", "boom"] if where == "before" else ["boom", "--debug"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err
    assert err.rstrip().splitlines()[-1].startswith("pwkit boom: error: FileNotFoundError")


def test_interrupt_is_one_line(monkeypatch, capsys):
    _fake(monkeypatch, KeyboardInterrupt())
    assert cli.main(["boom"]) == 130
    assert _one_error_line(capsys.readouterr().err, "boom") == "pwkit boom: error: interrupted"


def test_real_commands_report_missing_and_corrupt_files(tmp_path, capsys):
    pytest.importorskip("torch")
    assert cli.main(["convert", str(tmp_path / "nope.pt"), str(tmp_path / "out")]) == 1
    assert "nope.pt" in _one_error_line(capsys.readouterr().err, "convert")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\xff\xff\xff\xff\x00\x00\x00\x00{not json")
    assert cli.main(["convert", str(bad), str(tmp_path / "out")]) == 1
    _one_error_line(capsys.readouterr().err, "convert")
    assert cli.main(["eval", "--checkpoint", str(tmp_path / "none.pt"), "--data", str(tmp_path),
                     "--out", str(tmp_path / "e")]) == 1  # fmt: skip
    assert "none.pt" in _one_error_line(capsys.readouterr().err, "eval")
    assert cli.main(["eval", "--checkpoint", str(bad), "--data", str(tmp_path), "--out", str(tmp_path / "e")]) == 1
    _one_error_line(capsys.readouterr().err, "eval")


@pytest.mark.skipif(not SAMPLE_CK.is_file(), reason="the shipped sample checkpoint is absent")
def test_convert_never_overwrites_a_foreign_file(tmp_path, capsys):
    foreign = tmp_path / "x.json"
    foreign.write_text('{"mine": true}\n')
    assert cli.main(["convert", str(SAMPLE_CK), str(tmp_path / "x")]) == 1
    line = _one_error_line(capsys.readouterr().err, "convert")
    assert "x.json" in line and "--force" in line
    assert foreign.read_text() == '{"mine": true}\n' and not (tmp_path / "x.safetensors").exists()
    foreign_st = tmp_path / "y.safetensors"
    foreign_st.write_bytes(b"not mine")
    assert cli.main(["convert", str(SAMPLE_CK), str(tmp_path / "y")]) == 1
    assert "y.safetensors" in _one_error_line(capsys.readouterr().err, "convert")
    assert foreign_st.read_bytes() == b"not mine"
    # earlier pwkit outputs are replaced; --force replaces anything
    assert cli.main(["convert", str(SAMPLE_CK), str(tmp_path / "z")]) == 0
    assert cli.main(["convert", str(SAMPLE_CK), str(tmp_path / "z")]) == 0
    assert cli.main(["convert", str(SAMPLE_CK), str(tmp_path / "x"), "--force"]) == 0
    assert '"format"' in foreign.read_text()
    # the source is never a target
    slim = tmp_path / "z.safetensors"
    assert cli.main(["convert", str(slim), str(slim)]) == 1
    assert "source" in _one_error_line(capsys.readouterr().err, "convert")


@pytest.mark.parametrize("args, message", [
    (["--samples", "0"], "--samples: expected a finite number >= 1"),
    (["--iterations", "-2"], "--iterations: expected a finite number >= 1"),
    (["--max-plans", "0"], "--max-plans: expected a finite number >= 1"),
    (["--execute-steps", "0"], "--execute-steps: expected a finite number >= 1"),
    (["--workers", "0"], "--workers: expected a finite number >= 1"),
    (["--tasks", ","], "--tasks: expected at least one task name"),
])
def test_bench_plan_values_are_checked_before_anything_runs(args, message, tmp_path, capsys):
    from pwkit.cli import main

    assert main(["bench", "plan", "--model", "oracle", "--json", str(tmp_path / "b.json"), *args]) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()
