"""Benchmark: the whole timing phase against a paper-style baseline, in one process.

Baseline (as in the paper, section III-A): per demonstration SLSQP on the total time
with the velocity and acceleration constraints sampled at 100 points per segment and
finite-difference gradients, then the elementwise maximum over the demonstrations.
Ours: exact constraints with analytic gradients, exact scaling onto the limits, and a
common timing stretched until every demonstration is feasible.

Prints wall times (median of repeats), their ratio, the total durations found and the
worst limit violation of each result (exact, from the analytic extrema). Both run
with one BLAS thread (see :mod:`kp_promp.runtime`).

Run: ``.venv/bin/python benchmarks/bench_timing.py``
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from kp_promp import OptimalBasis, common_durations, time_optimal_durations
from kp_promp.runtime import single_threaded_blas
from kp_promp.timing import feasibility_scale

SAMPLES_PER_SEGMENT = 100
REPEATS = 5


def pick_and_place_demos(rng: np.random.Generator) -> list[np.ndarray]:
    base = np.array([[0.45, 0.0, 0.45], [0.55, -0.25, 0.20], [0.55, -0.25, 0.08],
                     [0.45, 0.30, 0.30], [0.45, 0.30, 0.15]])
    return [base + rng.normal(size=base.shape) * [0.08, 0.08, 0.03] for _ in range(8)]


def joint_space_demos(rng: np.random.Generator) -> list[np.ndarray]:
    base = np.cumsum(rng.normal(size=(10, 7)) * 0.4, axis=0)
    return [base + rng.normal(size=base.shape) * 0.05 for _ in range(8)]


def sampled_constraints(h: np.ndarray, y: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    basis = OptimalBasis(h, y.shape[1])
    w = np.concatenate([y.ravel(), np.zeros(2 * y.shape[1])])
    t = np.concatenate([np.linspace(a, b, SAMPLES_PER_SEGMENT) for a, b in zip(basis.knots[:-1], basis.knots[1:])])
    v = basis.trajectory(w, t, 1).ravel() / v_max
    a = basis.trajectory(w, t, 2).ravel() / a_max
    return np.concatenate([1 - v, 1 + v, 1 - a, 1 + a])


def baseline_durations(y: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    delta = np.abs(np.diff(y, axis=0))
    start = np.max(np.maximum(1.5 * delta / v_max, np.sqrt(6 * delta / a_max)), axis=1)
    result = minimize(np.sum, start, method="SLSQP", bounds=[(1e-3, None)] * len(start),
                      constraints=[{"type": "ineq", "fun": sampled_constraints, "args": (y, v_max, a_max)}],
                      options={"maxiter": 200, "ftol": 1e-9})
    return result.x


def baseline_common(demos: list[np.ndarray], v_max: float, a_max: float) -> np.ndarray:
    return np.max([baseline_durations(y, v_max, a_max) for y in demos], axis=0)


def timed(function, *args) -> tuple[float, np.ndarray]:
    times, result = [], None
    for _ in range(REPEATS):
        start = time.perf_counter()
        result = function(*args)
        times.append(time.perf_counter() - start)
    return float(np.median(times)), result


def worst_violation(demos: list[np.ndarray], h: np.ndarray, v_max: float, a_max: float) -> float:
    """Largest exact excess over a limit, relative (0 when feasible)."""
    return max(0.0, max(feasibility_scale(y, h, v_max, a_max) for y in demos) - 1.0)


def run_case(name: str, demos: list[np.ndarray], v_max: float, a_max: float) -> float:
    t_base, h_base = timed(baseline_common, demos, v_max, a_max)
    t_ours, h_ours = timed(common_durations, demos, v_max, a_max)
    ratio = t_base / t_ours
    base_demo = max(worst_violation([y], baseline_durations(y, v_max, a_max), v_max, a_max) for y in demos)
    ours_demo = max(worst_violation([y], time_optimal_durations(y, v_max, a_max), v_max, a_max) for y in demos)
    print(f"{name}: baseline {t_base * 1e3:8.1f} ms (T = {h_base.sum():.3f} s, worst violation "
          f"{worst_violation(demos, h_base, v_max, a_max):.2e}) | ours {t_ours * 1e3:6.1f} ms "
          f"(T = {h_ours.sum():.3f} s, worst violation {worst_violation(demos, h_ours, v_max, a_max):.2e})"
          f" | speed-up {ratio:.1f}x")
    print(f"  per-demonstration optima break the limits by up to {base_demo:.2e} (baseline) "
          f"and {ours_demo:.2e} (ours), relative")
    return ratio


def main() -> None:
    _blas = single_threaded_blas()  # same conditions for both (see kp_promp.runtime)  # noqa: F841
    rng = np.random.default_rng(0)
    print(f"timing phase for 8 demonstrations, median of {REPEATS} runs")
    run_case("pick-and-place (5 key positions, 3-D, 0.15 m/s, 2 m/s^2)", pick_and_place_demos(rng), 0.15, 2.0)
    run_case("joint space (10 key positions, 7 DoF, 1 rad/s, 3 rad/s^2)", joint_space_demos(rng), 1.0, 3.0)


if __name__ == "__main__":
    main()
