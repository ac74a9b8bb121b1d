"""Headless OpenGL backend selection for MuJoCo rendering.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported. pwkit.sim therefore imports
MuJoCo only through :func:`import_mujoco`, which first runs :func:`select_gl_backend`: it keeps
a value the user set, otherwise picks EGL when ``libEGL`` can be loaded and OSMesa when only
``libOSMesa`` can (``probe=True`` instead tries each in a short subprocess), and sets
``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` accordingly. ``import pwkit.sim`` changes nothing: the
environment is set right before the first MuJoCo import that pwkit.sim makes (if you import
``mujoco`` yourself first, the renderer is switched to the same choice when still possible).
The choice is reported by :func:`render_backend`.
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


def _loadable(name: str) -> bool:
    import ctypes
    import ctypes.util

    lib = ctypes.util.find_library(name)
    for cand in ([lib] if lib else []) + [f"lib{name}.so.1", f"lib{name}.so"]:
        try:
            ctypes.CDLL(cand)
            return True
        except OSError:
            continue
    return False


def _repair_after_import() -> str:
    """mujoco was imported without MUJOCO_GL (so it chose GLFW, which needs a display): swap
    its renderer's context class for EGL, else OSMesa, when that is still possible."""
    if os.environ.get("DISPLAY"):
        return "glfw"
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        plat = os.environ.get("PYOPENGL_PLATFORM")
        if plat not in (None, backend) or ("OpenGL" in sys.modules and plat != backend):
            continue
        if not _loadable(lib):
            continue
        try:
            os.environ["PYOPENGL_PLATFORM"] = backend
            import importlib

            ctx_mod = importlib.import_module(f"mujoco.{backend}")
            from mujoco.rendering.classic import gl_context

            gl_context.GLContext = ctx_mod.GLContext
            os.environ["MUJOCO_GL"] = backend
            return backend
        except Exception:  # noqa: BLE001 - any failure means: leave mujoco as it was
            if plat is None:
                os.environ.pop("PYOPENGL_PLATFORM", None)
            continue
    return "glfw"


def select_gl_backend(*, probe: bool = False) -> str:
    """Choose ``MUJOCO_GL`` (egl, then osmesa) unless it is already set; return the choice.

    A value already in the environment is kept as is. When ``mujoco`` was imported before this
    call, whatever it picked stays in force and is returned.

    Args:
        probe: create a tiny context of each backend in a subprocess (about a second) instead
            of only checking that its library loads.
    """
    global _CHOSEN
    if _CHOSEN is not None:
        return _CHOSEN
    if "MUJOCO_GL" in os.environ:
        _CHOSEN = os.environ["MUJOCO_GL"]
    elif "mujoco" in sys.modules:
        _CHOSEN = _repair_after_import()
    else:
        _CHOSEN = "osmesa"
        for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
            if _probe(backend) if probe else _loadable(lib):
                _CHOSEN = backend
                break
        os.environ["MUJOCO_GL"] = _CHOSEN
    if _CHOSEN in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", _CHOSEN)
    return _CHOSEN


def import_mujoco():
    """``import mujoco`` after :func:`select_gl_backend`; returns the module."""
    select_gl_backend()
    import mujoco

    return mujoco


def render_backend() -> str:
    """The OpenGL backend MuJoCo renders with in this process (``"egl"``, ``"osmesa"``, ...)."""
    return select_gl_backend()


__all__ = ["import_mujoco", "render_backend", "select_gl_backend"]
