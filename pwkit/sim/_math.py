"""MuJoCo-specific conventions on top of :mod:`pwkit.geometry` (no geometry is defined here).

MuJoCo stores quaternions scalar-first ``wxyz``; pwkit's are scalar-last ``xyzw``
(``wxyz_to_xyzw`` / ``xyzw_to_wxyz`` convert). OpenCV cameras look along +z with y down;
MuJoCo cameras look along -z with y up (``R_CV_MJ`` converts).
"""

from __future__ import annotations

import numpy as np

from pwkit.geometry import matrix_to_quat, quat_to_matrix

#: Rotation from an OpenCV camera frame to the MuJoCo camera frame (and back: it is symmetric).
R_CV_MJ = np.diag([1.0, -1.0, -1.0])


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) MuJoCo wxyz (normalised here) -> (..., 3, 3) float64."""
    return quat_to_matrix(wxyz_to_xyzw(np.asarray(q, dtype=np.float64)))


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) MuJoCo wxyz with w >= 0, float64."""
    return xyzw_to_wxyz(matrix_to_quat(np.asarray(R, dtype=np.float64)))
