"""Robot embodiments: URDF loading, batched forward kinematics, gripper surface points and
robot point flows (PointWorld's action representation).

Conventions: joints in rad, link poses ``T_base_link`` as 4x4, points in metres in the robot
base frame (pwkit's world frame). See :class:`Embodiment`.
"""

from __future__ import annotations

import functools
from pathlib import Path

from pwkit._lazy import lazy_getattr
from pwkit.robot._droid import ARM_JOINTS as ARM_JOINTS
from pwkit.robot._droid import DROID_GRIPPER_TO_FINGER_JOINT as DROID_GRIPPER_TO_FINGER_JOINT
from pwkit.robot._droid import DROID_T_LINK8_TCP as DROID_T_LINK8_TCP
from pwkit.robot._droid import FINGER_CLOSED as FINGER_CLOSED
from pwkit.robot._droid import FINGER_JOINT as FINGER_JOINT
from pwkit.robot._droid import FINGER_OPEN as FINGER_OPEN
from pwkit.robot._droid import PANDA_HOME as PANDA_HOME
from pwkit.robot._droid import tool_pose as tool_pose
from pwkit.robot._embodiment import Embodiment as Embodiment
from pwkit.robot._embodiment import Mimic as Mimic
from pwkit.robot._embodiment import SurfaceSamples as SurfaceSamples
from pwkit.robot._masks import render_point_depth as render_point_depth
from pwkit.robot._masks import robot_mask as robot_mask

#: The released DROID robot description shipped with pwkit (URDF + meshes, Apache-2.0).
DROID_URDF = Path(__file__).parent / "assets" / "droid" / "franka_panda_robotiq_2f85.urdf"


@functools.cache
def franka_robotiq_2f85() -> Embodiment:
    """The DROID setup: Franka Panda, DROID wrist-camera mount and Robotiq 2F-85.

    This is the released PointWorld robot description (``pwkit/robot/assets/droid``, copied
    unchanged from NVlabs/PointWorld, Apache-2.0), the geometry the released checkpoints were
    trained on. Its gripper (``robotiq_85_base_link`` and below) hangs from ``panda_link8``
    through the camera mount, turned 1.57 rad about z.

    Joint vector: ``panda_joint1..7`` then ``finger_joint`` (Robotiq, 0 open to ~0.8 closed).
    DROID's raw ``trajectory.h5`` stores ``gripper_position`` g in [0, 1], which maps to
    ``finger_joint = 0.725 g`` (:meth:`Embodiment.from_droid_gripper`); the released PointWorld
    clips already store ``gripper_positions`` as ``finger_joint`` radians. The same object is
    returned on every call.
    """
    return Embodiment(DROID_URDF, gripper_root="robotiq_85_base_link", name="franka_robotiq_2f85")


def from_urdf(path, **kwargs) -> Embodiment:
    """Shorthand for :meth:`Embodiment.from_urdf`."""
    return Embodiment.from_urdf(path, **kwargs)


__all__ = [
    "ARM_JOINTS",
    "DROID_GRIPPER_TO_FINGER_JOINT",
    "DROID_T_LINK8_TCP",
    "DROID_URDF",
    "PANDA_HOME",
    "Embodiment",
    "FINGER_CLOSED",
    "FINGER_JOINT",
    "FINGER_OPEN",
    "IKResult",
    "IKSolver",
    "Mimic",
    "SurfaceSamples",
    "franka_robotiq_2f85",
    "from_urdf",
    "render_point_depth",
    "robot_mask",
    "tool_pose",
]


# IK imports torch at module level: loaded on first use.
__getattr__ = lazy_getattr(__name__, {"IKSolver": "._ik", "IKResult": "._ik"})
