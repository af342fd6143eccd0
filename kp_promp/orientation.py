"""Key orientations (paper section IV-B): means, log-map covariances, fusion, eq. 10.

Quaternions are x, y, z, w (ROS, scipy). Orientation deviations live in the tangent
space at the mean, expressed in the base frame's axes (a "world" perturbation):
``q = Exp(r) mu``, ``r = Log(q mu^-1)`` as a rotation vector. Rotation vectors have an
angle in ``[0, pi]``, so a quaternion and its negative give the same deviation: the
statistics are sign-consistent by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from kp_promp import quaternion as quat
from kp_promp.linalg import solve_spd
from kp_promp.transforms import Pose

__all__ = ["OrientationGaussian", "angular_velocity_command", "fuse_orientations", "quaternion_mean"]


def _normalised(weights: ArrayLike | None, n: int) -> NDArray:
    """Sample weights (n,) summing to one; equal ones by default."""
    return np.full(n, 1.0 / n) if weights is None else np.asarray(weights, dtype=float) / np.sum(weights)


def quaternion_mean(quaternions: ArrayLike, weights: ArrayLike | None = None, iterations: int = 20) -> NDArray:
    """Mean orientation on SO(3): the Karcher mean, started from Markley's eigenvector.

    Markley's method (principal eigenvector of ``sum w q q^T``) ignores signs; the
    Karcher iterations ``mu <- Exp(mean_k Log(q_k mu^-1)) mu`` then give the point where
    the weighted mean deviation is zero. Returns a unit quaternion with w >= 0.
    """
    q = np.asarray(quaternions, dtype=float)
    w = _normalised(weights, len(q))
    _, eigenvectors = np.linalg.eigh((w[:, None] * q).T @ q)
    mean = eigenvectors[:, -1]
    for _ in range(iterations):
        step = w @ quat.relative_rotvec(mean, q)
        mean = quat.multiply(quat.exp(step), mean)
        if np.linalg.norm(step) < 1e-14:
            break
    return quat.canonical(mean / np.linalg.norm(mean))


@dataclass(frozen=True)
class OrientationGaussian:
    """A Gaussian on SO(3): ``mean`` quaternion (4,) and tangent ``covariance`` (3, 3).

    :meth:`rotated` also takes a stack of K Gaussians, ``mean`` (K, 4) and ``covariance`` (K, 3, 3).
    """

    mean: NDArray
    covariance: NDArray

    @classmethod
    def fit(cls, quaternions: ArrayLike, prior_std: float, strength: float,
            weights: ArrayLike | None = None) -> OrientationGaussian:
        """Mean and covariance of the log-map deviations, plus ``strength * prior_std^2 I``."""
        q = np.asarray(quaternions, dtype=float)
        w = _normalised(weights, len(q))
        mean = quaternion_mean(q, w)
        r = quat.relative_rotvec(mean, q)
        return cls(mean, (w[:, None] * r).T @ r + strength * prior_std**2 * np.eye(3))

    def rotated(self, frame: Pose) -> OrientationGaussian:
        """Given in a frame with pose ``frame``, expressed in that frame's parent (section IV-B).

        ``q' = q_frame q`` and, as the deviations are in the frame's axes, ``Sigma' = R
        Sigma R^T``. The sign of ``q'`` is left as it comes (``q'`` and ``-q'`` are the same
        rotation, and every use of the mean goes through the log map).
        """
        r = frame.rotation
        return OrientationGaussian(quat.multiply(frame.orientation, self.mean), r @ self.covariance @ r.T)


def _skew(v: NDArray) -> NDArray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def inverse_right_jacobian(phi: NDArray) -> NDArray:
    """``J_r^-1(phi)`` of SO(3), (..., 3, 3): ``Log(Exp(phi) Exp(d)) ~ phi + J_r^-1(phi) d``.

    ``J_r^-1 = I + [phi]/2 + (1/theta^2 - (1 + cos theta) / (2 theta sin theta)) [phi]^2``;
    the coefficient tends to 1/12 for small angles.
    """
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    coefficient = np.where(small, 1.0 / 12.0,
                           1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(np.where(small, 1.0, safe))))
    k = _skew(phi)
    return np.eye(3) + 0.5 * k + coefficient[..., None, None] * (k @ k)


def fuse_orientations(means: NDArray, covariances: NDArray, iterations: int = 10,
                      initial: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """Products of Gaussians on SO(3), by Gauss-Newton in the tangent space, batched.

    ``means`` (K, F, 4) and ``covariances`` (K, F, 3, 3) hold F factors for each of K
    variables. The fused mean minimises ``sum_i e_i^T Sigma_i^-1 e_i`` with
    ``e_i = Log(mu_i mu^-1)``; with the exact Jacobian of ``e_i`` under ``mu <- Exp(d) mu``,
    ``-J_r^-1(e_i)``, Gauss-Newton converges quadratically from the most certain factor.
    The fused covariance is the inverse Gauss-Newton Hessian at the mean, which is
    ``(sum_i Sigma_i^-1)^-1`` (eq. 6) when the factors agree. ``initial`` (K, 4) warm-starts
    the iterations (e.g. from the previous fusion when an object moved a little).
    """
    precisions = np.linalg.inv(covariances)
    if initial is None:
        best = np.argmin(np.trace(covariances, axis1=2, axis2=3), axis=1)
        mean = means[np.arange(means.shape[0]), best]
    else:
        mean = np.asarray(initial, dtype=float)
    for _ in range(iterations):
        errors = quat.relative_rotvec(mean[:, None], means)  # (K, F, 3)
        jac = inverse_right_jacobian(errors)
        weighted = np.swapaxes(jac, -1, -2) @ precisions  # J^T P, (K, F, 3, 3)
        hessian = (weighted @ jac).sum(axis=1)
        step = np.linalg.solve(hessian, (weighted @ errors[..., None]).sum(axis=1))[..., 0]
        mean = quat.multiply(quat.exp(step), mean)
        mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
        if np.max(np.abs(step)) < 1e-6:  # rad; converging quadratically, what is left is ~step^2
            break
    # the Hessian of the last linearisation, within one (converged) step of the mean
    covariance = np.linalg.inv(hessian)
    return quat.canonical(mean), 0.5 * (covariance + np.swapaxes(covariance, 1, 2))


def angular_velocity_command(q: ArrayLike, target: OrientationGaussian, gain: NDArray, error_covariance: NDArray,
                             max_angular_velocity: float) -> NDArray:
    """Desired angular velocity of eq. 10, clipped in norm (section IV-B).

    ``Delta theta = Log_q(mu_q)``; with ``Delta theta ~ N(Delta theta_d, Sigma_theta)`` and
    ``Delta theta_d ~ N(0, Sigma_theta_d)``, the conditional mean of
    ``omega_d = K_ori (Delta theta - Delta theta_d)`` is
    ``K_ori (Sigma_theta^-1 + Sigma_theta_d^-1)^-1 Sigma_theta_d^-1 Delta theta``, computed
    as ``K_ori Sigma_theta (Sigma_theta + Sigma_theta_d)^-1 Delta theta`` (the same matrix).
    """
    delta = quat.relative_rotvec(q, target.mean)
    omega = gain @ (error_covariance @ solve_spd(error_covariance + target.covariance, delta))
    norm = np.linalg.norm(omega)
    return omega if norm <= max_angular_velocity else omega * (max_angular_velocity / norm)
