"""The DROID arm's constants: joints, home pose, gripper range and the one tool frame.

Every pwkit module that moves, plans for or simulates the DROID arm takes these from here.

The tool frame (``DROID_T_LINK8_TCP``, "the TCP"):
    - origin: 0.15 m along ``panda_link8``'s z axis, between the Robotiq 2F-85 fingertips;
    - axes: those of ``panda_link8`` (no rotation): z is the approach direction (out of the
      flange), y the direction in which the fingers open (the left finger lies on +y), x = y x z;
    - relation to DROID: the released PointWorld clips store ``gripper_pose`` as the wrist
      (``panda_link8``) pose, which pwkit's DROID reader also takes ``cartesian_position`` to be;
      the release decodes the TCP as ``T_base_tcp = T_base_link8 @ DROID_T_LINK8_TCP``, and so
      does pwkit everywhere (planning costs, execution targets, simulator skills).
"""

from __future__ import annotations

import numpy as np

#: The 7 arm joints, in the order of every pwkit joint vector (then ``finger_joint``).
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
#: The Robotiq driver joint, the 8th entry of DROID joint vectors.
FINGER_JOINT = "finger_joint"
#: The DROID "home" configuration of the Panda (7 arm joints), rad.
PANDA_HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
#: DROID records the Robotiq 2F-85 opening as ``gripper_position`` in [0, 1] (0 open, 1 closed);
#: closed corresponds to ``finger_joint = 0.725`` rad.
DROID_GRIPPER_TO_FINGER_JOINT = 0.725
#: ``finger_joint`` fully open and fully closed, rad (the range every backend accepts).
FINGER_OPEN = 0.0
FINGER_CLOSED = 0.8

#: How far inside the URDF's joint limits planned joints stay, rad: more than pwkit.control's
#: default execution margin (0.02 rad), so the executor never refuses a plan for touching a limit.
PLAN_LIMIT_MARGIN = 0.03

#: The DROID tool frame in ``panda_link8`` (see the module docstring): 0.15 m along z.
DROID_T_LINK8_TCP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.15], [0.0, 0.0, 0.0, 1.0]]
)
DROID_T_LINK8_TCP.setflags(write=False)


def tool_pose(q, embodiment=None):
    """``T_base_tcp`` (..., 4, 4) for DROID joint vectors ``q`` (..., 8) or arm joints (..., 7).

    Numpy in, numpy out (float64); torch in, torch out. One batched FK call.
    """
    import torch

    from pwkit.robot import franka_robotiq_2f85

    emb = embodiment or franka_robotiq_2f85()
    is_numpy = not isinstance(q, torch.Tensor)
    qt = torch.from_numpy(np.array(q, dtype=np.float64)) if is_numpy else q  # a copy: q may be read-only
    if qt.shape[-1] == len(ARM_JOINTS):
        qt = torch.cat([qt, qt.new_zeros(*qt.shape[:-1], 1)], -1)
    T = emb.fk(qt, ["panda_link8"])["panda_link8"] @ torch.tensor(DROID_T_LINK8_TCP, dtype=qt.dtype, device=qt.device)
    return T.numpy() if is_numpy else T
