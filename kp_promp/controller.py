"""The probabilistic adaptive controller in task space (paper eq. 7-9; docs/design.md, "The authors' controller").

Every cycle the weight Gaussian ``N(mu_w, Sigma_w)`` (base frame, already fused over
the frames and conditioned on the context) is conditioned on the measured position
``y`` and velocity ``yd`` of the end effector:

    Sigma_w|x = (Sigma_w^-1 + Phi^T Sigma_y^-1 Phi + Phid^T Sigma_yd^-1 Phid)^-1
    mu_w|x    = mu_w + Sigma_w|x (Phi^T Sigma_y^-1 (y - Phi mu_w) + Phid^T Sigma_yd^-1 (yd - Phid mu_w))

computed in the equivalent Kalman form (a 6 x 6 solve instead of a 21 x 21 inverse).
The tracking law ``a = -K (y - Phi w) - D (yd - Phid w) + Phidd w`` (eq. 7) is linear
in ``w``; its mean given the state is eq. 8,

    mu_a|x = -K~ (y - Phi mu_w) - D~ (yd - Phid mu_w) + Phidd mu_w,

with the time-varying gains of eq. 9,

    K~ = K - (K Phi + D Phid + Phidd) Sigma_w|x Phi^T Sigma_y^-1
    D~ = D - (K Phi + D Phid + Phidd) Sigma_w|x Phid^T Sigma_yd^-1,

which equals ``(K Phi + D Phid + Phidd) mu_w|x - K y - D yd``. Where the demonstrations
agree (``Sigma_w`` small) ``K~ -> K``: stiff. Where they vary ``K~ -> 0``: compliant.

Per cycle (:meth:`TrajectoryTracker.command`, the 1 kHz path) the posterior covariance
(``(N+2) d`` squared) is not formed: with ``H = [Phi; Phid]``, ``S = H Sigma_w H^T + Sigma_x``
and the block-diagonal ``Sigma_x = diag(Sigma_y, Sigma_yd)``, the posterior satisfies
``Sigma_w|x H^T = Sigma_w H^T S^-1 Sigma_x``, so that eq. 9 is

    [K~  D~] = [K  D] - (K Phi + D Phid + Phidd) Sigma_w H^T S^-1,

and ``H mu_w|x = H mu_w + H Sigma_w H^T S^-1 (x - H mu_w)``: one solve with ``S`` for both.

Bounded gains (an extension, for safety): where the variance is large the ``Phidd`` term
can give ``K~`` or ``D~`` negative eigenvalues, and then the loop is unstable (measured:
two demonstrations that put the drill in different boxes make the arm throw it). The
command therefore uses the symmetric parts of ``K~`` and ``D~`` with their eigenvalues
clipped to ``[k_min, k_max]`` (by default between a tenth and all of the design gains'),
which keeps the paper's stiff-where-they-agree, compliant-where-they-vary behaviour and
the reference acceleration on the mean, and never pushes the arm away from the mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kp_promp.basis import OptimalBasis
from kp_promp.distribution import Gaussian
from kp_promp.linalg import solve_spd, symmetric_eigh
from kp_promp.phase import scale_rows

__all__ = ["TrackingCommand", "TrajectoryTracker"]


@dataclass(frozen=True)
class TrackingCommand:
    """One cycle of eq. 7-9: the mean acceleration and what it was made of."""

    acceleration: NDArray  # (d,) mu_a|x
    reference: NDArray  # (d,) Phi mu_w|x, the position the posterior expects now
    reference_velocity: NDArray  # (d,) Phid mu_w|x
    prior_reference: NDArray  # (d,) Phi mu_w, the learned mean without the state


class TrajectoryTracker:
    """Eq. 7-9 for a weight Gaussian and a basis.

    Parameters
    ----------
    basis : OptimalBasis
    stiffness, damping : ndarray (d, d)
        Design gains K and D of eq. 7 (1/s^2, 1/s).
    tracking_covariance, velocity_tracking_covariance : ndarray (d, d)
        ``Sigma_y`` and ``Sigma_yd``: the expected tracking errors.
    min_gain_ratio : tuple of float
        Lower bounds of the eigenvalues of ``K~`` and ``D~`` as fractions of the smallest
        eigenvalue of K and D (see the module docstring); the upper bounds are the largest
        eigenvalues of K and D.
    """

    def __init__(self, basis: OptimalBasis, stiffness: NDArray, damping: NDArray, tracking_covariance: NDArray,
                 velocity_tracking_covariance: NDArray, min_gain_ratio: tuple[float, float] = (0.1, 0.3)):
        self.basis = basis
        self.stiffness, self.damping = np.asarray(stiffness, float), np.asarray(damping, float)
        self.noise = np.zeros((2 * basis.n_dof, 2 * basis.n_dof))
        d = basis.n_dof
        self.noise[:d, :d], self.noise[d:, d:] = tracking_covariance, velocity_tracking_covariance
        k_eig, d_eig = np.linalg.eigvalsh(self.stiffness), np.linalg.eigvalsh(self.damping)
        self.gain_bounds = ((min_gain_ratio[0] * k_eig[0], k_eig[-1]), (min_gain_ratio[1] * d_eig[0], d_eig[-1]))
        # constant per cycle: [K D] (d, 2d) and [K D I] (d, 3d)
        self._design = np.hstack([self.stiffness, self.damping])
        self._gain_rows = np.hstack([self.stiffness, self.damping, np.eye(d)])
        #: what :func:`kp_promp.kernels.cycle_accelerations` takes of the tracker: noise, [K D], [K D I], gain bounds
        self.kernel_constants = (np.ascontiguousarray(self.noise), self._design, self._gain_rows,
                                 np.array(self.gain_bounds, dtype=float))

    def basis_matrices(self, t: float, hold: bool = False, basis: OptimalBasis | None = None,
                       rate: tuple[float, float] | None = None) -> tuple[NDArray, NDArray, NDArray]:
        """``Phi``, ``Phid``, ``Phidd`` (each (d, (N+2) d)) at ``t``; zero derivatives to hold.

        ``basis`` replaces the tracker's own (e.g. a re-timed rest, :mod:`kp_promp.retiming`).
        ``rate`` ``(r, dr/dt)``: the phase ``t`` advances at ``r`` (phase slowing,
        :func:`kp_promp.phase.scale_rows`); None: with the clock.
        """
        phi, phi_d, phi_dd = self._expanded(t, hold, basis, rate)
        return phi, phi_d, phi_dd

    def rows(self, t: float, hold: bool = False, basis: OptimalBasis | None = None,
             rate: tuple[float, float] | None = None) -> NDArray:
        """The per-DoF rows (3, N+2) of :meth:`basis_matrices` (``Phi = rows[0] kron I_d``, ...)."""
        rows = (self.basis if basis is None else basis).rows_at(t)
        if rate is not None:
            rows = scale_rows(rows, *rate)
        if hold:
            rows[1:] = 0.0
        return rows

    def _expanded(self, t: float, hold: bool, basis: OptimalBasis | None, rate: tuple[float, float] | None
                  ) -> NDArray:
        """``Phi``, ``Phid``, ``Phidd`` of :meth:`basis_matrices` as one array (3, d, (N+2) d)."""
        return self.basis.expand(self.rows(t, hold, basis, rate))

    def command(self, weights: Gaussian, t: float, y: NDArray, yd: NDArray, hold: bool = False,
                basis: OptimalBasis | None = None, rate: tuple[float, float] | None = None) -> TrackingCommand:
        """Mean acceleration ``mu_a|x`` (eq. 8, bounded gains) at phase ``t`` for ``(y, yd)``.

        With ``hold`` the reference velocity and acceleration are zero (resting at a
        knot or after the end). ``weights`` are those of ``basis`` (default: the tracker's);
        ``rate`` that of the phase (see :meth:`basis_matrices`). The compiled cycle does the same
        in :func:`kp_promp.kernels.cycle_accelerations` (on :attr:`kernel_constants`).
        """
        d = self.basis.n_dof
        prior, reference, gains, innovation = self._eq9(weights, self._expanded(t, hold, basis, rate), y, yd)
        acceleration = prior[2 * d:] - _bounded(gains, self.gain_bounds) @ innovation
        return TrackingCommand(acceleration, reference[:d], reference[d:], prior[:d])

    def _eq9(self, weights: Gaussian, expanded: NDArray, y: NDArray, yd: NDArray
             ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Eq. 8-9 at the rows ``expanded`` (3, d, (N+2) d) in the per-cycle form of the module docstring.

        Returns the prior means ``(Phi, Phid, Phidd) mu_w`` (3d,), ``H mu_w|x`` (2d,),
        ``[K~ D~]`` (d, 2d) and the innovation ``x - H mu_w`` (2d,).
        """
        d = self.basis.n_dof
        full = expanded.reshape(3 * d, -1)
        prior = full @ weights.mean
        projected = full @ (weights.covariance @ full[:2 * d].T)  # (Phi, Phid, Phidd) Sigma_w H^T, (3d, 2d)
        innovation = np.concatenate([y, yd]) - prior[:2 * d]
        # S^-1 [x - H mu_w, ((K Phi + D Phid + Phidd) Sigma_w H^T)^T]: one solve, the right-hand sides as columns
        solved = solve_spd(projected[:2 * d] + self.noise, np.vstack([innovation, self._gain_rows @ projected]).T)
        reference = prior[:2 * d] + projected[:2 * d] @ solved[:, 0]
        return prior, reference, self._design - solved[:, 1:].T, innovation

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

    def effective_gains(self, weights: Gaussian, t: float, hold: bool = False,
                        bounded: bool = False) -> tuple[NDArray, NDArray]:
        """``K~`` and ``D~`` of eq. 9 at phase ``t`` (they do not depend on the state).

        With ``bounded`` as the command uses them (symmetric, eigenvalues clipped).
        """
        d = self.basis.n_dof
        zero = np.zeros(d)
        gains = self._eq9(weights, self._expanded(t, hold, None, None), zero, zero)[2]
        if bounded:
            gains = _bounded(gains, self.gain_bounds)
        return gains[:, :d], gains[:, d:]


def _bounded(gains: NDArray, bounds: tuple[tuple[float, float], tuple[float, float]]) -> NDArray:
    """``[K D]`` (d, 2d) as the command uses them: each symmetric, its eigenvalues clipped to its ``(low, high)``."""
    d = gains.shape[0]
    out = np.empty_like(gains)
    for i, (low, high) in enumerate(bounds):
        block = gains[:, i * d:(i + 1) * d]
        values, vectors = symmetric_eigh(0.5 * (block + block.T))
        out[:, i * d:(i + 1) * d] = (vectors * np.minimum(np.maximum(values, low), high)) @ vectors.T
    return out
