"""pwkit.plan: MPPI with the world model (or any dynamics) toward goal points.

What it gives (IK and the tool frame are :mod:`pwkit.robot`'s): the :class:`Dynamics` interface with a toy
(:class:`FollowGripperDynamics`), the simulator oracle (:class:`SimDynamics`) and the world
model (:class:`WorldModelDynamics`), cubic-spline noise (:class:`SplineNoise`), costs
(:class:`PointGoal`, :class:`CostWeights`), the planner (:class:`MPPIPlanner`,
:class:`MPPIConfig`). Closed-loop tasks that use it live in :mod:`pwkit.tasks`.

Conventions: world = robot base, metres, radians; joint vectors are the embodiment's
(``panda_joint1..7``, ``finger_joint``); flows (B, 1 + H, N, 3) with step 0 the current points.
``import pwkit.plan`` loads torch only when a name is first used.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

_LAZY = {
    "Dynamics": "._dynamics",
    "FollowGripperDynamics": "._dynamics",
    "SplineNoise": "._spline",
    "noise_schedule": "._spline",
    "natural_cubic_matrix": "._spline",
    "PointGoal": "._costs",
    "CostWeights": "._costs",
    "task_cost": "._costs",
    "path_length": "._costs",
    "ik_residual": "._costs",
    "proximity": "._costs",
    "floor_penalty": "._costs",
    "total_cost": "._costs",
    "MPPIConfig": "._mppi",
    "MPPIPlanner": "._mppi",
    "PlanResult": "._mppi",
    "plan_to_joint_targets": "._mppi",
    "SimDynamics": "._sim_oracle",
    "WorldModelDynamics": "._model",
    "plot_plan_topdown": "._plot",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = sorted(_LAZY)
