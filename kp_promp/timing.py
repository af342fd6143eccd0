"""Time-optimal timing of key positions under velocity and acceleration limits (eq. 3).

The outer problem of the paper's cascade: find the segment durations ``h`` of minimal
total time ``T = sum(h)`` such that the minimum-acceleration trajectory through the key
positions (zero boundary velocities) respects ``|ydot^i(t)| <= v_max^i`` and
``|yddot^i(t)| <= a_max^i`` for every axis i and every ``t`` in ``[0, T]``.

Exact constraints instead of the paper's sampled ones: on a segment the acceleration is
linear, so ``|a|`` peaks at the segment's ends, and the velocity is quadratic, so
``|v|`` peaks at the knots or at the vertex (see :func:`kp_promp.basis.vertex_velocity`).
All of these are smooth functions of ``h`` whose gradients are computed analytically
here (implicit differentiation of the knot system ``P_v v = P_w w``). SLSQP then
optimises the direction of ``h`` and a final exact scaling puts the result on the
limits: stretching all durations by ``c`` scales velocities by ``1/c`` and
accelerations by ``1/c^2``.

Stops: a segment whose key positions coincide (within ``stop_tolerance`` on every
axis) is a dwell of ``dwell`` seconds at whose ends the arm rests; the key positions on
either side are then timed independently as rest-to-rest motions. A duration never
collapses onto a solver bound.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from kp_promp.basis import (boundary_acceleration_rows, boundary_acceleration_rows_dh, knot_system,
                            rest_knots_of_stops, vertex_velocity)
from kp_promp.validation import finite_array, positive_limits

__all__ = ["DEFAULT_DWELL", "DEFAULT_STOP_TOLERANCE", "Timing", "common_durations", "common_timing",
           "feasibility_scale", "rest_to_rest_duration", "stop_segments", "time_optimal_durations",
           "time_optimal_timing"]

#: Duration (s) of a stop between two identical key positions.
DEFAULT_DWELL = 0.2
#: Two consecutive key positions closer than this on every axis (m or rad) are a stop.
DEFAULT_STOP_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Timing:
    """Segment durations and the stop segments they were computed with."""

    durations: NDArray
    stops: tuple[int, ...] = ()

    @property
    def total(self) -> float:
        """Total duration ``T``."""
        return float(np.sum(self.durations))


def _check_key_positions(key_positions: ArrayLike, name: str = "key_positions") -> NDArray:
    y = finite_array(key_positions, name)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2:
        raise ValueError(f"{name}: expected shape (N, d), got {y.shape}")
    if y.shape[0] < 2:
        raise ValueError(f"{name}: need at least two key positions, got {y.shape[0]}")
    if y.shape[1] < 1:
        raise ValueError(f"{name}: need at least one axis, got shape {y.shape}")
    return y


def _check_limits(v_max: ArrayLike, a_max: ArrayLike, n_dof: int) -> tuple[NDArray, NDArray]:
    return positive_limits(v_max, "v_max", n_dof), positive_limits(a_max, "a_max", n_dof)


def rest_to_rest_duration(delta: ArrayLike, v_max: ArrayLike, a_max: ArrayLike) -> float:
    """Closed form for two key positions (N = 2): the shortest rest-to-rest cubic.

    ``T = max_i max(1.5 |dy_i| / v_max_i, sqrt(6 |dy_i| / a_max_i))``: the cubic's
    velocity peaks at ``1.5 dy / T`` in the middle, its acceleration at ``6 dy / T^2`` at
    the ends.
    """
    d = np.abs(np.asarray(delta, dtype=float))
    return float(np.max(np.maximum(1.5 * d / v_max, np.sqrt(6.0 * d / a_max))))


def stop_segments(key_positions: ArrayLike, tolerance: float = DEFAULT_STOP_TOLERANCE) -> tuple[int, ...]:
    """Segments whose two key positions coincide within ``tolerance`` on every axis."""
    y = _check_key_positions(key_positions)
    return tuple(int(k) for k in np.flatnonzero(np.all(np.abs(np.diff(y, axis=0)) <= tolerance, axis=1)))


class _Constraints:
    """Exact velocity and acceleration constraints of one demonstration, with gradients.

    Values are normalised as ``1 -/+ q / q_max >= 0`` for the knot velocities, the
    vertex velocities and the accelerations at both ends of every segment, per axis.
    """

    def __init__(self, key_positions: NDArray, v_max: NDArray, a_max: NDArray, stops: Sequence[int]):
        self.y = key_positions
        self.delta = np.diff(key_positions, axis=0)  # (N-1, d)
        self.v_max, self.a_max = v_max, a_max
        self.n_seg = key_positions.shape[0] - 1
        self.rest_knots = rest_knots_of_stops(stops, self.n_seg)
        self.weights = np.vstack([key_positions, np.zeros((2, key_positions.shape[1]))])  # zero boundary velocities

    def kinematics(self, h: NDArray, gradient: bool):
        """Knot velocities, end accelerations and vertex velocities (and d/dh)."""
        p_v, p_w = knot_system(h, self.rest_knots)
        v = np.linalg.solve(p_v, p_w @ self.weights)  # (N, d)
        rows = boundary_acceleration_rows(h)  # (S, 2, 3)
        state = np.stack([self.delta, v[:-1], v[1:]], axis=1)  # (S, 3, d)
        acc = np.einsum("sei,sid->sed", rows, state)  # (S, 2, d): start, end
        hh = h[:, None]
        a0, a1 = acc[:, 0], acc[:, 1]
        vertex = vertex_velocity(v[:-1], a0, a1, hh)
        if not gradient:
            return v, acc, vertex, None
        # implicit differentiation of r(v, h) = P_v v - P_w w = 0: dv/dh = -P_v^-1 dr/dh
        drows = boundary_acceleration_rows_dh(h)
        dacc_direct = np.einsum("sei,sid->sed", drows, state)  # partial d/dh_s at fixed v
        dr = np.zeros((self.n_seg + 1, self.delta.shape[1], self.n_seg))  # (N, d, S)
        interior = [k for k in range(1, self.n_seg) if k not in self.rest_knots]
        for k in interior:  # r_k = a_end(k-1) - a_start(k)
            dr[k, :, k - 1] = dacc_direct[k - 1, 1]
            dr[k, :, k] = -dacc_direct[k, 0]
        dv = -np.linalg.solve(p_v, dr.reshape(self.n_seg + 1, -1)).reshape(dr.shape)  # (N, d, S)
        dstate = np.stack([np.zeros_like(dv[:-1]), dv[:-1], dv[1:]], axis=1)  # (S, 3, d, S)
        dacc = np.einsum("sei,sidk->sedk", rows, dstate)
        seg = np.arange(self.n_seg)
        dacc[seg, :, :, seg] += dacc_direct
        # vertex velocity v0 + a0 tau - (a0 - a1) tau^2 / (2h): stationary in tau inside the
        # segment, tau = 0 fixed when clamped at the start; clamped at the end tau = h
        # moves with h and adds dv/dtau = a1
        da = a0 - a1
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(da != 0.0, a0 * hh / np.where(da == 0.0, 1.0, da), 0.0)
        at_end = tau >= hh
        tau = np.clip(tau, 0.0, hh)
        q = tau * tau / (2.0 * hh)
        dvertex = dv[:-1] + (tau - q)[..., None] * dacc[:, 0] + q[..., None] * dacc[:, 1]
        dvertex[seg, :, seg] += da * tau * tau / (2.0 * hh * hh) + np.where(at_end, a1, 0.0)
        return v, acc, vertex, (dv, dacc, dvertex)

    def values_and_jacobian(self, h: NDArray, gradient: bool = True):
        v, acc, vertex, grads = self.kinematics(h, gradient)
        parts = [v / self.v_max, acc.reshape(-1, acc.shape[-1]) / self.a_max, vertex / self.v_max]
        ratios = np.concatenate([p.ravel() for p in parts])
        values = np.concatenate([1.0 - ratios, 1.0 + ratios])
        if grads is None:
            return values, None
        dv, dacc, dvertex = grads
        n_var = self.n_seg
        jparts = [dv / self.v_max[:, None], dacc.reshape(-1, *dacc.shape[2:]) / self.a_max[:, None],
                  dvertex / self.v_max[:, None]]
        jac = np.concatenate([p.reshape(-1, n_var) for p in jparts])
        return values, np.concatenate([-jac, jac])

    def scale(self, h: NDArray) -> float:
        """Stretch factor that puts ``h`` exactly on the limits (see :func:`feasibility_scale`)."""
        v, acc, vertex, _ = self.kinematics(h, gradient=False)
        v_ratio = max(np.max(np.abs(v) / self.v_max), np.max(np.abs(vertex) / self.v_max))
        a_ratio = np.max(np.abs(acc) / self.a_max)
        return float(max(v_ratio, np.sqrt(a_ratio)))


def feasibility_scale(key_positions: ArrayLike, durations: ArrayLike, v_max: ArrayLike, a_max: ArrayLike,
                      stops: Sequence[int] = ()) -> float:
    """Factor ``c`` such that durations ``c h`` meet the limits exactly.

    ``c = max(max |v| / v_max, sqrt(max |a| / a_max))`` over all axes and all times,
    evaluated exactly; ``c <= 1`` means ``h`` is feasible.
    """
    y = _check_key_positions(key_positions)
    h = finite_array(durations, "durations", shape=(y.shape[0] - 1,))
    if np.any(h <= 0):
        raise ValueError(f"durations: every duration must be positive, got {h.tolist()}")
    v_max, a_max = _check_limits(v_max, a_max, y.shape[1])
    return _Constraints(y, v_max, a_max, stops).scale(h)


def _rest_to_rest_guess(delta: NDArray, v_max: NDArray, a_max: NDArray) -> NDArray:
    """Initial guess: every segment timed as its own rest-to-rest motion (positive).

    On random and pick-and-place sets, SLSQP from this start reached the same optimum as
    from a distance-over-speed start and as a brute-force search over directions
    (test_timing checks the latter).
    """
    return np.array([rest_to_rest_duration(d, v_max, a_max) for d in delta])


def _minimise_total_time(constraints: Sequence[_Constraints], starts: Sequence[NDArray],
                         lower: NDArray) -> NDArray:
    """SLSQP on ``sum(h)`` with ``h >= lower`` under every demo's exact constraints.

    Every start and every SLSQP result is clipped to ``lower`` and then scaled exactly
    onto the limits before the totals are compared, so the result is feasible and
    respects ``lower`` whatever SLSQP reports.
    """
    def finish(h: NDArray) -> NDArray:
        h = np.maximum(h, lower)
        factor = max(c.scale(h) for c in constraints)
        return h * max(factor, float(np.max(lower / h)))  # never shrink below ``lower``

    candidates = [finish(s) for s in starts]
    unit = float(np.mean(candidates[0]))  # optimise in units of the first start's mean duration

    cache: dict[bytes, tuple[NDArray, NDArray]] = {}

    def evaluate(x: NDArray) -> tuple[NDArray, NDArray]:
        key = x.tobytes()  # SLSQP asks for values and Jacobian at the same x: compute once
        if key not in cache:
            cache.clear()
            parts = [c.values_and_jacobian(x * unit) for c in constraints]
            cache[key] = (np.concatenate([p[0] for p in parts]), np.vstack([p[1] for p in parts]) * unit)
        return cache[key]

    bounds = [(lo / unit, None) for lo in lower]
    for start in list(candidates):
        result = minimize(np.sum, start / unit, jac=np.ones_like, method="SLSQP", bounds=bounds,
                          constraints=[{"type": "ineq", "fun": lambda x: evaluate(x)[0],
                                        "jac": lambda x: evaluate(x)[1]}],
                          options={"maxiter": 200, "ftol": 1e-12})
        if np.all(np.isfinite(result.x)) and np.all(result.x > 0):
            candidates.append(finish(result.x * unit))
    return min(candidates, key=np.sum)


def _segment_lower_bounds(delta: NDArray, v_max: NDArray) -> NDArray:
    """A segment cannot be shorter than its longest axis move at full speed."""
    return np.max(np.abs(delta) / v_max, axis=1)


def _optimal_chunk(y: NDArray, v_max: NDArray, a_max: NDArray) -> NDArray:
    """Durations of one rest-to-rest run of key positions without stops."""
    delta = np.diff(y, axis=0)
    if delta.shape[0] == 1:
        return np.array([rest_to_rest_duration(delta[0], v_max, a_max)])
    constraints = _Constraints(y, v_max, a_max, ())
    return _minimise_total_time([constraints], [_rest_to_rest_guess(delta, v_max, a_max)],
                                _segment_lower_bounds(delta, v_max))


def time_optimal_timing(key_positions: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, *,
                        dwell: float = DEFAULT_DWELL,
                        stop_tolerance: float = DEFAULT_STOP_TOLERANCE) -> Timing:
    """Shortest durations for one demonstration (eq. 3), with the stops it contains.

    See :func:`time_optimal_durations`; this variant also returns the stop segments.
    """
    y = _check_key_positions(key_positions)
    v_max, a_max = _check_limits(v_max, a_max, y.shape[1])
    if not (np.isfinite(dwell) and dwell > 0):
        raise ValueError(f"dwell: must be a positive number of seconds, got {dwell!r}")
    stops = stop_segments(y, stop_tolerance)
    h = np.empty(y.shape[0] - 1)
    start = 0
    for stop in list(stops) + [y.shape[0] - 1]:
        if stop > start:
            h[start:stop] = _optimal_chunk(y[start:stop + 1], v_max, a_max)
        if stop < y.shape[0] - 1:
            h[stop] = max(dwell, rest_to_rest_duration(y[stop + 1] - y[stop], v_max, a_max))
        start = stop + 1
    return Timing(h, stops)


def time_optimal_durations(key_positions: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, *,
                           dwell: float = DEFAULT_DWELL,
                           stop_tolerance: float = DEFAULT_STOP_TOLERANCE) -> NDArray:
    """Shortest segment durations whose trajectory respects the limits exactly (eq. 3).

    Parameters
    ----------
    key_positions : array_like, shape (N, d)
        Ordered key positions, N >= 2.
    v_max, a_max : float or array_like, shape (d,)
        Per-axis velocity and acceleration limits (positive).
    dwell : float
        Duration of a stop between repeated key positions.
    stop_tolerance : float
        Consecutive key positions closer than this on every axis make a stop.

    Returns
    -------
    durations : ndarray, shape (N-1,)
        ``h`` such that ``max |v| <= v_max`` and ``max |a| <= a_max`` hold everywhere in
        ``[0, T]`` (the binding limit is met to rounding), with zero boundary velocities.

    Raises
    ------
    ValueError
        Non-finite values, fewer than two key positions, bad limits.
    """
    return time_optimal_timing(key_positions, v_max, a_max, dwell=dwell,
                               stop_tolerance=stop_tolerance).durations


def common_timing(demonstrations: Sequence[ArrayLike], v_max: ArrayLike, a_max: ArrayLike, *,
                  method: str = "stretch", dwell: float = DEFAULT_DWELL,
                  stop_tolerance: float = DEFAULT_STOP_TOLERANCE) -> Timing:
    """One timing feasible for every demonstration (the common basis of section III-A).

    ``method="stretch"`` (default) starts from the paper's conservative timing, the
    elementwise maximum of the per-demonstration optima, and lengthens segments as
    little as needed (minimal total time with every ``h_n`` at least the maximum) until
    every demonstration respects the limits; the plain maximum breaks them for some
    demonstration sets. ``method="joint"`` instead minimises the total time under all
    demonstrations' constraints at once, which can be shorter than the maximum.

    A segment is a stop of the common timing when it is one in every demonstration.
    """
    if isinstance(demonstrations, np.ndarray) and demonstrations.ndim == 2:
        raise ValueError("demonstrations: expected a list of (N, d) key-position arrays, got one array")
    demos = [_check_key_positions(y, f"demonstrations[{k}]") for k, y in enumerate(demonstrations)]
    if not demos:
        raise ValueError("demonstrations: need at least one demonstration")
    shape = demos[0].shape
    for k, y in enumerate(demos):
        if y.shape != shape:
            raise ValueError(f"demonstrations[{k}]: shape {y.shape} differs from demonstrations[0] {shape} "
                             "(every demonstration needs the same number of key positions and axes)")
    if method not in ("stretch", "joint"):
        raise ValueError(f"method: must be 'stretch' or 'joint', got {method!r}")
    v_max, a_max = _check_limits(v_max, a_max, shape[1])
    timings = [time_optimal_timing(y, v_max, a_max, dwell=dwell, stop_tolerance=stop_tolerance) for y in demos]
    stops = tuple(sorted(set.intersection(*(set(t.stops) for t in timings))))
    conservative = np.max([t.durations for t in timings], axis=0)
    constraints = [_Constraints(y, v_max, a_max, stops) for y in demos]
    if method == "stretch":
        if max(c.scale(conservative) for c in constraints) <= 1.0:
            return Timing(conservative, stops)
        lower = conservative
    else:
        lower = np.max([_segment_lower_bounds(np.diff(y, axis=0), v_max) for y in demos], axis=0)
        lower[list(stops)] = conservative[list(stops)]
    return Timing(_minimise_total_time(constraints, [conservative], lower), stops)


def common_durations(demonstrations: Sequence[ArrayLike], v_max: ArrayLike, a_max: ArrayLike, *,
                     method: str = "stretch", dwell: float = DEFAULT_DWELL,
                     stop_tolerance: float = DEFAULT_STOP_TOLERANCE) -> NDArray:
    """Common segment durations ``h`` feasible for every demonstration, shape (N-1,).

    See :func:`common_timing`, which also returns the stop segments.
    """
    return common_timing(demonstrations, v_max, a_max, method=method, dwell=dwell,
                         stop_tolerance=stop_tolerance).durations
