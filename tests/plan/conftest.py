"""Shared fixtures for the planning tests: the IK solver, the home configuration, a toy scene."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def ik():
    from pwkit.robot import IKSolver

    return IKSolver()


@pytest.fixture(scope="session")
def q_home():
    from pwkit.robot import PANDA_HOME

    return np.array([*PANDA_HOME, 0.0])


@pytest.fixture()
def toy_scene(ik, q_home):
    """An object of 20 points 6 cm in front (+x) of the gripper and 30 distractor points."""
    ee = ik.fk(q_home)[:3, 3].numpy()
    rng = np.random.default_rng(0)
    obj = ee + [0.06, 0.0, 0.0] + rng.normal(0, 0.005, (20, 3))
    other = ee + [0.0, 0.25, 0.0] + rng.normal(0, 0.02, (30, 3))
    return np.concatenate([obj, other]), np.arange(20)
