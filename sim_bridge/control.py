"""A simple reference controller for tests, benchmarks and renders (not the product controller).

Joint impedance around an inverse-kinematics solution of a Cartesian pose, with the
stiffness of Franka's ``joint_impedance_example_controller`` and a damping a little below
critical for the sim's joint inertias; Cartesian motions are straight lines with a
minimum-jerk speed profile. Gravity is excluded from the torques, as the sim (like the
real robot) compensates it; a held object's weight is not, so the arm sags by a few mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from kp_promp.robot import PandaModel, panda_limits
from kp_promp.transforms import Pose, interpolate
from sim_bridge.geometry import MIN_JERK_PEAK, min_jerk

__all__ = ["JointImpedanceIK", "LinearMotion", "solve_ik"]

#: Joint stiffness (Nm/rad) and damping (Nm s/rad).
STIFFNESS = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
DAMPING = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])
#: Largest joint change (rad) of one IK iteration: small steps keep far targets from diverging.
MAX_IK_STEP = 0.2


@lru_cache(maxsize=1)
def _joint_limits() -> tuple[NDArray, NDArray]:
    limits = panda_limits()
    return limits.position_lower, limits.position_upper


def _pose_error(model: PandaModel, q: NDArray, position: NDArray, rotation: NDArray) -> tuple[NDArray, NDArray]:
    current_position, current_rotation, jacobian, _ = model.kinematics(q, np.zeros(model.nq))
    rotation_error = pin.log3(rotation @ current_rotation.T)
    return np.concatenate([position - current_position, rotation_error]), jacobian


def solve_ik(model: PandaModel, target: Pose, q0: ArrayLike, iterations: int = 200, tolerance: float = 1e-7,
             damping: float = 1e-6, posture_gain: float = 0.0, posture: ArrayLike | None = None) -> NDArray:
    """Joint positions (7,) that put the end effector at ``target``, from ``q0`` (7,).

    Damped least squares (Levenberg-Marquardt) on the 6-D pose error, within the joint
    limits. With ``posture_gain`` > 0, one null-space step first moves ``q0`` towards
    ``posture`` (7,), which keeps the redundant joint from drifting over many calls.
    Raises ``RuntimeError`` if the residual stays above 1e-4 (m or rad).
    """
    lower, upper = _joint_limits()
    q = np.clip(np.asarray(q0, dtype=float).copy(), lower, upper)
    position, rotation = target.position, target.rotation
    if posture_gain > 0.0 and posture is not None:
        _, jacobian = _pose_error(model, q, position, rotation)
        null = np.eye(model.nq) - np.linalg.pinv(jacobian) @ jacobian
        q = np.clip(q + posture_gain * null @ (np.asarray(posture, dtype=float) - q), lower, upper)
    for _ in range(iterations):
        error, jacobian = _pose_error(model, q, position, rotation)
        if error @ error < tolerance ** 2:
            break
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping * np.eye(6), error)
        q = np.clip(q + step * min(1.0, MAX_IK_STEP / np.abs(step).max()), lower, upper)
    else:
        error, _ = _pose_error(model, q, position, rotation)
    if np.linalg.norm(error) > 1e-4:
        raise RuntimeError(f"inverse kinematics did not converge to {target} (residual {np.linalg.norm(error):.2e})")
    return q


@dataclass(frozen=True, eq=False)
class LinearMotion:
    """A straight line from ``start`` to ``end`` with a minimum-jerk profile of peak ``speed`` (m/s).

    The orientation is interpolated by slerp with the same profile. ``duration`` is at
    least ``min_duration`` (s), so pure rotations take time too.
    """

    start: Pose
    end: Pose
    speed: float = 0.15
    min_duration: float = 0.5

    @property
    def duration(self) -> float:
        distance = float(np.linalg.norm(self.end.position - self.start.position))
        return max(MIN_JERK_PEAK * distance / self.speed, self.min_duration)

    def pose(self, t: float) -> Pose:
        return interpolate(self.start, self.end, min_jerk(t / self.duration))


class JointImpedanceIK:
    """Torques (7,) that pull the arm to the IK solution of a target pose.

    ``torque(q, dq, target)`` solves the IK warm-started at the previous solution, and
    returns ``K (q_ref - q) + D (dq_ref - dq)`` with ``dq_ref`` the change of ``q_ref``
    over ``period``. Arrays are the 7 arm joints.
    """

    def __init__(self, q_start: ArrayLike, period: float = 0.001, stiffness: ArrayLike = STIFFNESS,
                 damping: ArrayLike = DAMPING, model: PandaModel | None = None):
        self.model = model or PandaModel()
        self.period = float(period)
        self.stiffness = np.asarray(stiffness, dtype=float)
        self.damping = np.asarray(damping, dtype=float)
        self.q_ref = np.asarray(q_start, dtype=float).copy()
        self._posture = self.q_ref.copy()

    def reference(self, target: Pose) -> tuple[NDArray, NDArray]:
        """New joint reference (7,) and its velocity (7,) for ``target``."""
        q_ref = solve_ik(self.model, target, self.q_ref, posture_gain=0.01, posture=self._posture)
        dq_ref = (q_ref - self.q_ref) / self.period
        self.q_ref = q_ref
        return q_ref, dq_ref

    def torque(self, q: ArrayLike, dq: ArrayLike, target: Pose) -> NDArray:
        q_ref, dq_ref = self.reference(target)
        return self.stiffness * (q_ref - np.asarray(q)) + self.damping * (dq_ref - np.asarray(dq))
