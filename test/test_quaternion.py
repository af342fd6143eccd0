"""The quaternion kernels against scipy's Rotation (an independent implementation)."""

import numpy as np
from scipy.spatial.transform import Rotation

from kp_promp import quaternion as quat


def same_rotation(a, b, atol=1e-12):
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    return np.all(np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1)) < atol)


def test_kernels_match_scipy():
    a, b = Rotation.random(50, random_state=1), Rotation.random(50, random_state=2)
    assert same_rotation(quat.multiply(a.as_quat(), b.as_quat()), (a * b).as_quat())
    assert same_rotation(quat.conjugate(a.as_quat()), a.inv().as_quat())
    np.testing.assert_allclose(quat.log(a.as_quat()), a.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(quat.log(-a.as_quat()), a.as_rotvec(), atol=1e-12)
    assert same_rotation(quat.exp(a.as_rotvec()), a.as_quat())
    np.testing.assert_allclose(quat.to_matrix(a.as_quat()), a.as_matrix(), atol=1e-12)
    for r in a:
        assert same_rotation(quat.from_matrix(r.as_matrix()), r.as_quat())
    np.testing.assert_allclose(quat.relative_rotvec(a.as_quat(), b.as_quat()), (b * a.inv()).as_rotvec(), atol=1e-12)


def test_small_and_half_turn_angles():
    for r in ([1e-10, 0.0, 0.0], [0.0, 1e-7, 2e-7], [np.pi, 0.0, 0.0], [0.0, 0.0, np.pi - 1e-9]):
        np.testing.assert_allclose(quat.log(quat.exp(r)), r, atol=1e-12)
        assert same_rotation(quat.exp(r), Rotation.from_rotvec(r).as_quat())
    for angle in (np.pi, np.pi - 1e-6):
        matrix = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
        assert same_rotation(quat.from_matrix(matrix), Rotation.from_matrix(matrix).as_quat(), atol=1e-9)
