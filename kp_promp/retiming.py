"""Online re-timing: the shortest durations for the rest of a motion from the current state.

The paper's timing (eq. 3) is computed offline (section VI names this as its limitation):
when the motion adapts online, e.g. the object is pushed and the frames' fusion (eq. 6)
moves the key positions, the trajectory keeps the old durations. It is then no longer
time-optimal and may break the velocity and acceleration limits the timing was built to
respect. This module re-solves eq. 3 for the *rest* of the motion:

    min_h  sum(h)   s.t.  |ydot^i(t)| <= v_max^i,  |yddot^i(t)| <= a_max^i  on [t_s, T']

for the trajectory that starts at the switch time ``t_s`` from the reference's current
position, velocity and acceleration ``(p_0, v_0, a_0)`` (so that the switch is C2 in the
reference), passes through the remaining key positions, rests where the timing rests and
ends at rest. Its basis is :class:`kp_promp.basis.InitialStateBasis` (eq. 1-2 with the
initial acceleration; the first segment is a quartic, see there).

Constraints are exact as in :mod:`kp_promp.timing`: per cubic segment ``|a|`` at the ends
and ``|v|`` at the knots and at the vertex (:func:`kp_promp.basis.vertex_velocity`), on
the quartic first segment ``|a|`` also at the vertex of its quadratic acceleration and
``|v|`` at its roots (:func:`kp_promp.basis.quartic_stationary_values`). What differs from
the offline problem: the start state is fixed, so stretching all durations by ``c`` no
longer scales the velocities by ``1/c`` and the offline exact rescaling does not apply.
SLSQP (the same subproblem as offline, :class:`kp_promp.timing._Subproblem`, with
finite-difference gradients) gives the direction; the result is then made exactly feasible
by the smallest stretch, found by bisection on the exact constraints. Rest knots split the
rest as offline: only the run up to the first rest knot starts from the switch state; the
runs after it are rest-to-rest and timed by :func:`kp_promp.timing.time_optimal_timing`.

The controller runs the result as a :class:`Plan`: a chain of :class:`PlanLink` (the
offline basis, then one per re-timing from its switch time on), each with an affine map
from the fused weights (the paper's ``w``) to its own weights, so that a new fusion moves
every link as it moves the offline trajectory.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from kp_promp import kernels
from kp_promp.basis import (InitialStateBasis, OptimalBasis, boundary_acceleration_rows_dh,
                            initial_state_acceleration_rows, knot_system, quartic_stationary_times,
                            quartic_stationary_values)
from kp_promp.distribution import Gaussian
from kp_promp.timing import (DEFAULT_DWELL, DEFAULT_STOP_TOLERANCE, _Constraints, _segment_lower_bounds, _Subproblem,
                             rest_to_rest_duration, time_optimal_timing)

__all__ = ["Plan", "PlanLink", "RestTiming", "Superseded", "rest_constraint_ratios", "retime_rest", "retimed_plan"]


class Superseded(Exception):
    """Raised by a checkpoint when a newer request makes the running computation useless."""


def _no_checkpoint() -> None:
    return None


@dataclass(frozen=True)
class RestTiming:
    """Durations (S,) of the rest from the switch, its rest knots (1..S-1) and whether it is feasible."""

    durations: NDArray
    rest_knots: tuple[int, ...]
    feasible: bool
    peak_ratio: float  # max over rows of |q| / q_max (<= 1 when feasible)


class _RestConstraints(_Constraints):
    """Exact constraints of the first run (switch state to the first rest knot), with gradients.

    :class:`kp_promp.timing._Constraints` with the initial-state knot system (the quartic
    first segment's end-acceleration row, its ``a_0`` term, implicit differentiation as
    offline). Rows (signed ratios), per axis: the interior knot velocities, the
    accelerations at the end of the quartic and at both ends of every later segment, the
    later segments' vertex velocities, the quartic's two stationary velocities and its
    acceleration vertex. The start values (``v_0``, ``a_0``) do not depend on the durations
    and are checked apart.
    """

    def __init__(self, start: NDArray, keys: NDArray, end_velocity: NDArray, v_max: NDArray, a_max: NDArray,
                 checkpoint: Callable[[], None] = _no_checkpoint, compiled: bool = False):
        points = np.vstack([start[:1], keys])
        super().__init__(points, np.array(v_max, dtype=float), np.array(a_max, dtype=float), ())
        # kp_promp.kernels.rest_ratios does the same without the interpreter lock (a zero end velocity)
        self.compiled = compiled and kernels.ready() and not np.any(end_velocity)
        self.start = start  # (3, d): p0, v0, a0
        self.weights = np.vstack([points, start[1], end_velocity, start[2]])  # InitialStateBasis order
        self.acceleration_offset = np.zeros((self.n_seg, 2, points.shape[1]))
        self.acceleration_offset[0] = start[2]  # a_0 at the start and in the end row of the quartic
        self.checkpoint = checkpoint

    def _rows(self, h: NDArray) -> NDArray:
        return initial_state_acceleration_rows(h)

    def _rows_dh(self, h: NDArray) -> NDArray:
        rows = boundary_acceleration_rows_dh(h)
        rows[0, 0] = 0.0
        rows[0, 1] = [24.0 / h[0]**3, -6.0 / h[0]**2, -6.0 / h[0]**2]
        return rows

    def _knot_system(self, h: NDArray, rows: NDArray) -> tuple[NDArray, NDArray]:
        return knot_system(h, (), rows, initial_acceleration=True)

    def ratios(self, h: NDArray, gradient: bool = True) -> tuple[NDArray, NDArray | None]:
        """Signed ratios (M,) and, with ``gradient``, their derivatives d/dh (M, S)."""
        self.checkpoint()
        if self.compiled:
            return kernels.rest_ratios(np.ascontiguousarray(h, dtype=float), self.weights, self.delta, self.start,
                                       self.v_max, self.a_max, gradient)
        v, acc, vertex, grads = self.kinematics(h, gradient)
        p0, v0, a0 = self.start
        h0, e0 = h[0], np.zeros(h.size)
        e0[0] = 1.0
        r = self.delta[0] - v0 * h0 - 0.5 * a0 * h0 * h0
        q = v[1] - v0 - a0 * h0
        c3, c4 = 4.0 * r / h0**3 - q / h0**2, -3.0 * r / h0**4 + q / h0**3
        stationary = quartic_stationary_values(np.stack([p0, v0, 0.5 * a0, c3, c4]), h0)
        values = np.concatenate([(v[1:-1] / self.v_max).ravel(), (acc[0, 1] / self.a_max).ravel(),
                                 (acc[1:].reshape(-1, acc.shape[-1]) / self.a_max).ravel(),
                                 (vertex[1:] / self.v_max).ravel(), (stationary[:2] / self.v_max).ravel(),
                                 (stationary[2] / self.a_max).ravel()])
        if grads is None:
            return values, None
        dv, dacc, dvertex = grads  # (N, d, S), (S, 2, d, S), (S, d, S)
        # the quartic's coefficients: d/dh = direct (h_0) + through v_1
        dr, dq = -v0 - a0 * h0, -a0
        dc3 = (4.0 * dr / h0**3 - 12.0 * r / h0**4 - dq / h0**2 + 2.0 * q / h0**3)[:, None] * e0 - dv[1] / h0**2
        dc4 = (-3.0 * dr / h0**4 + 12.0 * r / h0**5 + dq / h0**3 - 3.0 * q / h0**4)[:, None] * e0 + dv[1] / h0**3
        taus = quartic_stationary_times(np.stack([p0, v0, 0.5 * a0, c3, c4]), h0)
        dstationary = []
        for tau in taus[:2]:  # velocity at the roots: envelope, plus the end's motion when clamped there
            acceleration = a0 + 6.0 * c3 * tau + 12.0 * c4 * tau * tau
            dstationary.append((3.0 * tau * tau)[:, None] * dc3 + (4.0 * tau**3)[:, None] * dc4
                               + (acceleration * (tau >= h0))[:, None] * e0)
        tau = taus[2]
        jerk = 6.0 * c3 + 24.0 * c4 * tau
        dstationary.append((6.0 * tau)[:, None] * dc3 + (12.0 * tau * tau)[:, None] * dc4
                           + (jerk * (tau >= h0))[:, None] * e0)
        jac = np.concatenate([(dv[1:-1] / self.v_max[:, None]).reshape(-1, h.size),
                              (dacc[0, 1] / self.a_max[:, None]).reshape(-1, h.size),
                              (dacc[1:].reshape(-1, *dacc.shape[2:]) / self.a_max[:, None]).reshape(-1, h.size),
                              (dvertex[1:] / self.v_max[:, None]).reshape(-1, h.size),
                              (np.stack(dstationary[:2]) / self.v_max[:, None]).reshape(-1, h.size),
                              (dstationary[2] / self.a_max[:, None]).reshape(-1, h.size)])
        return values, jac

    def values(self, h: NDArray) -> NDArray:
        return self.ratios(h, gradient=False)[0]

    def peak(self, h: NDArray) -> float:
        return float(np.max(np.abs(self.values(h))))


def _smallest_feasible_stretch(constraints: _RestConstraints, h: NDArray, limit: float = 4.0) -> float | None:
    """The smallest ``c >= 1`` (to 1e-10 relative) with ``c h`` exactly feasible, or None up to ``limit``."""
    if constraints.peak(h) <= 1.0:
        return 1.0
    low, step = 1.0, 1e-9
    while True:
        high = 1.0 + step
        if high > limit:
            return None
        if constraints.peak(h * high) <= 1.0:
            break
        low, step = high, step * 4.0
    while high - low > 1e-10 * high:
        middle = 0.5 * (low + high)
        low, high = (low, middle) if constraints.peak(h * middle) <= 1.0 else (middle, high)
    return high


def _first_run(start: NDArray, keys: NDArray, end_velocity: NDArray, v_max: NDArray, a_max: NDArray,
               guess: NDArray, checkpoint: Callable[[], None], compiled: bool) -> tuple[NDArray, bool, float]:
    """SLSQP from the guess (then, while that fails, from rest-to-rest durations and both doubled), made feasible.

    When no start gives a feasible timing, the one that breaks the limits least.
    """
    constraints = _RestConstraints(start, keys, end_velocity, v_max, a_max, checkpoint, compiled)
    lower = np.maximum(_segment_lower_bounds(constraints.delta, v_max), 1e-3)  # never onto a solver's bound
    rest_to_rest = np.array([rest_to_rest_duration(d, v_max, a_max) for d in constraints.delta])
    starts = [np.maximum(x, lower) for x in (guess, rest_to_rest, 2.0 * guess, 2.0 * rest_to_rest)]
    failed = None
    for point in starts:
        unit = float(np.mean(point))
        selected = [np.ones(constraints.values(point).size, dtype=bool)]
        result = minimize(np.sum, point / unit, jac=np.ones_like, method="SLSQP",
                          bounds=[(lo / unit, None) for lo in lower],
                          constraints=_Subproblem([constraints], selected, unit).as_scipy(),
                          options={"maxiter": 100, "ftol": 1e-10})
        h = np.maximum(result.x * unit, lower) if np.all(np.isfinite(result.x)) else point
        stretch = _smallest_feasible_stretch(constraints, h)
        if stretch is not None:
            return h * stretch, True, constraints.peak(h * stretch)
        peak = constraints.peak(h)
        if failed is None or peak < failed[2]:
            failed = (h, False, peak)
    return failed


def retime_rest(start: ArrayLike, keys: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, *,
                rest_knots: Sequence[int] = (), guess: ArrayLike | None = None,
                dwell: float = DEFAULT_DWELL, stop_tolerance: float = DEFAULT_STOP_TOLERANCE,
                checkpoint: Callable[[], None] = _no_checkpoint, compiled: bool = False) -> RestTiming:
    """Shortest durations of the rest of a motion from ``start = (p_0, v_0, a_0)`` (3, d).

    Parameters
    ----------
    start : array_like (3, d)
        Position, velocity and acceleration of the reference at the switch.
    keys : array_like (S, d)
        The remaining key positions; the motion ends at rest at the last one.
    v_max, a_max : float or array_like (d,)
    rest_knots : sequence of int
        Knots 1..S-1 of the rest (knot j is ``keys[j - 1]``) where the motion rests.
    guess : array_like (S,), optional
        Durations to start from (e.g. the current timing's rest); they warm-start SLSQP.
    checkpoint : callable
        Called at every constraint evaluation; raise :class:`Superseded` to abandon.
    compiled : bool
        Evaluate the constraints with :func:`kp_promp.kernels.rest_ratios` when the kernels
        are ready (the same to rounding, without holding the interpreter lock).

    Returns
    -------
    RestTiming
        ``feasible`` is False when no stretch of SLSQP's result meets the limits (e.g. the
        start state itself breaks them, or a large push right before a key position asks
        for a turn the quartic first segment cannot make within them); the durations are
        then those that break them least among SLSQP's results (``peak_ratio``).
    """
    start = np.asarray(start, dtype=float)
    keys = np.asarray(keys, dtype=float)
    d = keys.shape[1]
    v_max, a_max = np.broadcast_to(np.asarray(v_max, float), d), np.broadcast_to(np.asarray(a_max, float), d)
    n_seg = keys.shape[0]
    rest = tuple(sorted(int(k) for k in rest_knots if 0 < int(k) < n_seg))
    first = rest[0] if rest else n_seg
    guess = np.asarray(guess, dtype=float) if guess is not None else None
    if guess is None:
        points = np.vstack([start[:1], keys])
        guess = np.array([rest_to_rest_duration(x, v_max, a_max) for x in np.diff(points, axis=0)])
    h = np.empty(n_seg)
    h[:first], feasible, peak = _first_run(start, keys[:first], np.zeros(d), v_max, a_max, guess[:first], checkpoint,
                                           compiled)
    feasible = feasible and bool(np.all(np.abs(start[1]) <= v_max) and np.all(np.abs(start[2]) <= a_max))
    if first < n_seg:  # rest to rest from the first rest knot on, as offline
        checkpoint()
        # point j of this run is knot first + j (keys[first - 1 + j])
        later = time_optimal_timing(keys[first - 1:], v_max, a_max, rest_knots=[k - first for k in rest[1:]],
                                    dwell=dwell, stop_tolerance=stop_tolerance)
        h[first:] = later.durations
        rest = tuple(sorted(set(rest) | {k + first for k in later.rest_knots}))
    return RestTiming(h, rest, feasible, peak)


def rest_constraint_ratios(start: ArrayLike, keys: ArrayLike, durations: ArrayLike, v_max: ArrayLike,
                           a_max: ArrayLike) -> NDArray:
    """Signed ratios of the first run's exact constraints for given durations (for tests)."""
    keys = np.asarray(keys, dtype=float)
    d = keys.shape[1]
    return _RestConstraints(np.asarray(start, float), keys, np.zeros(d), np.broadcast_to(v_max, d),
                            np.broadcast_to(a_max, d)).values(np.asarray(durations, float))


@dataclass(frozen=True)
class PlanLink:
    """One piece of a :class:`Plan`: a basis that runs from ``start`` (plan time) on.

    ``weight_map`` (B_link, B) and ``offset`` (B_link, d) give the link's weights (per DoF
    rows) from the fused weights ``W`` (B, d) as ``weight_map @ W + offset``; both None for
    the offline basis, whose weights are ``W`` itself. Knot j >= 1 of the link is key
    ``first_key + j - 1``; for the offline link (``first_key`` 0) knot j is key j.
    ``start_fraction`` is how far along its key segment the orientation interpolation is at
    ``start``, and ``cut_end`` when that segment ended before this link (see :meth:`Plan.fraction`).
    """

    start: float
    basis: OptimalBasis
    weight_map: NDArray | None = None
    offset: NDArray | None = None
    first_key: int = 0
    start_fraction: float = 0.0
    cut_end: float = 0.0

    def weights(self, fused: Gaussian) -> Gaussian:
        """The fused weight Gaussian mapped into this link's weights (stacked as the basis expects)."""
        if self.weight_map is None:
            return fused
        d = self.basis.n_dof
        mean = (self.weight_map @ fused.mean.reshape(-1, d) + self.offset).ravel()
        full = np.kron(self.weight_map, np.eye(d))
        covariance = full @ fused.covariance @ full.T
        return Gaussian(mean, 0.5 * (covariance + covariance.T))


@dataclass(frozen=True)
class Plan:
    """The timing a skill runs on: links by start time, and when each key position is reached.

    ``key_times`` (N,) are plan times; ``timing_keys`` (N, d) the fused key positions the
    current timing was computed for (a re-timing is due when the fusion moves them).
    """

    links: tuple[PlanLink, ...]
    key_times: NDArray
    timing_keys: NDArray

    @classmethod
    def of_basis(cls, basis: OptimalBasis, keys: NDArray) -> Plan:
        return cls((PlanLink(0.0, basis),), basis.knots, keys)

    @property
    def duration(self) -> float:
        return float(self.key_times[-1])

    @cached_property
    def _starts(self) -> list[float]:
        return [link.start for link in self.links]

    @cached_property
    def _key_list(self) -> list[float]:
        return self.key_times.tolist()

    @property
    def offline(self) -> bool:
        """Whether this is the offline timing alone (no re-timing in force)."""
        return len(self.links) == 1 and self.links[0].weight_map is None

    def link_index(self, t: float) -> int:
        """The link in force at plan time ``t`` (the last one that started at or before it)."""
        if len(self.links) == 1:
            return 0
        return max(bisect_right(self._starts, t) - 1, 0)

    def key_segment(self, t: float) -> int:
        """Key segment n (from key n to n+1) that ``t`` lies in."""
        return min(max(bisect_right(self._key_list, t) - 1, 0), self.key_times.size - 2)

    def fraction(self, t: float) -> tuple[int, float]:
        """Key segment of ``t`` and how far along it (0..1), continuous across re-timings.

        In the segment a switch cuts, the fraction runs on from where it was at the switch
        to 1 at the new key time; before the switch it runs as it did before the re-timing.
        """
        index = self.link_index(t)
        link = self.links[index]
        n = self.key_segment(t)
        begin, base, end = float(self.key_times[n]), 0.0, float(self.key_times[n + 1])
        if link.weight_map is not None and n == link.first_key - 1:  # the segment the switch cut
            begin, base = link.start, link.start_fraction
        later = self.links[index + 1:]
        if later and later[0].first_key - 1 == n:  # a switch ahead in this segment: the old end time
            end = later[0].cut_end
        span = end - begin
        s = base + (1.0 - base) * (t - begin) / span if span > 0.0 else 1.0
        return n, min(max(s, 0.0), 1.0)


def retimed_plan(plan: Plan, link_weights: Sequence[Gaussian], fused: Gaussian, switch: float, v_max: NDArray,
                 a_max: NDArray, rest_knots: Sequence[int], stops: Sequence[int] = (),
                 checkpoint: Callable[[], None] = _no_checkpoint, now: float | None = None, compiled: bool = False,
                 accept_peak: float = 1.0) -> tuple[Plan, RestTiming, int] | None:
    """``plan`` re-timed from ``switch`` on for the fused weights ``fused`` (3-D, the model's ``w``).

    The new link starts from the reference state at ``switch`` of the link in force there,
    with that link's weights ``link_weights`` (what the controller was tracking), so the
    reference is continuous in position, velocity and acceleration at the switch; it runs
    through the fused mean's remaining key positions and ends at rest. ``rest_knots`` are
    the model's (key indices), ``stops`` its stop segments. Returns None when nothing is
    left to re-time (the switch is at the end or inside a stop) or when no feasible timing
    was found.
    """
    n_key = plan.key_times.size
    segment = plan.key_segment(switch)
    if switch >= plan.duration or segment in stops:
        return None
    index = plan.link_index(switch)
    link = plan.links[index]
    d = link.basis.n_dof
    rows = link.basis.rows_at(switch - link.start)  # (3, B_link)
    tracked = rows @ link_weights[index].mean.reshape(-1, d)  # (p0, v0, a0) as tracked now
    n_weights = fused.mean.size // d
    weight_map = np.eye(n_weights) if link.weight_map is None else link.weight_map
    initial = rows @ weight_map  # (3, B): the start state as a function of the fused weights
    mean = fused.mean.reshape(-1, d)
    keys = mean[segment + 1:n_key]
    rest = [k - segment for k in rest_knots if k > segment]
    guess = np.diff(np.concatenate([[switch], plan.key_times[segment + 1:]]))
    timing = retime_rest(tracked, keys, v_max, a_max, rest_knots=rest, guess=guess, checkpoint=checkpoint,
                         compiled=compiled)
    if not (timing.feasible or timing.peak_ratio < accept_peak):
        return None
    n_seg = keys.shape[0]
    new_map = np.zeros((n_seg + 4, n_weights))
    new_map[0], new_map[n_seg + 1], new_map[n_seg + 3] = initial
    new_map[np.arange(1, n_seg + 1), np.arange(segment + 1, n_key)] = 1.0
    new_map[n_seg + 2, n_key + 1] = 1.0  # the end velocity ydot_N
    new_offset = np.zeros((n_seg + 4, d))
    # the start state equals the tracked one for this fusion (and moves with later fusions)
    new_offset[[0, n_seg + 1, n_seg + 3]] = tracked - initial @ mean
    basis = InitialStateBasis(timing.durations, d, timing.rest_knots)
    _, fraction = plan.fraction(switch)
    new_link = PlanLink(float(switch), basis, new_map, new_offset, segment + 1, fraction,
                        float(plan.key_times[segment + 1]))
    first = min(plan.link_index(switch if now is None else now), index)
    key_times = np.concatenate([plan.key_times[:segment + 1], switch + basis.knots[1:]])
    timing_keys = plan.timing_keys.copy()
    timing_keys[segment + 1:] = keys
    return Plan(plan.links[first:index + 1] + (new_link,), key_times, timing_keys), timing, first
