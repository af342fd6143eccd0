"""Gaussians and Gaussian mixtures over weights and context (paper eq. 4-6).

``Gaussian`` carries the operations the method needs: conditioning (``w | s``, eq. 5),
affine maps (a frame's weights into the base frame, eq. 6) and the product of
Gaussians (fusion of frames, eq. 6). ``fit_mixture`` learns eq. 4 from a handful of
demonstrations with a documented regulariser:

    Sigma_c = S_c + lambda * Sigma_0,    Sigma_0 = diag(prior_std^2)

where ``S_c`` is the (responsibility-weighted) maximum-likelihood covariance and
``prior_std`` has the units of each dimension (e.g. 5 mm for key positions). This is
diagonal loading with a physically scaled prior: with 4 demonstrations in 21+
dimensions ``S_c`` has rank 3, and the prior makes ``Sigma_c`` positive definite with
a condition number bounded by the ratio of the data's spread to the prior's. With
``lambda = 0`` the mean and covariance are exactly the sample mean and the MLE
covariance. For several components the EM of :class:`sklearn.mixture.GaussianMixture`
runs on the data scaled by ``prior_std``, where its ``reg_covar * I`` is exactly
``lambda * Sigma_0``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve

from kp_promp.validation import finite_array

__all__ = ["Gaussian", "Information", "Mixture", "fit_mixture", "gaussian_product", "responsibilities_of"]


def _symmetric(matrix: NDArray) -> NDArray:
    return 0.5 * (matrix + matrix.T)


@dataclass(frozen=True)
class Gaussian:
    """``N(mean, covariance)``; ``mean`` (D,), ``covariance`` (D, D)."""

    mean: NDArray
    covariance: NDArray

    @property
    def dim(self) -> int:
        return self.mean.size

    def marginal(self, index: ArrayLike) -> Gaussian:
        i = np.asarray(index)
        return Gaussian(self.mean[i], self.covariance[np.ix_(i, i)])

    def condition(self, given: ArrayLike, value: ArrayLike) -> Gaussian:
        """Distribution of the other dimensions given ``x[given] = value``.

        ``mu_a|b = mu_a + S_ab S_bb^-1 (b - mu_b)``, ``S_a|b = S_aa - S_ab S_bb^-1 S_ba``.
        """
        b = np.asarray(given, dtype=int)
        a = np.setdiff1d(np.arange(self.dim), b)
        value = finite_array(value, "context", shape=(b.size,))
        s_bb = cho_factor(self.covariance[np.ix_(b, b)])
        s_ab = self.covariance[np.ix_(a, b)]
        gain = cho_solve(s_bb, s_ab.T).T
        return Gaussian(self.mean[a] + gain @ (value - self.mean[b]),
                        _symmetric(self.covariance[np.ix_(a, a)] - gain @ s_ab.T))

    def affine(self, matrix: NDArray, offset: NDArray) -> Gaussian:
        """Distribution of ``A x + b``."""
        return Gaussian(matrix @ self.mean + offset, _symmetric(matrix @ self.covariance @ matrix.T))

    def log_pdf(self, x: ArrayLike) -> float:
        factor = cho_factor(self.covariance)
        diff = np.asarray(x, dtype=float) - self.mean
        log_det = 2.0 * np.sum(np.log(np.diag(factor[0])))
        return float(-0.5 * (diff @ cho_solve(factor, diff) + log_det + self.dim * np.log(2.0 * np.pi)))


@dataclass(frozen=True)
class Information:
    """Canonical form of a Gaussian: precision ``Lambda = Sigma^-1``, vector ``eta = Lambda mu``.

    Products of Gaussians are sums in this form (eq. 6).
    """

    precision: NDArray
    vector: NDArray

    @classmethod
    def of(cls, gaussian: Gaussian) -> Information:
        factor = cho_factor(gaussian.covariance)
        return cls(_symmetric(cho_solve(factor, np.eye(gaussian.dim))), cho_solve(factor, gaussian.mean))

    def __add__(self, other: Information) -> Information:
        return Information(self.precision + other.precision, self.vector + other.vector)

    def gaussian(self) -> Gaussian:
        factor = cho_factor(_symmetric(self.precision))
        return Gaussian(cho_solve(factor, self.vector), _symmetric(cho_solve(factor, np.eye(self.vector.size))))


def gaussian_product(gaussians: Sequence[Gaussian]) -> Gaussian:
    """Normalised product of Gaussians over the same variable (eq. 6).

    ``Sigma = (sum_i Sigma_i^-1)^-1``, ``mu = Sigma sum_i Sigma_i^-1 mu_i``: the fusion
    weighs each factor by its precision. Of identical factors ``N(mu, Sigma)`` it is
    ``N(mu, Sigma / n)``.
    """
    if not gaussians:
        raise ValueError("gaussian_product: need at least one Gaussian")
    if len(gaussians) == 1:
        return gaussians[0]
    return sum((Information.of(g) for g in gaussians[1:]), Information.of(gaussians[0])).gaussian()


@dataclass(frozen=True)
class Mixture:
    """Gaussian mixture: ``weights`` (C,) summing to one and C components."""

    weights: NDArray
    components: tuple[Gaussian, ...]

    def condition(self, given: ArrayLike, value: ArrayLike) -> Mixture:
        """GMR: condition every component, reweight by the likelihood of ``value``."""
        given = np.asarray(given, dtype=int)
        log_w = np.log(self.weights) + np.array([c.marginal(given).log_pdf(value) for c in self.components])
        return Mixture(np.exp(log_w - np.logaddexp.reduce(log_w)),
                       tuple(c.condition(given, value) for c in self.components))


def responsibilities_of(features: NDArray, n_components: int, prior_std: NDArray, strength: float,
                        seed: int = 0) -> NDArray:
    """Responsibilities (K, C) from scikit-learn's EM on features (K, F) scaled by prior_std.

    Diagonal covariances: with a handful of demonstrations per component a full
    covariance per component is not identifiable, the modes are.
    """
    if n_components == 1:
        return np.ones((features.shape[0], 1))
    from sklearn.mixture import GaussianMixture
    if features.shape[0] < n_components:
        raise ValueError(f"components: {n_components} mixture components need at least as many "
                         f"demonstrations, got {features.shape[0]}")
    scaled = features / prior_std
    gmm = GaussianMixture(n_components, covariance_type="diag", reg_covar=max(strength, 1e-6), n_init=5,
                          random_state=seed).fit(scaled)
    return gmm.predict_proba(scaled)


def fit_mixture(samples: ArrayLike, responsibilities: ArrayLike, prior_std: ArrayLike, strength: float) -> Mixture:
    """Components from samples (K, D) and responsibilities (K, C), regularised.

    ``mu_c`` is the responsibility-weighted mean and ``Sigma_c = S_c + strength *
    diag(prior_std^2)`` (see the module docstring).
    """
    x = finite_array(samples, "samples", ndim=2)
    r = finite_array(responsibilities, "responsibilities", shape=(x.shape[0], None))
    std = finite_array(prior_std, "prior_std", shape=(x.shape[1],))
    if strength < 0 or not np.isfinite(strength):
        raise ValueError(f"regularisation strength: must be >= 0, got {strength!r}")
    counts = r.sum(axis=0)
    components = []
    for c in range(r.shape[1]):
        mean = r[:, c] @ x / counts[c]
        diff = x - mean
        scatter = (r[:, c, None] * diff).T @ diff / counts[c]
        components.append(Gaussian(mean, _symmetric(scatter + strength * np.diag(std**2))))
    return Mixture(counts / counts.sum(), tuple(components))
