"""pwkit.sim: MuJoCo tabletop simulation of the DROID setup (Franka Panda + Robotiq 2F-85).

What it gives: seeded scenes (:func:`sample_scene`; an :class:`ObjectSpec` is a box, cylinder,
drawer, door or cloth, a cloth being a MuJoCo flex grid, see :func:`scene_with_cloth`), a closed-loop environment
(:class:`TabletopEnv`), scripted skills (:func:`make_skill_plan`), recordings at 15 Hz
(:func:`record_episode`), ground-truth point tracks and PointWorld training clips
(:func:`build_clips`), and the sample-data generator (:func:`generate_samples`).

Conventions: world = robot base, metres, radians, seconds. Cameras are OpenCV pinholes with
world-to-camera extrinsics. ``import pwkit.sim`` has no side effects: MuJoCo loads when first
needed, and right before that the headless GL backend is chosen (``MUJOCO_GL``: EGL, else OSMesa;
a value you set is kept; :func:`render_backend` says which, :func:`import_mujoco` imports MuJoCo
the same way for your own code).
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr
from pwkit.sim._backend import import_mujoco as import_mujoco
from pwkit.sim._backend import render_backend as render_backend
from pwkit.sim._backend import select_gl_backend as select_gl_backend

_LAZY = {
    "SceneSpec": "._scene",
    "SceneConfig": "._scene",
    "ObjectSpec": "._scene",
    "CameraSpec": "._scene",
    "sample_scene": "._scene",
    "build_model": "._scene",
    "build_spec": "._scene",
    "TabletopEnv": "._env",
    "make_env": "._env",
    "PRESETS": "._env",
    "SimConfig": "._env",
    "CameraObservation": "._env",
    "intrinsic_matrix": "._env",
    "SKILLS": "._skills",
    "plan_skill": "._skills",
    "make_skill_plan": "._skills",
    "keyframes_to_joint_targets": "._skills",
    "Recording": "._record",
    "record_episode": "._record",
    "GroundTruthTracks": "._gt",
    "compute_tracks": "._gt",
    "build_clips": "._clips",
    "build_clip": "._clips",
    "motion_starts": "._clips",
    "generate_clips": "._samples",
    "simulate_droid_episode": "._samples",
    "generate_samples": "._samples",
    "SampleConfig": "._samples",
    "SKILL_WEIGHTS": "._samples",
    "check_samples": "._samples",
    "CLOTH_PRESS_Z": "._cloth",
    "CLOTH_RADIUS": "._cloth",
    "scene_with_cloth": "._skills",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = sorted([*_LAZY, "import_mujoco", "render_backend", "select_gl_backend"])
