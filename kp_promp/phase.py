"""Phase slowing: the skill's phase waits while the arm is off the learned distribution (an extension).

Not in the paper. The skill's phase ``tau`` runs with the clock, so a shove that holds the
arm back leaves it behind a reference that keeps going (for a peg: pressed onto the block
beside the hole while the reference descends). This is the *phase stopping* of dynamic
movement primitives (Ijspeert, Nakanishi, Hoffmann, Pastor, Schaal, "Dynamical movement
primitives: learning attractor models for motor behaviors", Neural Computation 25(2), 2013,
section 3.3) carried over to the ProMP reference: the phase advances at a rate
``r = dtau / dt`` in ``(0, 1]`` that falls with the distance of the measured TCP position
``y`` from the reference's distribution,

    d^2 = (y - Phi mu_w)^T (Phi Sigma_w Phi^T + Sigma_y)^-1 (y - Phi mu_w)      (Mahalanobis)
    r*  = 1 / (1 + (d / d_0)^2),

``Sigma_y`` the expected tracking error of eq. 8 (so that the ordinary tracking error
where the demonstrations agree, with ``Phi Sigma_w Phi^T`` near zero, does not count as
off the distribution). ``r*`` is low-passed with the time constant ``T``,
``r <- r + (1 - exp(-dt / T)) (r* - r)``: ``r`` is continuous and ``|dr/dt| <= 1 / T``.
On the mean ``d = 0``, ``r* = 1``, and ``r`` returns to 1 when the arm is back.

The reference follows the phase by the chain rule (:func:`scale_rows`):

    x(t) = x(tau),  xd = x'(tau) r,  xdd = x''(tau) r^2 + x'(tau) dr/dt,

so its position and velocity stay continuous when the rate changes (its acceleration
jumps by at most ``|x'| / T``), and ``tau`` never goes backwards (``r > 0``).

Interaction with the timing's limits (eq. 3): a slower phase only lowers the reference's
velocity (``|x'(tau) r| <= |x'(tau)|``) and scales the planned acceleration by ``r^2 <= 1``;
the only addition is ``x'(tau) dr/dt``, at most ``v_max / T`` while the rate changes (with
``T`` = 0.1 s and the study's ``v_max`` = 0.15 m/s: 1.5 m/s^2). The joint limits are kept
by :func:`kp_promp.safety.joint_acceleration_bounds` in any case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kp_promp.linalg import solve_spd

__all__ = ["PhaseRate", "mahalanobis", "scale_rows", "target_rate"]


def mahalanobis(offset: NDArray, covariance: NDArray) -> float:
    """``sqrt(e^T C^-1 e)`` for the offset ``e`` (d,) and the covariance ``C`` (d, d)."""
    offset = np.asarray(offset, dtype=float)
    return float(math.sqrt(max(float(offset @ solve_spd(covariance, offset)), 0.0)))


def target_rate(distance: float, scale: float) -> float:
    """``r* = 1 / (1 + (d / d_0)^2)`` in ``(0, 1]`` for the distance ``d`` and the scale ``d_0`` > 0."""
    return 1.0 / (1.0 + (distance / scale) ** 2)


def scale_rows(rows: NDArray, rate: float, rate_derivative: float) -> NDArray:
    """Basis rows in the phase (3, B) as rows in time: the chain rule of the module docstring."""
    scaled = np.array(rows, dtype=float)
    scaled[1] = rows[1] * rate
    scaled[2] = rows[2] * rate**2 + rows[1] * rate_derivative
    return scaled


@dataclass
class PhaseRate:
    """The filtered phase rate ``r`` (module docstring); ``scale`` ``d_0``, ``time_constant`` ``T`` (s).

    :meth:`update` takes the distance of this cycle and returns ``(r, dr/dt)`` to use now.
    """

    scale: float
    time_constant: float
    rate: float = 1.0

    def __post_init__(self):
        if not (self.scale > 0.0 and math.isfinite(self.scale)):
            raise ValueError(f"phase slowing: the distance scale must be positive and finite, got {self.scale}")
        if not (self.time_constant > 0.0 and math.isfinite(self.time_constant)):
            raise ValueError(f"phase slowing: the time constant must be positive and finite, got {self.time_constant}")

    def update(self, distance: float, dt: float) -> tuple[float, float]:
        """Move ``r`` towards ``r*(distance)`` over ``dt`` s; the new ``r`` and its rate of change (1/s)."""
        previous = self.rate
        self.rate += (1.0 - math.exp(-dt / self.time_constant)) * (target_rate(distance, self.scale) - previous)
        return self.rate, (self.rate - previous) / dt
