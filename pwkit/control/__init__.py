"""pwkit.control: execute plans on a Franka arm, simulated (the default) or real.

What it gives: the :class:`FrankaDriver` interface (connect, state, move to joints, execute a
joint or end-effector plan, gripper, stop; a context manager) and its backends
:class:`SimFranka` (``pwkit.sim``) and :class:`FrankyFranka` (franky-control, FR3). Every backend shares the same checks
(:class:`ExecutionConfig`): end-effector targets clipped to a workspace box, interpolation in
steps of at most 5 mm / 1 degree, IK per interpolated pose, joint position, velocity and
acceleration limits before anything moves; an unsafe plan raises :class:`UnsafePlanError` with
the reason. Every reference a backend streams is checked again right before streaming
(:func:`validate_trajectory`, against the measured joints: a stale or hand-built trajectory is
refused). An arm outside its position limits less ``position_margin`` accepts only the slow
``driver.recover_into_limits(speed=0.1)``, which moves the joints that are outside back in.
Goal picking helpers (:class:`GoalGroup`, :func:`nearest_point_to_ray`,
:func:`points_in_rect`, :func:`transfer_group`) serve ``widgets.GoalPicker``; a click's object
mask comes from region growing, or from SAM2 on the camera images (:class:`ClickSegmenter`,
:class:`Sam2Segmenter`: local weights only, the optional ``sam2`` extra).

Conventions: arm joints ``panda_joint1..7`` rad, gripper ``finger_joint`` rad (0 open .. 0.8
closed), poses ``[x, y, z, qx, qy, qz, qw]`` or (4, 4) in the robot base frame, end effector
= the DROID tool frame (``pwkit.robot.DROID_T_LINK8_TCP``). Plans hold one target every ``plan_dt`` (0.1 s)
and start at the robot's current state. Robot addresses are always explicit; nothing connects
until ``connect()`` (or ``with``); the real-robot packages are imported only then.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

_LAZY = {
    "FrankaDriver": "._driver",
    "FrankaState": "._driver",
    "ExecutionReport": "._driver",
    "ExecutionHandle": "._driver",
    "NotConnectedError": "._driver",
    "ConnectionLostError": "._driver",
    "RobotBusyError": "._driver",
    "SimFranka": "._sim",
    "FrankyFranka": "._franky",
    "ExecutionConfig": "._safety",
    "WorkspaceBox": "._safety",
    "JointLimits": "._safety",
    "PANDA_LIMITS": "._safety",
    "FR3_LIMITS": "._safety",
    "FINGER_CLOSED": "._safety",
    "Trajectory": "._safety",
    "UnsafePlanError": "._safety",
    "prepare_ee_plan": "._safety",
    "prepare_joint_plan": "._safety",
    "validate_trajectory": "._safety",
    "plan_speed_limits": "._safety",
    "recovery_trajectory": "._safety",
    "check_start_inside": "._safety",
    "CONFIG_RANGES": "._safety",
    "RECOVERY_MAX_SPEED": "._safety",
    "ACCEL_WINDOW_S": "._safety",
    "FRANKA_ACCELERATION": "._safety",
    "pose7_to_matrix": "._safety",
    "forward_kinematics": "._kinematics",
    "solve_ik": "._kinematics",
    "GoalGroup": "._goals",
    "nearest_point_to_ray": "._goals",
    "points_in_rect": "._goals",
    "project_points": "._goals",
    "goal_points": "._goals",
    "grow_region": "._goals",
    "transfer_group": "._goals",
    "ClickSegmenter": "._segment",
    "Sam2Segmenter": "._segment",
    "points_in_image_mask": "._segment",
    "SAM2_CHECKPOINT_ENV": "._segment",
    "sam2_weights_present": "._segment",
    "camera_matrix_from_viser": "._goals",
    "make_driver": "._registry",
    "DRIVERS": "._registry",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = sorted(_LAZY)
