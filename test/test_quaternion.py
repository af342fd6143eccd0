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


def test_canonical_keeps_the_rotation_with_w_non_negative():
    q = Rotation.random(20, random_state=3).as_quat() * np.where(np.arange(20) % 2, -1.0, 1.0)[:, None]
    canonical = quat.canonical(q)
    assert np.all(canonical[:, 3] >= 0.0) and same_rotation(canonical, q)
    np.testing.assert_array_equal(quat.canonical(canonical), canonical)


def test_small_and_half_turn_angles():
    for r in ([1e-10, 0.0, 0.0], [0.0, 1e-7, 2e-7], [np.pi, 0.0, 0.0], [0.0, 0.0, np.pi - 1e-9]):
        np.testing.assert_allclose(quat.log(quat.exp(r)), r, atol=1e-12)
        assert same_rotation(quat.exp(r), Rotation.from_rotvec(r).as_quat())
    for angle in (np.pi, np.pi - 1e-6):
        matrix = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
        assert same_rotation(quat.from_matrix(matrix), Rotation.from_matrix(matrix).as_quat(), atol=1e-9)


def test_pose_filter_smooths_noise_and_follows_motion():
    from kp_promp.transforms import Pose, PoseFilter
    rng = np.random.default_rng(3)
    pose_filter = PoseFilter(0.1)
    raw, filtered = [], []
    for k in range(300):  # 10 s at 30 Hz: still, then moving at 5 cm/s
        t = k / 30.0
        true = np.array([0.5 + 0.05 * max(t - 5.0, 0.0), -0.3, 0.0])
        noisy = Pose(true + rng.normal(scale=0.002, size=3), quat.exp(rng.normal(scale=0.01, size=3)))
        out = pose_filter.update(noisy, t)
        if 2.0 < t < 5.0:
            raw.append(noisy.position - true)
            filtered.append(out.position - true)
        if t > 8.0:  # a first-order filter lags a ramp by speed * time constant
            np.testing.assert_allclose(out.position[0], true[0] - 0.05 * 0.1, atol=2.5e-3)
    # white noise through x += a (z - x): std ratio sqrt(a / (2 - a)) = 0.40 for a = 1 - e^(-1/3)
    assert np.std(filtered) < 0.5 * np.std(raw)
    assert pose_filter.update(noisy, t) is out, "a repeated stamp changes nothing"
    reset = Pose(np.zeros(3), np.array([0, 0, 0, 1.0]))
    assert pose_filter.update(reset, 0.0) is reset, "time going back (a restarted bag) restarts the filter"
