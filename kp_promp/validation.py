"""Input checks shared by the core: every public function refuses bad numbers early.

Each check raises ``ValueError`` with the name of the offending argument and what is
wrong with it, so that a caller (a CLI, a ROS node) can pass the message on as it is.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["finite_array", "positive_limits"]


def finite_array(value: ArrayLike, name: str, ndim: int | None = None,
                 shape: tuple[int | None, ...] | None = None) -> NDArray:
    """``value`` as a float array, refusing non-numbers, NaN, inf and wrong shapes.

    ``ndim=1`` also accepts a scalar (promoted to one element). In ``shape`` a ``None``
    entry matches any length.
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as error:  # OverflowError: an integer beyond float range
        raise ValueError(f"{name}: not an array of numbers ({error})") from None
    if ndim == 1 and array.ndim == 0:
        array = array.reshape(1)
    if ndim is not None and array.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimension(s), got shape {array.shape}")
    if shape is not None and (array.ndim != len(shape) or any(
            want is not None and want != got for want, got in zip(shape, array.shape))):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return array


def positive_limits(value: ArrayLike, name: str, n_dof: int) -> NDArray:
    """A scalar or per-DoF limit as a positive, finite array of shape (n_dof,)."""
    array = finite_array(value, name)
    if array.ndim == 0:
        array = np.full(n_dof, float(array))
    if array.shape != (n_dof,):
        raise ValueError(f"{name}: expected a scalar or {n_dof} values (one per axis), got shape {array.shape}")
    if np.any(array <= 0.0):
        raise ValueError(f"{name}: limits must be positive, got {array.tolist()}")
    return array
