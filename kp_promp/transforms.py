"""Rigid poses and unit quaternions (x, y, z, w, as in ROS messages).

Rotations are delegated to :class:`scipy.spatial.transform.Rotation`, whose quaternion
convention is also scalar-last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from kp_promp.validation import finite_array

__all__ = ["Pose", "QUATERNION_NORM_TOLERANCE", "unit_quaternion"]

#: A quaternion whose norm is further than this from 1 is refused, not normalised.
QUATERNION_NORM_TOLERANCE = 1e-3


def unit_quaternion(value: ArrayLike, name: str = "orientation") -> NDArray:
    """A finite (4,) quaternion with norm 1 +/- 1e-3, normalised exactly."""
    q = finite_array(value, name, shape=(4,))
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"{name}: not a unit quaternion (norm {norm:.6g}; expected x, y, z, w with norm 1)")
    return q / norm


@dataclass(frozen=True)
class Pose:
    """A rigid transform: ``position`` (3,) and unit quaternion ``orientation`` (4,).

    As a frame's pose in a parent frame, it maps coordinates in the frame to the parent:
    ``p_parent = R p_frame + position``.
    """

    position: NDArray
    orientation: NDArray

    @classmethod
    def create(cls, position: ArrayLike, orientation: ArrayLike = (0.0, 0.0, 0.0, 1.0), name: str = "pose") -> Pose:
        """Validated pose (finite position, unit quaternion)."""
        return cls(finite_array(position, f"{name}.position", shape=(3,)),
                   unit_quaternion(orientation, f"{name}.orientation"))

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))

    @classmethod
    def from_rotation(cls, position: ArrayLike, rotation: NDArray) -> Pose:
        """From a position and a (3, 3) rotation matrix."""
        return cls(np.asarray(position, dtype=float).copy(), Rotation.from_matrix(rotation).as_quat())

    @classmethod
    def from_dict(cls, document: dict, name: str = "pose") -> Pose:
        """From ``{"position": [x, y, z], "orientation": [x, y, z, w]}``."""
        return cls.create(document["position"], document["orientation"], name)

    def to_dict(self) -> dict:
        return {"position": self.position.tolist(), "orientation": self.orientation.tolist()}

    @property
    def rotation(self) -> NDArray:
        """Rotation matrix (3, 3)."""
        return Rotation.from_quat(self.orientation).as_matrix()

    def inverse(self) -> Pose:
        r = Rotation.from_quat(self.orientation).inv()
        return Pose(-r.apply(self.position), r.as_quat())

    def compose(self, other: Pose) -> Pose:
        """``self * other``: ``other`` expressed in this pose's parent frame."""
        r = Rotation.from_quat(self.orientation)
        return Pose(r.apply(other.position) + self.position, (r * Rotation.from_quat(other.orientation)).as_quat())

    def apply(self, points: ArrayLike) -> NDArray:
        """Map points (..., 3) from this frame to the parent frame."""
        p = np.asarray(points, dtype=float)
        return p @ self.rotation.T + self.position
