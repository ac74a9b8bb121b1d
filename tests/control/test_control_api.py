"""pwkit.control's surface: lazy imports, registry, optional-package errors, reports."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from pwkit.control import ExecutionReport, make_driver
from pwkit.control._optional import require_package
from pwkit.errors import OptionalDependencyError, UnknownNameError


def test_nothing_heavy_or_real_imported_until_connect():
    code = (
        "import sys, pwkit.control as c\n"
        "r = c.FrankyFranka('192.0.2.1')\n"  # TEST-NET address, never contacted
        "assert not r.is_connected\n"
        "bad = [m for m in ('franky', 'franka', 'mujoco', 'viser', 'torch') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_registry_and_optional_errors():
    with pytest.raises(UnknownNameError, match=r"unknown driver 'ur5'; choose from \['franky', 'sim'\]"):
        make_driver("ur5")
    assert make_driver("franky", address="192.0.2.1").backend == "franky"
    with pytest.raises(OptionalDependencyError, match="needs the optional package 'no_such_pkg_pwkit'"):
        require_package("no_such_pkg_pwkit", what="a test")


def test_report_summary_numbers():
    rep = ExecutionReport(4, n_sent=4, stream_dt=0.05, joint_error=np.full((4, 7), 0.01), ee_error=np.full(4, 0.002))
    s = rep.summary()
    assert s["stream_hz"] == 20.0 and s["max_joint_error_rad"] == 0.01 and s["max_ee_error_m"] == 0.002
