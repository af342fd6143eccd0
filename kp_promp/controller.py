"""The probabilistic adaptive controller in task space (paper eq. 7-9, NOTES.md).

Every cycle the weight Gaussian ``N(mu_w, Sigma_w)`` (base frame, already fused over
the frames and conditioned on the context) is conditioned on the measured position
``y`` and velocity ``yd`` of the end effector:

    Sigma_w|x = (Sigma_w^-1 + Phi^T Sigma_y^-1 Phi + Phid^T Sigma_yd^-1 Phid)^-1
    mu_w|x    = mu_w + Sigma_w|x (Phi^T Sigma_y^-1 (y - Phi mu_w) + Phid^T Sigma_yd^-1 (yd - Phid mu_w))

computed in the equivalent Kalman form (a 6 x 6 solve instead of a 21 x 21 inverse).
The tracking law ``a = -K (y - Phi w) - D (yd - Phid w) + Phidd w`` (eq. 7) is linear
in ``w``, so its mean given the state is

    mu_a|x = (K Phi + D Phid + Phidd) mu_w|x - K y - D yd,

which equals eq. 8 with the time-varying gains of eq. 9:

    K~ = K - (K Phi + D Phid + Phidd) Sigma_w|x Phi^T Sigma_y^-1
    D~ = D - (K Phi + D Phid + Phidd) Sigma_w|x Phid^T Sigma_yd^-1.

Where the demonstrations agree (``Sigma_w`` small) ``K~ -> K``: stiff. Where they vary
the posterior follows the robot and ``K~ -> 0``: compliant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kp_promp.basis import OptimalBasis
from kp_promp.distribution import Gaussian

__all__ = ["TrackingCommand", "TrajectoryTracker"]


@dataclass(frozen=True)
class TrackingCommand:
    """One cycle of eq. 7-9: the mean acceleration and what it was made of."""

    acceleration: NDArray  # (d,) mu_a|x
    reference: NDArray  # (d,) Phi mu_w|x, the position the posterior expects now
    reference_velocity: NDArray  # (d,) Phid mu_w|x
    prior_reference: NDArray  # (d,) Phi mu_w, the learned mean without the state
    posterior: Gaussian  # w | x


class TrajectoryTracker:
    """Eq. 7-9 for a weight Gaussian and a basis.

    Parameters
    ----------
    basis : OptimalBasis
    stiffness, damping : ndarray (d, d)
        Design gains K and D of eq. 7 (1/s^2, 1/s).
    tracking_covariance, velocity_tracking_covariance : ndarray (d, d)
        ``Sigma_y`` and ``Sigma_yd``: the expected tracking errors.
    """

    def __init__(self, basis: OptimalBasis, stiffness: NDArray, damping: NDArray, tracking_covariance: NDArray,
                 velocity_tracking_covariance: NDArray):
        self.basis = basis
        self.stiffness, self.damping = np.asarray(stiffness, float), np.asarray(damping, float)
        self.noise = np.zeros((2 * basis.n_dof, 2 * basis.n_dof))
        d = basis.n_dof
        self.noise[:d, :d], self.noise[d:, d:] = tracking_covariance, velocity_tracking_covariance

    def basis_matrices(self, t: float, hold: bool = False) -> tuple[NDArray, NDArray, NDArray]:
        """``Phi``, ``Phid``, ``Phidd`` (each (d, (N+2) d)) at ``t``; zero derivatives to hold."""
        rows = self.basis.rows_at(t)
        if hold:
            rows[1:] = 0.0
        phi, phi_d, phi_dd = self.basis.expand(rows)
        return phi, phi_d, phi_dd

    def command(self, weights: Gaussian, t: float, y: NDArray, yd: NDArray, hold: bool = False) -> TrackingCommand:
        """Mean acceleration ``mu_a|x`` (eq. 8) at phase ``t`` for the state ``(y, yd)``.

        With ``hold`` the reference velocity and acceleration are zero (resting at a
        knot or after the end).
        """
        phi, phi_d, phi_dd = self.basis_matrices(t, hold)
        posterior = self.condition(weights, phi, phi_d, y, yd)
        gain_map = self.stiffness @ phi + self.damping @ phi_d + phi_dd
        acceleration = gain_map @ posterior.mean - self.stiffness @ y - self.damping @ yd
        return TrackingCommand(acceleration, phi @ posterior.mean, phi_d @ posterior.mean, phi @ weights.mean,
                               posterior)

    def condition(self, weights: Gaussian, phi: NDArray, phi_d: NDArray, y: NDArray, yd: NDArray,
                  noise: NDArray | None = None) -> Gaussian:
        """``w | x`` for the observation ``x = (y, yd)`` of ``(Phi w, Phid w)`` (Kalman form).

        ``noise`` (2d, 2d) replaces the tracking covariances ``(Sigma_y, Sigma_yd)``.
        """
        h = np.vstack([phi, phi_d])
        sigma_ht = weights.covariance @ h.T
        innovation = h @ sigma_ht + (self.noise if noise is None else noise)
        gain = np.linalg.solve(innovation, sigma_ht.T).T
        mean = weights.mean + gain @ (np.concatenate([y, yd]) - h @ weights.mean)
        covariance = weights.covariance - gain @ sigma_ht.T
        return Gaussian(mean, 0.5 * (covariance + covariance.T))

    def effective_gains(self, weights: Gaussian, t: float, hold: bool = False) -> tuple[NDArray, NDArray]:
        """``K~`` and ``D~`` of eq. 9 at phase ``t`` (they do not depend on the state)."""
        phi, phi_d, phi_dd = self.basis_matrices(t, hold)
        d = self.basis.n_dof
        zero = np.zeros(d)
        posterior = self.condition(weights, phi, phi_d, zero, zero)
        gain_map = self.stiffness @ phi + self.damping @ phi_d + phi_dd
        noise_y, noise_yd = self.noise[:d, :d], self.noise[d:, d:]
        k_eff = self.stiffness - gain_map @ posterior.covariance @ phi.T @ np.linalg.inv(noise_y)
        d_eff = self.damping - gain_map @ posterior.covariance @ phi_d.T @ np.linalg.inv(noise_yd)
        return k_eff, d_eff
