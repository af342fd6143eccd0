"""Rigid poses and unit quaternions (x, y, z, w, as in ROS messages)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from kp_promp import quaternion as quat
from kp_promp.validation import finite_array

__all__ = ["Pose", "PoseFilter", "QUATERNION_NORM_TOLERANCE", "interpolate", "unit_quaternion"]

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


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform: ``position`` (3,) and unit quaternion ``orientation`` (4,).

    As a frame's pose in a parent frame, it maps coordinates in the frame to the parent:
    ``p_parent = R p_frame + position``. The constructor only converts to float arrays;
    :meth:`create` also validates (finite, unit quaternion) and is what reads input.
    """

    position: NDArray
    orientation: NDArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        object.__setattr__(self, "orientation", np.asarray(self.orientation, dtype=float).reshape(4))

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
    def from_xyz_yaw(cls, x: float, y: float, z: float, yaw: float) -> Pose:
        """At ``(x, y, z)``, turned by ``yaw`` (rad) about the vertical axis."""
        return cls(np.array([x, y, z], dtype=float), np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]))

    @classmethod
    def from_dict(cls, document: dict, name: str = "pose") -> Pose:
        """From ``{"position": [x, y, z], "orientation": [x, y, z, w]}``."""
        return cls.create(document["position"], document["orientation"], name)

    def to_dict(self) -> dict:
        return {"position": self.position.tolist(), "orientation": self.orientation.tolist()}

    def as_list(self) -> list[float]:
        """``[x, y, z, qx, qy, qz, qw]``."""
        return [*map(float, self.position), *map(float, self.orientation)]

    @cached_property
    def rotation(self) -> NDArray:
        """Rotation matrix (3, 3), computed once per pose."""
        return quat.to_matrix(self.orientation)

    def yaw(self) -> float:
        """Heading of the frame's x axis in the horizontal plane (rad)."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))

    def inverse(self) -> Pose:
        inverse = quat.conjugate(self.orientation)
        return Pose(-quat.rotate(inverse, self.position), inverse)

    def compose(self, other: Pose) -> Pose:
        """``self * other``: ``other`` expressed in this pose's parent frame."""
        return Pose(quat.rotate(self.orientation, other.position) + self.position,
                    quat.multiply(self.orientation, other.orientation))

    __mul__ = compose

    def translated(self, offset: ArrayLike) -> Pose:
        """The same orientation, moved by ``offset`` (3,) in the parent frame."""
        return Pose(self.position + np.asarray(offset, dtype=float), self.orientation)

    def apply(self, points: ArrayLike) -> NDArray:
        """Map points (..., 3) from this frame to the parent frame."""
        p = np.asarray(points, dtype=float)
        return p @ self.rotation.T + self.position


def interpolate(start: Pose, end: Pose, s: float) -> Pose:
    """The pose a fraction ``s`` in [0, 1] of the way: linear in position, slerp in rotation."""
    s = min(max(float(s), 0.0), 1.0)
    turn = quat.exp(s * quat.relative_rotvec(start.orientation, end.orientation))
    return Pose(start.position + s * (end.position - start.position), quat.multiply(turn, start.orientation))


class PoseFilter:
    """First-order low-pass filter of a pose stream (a camera's estimates of an object).

    ``x <- x + alpha (z - x)`` with ``alpha = 1 - exp(-dt / time_constant)``: linear in the
    position, along the shortest rotation in the orientation. A ``time_constant`` of 0
    passes the poses through. A repeated stamp is ignored; a stamp earlier than the last
    one (time went back: a bag restarted) restarts the filter.
    """

    def __init__(self, time_constant: float):
        if not (np.isfinite(time_constant) and time_constant >= 0.0):
            raise ValueError(f"time_constant: must be >= 0 s, got {time_constant!r}")
        self.time_constant = float(time_constant)
        self.pose: Pose | None = None
        self.stamp = -np.inf

    def update(self, pose: Pose, stamp: float) -> Pose:
        """Filter a new sample taken at ``stamp`` (s); returns the filtered pose."""
        if self.pose is None or self.time_constant == 0.0 or stamp < self.stamp:
            return self.restart(pose, stamp)
        if stamp > self.stamp:
            alpha = 1.0 - np.exp(-(stamp - self.stamp) / self.time_constant)
            self.pose, self.stamp = interpolate(self.pose, pose, alpha), stamp
        return self.pose

    def restart(self, pose: Pose, stamp: float) -> Pose:
        """Forget the history: the filter starts again from ``pose`` taken at ``stamp`` (s)."""
        self.pose, self.stamp = pose, stamp
        return pose
