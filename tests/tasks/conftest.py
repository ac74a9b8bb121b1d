"""Fixtures of the task tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def ik():
    from pwkit.robot import IKSolver

    return IKSolver()
