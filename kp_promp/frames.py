"""Weights in several coordinate frames (paper section III-C, eq. 6).

A weight vector ``w = (y_1, ..., y_N, ydot_1, ydot_N)`` of 3-D positions expressed in a
frame M with pose ``(R, t)`` in the base frame maps to the base frame as

    w_base = Rbar w_M + tbar,   Rbar = I_{N+2} kron R,   tbar = (t, ..., t, 0, 0)

(key positions are rotated and translated, the two boundary velocities only rotated),
and back as ``w_M = Rbar^T (w_base - tbar)``. The basis is the same in every frame
because the timing is.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kp_promp.distribution import Information
from kp_promp.transforms import Pose

__all__ = ["BASE", "frame_affine", "information_to_base", "to_frame"]

#: Name of the robot's base frame, in which every pose is given.
BASE = "base"


def frame_affine(pose: Pose, n_key: int) -> tuple[NDArray, NDArray]:
    """``(Rbar, tbar)`` of eq. 6 for a frame with ``pose`` in the base, 3-D positions.

    Returns shapes ((N+2) 3, (N+2) 3) and ((N+2) 3,).
    """
    rotation = np.kron(np.eye(n_key + 2), pose.rotation)
    offset = np.concatenate([np.tile(pose.position, n_key), np.zeros(6)])
    return rotation, offset


def to_frame(weights: NDArray, pose: Pose, n_key: int) -> NDArray:
    """Weights (..., (N+2) 3) from the base frame into the frame with ``pose``."""
    rotation, offset = frame_affine(pose, n_key)
    return (np.asarray(weights) - offset) @ rotation


def information_to_base(local: Information, pose: Pose, n_key: int) -> Information:
    """A frame's weight Gaussian, in canonical form, expressed in the base frame (eq. 6).

    With ``w_base = Rbar w_M + tbar`` and ``Rbar`` orthogonal: ``Lambda' = Rbar Lambda
    Rbar^T`` and ``eta' = Rbar eta + Lambda' tbar``. ``Rbar = I kron R`` is applied block
    by block instead of as a dense matrix (this runs whenever the object moves).
    """
    r = pose.rotation
    blocks = n_key + 2
    precision = np.einsum("ab,ibjc,dc->iajd", r, local.precision.reshape(blocks, 3, blocks, 3), r,
                          optimize=False).reshape(local.precision.shape)
    offset = np.concatenate([np.tile(pose.position, n_key), np.zeros(6)])
    vector = (local.vector.reshape(blocks, 3) @ r.T).ravel() + precision @ offset
    return Information(precision, vector)
