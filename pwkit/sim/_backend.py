"""Headless OpenGL backend selection for MuJoCo rendering.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported. :func:`select_gl_backend`
therefore runs before that import: it keeps a value the user set, otherwise it probes EGL in a
short subprocess and falls back to OSMesa. The choice is reported by :func:`render_backend`.
"""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"
_CHOSEN: str | None = None


def _probe(backend: str) -> bool:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        res = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0


def select_gl_backend() -> str:
    """Choose ``MUJOCO_GL`` (egl, then osmesa) unless it is already set; return the choice.

    A value already in the environment is kept as is. When ``mujoco`` was imported before this
    call, whatever it picked stays in force and is returned.
    """
    global _CHOSEN
    if _CHOSEN is not None:
        return _CHOSEN
    if "MUJOCO_GL" in os.environ:
        _CHOSEN = os.environ["MUJOCO_GL"]
    elif "mujoco" in sys.modules:
        _CHOSEN = os.environ.get("MUJOCO_GL", "glfw")
    else:
        _CHOSEN = "osmesa"
        for backend in ("egl", "osmesa"):
            if _probe(backend):
                _CHOSEN = backend
                break
        os.environ["MUJOCO_GL"] = _CHOSEN
    if _CHOSEN in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", _CHOSEN)
    return _CHOSEN


def render_backend() -> str:
    """The OpenGL backend MuJoCo renders with in this process (``"egl"``, ``"osmesa"``, ...)."""
    return select_gl_backend()


__all__ = ["render_backend", "select_gl_backend"]
