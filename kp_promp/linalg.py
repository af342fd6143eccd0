"""Small dense solves of the 1 kHz control cycle, straight through LAPACK.

On matrices of 3 to 7 rows ``numpy.linalg.solve`` and ``eigh`` spend most of their time in
checks and dispatch (about 30 us a call on the project's 2-core machine, against 5-9 us for
the LAPACK routine itself), and a control cycle makes several. These helpers call LAPACK's
symmetric routines through :mod:`scipy.linalg.lapack` directly: the same factorisations,
results equal to numpy's to rounding.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["solve_spd", "symmetric_eigh"]


def solve_spd(a: NDArray, b: NDArray) -> NDArray:
    """``a^-1 b`` for a symmetric positive definite ``a`` (n, n) and ``b`` (n,) or (n, k), by Cholesky.

    A matrix that is not positive definite to working precision falls back to
    :func:`numpy.linalg.solve` (LU; singular: ``LinAlgError``); non-finite input gives non-finite
    output, as there.
    """
    _, x, info = lapack.dposv(a, b)
    return x if info == 0 else np.linalg.solve(a, b)


def symmetric_eigh(a: NDArray) -> tuple[NDArray, NDArray]:
    """Eigenvalues (n,) ascending and eigenvectors (n, n), as columns, of a symmetric ``a`` (n, n).

    Only the upper triangle is read (``a`` is taken as symmetric); not converged (or not
    finite): :func:`numpy.linalg.eigh`.
    """
    values, vectors, info = lapack.dsyevd(a, lower=0)
    return (values, vectors) if info == 0 else np.linalg.eigh(a)
