"""Quaternion order conversion for MuJoCo, and the minimum-jerk profile of the scene's motions.

Poses are :class:`kp_promp.transforms.Pose` (``x, y, z, w`` as in ROS). MuJoCo stores
quaternions scalar first ``(w, x, y, z)``; the two converters here are the only place where
that order appears, so every public value of ``sim_bridge`` is in the ROS order.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from kp_promp.transforms import Pose

__all__ = ["MIN_JERK_PEAK", "min_jerk", "mj_quat", "perturbed", "ros_quat"]

#: Peak over mean speed of a minimum-jerk rest-to-rest motion.
MIN_JERK_PEAK = 1.875


def mj_quat(quaternion_xyzw: ArrayLike) -> NDArray:
    """ROS ``(x, y, z, w)`` to MuJoCo ``(w, x, y, z)``."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def ros_quat(quaternion_wxyz: ArrayLike) -> NDArray:
    """MuJoCo ``(w, x, y, z)`` to ROS ``(x, y, z, w)``."""
    q = np.asarray(quaternion_wxyz, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def perturbed(pose: Pose, rng: np.random.Generator, position_std: float, orientation_std: float) -> Pose:
    """``pose`` with Gaussian noise: a rotation vector (rad) drawn first, then a position offset (m)."""
    rotation = Rotation.from_rotvec(rng.normal(0.0, orientation_std, 3))
    return Pose(pose.position + rng.normal(0.0, position_std, 3),
                (rotation * Rotation.from_quat(pose.orientation)).as_quat())


def min_jerk(s: float) -> float:
    """Minimum-jerk rest-to-rest profile at normalised time ``s``: 0 before 0, 1 after 1."""
    s = min(max(float(s), 0.0), 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
