"""pwkit.tasks: closed-loop planning tasks, run in the simulator through pwkit.control.

What it gives: seeded tasks in four families (:data:`FAMILIES`: pushing, articulation,
deformable, tool use; :data:`TASKS`, :func:`make_task`: a scene, the object to move, its goal and
a start pose), their success tests, the scene as a user's cameras see it
(:func:`observe_points`) and :func:`run_episode`, the loop a user runs on a robot: observe, plan
with :mod:`pwkit.plan`, execute the first steps on the arm through :mod:`pwkit.control` (with
every safety check of a real run), repeat. ``pwkit bench plan`` and notebook 06 use it.

It sits above ``plan``, ``control`` and ``sim`` (it uses all three); the planner and the
simulator know nothing of it.

Conventions: world = robot base, metres; the table top is z = 0.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

_LAZY = {name: "._tasks" for name in (
    "TaskSpec", "EpisodeResult", "setup_env", "observe_points", "label_points",
    "goal_for", "object_position", "color_points", "PLANAR_PUSH", "task_distance", "task_success", "run_episode",
)}  # fmt: skip
_LAZY.update({name: "._families" for name in (
    "TASKS", "FAMILIES", "make_task", "expand_tasks", "family_of", "register_task", "task_names", "PUSH_Z",
)})  # fmt: skip

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = sorted(_LAZY)
