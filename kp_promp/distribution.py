"""Gaussians and Gaussian mixtures over weights and context (paper eq. 4-6).

``Gaussian`` carries the operations the method needs: conditioning (``w | s``, eq. 5),
affine maps (a frame's weights into the base frame, eq. 6) and the product of
Gaussians (fusion of frames, eq. 6). ``fit_mixture`` learns eq. 4 from a handful of
demonstrations with a documented regulariser:

    Sigma_c = S_c + lambda * (Sigma_0 + beta * Iso(S_c)),    Sigma_0 = diag(prior_std^2)

where ``S_c`` is the (responsibility-weighted) maximum-likelihood covariance and
``prior_std`` has the units of each dimension (e.g. 5 mm for key positions). This is
diagonal loading with a physically scaled prior: with 4 demonstrations in 21+
dimensions ``S_c`` has rank 3, and the prior makes ``Sigma_c`` positive definite with
a condition number bounded by the ratio of the data's spread to the prior's.
``Iso(S_c)`` is block diagonal with ``tr(S_k) / 3 I`` for every 3-D block ``S_k`` (a key
position; of the spread the context does not explain): a point seen to move by
centimetres in some direction in a frame is assumed uncertain in the other directions
too. With few demonstrations the spread is only sampled in a few directions; without
this, two demonstrations would make a frame as sure of a grasp anywhere off the line
between them as the object's frame is. With ``lambda = 0`` the mean and covariance are
exactly the sample mean and the MLE covariance. For several components the EM of
:class:`sklearn.mixture.GaussianMixture` (responsibilities only) runs on the data scaled by
``prior_std``, where its ``reg_covar * I`` is ``lambda * Sigma_0``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve

from kp_promp.validation import finite_array

__all__ = ["Gaussian", "Information", "Mixture", "Regularization", "fit_mixture", "gaussian_product",
           "responsibilities_of"]


@dataclass(frozen=True)
class Regularization:
    """Prior of the covariances: ``Sigma = S + strength * (diag(std^2) + isotropy * Iso(S))``.

    See the module docstring. The standard deviations are per dimension kind, in its
    units: positions (m: KP's key positions, FT's RBF weights), velocities (m/s: KP's
    boundary velocities), context (its own units; the default suits positions in metres)
    and key orientations (rad). ``isotropy`` spreads a position's variance seen in some
    directions to all (0 turns it off).
    """

    strength: float = 1.0
    isotropy: float = 0.5
    position_std: float = 0.005
    velocity_std: float = 0.005
    context_std: float = 0.001
    orientation_std: float = float(np.deg2rad(2.0))

    def weight_prior_std(self, n_blocks: int, n_translated: int, context_dim: int = 0) -> NDArray:
        """``prior_std`` of ``n_blocks`` 3-D weight blocks (the first ``n_translated`` positions,
        the others velocities) followed by ``context_dim`` context values."""
        return np.concatenate([np.full(3 * n_translated, self.position_std),
                               np.full(3 * (n_blocks - n_translated), self.velocity_std),
                               np.full(context_dim, self.context_std)])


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


def gaussian_product(factors: Sequence[Gaussian | Information]) -> Gaussian:
    """Normalised product of Gaussians over the same variable (eq. 6).

    ``Sigma = (sum_i Sigma_i^-1)^-1``, ``mu = Sigma sum_i Sigma_i^-1 mu_i``: the fusion
    weighs each factor by its precision. Of identical factors ``N(mu, Sigma)`` it is
    ``N(mu, Sigma / n)``. Factors may be given in canonical form (:class:`Information`),
    where the product is a sum.
    """
    if not factors:
        raise ValueError("gaussian_product: need at least one Gaussian")
    if len(factors) == 1 and isinstance(factors[0], Gaussian):
        return factors[0]
    information = [f if isinstance(f, Information) else Information.of(f) for f in factors]
    return sum(information[1:], information[0]).gaussian()


@dataclass(frozen=True)
class Mixture:
    """Gaussian mixture: ``weights`` (C,) summing to one and C components."""

    weights: NDArray
    components: tuple[Gaussian, ...]

    def responsibilities(self, given: ArrayLike, value: ArrayLike) -> NDArray:
        """``p(c | x[given] = value)`` (C,), proportional to ``pi_c N(value; mu_c[given], Sigma_c[given])``."""
        given = np.asarray(given, dtype=int)
        with np.errstate(divide="ignore"):  # a component of weight 0 stays at 0
            log_w = np.log(self.weights) + np.array([c.marginal(given).log_pdf(value) for c in self.components])
        return np.exp(log_w - np.logaddexp.reduce(log_w))

    def condition(self, given: ArrayLike, value: ArrayLike) -> Mixture:
        """GMR: condition every component, reweight by the likelihood of ``value``."""
        return Mixture(self.responsibilities(given, value), tuple(c.condition(given, value) for c in self.components))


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


def _block_spread(scatter: NDArray, n_blocks: int) -> NDArray:
    """``tr(S_k) / 3`` of the first ``n_blocks`` 3-D blocks, of what the rest does not explain.

    The dimensions after the blocks (the context) explain part of the spread linearly;
    only the residual ``S_bb - S_bc S_cc^+ S_cb`` is spread isotropically, so that
    conditioning on the context still removes what it explains.
    """
    b = 3 * n_blocks
    residual = scatter[:b, :b]
    if b < scatter.shape[0]:
        cross = scatter[:b, b:]
        residual = residual - cross @ np.linalg.pinv(scatter[b:, b:]) @ cross.T
    return np.trace(residual.reshape(n_blocks, 3, n_blocks, 3), axis1=1, axis2=3).diagonal() / 3.0


def fit_mixture(samples: ArrayLike, responsibilities: ArrayLike, prior_std: ArrayLike, strength: float,
                isotropy: float = 0.0, n_blocks: int = 0) -> Mixture:
    """Components from samples (K, D) and responsibilities (K, C), regularised.

    ``mu_c`` is the responsibility-weighted mean and ``Sigma_c = S_c + strength *
    (diag(prior_std^2) + isotropy * Iso(S_c))``, ``Iso`` over the first ``n_blocks`` 3-D
    blocks (see the module docstring).
    """
    x = finite_array(samples, "samples", ndim=2)
    r = finite_array(responsibilities, "responsibilities", shape=(x.shape[0], None))
    std = finite_array(prior_std, "prior_std", shape=(x.shape[1],))
    if strength < 0 or not np.isfinite(strength) or isotropy < 0 or not np.isfinite(isotropy):
        raise ValueError(f"regularisation strength and isotropy: must be >= 0, got {strength!r}, {isotropy!r}")
    if not 0 <= 3 * n_blocks <= x.shape[1]:
        raise ValueError(f"n_blocks: {n_blocks} blocks of 3 do not fit {x.shape[1]} dimensions")
    counts = r.sum(axis=0)
    if np.any(counts < 1e-6 * x.shape[0]):  # e.g. identical demonstrations: fewer modes than components
        raise ValueError(f"components: {int(np.sum(counts < 1e-6 * x.shape[0]))} of {r.shape[1]} mixture "
                         "components explain none of the demonstrations; learn with fewer components")
    components = []
    for c in range(r.shape[1]):
        mean = r[:, c] @ x / counts[c]
        diff = x - mean
        scatter = (r[:, c, None] * diff).T @ diff / counts[c]
        iso = np.concatenate([np.repeat(_block_spread(scatter, n_blocks), 3), np.zeros(x.shape[1] - 3 * n_blocks)])
        components.append(Gaussian(mean, _symmetric(scatter + strength * np.diag(std**2 + isotropy * iso))))
    return Mixture(counts / counts.sum(), tuple(components))
