"""Compiled kernels of the frame fusion (eq. 6 and the key orientations of IV-B) and of the control cycle, optional.

A new object pose makes the controller fuse the frames again: map every frame's weight
Gaussian into the base frame block by block (``Lambda' = Rbar Lambda Rbar^T``,
``eta' = Rbar eta + Lambda' tbar``) and add them up, then fuse the key orientations by
Gauss-Newton on SO(3). In numpy that is some sixty small calls, each holding the
interpreter lock, about 0.45 ms. With ``numba`` these kernels do the same arithmetic
compiled and without the interpreter lock (``nogil``), so that a fusion on a worker thread
does not hold up the 1 kHz control thread.

The control cycle (:meth:`kp_promp.skill.SkillController.step` with ``compiled=True``): from the
kinematics to the joint accelerations, one call (:func:`cycle_accelerations`): the hand's twist,
the conditioning and bounded gains of eq. 7-9 (:meth:`kp_promp.controller.TrajectoryTracker.command`),
the orientation target and eq. 10, and the joint-space composition with its safety bounds
(``SkillController._compose``), about a hundred small numpy calls in all (measured: the cycle's
CPU time falls to 0.36-0.49 of numpy's, ``benchmarks/bench_step.py --compiled``). One call rather
than one per step: each call from Python converts its arguments and returns boxed arrays, and
after the CPU idled between two cycles every further interpreter step runs on cold caches.
These keep the interpreter lock: a kernel that released it would hand it to a waiting worker
thread, and the cycle would wait for it back (up to the 5 ms switch interval).

The numpy code of :mod:`kp_promp.frames`, :mod:`kp_promp.orientation`, :mod:`kp_promp.controller`
and :mod:`kp_promp.skill` stays the reference (the tests compare both at 1e-12 relative) and runs
wherever the kernels are not ready.

Nothing here imports numba by itself: :func:`warm_up` imports and compiles the kernels
(seconds; cached on disk next to this file when it is writable) and :func:`ready` tells
whether that has been done. A process that wants them calls :func:`warm_up` once at
start-up, away from its control loop. ``KP_PROMP_NUMBA=0`` in the environment, or numba
not installed, keeps the numpy code.
"""

from __future__ import annotations

import os
import threading

import numpy as np
from numpy.typing import NDArray

__all__ = ["cycle_accelerations", "fuse_orientations", "ready", "rest_ratios", "rotate_information", "warm_up"]

_kernels: dict = {}
_lock = threading.Lock()


def ready() -> bool:
    """Whether the kernels are compiled (after a successful :func:`warm_up`)."""
    return bool(_kernels)


def warm_up() -> bool:
    """Import numba and compile the kernels, once; False when numba is missing or turned off."""
    with _lock:
        if _kernels:
            return True
        if os.environ.get("KP_PROMP_NUMBA", "1") == "0":
            return False
        try:
            import numba
        except ImportError:
            return False
        compiled = {name: numba.njit(cache=True, nogil=name not in _HOLDS_THE_LOCK)(function)
                    for name, function in _PYTHON.items()}
        globals().update(compiled)  # the kernels call each other by these names
        eye = np.eye(3)
        compiled["_rotate_information"](np.eye(6), np.zeros(6), eye, np.zeros(3), 2, 1)
        compiled["_fuse_orientations"](np.tile([0.0, 0.0, 0.0, 1.0], (1, 2, 1)), np.tile(eye, (1, 2, 1, 1)),
                                       np.array([[0.0, 0.0, 0.0, 1.0]]), 10)
        start = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
        compiled["_rest_ratios"](np.ones(2), np.vstack([np.zeros((3, 3)), start]), np.ones((2, 3)), start,
                                 np.ones(3), np.ones(3), True)
        _warm_up_the_cycle(compiled)
        _kernels.update(compiled)
        return True


def _warm_up_the_cycle(compiled: dict) -> None:
    """Compile the control cycle's kernels for the argument types :mod:`kp_promp.skill` passes."""
    eye, n_basis = np.eye(3), 7
    compiled["_cycle_accelerations"](
        np.ones((3, n_basis)), np.zeros(3 * n_basis), np.eye(3 * n_basis), np.zeros(3), eye, np.ones((6, 7)),
        np.zeros(6), np.zeros(7), np.zeros(7), np.array([0.0, 0.0, 0.0, 1.0]), eye, eye, np.zeros(3), 0.5,
        np.eye(6), np.ones((3, 6)), np.ones((3, 9)), np.ones((2, 2)), eye, eye, 1.0, 1.0,
        np.ones(6), np.eye(7), 1.0, np.zeros(7), np.ones(2), -np.ones(7), np.ones(7), np.ones(7), 1e-3, np.ones(3))


def _compiled(function):
    """Registers a kernel; until :func:`warm_up` compiles it, the module name is the Python function."""
    _PYTHON[function.__name__] = function
    return function


def _holds_the_lock(function):
    """Registers a kernel of the control cycle: compiled without ``nogil`` (see the module docstring)."""
    _HOLDS_THE_LOCK.add(function.__name__)
    return _compiled(function)


_PYTHON: dict = {}
_HOLDS_THE_LOCK: set = set()


@_compiled
def _rotate_information(precision, vector, rotation, position, n_blocks, n_translated):  # pragma: no cover - compiled
    dim = 3 * n_blocks
    out = np.empty((dim, dim))
    for i in range(n_blocks):
        for j in range(n_blocks):
            for a in range(3):
                for d in range(3):
                    total = 0.0
                    for b in range(3):
                        inner = 0.0
                        for c in range(3):
                            inner += precision[3 * i + b, 3 * j + c] * rotation[d, c]
                        total += rotation[a, b] * inner
                    out[3 * i + a, 3 * j + d] = total
    eta = np.empty(dim)
    for i in range(n_blocks):
        for a in range(3):
            total = 0.0
            for b in range(3):
                total += vector[3 * i + b] * rotation[a, b]
            eta[3 * i + a] = total
    for r in range(dim):
        total = 0.0
        for i in range(n_translated):
            for c in range(3):
                total += out[r, 3 * i + c] * position[c]
        eta[r] += total
    return out, eta


def rotate_information(precision: NDArray, vector: NDArray, rotation: NDArray, position: NDArray, n_blocks: int,
                       n_translated: int) -> tuple[NDArray, NDArray]:
    """``(Rbar Lambda Rbar^T, Rbar eta + Lambda' tbar)`` of :func:`kp_promp.frames.information_to_base`."""
    return _kernels["_rotate_information"](precision, vector, rotation, position, n_blocks, n_translated)


@_compiled
def _quat_multiply(a, b):  # pragma: no cover - compiled
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


@_compiled
def _quat_log(q):  # pragma: no cover - compiled
    if q[3] < 0.0:
        q = -q
    s = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    angle = 2.0 * np.arctan2(s, q[3])
    scale = angle / s if s > 1e-12 else 2.0 / max(q[3], 1e-300)
    return np.array([q[0] * scale, q[1] * scale, q[2] * scale])


@_compiled
def _quat_exp(r):  # pragma: no cover - compiled
    angle = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    half = 0.5 * angle
    scale = np.sin(half) / angle if angle > 1e-8 else 0.5 - angle * angle / 48.0
    return np.array([r[0] * scale, r[1] * scale, r[2] * scale, np.cos(half)])


@_compiled
def _inverse_right_jacobian(phi):  # pragma: no cover - compiled
    theta = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    if theta < 1e-6:
        coefficient = 1.0 / 12.0
    else:
        coefficient = 1.0 / theta**2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    k = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    return np.eye(3) + 0.5 * k + coefficient * (k @ k)


@_compiled
def _fuse_orientations(means, covariances, initial, iterations):  # pragma: no cover - compiled
    """All knots step together and stop together, as the numpy version (same iterations, same results)."""
    n_var, n_factors = means.shape[0], means.shape[1]
    precisions = np.empty((n_var, n_factors, 3, 3))
    for k in range(n_var):
        for f in range(n_factors):
            precisions[k, f] = np.linalg.inv(covariances[k, f])
    mean = initial.copy()
    hessian = np.zeros((n_var, 3, 3))
    for _ in range(iterations):
        largest = 0.0
        for k in range(n_var):
            total = np.zeros((3, 3))
            gradient = np.zeros(3)
            conjugate = np.array([-mean[k, 0], -mean[k, 1], -mean[k, 2], mean[k, 3]])
            for f in range(n_factors):
                error = _quat_log(_quat_multiply(means[k, f], conjugate))
                jac = _inverse_right_jacobian(error)
                weighted = jac.T @ precisions[k, f]
                total += weighted @ jac
                gradient += weighted @ error
            hessian[k] = total
            step = np.linalg.solve(total, gradient)
            moved = _quat_multiply(_quat_exp(step), mean[k])
            mean[k] = moved / np.sqrt(moved[0] ** 2 + moved[1] ** 2 + moved[2] ** 2 + moved[3] ** 2)
            largest = max(largest, np.max(np.abs(step)))
        if largest < 1e-6:  # rad, as kp_promp.orientation.fuse_orientations
            break
    covariance = np.empty((n_var, 3, 3))
    for k in range(n_var):
        inverse = np.linalg.inv(hessian[k])
        covariance[k] = 0.5 * (inverse + inverse.T)
        if mean[k, 3] < 0.0:
            mean[k] = -mean[k]
    return mean, covariance


def fuse_orientations(means: NDArray, covariances: NDArray, iterations: int = 10,
                      initial: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """:func:`kp_promp.orientation.fuse_orientations`, compiled (same arguments and results)."""
    means = np.ascontiguousarray(means, dtype=float)
    covariances = np.ascontiguousarray(covariances, dtype=float)
    if initial is None:
        best = np.argmin(np.trace(covariances, axis1=2, axis2=3), axis=1)
        initial = means[np.arange(means.shape[0]), best]
    return _kernels["_fuse_orientations"](means, covariances, np.ascontiguousarray(initial, dtype=float), iterations)


@_compiled
def _rest_ratios(h, weights, delta, start, v_max, a_max, gradient):  # pragma: no cover - compiled
    """:meth:`kp_promp.retiming._RestConstraints.ratios` (same rows, same order), loops instead of arrays."""
    n_seg, d = delta.shape
    n_key = n_seg + 1
    rows = np.zeros((n_seg, 2, 3))
    drows = np.zeros((n_seg, 2, 3))
    for s in range(n_seg):
        x = h[s]
        if s == 0:  # the quartic: start acceleration a_0 itself, its own end row
            rows[s, 1, 0], rows[s, 1, 1], rows[s, 1, 2] = -12.0 / x**2, 6.0 / x, 6.0 / x
            drows[s, 1, 0], drows[s, 1, 1], drows[s, 1, 2] = 24.0 / x**3, -6.0 / x**2, -6.0 / x**2
        else:
            rows[s, 0, 0], rows[s, 0, 1], rows[s, 0, 2] = 6.0 / x**2, -4.0 / x, -2.0 / x
            rows[s, 1, 0], rows[s, 1, 1], rows[s, 1, 2] = -6.0 / x**2, 2.0 / x, 4.0 / x
            drows[s, 0, 0], drows[s, 0, 1], drows[s, 0, 2] = -12.0 / x**3, 4.0 / x**2, 2.0 / x**2
            drows[s, 1, 0], drows[s, 1, 1], drows[s, 1, 2] = 12.0 / x**3, -2.0 / x**2, -4.0 / x**2
    p_v = np.zeros((n_key, n_key))
    p_w = np.zeros((n_key, n_key + 3))
    p_v[0, 0], p_w[0, n_key] = 1.0, 1.0
    p_v[n_key - 1, n_key - 1], p_w[n_key - 1, n_key + 1] = 1.0, 1.0
    for k in range(1, n_key - 1):
        end, first = rows[k - 1, 1], rows[k, 0]
        p_v[k, k - 1], p_v[k, k], p_v[k, k + 1] = end[1], end[2] - first[1], -first[2]
        p_w[k, k - 1], p_w[k, k], p_w[k, k + 1] = end[0], -end[0] - first[0], first[0]
    if n_key > 2:
        p_w[1, n_key + 2] = -1.0
    v = np.linalg.solve(p_v, p_w @ weights)
    acc = np.empty((n_seg, 2, d))
    for s in range(n_seg):
        for e in range(2):
            for i in range(d):
                acc[s, e, i] = rows[s, e, 0] * delta[s, i] + rows[s, e, 1] * v[s, i] + rows[s, e, 2] * v[s + 1, i]
    for i in range(d):
        acc[0, 0, i] += start[2, i]
        acc[0, 1, i] += start[2, i]
    tau = np.zeros((n_seg, d))
    vertex = np.zeros((n_seg, d))
    for s in range(1, n_seg):
        for i in range(d):
            a0, a1 = acc[s, 0, i], acc[s, 1, i]
            t = 0.0 if a0 - a1 == 0.0 else a0 * h[s] / (a0 - a1)
            t = min(max(t, 0.0), h[s])
            tau[s, i] = t
            vertex[s, i] = v[s, i] + a0 * t - (a0 - a1) * (t * t / (2.0 * h[s]))
    h0 = h[0]
    c = np.empty((5, d))
    r = np.empty(d)
    q = np.empty(d)
    for i in range(d):
        r[i] = delta[0, i] - start[1, i] * h0 - 0.5 * start[2, i] * h0 * h0
        q[i] = v[1, i] - start[1, i] - start[2, i] * h0
        c[0, i], c[1, i], c[2, i] = start[0, i], start[1, i], 0.5 * start[2, i]
        c[3, i] = 4.0 * r[i] / h0**3 - q[i] / h0**2
        c[4, i] = -3.0 * r[i] / h0**4 + q[i] / h0**3
    taus = np.empty((3, d))
    for i in range(d):
        qa, qb, qc = 12.0 * c[4, i], 6.0 * c[3, i], 2.0 * c[2, i]
        disc = qb * qb - 4.0 * qa * qc
        root = np.sqrt(max(disc, 0.0))
        big = -0.5 * (qb + (root if qb >= 0.0 else -root))
        if qa != 0.0:
            first_root = big / qa
        elif qb != 0.0:
            first_root = -qc / qb
        else:
            first_root = 0.0
        second_root = qc / big if big != 0.0 else first_root
        for j, x in enumerate((first_root, second_root)):
            x = x if disc >= 0.0 and np.isfinite(x) else 0.0
            taus[j, i] = min(max(x, 0.0), h0)
        x = -qb / (2.0 * qa) if qa != 0.0 else 0.0
        taus[2, i] = min(max(x if np.isfinite(x) else 0.0, 0.0), h0)
    n_rows = (n_key - 2) * d + d + 2 * (n_seg - 1) * d + (n_seg - 1) * d + 3 * d
    values = np.empty(n_rows)
    jac = np.zeros((n_rows, n_seg))
    # implicit differentiation of the knot system, as kp_promp.timing._Constraints.kinematics
    dv = np.zeros((n_key, d, n_seg))
    dacc = np.zeros((n_seg, 2, d, n_seg))
    dc3 = np.zeros((d, n_seg))
    dc4 = np.zeros((d, n_seg))
    if gradient:
        dr = np.zeros((n_key, d * n_seg))
        for k in range(1, n_key - 1):
            for i in range(d):
                dr[k, i * n_seg + k - 1] = (drows[k - 1, 1, 0] * delta[k - 1, i] + drows[k - 1, 1, 1] * v[k - 1, i]
                                            + drows[k - 1, 1, 2] * v[k, i])
                dr[k, i * n_seg + k] = -(drows[k, 0, 0] * delta[k, i] + drows[k, 0, 1] * v[k, i]
                                         + drows[k, 0, 2] * v[k + 1, i])
        dv = -np.ascontiguousarray(np.linalg.solve(p_v, dr)).reshape((n_key, d, n_seg))
        for s in range(n_seg):
            for e in range(2):
                for i in range(d):
                    for m in range(n_seg):
                        dacc[s, e, i, m] = rows[s, e, 1] * dv[s, i, m] + rows[s, e, 2] * dv[s + 1, i, m]
                    dacc[s, e, i, s] += (drows[s, e, 0] * delta[s, i] + drows[s, e, 1] * v[s, i]
                                         + drows[s, e, 2] * v[s + 1, i])
        for i in range(d):  # the quartic's coefficients: directly through h_0 and through v_1
            dr0, dq0 = -start[1, i] - start[2, i] * h0, -start[2, i]
            for m in range(n_seg):
                dc3[i, m] = -dv[1, i, m] / h0**2
                dc4[i, m] = dv[1, i, m] / h0**3
            dc3[i, 0] += 4.0 * dr0 / h0**3 - 12.0 * r[i] / h0**4 - dq0 / h0**2 + 2.0 * q[i] / h0**3
            dc4[i, 0] += -3.0 * dr0 / h0**4 + 12.0 * r[i] / h0**5 + dq0 / h0**3 - 3.0 * q[i] / h0**4
    row = 0
    for k in range(1, n_key - 1):  # interior knot velocities
        for i in range(d):
            values[row], jac[row] = v[k, i] / v_max[i], dv[k, i] / v_max[i]
            row += 1
    for i in range(d):  # the end of the quartic
        values[row], jac[row] = acc[0, 1, i] / a_max[i], dacc[0, 1, i] / a_max[i]
        row += 1
    for s in range(1, n_seg):  # both ends of the cubics
        for e in range(2):
            for i in range(d):
                values[row], jac[row] = acc[s, e, i] / a_max[i], dacc[s, e, i] / a_max[i]
                row += 1
    for s in range(1, n_seg):  # the cubics' vertex velocities
        for i in range(d):
            t, a0, a1 = tau[s, i], acc[s, 0, i], acc[s, 1, i]
            qq = t * t / (2.0 * h[s])
            values[row] = vertex[s, i] / v_max[i]
            jac[row] = (dv[s, i] + (t - qq) * dacc[s, 0, i] + qq * dacc[s, 1, i]) / v_max[i]
            jac[row, s] += ((a0 - a1) * qq / h[s] + (a1 if t >= h[s] else 0.0)) / v_max[i]
            row += 1
    for j in range(2):  # the quartic's stationary velocities: envelope, plus the end's motion when clamped there
        for i in range(d):
            x = taus[j, i]
            values[row] = (c[1, i] + 2.0 * c[2, i] * x + 3.0 * c[3, i] * x * x + 4.0 * c[4, i] * x**3) / v_max[i]
            jac[row] = (3.0 * x * x * dc3[i] + 4.0 * x**3 * dc4[i]) / v_max[i]
            if x >= h0:
                jac[row, 0] += (start[2, i] + 6.0 * c[3, i] * x + 12.0 * c[4, i] * x * x) / v_max[i]
            row += 1
    for i in range(d):  # the quartic's acceleration vertex
        x = taus[2, i]
        values[row] = (2.0 * c[2, i] + 6.0 * c[3, i] * x + 12.0 * c[4, i] * x * x) / a_max[i]
        jac[row] = (6.0 * x * dc3[i] + 12.0 * x * x * dc4[i]) / a_max[i]
        if x >= h0:
            jac[row, 0] += (6.0 * c[3, i] + 24.0 * c[4, i] * x) / a_max[i]
        row += 1
    return values, jac


def rest_ratios(h: NDArray, weights: NDArray, delta: NDArray, start: NDArray, v_max: NDArray, a_max: NDArray,
                gradient: bool) -> tuple[NDArray, NDArray | None]:
    """Signed ratios of a re-timed rest's first run and d/dh (:class:`kp_promp.retiming._RestConstraints`)."""
    values, jac = _kernels["_rest_ratios"](h, weights, delta, start, v_max, a_max, gradient)
    return values, (jac if gradient else None)


# -- the control cycle (1 kHz): compiled without ``nogil``, see the module docstring ------------------------------


@_compiled
def _solve_spd(a, b):  # pragma: no cover - compiled
    """:func:`kp_promp.linalg.solve_spd` for ``b`` (n, m): Cholesky on the upper triangle (as dposv), else LU."""
    n, m = b.shape
    lower = np.zeros((n, n))
    for j in range(n):
        pivot = a[j, j]
        for k in range(j):
            pivot -= lower[j, k] * lower[j, k]
        if not pivot > 0.0:  # not positive definite to working precision (or NaN): as numpy.linalg.solve
            return np.linalg.solve(a, b)
        lower[j, j] = np.sqrt(pivot)
        for i in range(j + 1, n):
            total = a[j, i]
            for k in range(j):
                total -= lower[i, k] * lower[j, k]
            lower[i, j] = total / lower[j, j]
    x = b.copy()
    for c in range(m):
        for i in range(n):
            total = x[i, c]
            for k in range(i):
                total -= lower[i, k] * x[k, c]
            x[i, c] = total / lower[i, i]
        for i in range(n - 1, -1, -1):
            total = x[i, c]
            for k in range(i + 1, n):
                total -= lower[k, i] * x[k, c]
            x[i, c] = total / lower[i, i]
    return x


@_compiled
def _tracking_command(rows, mean, covariance, y, yd, noise, design, gain_rows, gain_bounds):  # pragma: no cover
    """:meth:`kp_promp.controller.TrajectoryTracker.command` on the rows (3, B): ``Phi`` (3, d, B d) = rows kron I_d."""
    d = y.shape[0]
    n_basis = rows.shape[1]
    prior = np.zeros(3 * d)
    for k in range(3):
        for i in range(d):
            total = 0.0
            for b in range(n_basis):
                total += rows[k, b] * mean[b * d + i]
            prior[k * d + i] = total
    # Sigma_w H^T (B d, 2d), then (Phi, Phid, Phidd) Sigma_w H^T (3d, 2d)
    sigma_ht = np.zeros((n_basis * d, 2 * d))
    for r in range(n_basis * d):
        for k in range(2):
            for j in range(d):
                total = 0.0
                for b in range(n_basis):
                    total += covariance[r, b * d + j] * rows[k, b]
                sigma_ht[r, k * d + j] = total
    projected = np.zeros((3 * d, 2 * d))
    for k in range(3):
        for i in range(d):
            for c in range(2 * d):
                total = 0.0
                for b in range(n_basis):
                    total += rows[k, b] * sigma_ht[b * d + i, c]
                projected[k * d + i, c] = total
    innovation = np.empty(2 * d)
    for i in range(d):
        innovation[i] = y[i] - prior[i]
        innovation[d + i] = yd[i] - prior[d + i]
    system = projected[:2 * d] + noise
    rhs = np.empty((2 * d, 1 + d))
    rhs[:, 0] = innovation
    rhs[:, 1:] = (gain_rows @ projected).T
    solved = _solve_spd(system, rhs)
    reference = prior[:2 * d].copy()
    for r in range(2 * d):
        for c in range(2 * d):
            reference[r] += projected[r, c] * solved[c, 0]
    gains = design - solved[:, 1:].T
    acceleration = prior[2 * d:].copy()
    for block in range(2):  # K~ and D~ symmetric, their eigenvalues clipped (kp_promp.controller._bounded)
        part = gains[:, block * d:(block + 1) * d]
        values, vectors = np.linalg.eigh(0.5 * (part + part.T))
        clipped = np.minimum(np.maximum(values, gain_bounds[block, 0]), gain_bounds[block, 1])
        bounded = (vectors * clipped) @ vectors.T
        acceleration -= bounded @ innovation[block * d:(block + 1) * d]
    return acceleration, reference, prior


@_compiled
def _quat_from_matrix(m):  # pragma: no cover - compiled
    """:func:`kp_promp.quaternion.from_matrix` (Shepperd's method, w >= 0)."""
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    k, largest = 3, trace
    for i in range(3):
        if m[i, i] > largest:  # the first of the largest, as list.index(max(...))
            k, largest = i, m[i, i]
    q = np.empty(4)
    if k == 3:
        w = 0.5 * np.sqrt(1.0 + trace)
        q[0], q[1], q[2], q[3] = (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), \
            (m[1, 0] - m[0, 1]) / (4 * w), w
    else:
        i, j, n = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[n, n])
        q[i], q[j], q[n], q[3] = 0.25 * s, (m[j, i] + m[i, j]) / s, (m[n, i] + m[i, n]) / s, (m[n, j] - m[j, n]) / s
    norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q / norm if q[3] >= 0 else -q / norm


@_compiled
def _angular_acceleration(rotation, omega, start_mean, start_covariance, end_covariance, rotvec, blend, gain,
                          error_covariance, max_angular_velocity, damping):  # pragma: no cover - compiled
    """The orientation target of :meth:`kp_promp.skill.SkillController._orientation_target` and eq. 10.

    ``-damping (omega - omega_d)`` with ``omega_d`` of
    :func:`kp_promp.orientation.angular_velocity_command`, and the target quaternion (4,).
    """
    target = _quat_multiply(_quat_exp(blend * rotvec), start_mean)
    covariance = (1.0 - blend) * start_covariance + blend * end_covariance
    current = _quat_from_matrix(rotation)
    delta = _quat_log(_quat_multiply(target, np.array([-current[0], -current[1], -current[2], current[3]])))
    solved = _solve_spd(error_covariance + covariance, delta.reshape(3, 1))[:, 0].copy()
    omega_d = gain @ (error_covariance @ solved)
    norm = np.sqrt(omega_d[0] ** 2 + omega_d[1] ** 2 + omega_d[2] ** 2)
    if norm > max_angular_velocity:
        omega_d = omega_d * (max_angular_velocity / norm)
    return -damping * (omega - omega_d), target


@_compiled
def _composed_acceleration(jacobian, bias, task, q, dq, row_weights, posture_hessian, posture_weight, posture,
                           posture_gains, position_lower, position_upper, velocity_limit, dt,
                           bound_parameters):  # pragma: no cover - compiled
    """:meth:`kp_promp.skill.SkillController._compose`: the weighted least squares ``ddq`` (7,), bounded by
    :func:`kp_promp.safety.joint_acceleration_bounds` (``bound_parameters``: margin, brake acceleration,
    velocity fraction)."""
    n_rows, n_joints = jacobian.shape
    hessian = posture_hessian.copy()
    gradient = np.empty((n_joints, 1))
    for a in range(n_joints):
        total = 0.0
        for r in range(n_rows):
            total += jacobian[r, a] * row_weights[r] * (task[r] - bias[r])
        gradient[a, 0] = total + posture_weight * (posture_gains[0] * (posture[a] - q[a]) - posture_gains[1] * dq[a])
        for b in range(n_joints):
            total = 0.0
            for r in range(n_rows):
                total += jacobian[r, a] * row_weights[r] * jacobian[r, b]
            hessian[a, b] += total
    ddq = _solve_spd(hessian, gradient)[:, 0]
    margin, brake, fraction = bound_parameters[0], bound_parameters[1], bound_parameters[2]
    room_up = np.maximum(position_upper - margin - q, 0.0)
    room_down = np.maximum(q - (position_lower + margin), 0.0)
    v_cap = fraction * velocity_limit
    v_up = np.minimum(np.sqrt(2.0 * brake * room_up), v_cap)
    v_down = np.minimum(np.sqrt(2.0 * brake * room_down), v_cap)
    return np.minimum(np.maximum(ddq, (-v_down - dq) / dt), (v_up - dq) / dt)


@_holds_the_lock
def _cycle_accelerations(rows, mean, covariance, position, rotation, jacobian, bias, q, dq, start_mean,
                         start_covariance, end_covariance, rotvec, blend, noise, design, gain_rows, gain_bounds,
                         orientation_gain, orientation_error, max_angular_velocity, orientation_damping, row_weights,
                         posture_hessian, posture_weight, posture, posture_gains, position_lower, position_upper,
                         velocity_limit, dt, bound_parameters):  # pragma: no cover - compiled
    """:func:`cycle_accelerations`: the twist ``jacobian dq``, then the three tasks' kernels in the order of
    :meth:`kp_promp.skill.SkillController.step`."""
    n_rows, n_joints = jacobian.shape
    twist = np.zeros(n_rows)
    for r in range(n_rows):
        for j in range(n_joints):
            twist[r] += jacobian[r, j] * dq[j]
    linear, reference, prior = _tracking_command(rows, mean, covariance, position, twist[:3], noise, design, gain_rows,
                                                 gain_bounds)
    angular, target = _angular_acceleration(rotation, twist[3:], start_mean, start_covariance, end_covariance, rotvec,
                                            blend, orientation_gain, orientation_error, max_angular_velocity,
                                            orientation_damping)
    task = np.empty(n_rows)
    task[:3], task[3:] = linear, angular
    ddq = _composed_acceleration(jacobian, bias, task, q, dq, row_weights, posture_hessian, posture_weight, posture,
                                 posture_gains, position_lower, position_upper, velocity_limit, dt, bound_parameters)
    return ddq, reference, prior, target


def _floats(array) -> NDArray:
    """A C-contiguous float64 array (the layout the kernels were compiled for: no compilation in the loop)."""
    return np.ascontiguousarray(array, dtype=float)


def cycle_accelerations(rows: NDArray, mean: NDArray, covariance: NDArray, position: NDArray, rotation: NDArray,
                        jacobian: NDArray, bias: NDArray, q: NDArray, dq: NDArray, start_mean: NDArray,
                        start_covariance: NDArray, end_covariance: NDArray, rotvec: NDArray, blend: float,
                        constants: tuple) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """One control cycle from the kinematics to the joint accelerations (``SkillController.step``).

    The position task: eq. 8-9 with bounded gains, as :meth:`kp_promp.controller.TrajectoryTracker.command`,
    on the per-DoF basis rows ``rows`` (3, B) (``Phi = rows kron I_d``) and the weights ``mean``
    (B d,) and ``covariance`` (B d, B d), at the hand's ``position`` (d,) and linear velocity.
    The orientation task: the target ``Exp(blend rotvec) start_mean`` with the covariance blended
    from ``start_covariance`` to ``end_covariance`` and eq. 10 at the hand's ``rotation`` (3, 3) and
    angular velocity. The composition: ``SkillController._compose`` at the Jacobian (6, 7), its bias
    ``Jdot dq`` (6,) and the joint state ``q``, ``dq`` (7,), bounded for the joint limits.

    ``constants`` are the controller's, in this order: the tracker's noise (2d, 2d), ``[K D]``
    (d, 2d), ``[K D I]`` (d, 3d) and gain bounds (2, 2); the orientation gain and error
    covariance (3, 3), maximum angular velocity and damping; the row weights (6,), posture
    Hessian (7, 7), weight, target (7,) and gains (2,), the joint position bounds and velocity
    limits (7,), the period and the bound parameters (3,) of
    :func:`kp_promp.safety.joint_acceleration_bounds` (C-contiguous float arrays and floats).

    Returns ``ddq`` (7,), the reference ``H mu_w|x`` (2d,), the prior means ``(Phi, Phid, Phidd)
    mu_w`` (3d,) and the target quaternion (4,).
    """
    return _kernels["_cycle_accelerations"](
        _floats(rows), _floats(mean), _floats(covariance), _floats(position), _floats(rotation), _floats(jacobian),
        _floats(bias), _floats(q), _floats(dq), _floats(start_mean), _floats(start_covariance),
        _floats(end_covariance), _floats(rotvec), float(blend), *constants)
