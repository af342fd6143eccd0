"""Safety of joint commands, always on: joint position, velocity, torque and torque-rate limits.

Two layers:

* :func:`joint_acceleration_bounds` bounds the commanded joint accelerations so that
  every joint can still brake (at ``brake_acceleration``) before its position limit
  minus a margin, and never exceeds a fraction of its velocity limit after one step;
  near a limit this acts as damping towards it.
* :class:`TorqueGuard` refuses non-finite input and joint states no Panda can be in (no
  command at all, with a reason), saturates torques at the Panda's limits and limits their
  rate of change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from kp_promp.robot import PandaLimits

__all__ = ["JOINT_BOUND_PARAMETERS", "STATE_POSITION_MARGIN", "STATE_VELOCITY_FACTOR", "TorqueGuard",
           "joint_acceleration_bounds"]

# A reading beyond the joint range by more than this (rad), or faster than this multiple of the
# velocity limits, is not a state of the arm: a broken sensor, a wrong joint order, degrees.
STATE_POSITION_MARGIN = 0.1
STATE_VELOCITY_FACTOR = 2.0
#: The defaults of :func:`joint_acceleration_bounds`: margin (rad), brake acceleration (rad/s^2), velocity fraction.
JOINT_BOUND_PARAMETERS = (0.05, 5.0, 0.9)


def joint_acceleration_bounds(q: NDArray, dq: NDArray, dt: float, limits: PandaLimits,
                              margin: float = JOINT_BOUND_PARAMETERS[0],
                              brake_acceleration: float = JOINT_BOUND_PARAMETERS[1],
                              velocity_fraction: float = JOINT_BOUND_PARAMETERS[2]) -> tuple[NDArray, NDArray]:
    """Lower and upper bounds (7,) on joint accelerations for the next step of ``dt``.

    The velocity towards a limit may not exceed ``sqrt(2 a_brake d)``, with ``d`` the
    distance to the limit minus ``margin``, nor ``velocity_fraction`` of the velocity
    limit; the bounds are the accelerations that reach those velocities in one step.
    Inside the margin the allowed velocity towards the limit is zero, so the joint is
    pushed back out.
    """
    room_up = np.maximum(limits.position_upper - margin - q, 0.0)
    room_down = np.maximum(q - (limits.position_lower + margin), 0.0)
    v_cap = velocity_fraction * limits.velocity
    v_up = np.minimum(np.sqrt(2.0 * brake_acceleration * room_up), v_cap)
    v_down = np.minimum(np.sqrt(2.0 * brake_acceleration * room_down), v_cap)
    return (-v_down - dq) / dt, (v_up - dq) / dt


@dataclass
class TorqueGuard:
    """Saturates and rate-limits torques; refuses to command from non-finite numbers."""

    limits: PandaLimits
    dt: float = 0.001
    previous: NDArray | None = None

    def reset(self, torque: NDArray | None = None) -> None:
        """Forget the previous command (the next one is rate-limited from ``torque``)."""
        self.previous = None if torque is None else np.asarray(torque, dtype=float).copy()

    def check_inputs(self, **arrays: NDArray) -> str | None:
        """The reason to command nothing, or None when every input is finite."""
        for name, value in arrays.items():
            if value is None or not np.all(np.isfinite(value)):
                return f"non-finite {name}"
        return None

    @cached_property
    def _plausible(self) -> tuple[NDArray, NDArray, NDArray]:
        """Lower and upper joint positions and the speed (7,) a joint state may have."""
        limits = self.limits
        return (limits.position_lower - STATE_POSITION_MARGIN, limits.position_upper + STATE_POSITION_MARGIN,
                STATE_VELOCITY_FACTOR * limits.velocity)

    @cached_property
    def _saturation(self) -> tuple[NDArray, NDArray, float, NDArray]:
        """Lower and upper torques (7,), the largest change per cycle (Nm) and the zero torque of :meth:`apply`."""
        return -self.limits.torque, self.limits.torque, self.limits.torque_rate * self.dt, \
            np.zeros_like(self.limits.torque)

    def check_state(self, q: NDArray, dq: NDArray, dt: float) -> str | None:
        """The reason not to command from this joint state (7,), (7,), or None."""
        lower, upper, speed = self._plausible
        # one pass for the 1 kHz loop: comparisons with NaN are false, so this also refuses them
        # (the arrays' .all(): np.all costs twice as much on (7,) arrays)
        if (lower <= q).all() and (q <= upper).all() and (np.abs(dq) <= speed).all() and math.isfinite(dt):
            return None
        reason = self.check_inputs(q=q, dq=dq, dt=dt)
        if reason is not None:
            return reason
        if np.any(q < lower) or np.any(q > upper):
            return "joint positions outside the Panda's range (radians expected)"
        return f"joint velocities beyond {STATE_VELOCITY_FACTOR:g} times the Panda's limits"

    def apply(self, torque: NDArray) -> tuple[NDArray | None, str | None]:
        """Saturated, rate-limited torque (7,), or ``(None, reason)`` when non-finite.

        The first command is rate-limited from zero, the torque of a robot that only
        compensates gravity.
        """
        if not np.isfinite(torque).all():
            return None, "non-finite torque computed"
        lower, upper, step, zero = self._saturation
        previous = zero if self.previous is None else self.previous
        # np.minimum/np.maximum: np.clip costs several times more on (7,) arrays in the 1 kHz loop
        saturated = np.minimum(np.maximum(torque, lower), upper)
        limited = np.minimum(np.maximum(saturated, previous - step), previous + step)
        self.previous = limited
        return limited.copy(), None
