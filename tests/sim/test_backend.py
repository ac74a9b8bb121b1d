"""``import pwkit.sim`` changes nothing; the GL backend is chosen right before MuJoCo loads."""

from __future__ import annotations

import os
import subprocess
import sys


def _run(code: str, **env: str) -> str:
    e = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")} | env
    return subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True,
                          timeout=120).stdout.strip()


def test_import_has_no_side_effects_and_backend_is_chosen_before_mujoco():
    code = ("import os, sys; import pwkit.sim as s; before = dict(os.environ); "
            "assert 'mujoco' not in sys.modules; s.sample_scene; "
            "assert os.environ == before and 'MUJOCO_GL' not in os.environ; "
            "m = s.import_mujoco(); print(os.environ['MUJOCO_GL'], s.render_backend())")
    chosen, reported = _run(code).split()
    assert chosen == reported and chosen in ("egl", "osmesa")


def test_a_value_you_set_is_kept():
    assert _run("import os, pwkit.sim as s; s.import_mujoco(); print(os.environ['MUJOCO_GL'], s.render_backend())",
                MUJOCO_GL="osmesa") == "osmesa osmesa"
