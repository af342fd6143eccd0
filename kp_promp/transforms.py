"""Rigid poses and unit quaternions (x, y, z, w, as in ROS messages)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from kp_promp import quaternion as quat
from kp_promp.validation import finite_array

__all__ = ["Pose", "QUATERNION_NORM_TOLERANCE", "unit_quaternion"]

#: A quaternion whose norm is further than this from 1 is refused, not normalised.
QUATERNION_NORM_TOLERANCE = 1e-3


def unit_quaternion(value: ArrayLike, name: str = "orientation") -> NDArray:
    """A finite (4,) quaternion with norm 1 +/- 1e-3, normalised.

    One already unit to rounding is returned unchanged, so documents round-trip exactly.
    """
    q = finite_array(value, name, shape=(4,))
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"{name}: not a unit quaternion (norm {norm:.6g}; expected x, y, z, w with norm 1)")
    return q if abs(norm - 1.0) <= 1e-12 else q / norm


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
        return cls(np.asarray(position, dtype=float).copy(), quat.from_matrix(rotation))

    @classmethod
    def from_dict(cls, document: dict, name: str = "pose") -> Pose:
        """From ``{"position": [x, y, z], "orientation": [x, y, z, w]}``."""
        return cls.create(document["position"], document["orientation"], name)

    def to_dict(self) -> dict:
        return {"position": self.position.tolist(), "orientation": self.orientation.tolist()}

    @cached_property
    def rotation(self) -> NDArray:
        """Rotation matrix (3, 3), computed once per pose."""
        return quat.to_matrix(self.orientation)

    def inverse(self) -> Pose:
        inverse = quat.conjugate(self.orientation)
        return Pose(-quat.rotate(inverse, self.position), inverse)

    def compose(self, other: Pose) -> Pose:
        """``self * other``: ``other`` expressed in this pose's parent frame."""
        return Pose(quat.rotate(self.orientation, other.position) + self.position,
                    quat.multiply(self.orientation, other.orientation))

    def apply(self, points: ArrayLike) -> NDArray:
        """Map points (..., 3) from this frame to the parent frame."""
        p = np.asarray(points, dtype=float)
        return p @ self.rotation.T + self.position
