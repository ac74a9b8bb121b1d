"""Fixtures for pwkit.sense: a simulated rig and a RealSense SDK recording made from it."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def sim_env():
    import torch

    import pwkit.sim as S

    torch.set_num_threads(1)
    env = S.TabletopEnv(seed=3)
    yield env
    env.close()


@pytest.fixture(scope="module")
def recording(sim_env, tmp_path_factory):
    """A 3-frame SDK recording (colour, depth, infrared pair) of the simulated ext1 camera with
    the arm at three configurations; returns (path, the frames recorded)."""
    pytest.importorskip(
        "pyrealsense2", reason="pyrealsense2 is not installed (pip install 'pwkit[realsense]')"
    )
    from pwkit.sense import SimCameraSource, calibration_poses, record_realsense

    src = SimCameraSource(sim_env, "ext1", depth="stereo")
    frames = []
    for q in calibration_poses(3, rng=1):
        sim_env.set_joint_positions(q)
        sim_env.step(q)  # time moves on: distinct timestamps
        frames.append(src.read())
    path = tmp_path_factory.mktemp("rs") / "sim.db3"
    record_realsense(frames, path, infrared=True)
    return path, frames


def assert_pose_close(E, truth, cm=1.0, deg=1.0):
    from pwkit.annotate import pose_error

    t, r = pose_error(E, truth)
    assert 100 * t < cm and r < deg, (100 * t, r)
    return t, r


@pytest.fixture()
def rng():
    return np.random.default_rng(0)
