"""The `pwkit` entry point: subcommand discovery, help, and error reporting."""

from __future__ import annotations

import pytest

import pwkit
from pwkit import cli


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert pwkit.__version__ in capsys.readouterr().out
    assert cli.main([]) == 2  # no subcommand: help, usage exit code
    assert "COMMAND" in capsys.readouterr().out


def test_every_subcommand_module_is_well_formed():
    cmds = cli._commands()
    assert cmds, "no subcommands discovered"
    for name, mod in cmds.items():
        assert isinstance(mod.HELP, str) and mod.HELP, name
        assert callable(mod.add_arguments) and callable(mod.run), name
    parser = cli.build_parser()
    for name in cmds:
        with pytest.raises(SystemExit) as e:
            parser.parse_args([name, "--help"])
        assert e.value.code == 0


def test_pwkit_errors_become_exit_code_1(monkeypatch, capsys):
    import types

    from pwkit.errors import ConfigError

    def boom(args):
        raise ConfigError("seeds: expected A-B, got 'x'")

    fake = types.SimpleNamespace(NAME="boom", HELP="fails", add_arguments=lambda p: None, run=boom)
    monkeypatch.setattr(cli, "_commands", lambda: {"boom": fake})
    assert cli.main(["boom"]) == 1
    assert "pwkit boom: error: seeds: expected A-B, got 'x'" in capsys.readouterr().err


def test_import_pwkit_stays_light():
    import subprocess
    import sys

    code = "import sys, pwkit; print(any(m in sys.modules for m in ('torch', 'mujoco', 'open3d')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bench_workers_exit_when_their_parent_is_gone():
    """``pwkit bench plan --workers N`` workers watch their parent: a worker whose parent is not
    the one it was started from exits at once, one whose parent lives keeps running."""
    import os
    import subprocess
    import sys
    import time

    code = ("import os, sys, time; from pwkit.cli.bench import _exit_with_parent; "
            "_exit_with_parent(int(sys.argv[1]) if sys.argv[1] != 'self' else os.getppid()); time.sleep(20)")  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    orphan = subprocess.Popen([sys.executable, "-c", code, "1"], env=env)  # parent is not pid 1
    kept = subprocess.Popen([sys.executable, "-c", code, "self"], env=env)
    try:
        assert orphan.wait(timeout=30) == 1
        time.sleep(1.0)
        assert kept.poll() is None
    finally:
        kept.kill()
        orphan.kill()
