"""Unit quaternions x, y, z, w (ROS order) as small vectorised numpy kernels.

The control loop runs at 1 kHz, where an object-based rotation library costs more than
the whole rest of a cycle; these functions work on arrays of shape (..., 4) directly. For
one quaternion (4,) or rotation vector (3,), the control loop's case, ``multiply``,
``conjugate``, ``log``, ``exp`` and ``from_matrix`` compute on Python floats (the same
formulas; several times faster than numpy on arrays this small).
``log`` and ``exp`` map between a quaternion and its rotation vector (angle in
``[0, pi]``, so ``q`` and ``-q`` give the same vector). Tests check every kernel against
:class:`scipy.spatial.transform.Rotation`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["canonical", "conjugate", "exp", "from_matrix", "log", "multiply", "relative_rotvec", "rotate", "to_matrix"]


def _hamilton_tensor() -> NDArray:
    """``H`` with ``(a b)_i = H_ijk a_j b_k`` for quaternions x, y, z, w."""
    h = np.zeros((4, 4, 4))
    terms = {0: [(3, 0, 1), (0, 3, 1), (1, 2, 1), (2, 1, -1)], 1: [(3, 1, 1), (0, 2, -1), (1, 3, 1), (2, 0, 1)],
             2: [(3, 2, 1), (0, 1, 1), (1, 0, -1), (2, 3, 1)], 3: [(3, 3, 1), (0, 0, -1), (1, 1, -1), (2, 2, -1)]}
    for i, entries in terms.items():
        for j, k, sign in entries:
            h[i, j, k] = sign
    return h


_HAMILTON = _hamilton_tensor()


def multiply(a: ArrayLike, b: ArrayLike) -> NDArray:
    """Hamilton product ``a b`` (rotation ``b`` first, then ``a``), broadcasting over (..., 4)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape == b.shape == (4,):
        return np.array(_multiply(a.tolist(), b.tolist()))
    return np.einsum("ijk,...j,...k->...i", _HAMILTON, a, b)


def _multiply(a: list, b: list) -> list:
    """:func:`multiply` of two quaternions as Python floats (the products of :func:`_hamilton_tensor`)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz]


def conjugate(q: ArrayLike) -> NDArray:
    """The inverse rotation of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        x, y, z, w = q.tolist()
        return np.array([-x, -y, -z, w])
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def canonical(q: ArrayLike) -> NDArray:
    """The representative with w >= 0 of each quaternion (..., 4): the same rotation."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., 3:] < 0.0, -q, q)


def log(q: ArrayLike) -> NDArray:
    """Rotation vector (..., 3) of a unit quaternion: axis times angle, angle <= pi."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        return np.array(_log(q.tolist()))
    q = canonical(q)  # w >= 0: angle <= pi
    v, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    # angle / sin(angle / 2), which tends to 2 / w for small angles
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.maximum(w, 1e-300))
    return v * scale[..., None]


def _log(q: list) -> list:
    """:func:`log` of one quaternion as Python floats."""
    x, y, z, w = q if q[3] >= 0.0 else [-c for c in q]
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0 / max(w, 1e-300)
    return [x * scale, y * scale, z * scale]


def exp(r: ArrayLike) -> NDArray:
    """Unit quaternion of a rotation vector (..., 3)."""
    r = np.asarray(r, dtype=float)
    if r.shape == (3,):
        x, y, z = r.tolist()
        angle = math.sqrt(x * x + y * y + z * z)
        scale = math.sin(0.5 * angle) / angle if angle > 1e-8 else 0.5 - angle**2 / 48.0
        return np.array([x * scale, y * scale, z * scale, math.cos(0.5 * angle)])
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    # sin(angle / 2) / angle, Taylor series near zero
    scale = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate([r * scale[..., None], np.cos(half)[..., None]], axis=-1)


def relative_rotvec(q: ArrayLike, target: ArrayLike) -> NDArray:
    """``Log(target q^-1)``: the rotation vector, in base axes, that turns ``q`` into ``target``."""
    q, target = np.asarray(q, dtype=float), np.asarray(target, dtype=float)
    if q.shape == target.shape == (4,):
        x, y, z, w = q.tolist()
        return np.array(_log(_multiply(target.tolist(), [-x, -y, -z, w])))
    return log(multiply(target, conjugate(q)))


def to_matrix(q: ArrayLike) -> NDArray:
    """Rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):  # one pose (every camera frame): Python floats are several times faster
        x, y, z, w = q.tolist()
    else:
        x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    entries = [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
               2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
               2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]
    return np.array(entries).reshape(3, 3) if q.shape == (4,) else np.stack(entries, -1).reshape(q.shape[:-1] + (3, 3))


def from_matrix(matrix: ArrayLike) -> NDArray:
    """Unit quaternion (4,) of a rotation matrix (3, 3), by Shepperd's method (w >= 0)."""
    m = np.asarray(matrix, dtype=float).tolist()  # Python floats (one matrix per control cycle)
    trace = m[0][0] + m[1][1] + m[2][2]
    candidates = [m[0][0], m[1][1], m[2][2], trace]
    k = candidates.index(max(candidates))
    if k == 3:
        w = 0.5 * math.sqrt(1.0 + trace)
        q = [(m[2][1] - m[1][2]) / (4 * w), (m[0][2] - m[2][0]) / (4 * w), (m[1][0] - m[0][1]) / (4 * w), w]
    else:
        i, j, m_ = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i][i] - m[j][j] - m[m_][m_])
        q = [0.0] * 4
        q[i], q[j], q[m_] = 0.25 * s, (m[j][i] + m[i][j]) / s, (m[m_][i] + m[i][m_]) / s
        q[3] = (m[m_][j] - m[j][m_]) / s
    norm = math.sqrt(sum(c * c for c in q))
    return np.array([c / norm for c in q] if q[3] >= 0 else [-c / norm for c in q])


def rotate(q: ArrayLike, points: ArrayLike) -> NDArray:
    """Rotate points (..., 3) by the unit quaternion q (4,)."""
    return np.asarray(points, dtype=float) @ to_matrix(q).T
