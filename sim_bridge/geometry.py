"""Rigid poses for the scene: a position and a unit quaternion ``(x, y, z, w)`` as in ROS.

MuJoCo stores quaternions scalar first ``(w, x, y, z)``; the two converters here are the
only place where that order appears, so every public value of ``sim_bridge`` is in the
ROS order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from kp_promp.validation import finite_array

__all__ = ["MIN_JERK_PEAK", "Pose", "interpolate", "min_jerk", "mj_quat", "ros_quat"]

#: Peak over mean speed of a minimum-jerk rest-to-rest motion.
MIN_JERK_PEAK = 1.875


@dataclass(frozen=True, eq=False)
class Pose:
    """A frame's pose: ``position`` (3,) in metres and ``quaternion`` (4,) ``x, y, z, w``.

    The quaternion is normalised on construction; its sign is kept as given.
    """

    position: NDArray
    quaternion: NDArray

    def __post_init__(self) -> None:
        position = finite_array(self.position, "position", shape=(3,))
        quaternion = finite_array(self.quaternion, "quaternion", shape=(4,))
        norm = np.linalg.norm(quaternion)
        if norm < 1e-9:
            raise ValueError("quaternion: zero norm")
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "quaternion", quaternion / norm)

    @classmethod
    def from_xyz_yaw(cls, x: float, y: float, z: float, yaw: float) -> "Pose":
        """A pose at ``(x, y, z)`` rotated by ``yaw`` (rad) about the vertical axis."""
        return cls(np.array([x, y, z]), np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]))

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> "Pose":
        """From a homogeneous transform (4, 4)."""
        matrix = finite_array(matrix, "matrix", shape=(4, 4))
        return cls(matrix[:3, 3].copy(), Rotation.from_matrix(matrix[:3, :3]).as_quat())

    @classmethod
    def from_rotation(cls, position: ArrayLike, rotation: ArrayLike) -> "Pose":
        """From a position (3,) and a rotation matrix (3, 3)."""
        return cls(np.asarray(position, dtype=float), Rotation.from_matrix(rotation).as_quat())

    def rotation(self) -> NDArray:
        """Rotation matrix (3, 3)."""
        return Rotation.from_quat(self.quaternion).as_matrix()

    def matrix(self) -> NDArray:
        """Homogeneous transform (4, 4)."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation()
        matrix[:3, 3] = self.position
        return matrix

    def yaw(self) -> float:
        """Heading of the frame's x axis in the horizontal plane (rad)."""
        x_axis = self.rotation()[:, 0]
        return float(np.arctan2(x_axis[1], x_axis[0]))

    def __mul__(self, other: "Pose") -> "Pose":
        """Composition ``self * other``: ``other`` is expressed in the frame ``self``."""
        rotation = Rotation.from_quat(self.quaternion)
        return Pose(self.position + rotation.apply(other.position),
                    (rotation * Rotation.from_quat(other.quaternion)).as_quat())

    def inverse(self) -> "Pose":
        rotation = Rotation.from_quat(self.quaternion).inv()
        return Pose(-rotation.apply(self.position), rotation.as_quat())

    def translated(self, offset: ArrayLike) -> "Pose":
        """The same orientation, moved by ``offset`` (3,) in the parent frame."""
        return Pose(self.position + np.asarray(offset, dtype=float), self.quaternion)

    def as_list(self) -> list[float]:
        """``[x, y, z, qx, qy, qz, qw]``."""
        return [*map(float, self.position), *map(float, self.quaternion)]


def mj_quat(quaternion_xyzw: ArrayLike) -> NDArray:
    """ROS ``(x, y, z, w)`` to MuJoCo ``(w, x, y, z)``."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def ros_quat(quaternion_wxyz: ArrayLike) -> NDArray:
    """MuJoCo ``(w, x, y, z)`` to ROS ``(x, y, z, w)``."""
    q = np.asarray(quaternion_wxyz, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def min_jerk(s: float) -> float:
    """Minimum-jerk rest-to-rest profile at normalised time ``s``: 0 before 0, 1 after 1."""
    s = min(max(float(s), 0.0), 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


def interpolate(start: Pose, end: Pose, s: float) -> Pose:
    """The pose a fraction ``s`` in [0, 1] of the way: linear in position, slerp in rotation."""
    s = min(max(float(s), 0.0), 1.0)
    rotation = Slerp([0.0, 1.0], Rotation.from_quat([start.quaternion, end.quaternion]))(s)
    return Pose(start.position + s * (end.position - start.position), rotation.as_quat())
