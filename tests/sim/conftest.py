"""Shared fixtures for the simulation tests: one compiled scene, reused (compiling costs ~1 s)."""

from __future__ import annotations

import pytest

from pwkit.sim import select_gl_backend

select_gl_backend()  # before the first `import mujoco` (pwkit.sim itself sets nothing at import)
pytest.importorskip("mujoco")


@pytest.fixture(scope="session")
def simple_scene():
    """A box in front of the robot, a cylinder beside it, no drawer; fixed cameras."""
    from pwkit.sim import ObjectSpec, SceneSpec
    from pwkit.sim._scene import default_cameras

    return SceneSpec(
        objects=(
            ObjectSpec("box", "box", (0.025, 0.025, 0.03), (0.5, 0.0), 0.3, (0.9, 0.2, 0.2, 1), mass=0.1),
            ObjectSpec("can", "cylinder", (0.025, 0.04), (0.52, 0.16), 0.0, (0.2, 0.4, 0.9, 1), mass=0.1),
        ),
        cameras=default_cameras(0),
        seed=None,
    )


@pytest.fixture(scope="session")
def env(simple_scene):
    from pwkit.sim import TabletopEnv

    e = TabletopEnv(scene=simple_scene)
    yield e
    e.close()


@pytest.fixture()
def fresh_env(env, simple_scene):
    """The session env, reset to the simple scene (cheap: the mesh cache makes compiles ~0.1 s)."""
    env.reset(scene=simple_scene)
    return env
