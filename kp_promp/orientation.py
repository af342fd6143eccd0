"""Key orientations (paper section IV-B): means, log-map covariances, fusion, eq. 10.

Quaternions are x, y, z, w (ROS, scipy). Orientation deviations live in the tangent
space at the mean, expressed in the base frame's axes (a "world" perturbation):
``q = Exp(r) mu``, ``r = Log(q mu^-1)`` as a rotation vector. Rotation vectors have an
angle in ``[0, pi]``, so a quaternion and its negative give the same deviation: the
statistics are sign-consistent by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = ["OrientationGaussian", "angular_velocity_command", "log_map", "orientation_product",
           "quaternion_mean"]


def log_map(q: ArrayLike, target: ArrayLike) -> NDArray:
    """``Log_q(target)``: the rotation vector (base axes) that turns ``q`` into ``target``.

    Shapes (..., 4) -> (..., 3); the shortest rotation (angle <= pi).
    """
    return (Rotation.from_quat(target) * Rotation.from_quat(q).inv()).as_rotvec()


def _canonical(q: NDArray) -> NDArray:
    """The representative with w >= 0."""
    return q * (1.0 if q[3] >= 0 else -1.0)


def quaternion_mean(quaternions: ArrayLike, weights: ArrayLike | None = None, iterations: int = 20) -> NDArray:
    """Mean orientation on SO(3): the Karcher mean, started from Markley's eigenvector.

    Markley's method (principal eigenvector of ``sum w q q^T``) ignores signs; the
    Karcher iterations ``mu <- Exp(mean_k Log(q_k mu^-1)) mu`` then give the point where
    the weighted mean deviation is zero. Returns a unit quaternion with w >= 0.
    """
    q = np.asarray(quaternions, dtype=float)
    w = np.full(len(q), 1.0 / len(q)) if weights is None else np.asarray(weights, dtype=float) / np.sum(weights)
    eigenvalues, eigenvectors = np.linalg.eigh((w[:, None] * q).T @ q)
    mean = Rotation.from_quat(eigenvectors[:, -1])
    for _ in range(iterations):
        step = w @ (Rotation.from_quat(q) * mean.inv()).as_rotvec()
        mean = Rotation.from_rotvec(step) * mean
        if np.linalg.norm(step) < 1e-14:
            break
    return _canonical(mean.as_quat())


@dataclass(frozen=True)
class OrientationGaussian:
    """A Gaussian on SO(3): ``mean`` quaternion (4,) and tangent ``covariance`` (3, 3)."""

    mean: NDArray
    covariance: NDArray

    @classmethod
    def fit(cls, quaternions: ArrayLike, prior_std: float, strength: float,
            weights: ArrayLike | None = None) -> OrientationGaussian:
        """Mean and covariance of the log-map deviations, plus ``strength * prior_std^2 I``."""
        q = np.asarray(quaternions, dtype=float)
        w = np.full(len(q), 1.0 / len(q)) if weights is None else np.asarray(weights, dtype=float) / np.sum(weights)
        mean = quaternion_mean(q, w)
        r = (Rotation.from_quat(q) * Rotation.from_quat(mean).inv()).as_rotvec()
        return cls(mean, (w[:, None] * r).T @ r + strength * prior_std**2 * np.eye(3))

    def rotated(self, rotation: ArrayLike) -> OrientationGaussian:
        """Expressed in a parent frame: ``q' = q_frame q``, ``Sigma' = R Sigma R^T``."""
        frame = Rotation.from_quat(rotation)
        r = frame.as_matrix()
        return OrientationGaussian(_canonical((frame * Rotation.from_quat(self.mean)).as_quat()),
                                   r @ self.covariance @ r.T)


def orientation_product(gaussians: Sequence[OrientationGaussian], iterations: int = 10) -> OrientationGaussian:
    """Product of Gaussians on SO(3), by Gauss-Newton in the tangent space at the estimate.

    The fused mean minimises ``sum_i Log(mu_i mu^-1)^T Sigma_i^-1 Log(mu_i mu^-1)``; the
    fused covariance is ``(sum_i Sigma_i^-1)^-1`` (the tangent-space analogue of eq. 6).
    """
    precisions = [np.linalg.inv(g.covariance) for g in gaussians]
    covariance = np.linalg.inv(sum(precisions))
    mean = Rotation.from_quat(gaussians[int(np.argmin([np.trace(g.covariance) for g in gaussians]))].mean)
    for _ in range(iterations):
        info = sum(p @ (Rotation.from_quat(g.mean) * mean.inv()).as_rotvec() for p, g in zip(precisions, gaussians))
        step = covariance @ info
        mean = Rotation.from_rotvec(step) * mean
        if np.linalg.norm(step) < 1e-14:
            break
    return OrientationGaussian(_canonical(mean.as_quat()), 0.5 * (covariance + covariance.T))


def angular_velocity_command(q: ArrayLike, target: OrientationGaussian, gain: NDArray, error_covariance: NDArray,
                             max_angular_velocity: float) -> NDArray:
    """Desired angular velocity of eq. 10, clipped in norm (section IV-B).

    ``Delta theta = Log_q(mu_q)``; with ``Delta theta ~ N(Delta theta_d, Sigma_theta)`` and
    ``Delta theta_d ~ N(0, Sigma_theta_d)``, the conditional mean of
    ``omega_d = K_ori (Delta theta - Delta theta_d)`` is
    ``K_ori (Sigma_theta^-1 + Sigma_theta_d^-1)^-1 Sigma_theta_d^-1 Delta theta``.
    """
    delta = log_map(q, target.mean)
    blend = np.linalg.solve(np.linalg.inv(error_covariance) + np.linalg.inv(target.covariance),
                            np.linalg.solve(target.covariance, delta))
    omega = gain @ blend
    norm = np.linalg.norm(omega)
    return omega if norm <= max_angular_velocity else omega * (max_angular_velocity / norm)
