"""Benchmark: online re-timing (kp_promp.retiming) against the fixed offline timing and TOPP-RA.

1. Limits along the fused mean trajectory the controller tracks (position reference of
   eq. 8: ``Phi mu_w`` and its derivatives at each cycle's phase), over a whole run, with
   the fixed offline timing and with re-timing, peak ``|v| / v_max`` and ``|a| / a_max`` per
   axis (> 1: the limit is broken), the total duration, and the largest step of the
   reference position between two cycles (where a new fusion makes it jump):
   - the handover: the bundled model ``bags/model.json`` fed the committed run
     ``bags/handover.mcap`` (drill poses, filtered as the node does, and joint states in
     log order; the pusher moves the drill twice before the grasp);
   - the eight example demonstrations (``kp_promp/data/examples``) with a scripted push of
     the drill (8.5 cm away, 0.2 s) in closed loop on Pinocchio's Panda;
   - test_retiming's case: the synthetic skill with the drill pushed beyond where it was
     demonstrated (the bundled cases stay within the conservative common timing's limits).
2. Time to re-time the rest of a 5- and a 10-key motion after a push (p50, p99), with the
   numpy constraints and with the compiled ones of :mod:`kp_promp.kernels` (numba), in the
   same run.
3. The duration of the re-timed rest against TOPP-RA (``toppra``) re-timing the same
   geometric path under the same per-axis limits from the same start velocity, in the same
   run: TOPP-RA is the time-optimal parametrisation of that path (a lower bound for any
   timing of it, ignoring acceleration continuity).

Run: ``.venv/bin/python benchmarks/bench_retiming.py``
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from kp_promp.basis import InitialStateBasis, OptimalBasis  # noqa: E402
from kp_promp.demonstration import example_paths, load_demonstrations  # noqa: E402
from kp_promp.model import KPModel, learn  # noqa: E402
from kp_promp.retiming import rest_constraint_ratios, retime_rest  # noqa: E402
from kp_promp.robot import PandaModel  # noqa: E402
from kp_promp.runtime import single_threaded_blas  # noqa: E402
from kp_promp.skill import ControllerGains, SkillController  # noqa: E402
from kp_promp.timing import time_optimal_timing  # noqa: E402
from kp_promp.transforms import Pose  # noqa: E402

REPEATS = 40


def handover_run(retiming: bool) -> tuple[np.ndarray, SkillController]:
    """Reference states (cycles, 3, 3) of the handover replayed into the core, as the node feeds it."""
    from kp_promp.ros.bag import read_messages
    from kp_promp.ros.demo import run_events
    from kp_promp.ros.replay import replay_cycles
    bag = ROOT / "bags" / "handover.mcap"
    # the run starts at the state its started event names (the sim's reset: its clock runs on)
    start = run_events([json.loads(m.data) for _, m, _ in read_messages(bag, ["/kp_controller/events"])])[0]["stamp"]
    stream = ((topic, message) for topic, message, _ in read_messages(bag, ["/joint_states", "/drill/pose"]))
    states, skill = [], None
    for skill, _ in replay_cycles(stream, KPModel.load(ROOT / "bags" / "model.json"), start,
                                  ControllerGains(payload_mass=1.0), retiming=retiming):
        states.append(skill.reference_state())
    return np.array(states), skill


def pushed_run(retiming: bool) -> tuple[np.ndarray, SkillController]:
    """The example model in closed loop on Pinocchio; the drill is pushed 8 cm away over 0.2 s at t = 1 s."""
    from scipy.spatial.transform import Rotation
    from kp_promp.robot import READY_CONFIGURATION
    model = learn(load_demonstrations(example_paths()), 0.15, 2.0)
    robot = PandaModel()
    skill = SkillController(model, ControllerGains(payload_mass=1.0), robot, retiming=retiming)

    def drill(t: float) -> dict:
        s = min(max((t - 1.0) / 0.2, 0.0), 1.0)
        return {"drill": Pose(np.array([0.5 + 0.06 * s, -0.3 - 0.06 * s, 0.0]),
                              Rotation.from_euler("z", 0.2 + 0.3 * s).as_quat())}

    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    skill.start(q, dq, drill(0.0))
    states = []
    for i in range(int(40 / dt)):
        if i % 33 == 0:
            skill.set_frames(drill(i * dt))
        result = skill.step(q, dq, dt)
        states.append(skill.reference_state())
        dq = dq + robot.forward_dynamics(q, dq, result.torque) * dt
        q = q + dq * dt
        if result.done:
            break
    return np.array(states), skill


def beyond_run(retiming: bool) -> tuple[np.ndarray, SkillController]:
    """test_retiming's case: the synthetic skill, the drill pushed beyond the demonstrations at 0.8 s (arm still)."""
    from synthetic import demo_set, drill_pose
    from kp_promp.robot import READY_CONFIGURATION
    model = learn(demo_set(0, 8), 0.15, 2.0)
    skill = SkillController(model, robot=PandaModel(), retiming=retiming)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    skill.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    states = []
    for i in range(20000):
        if i == 800:
            skill.set_frames({"drill": drill_pose(0.72, -0.55, 0.3)})
        result = skill.step(q, dq, 0.001)
        states.append(skill.reference_state())
        if result.done:
            break
    return np.array(states), skill


def peaks(states: np.ndarray, model) -> tuple[np.ndarray, np.ndarray]:
    return np.abs(states[:, 1]).max(axis=0) / model.v_max, np.abs(states[:, 2]).max(axis=0) / model.a_max


def limits_report() -> None:
    print("peak |v|/v_max and |a|/a_max per axis (x, y, z) along the tracked mean (> 1 breaks the limit)")
    for name, run in (("handover (bags/handover.mcap)", handover_run),
                      ("examples + scripted push (closed loop)", pushed_run),
                      ("synthetic, pushed beyond the demos", beyond_run)):
        for retiming in (False, True):
            states, skill = run(retiming)
            v, a = peaks(states, skill.model)
            label = "re-timed" if retiming else "fixed   "
            step = np.abs(np.diff(states[:, 0], axis=0)).max()  # a new fusion's jump, or a cycle's motion
            print(f"  {name:40s} {label}: v {np.array2string(v, precision=3)}, a {np.array2string(a, precision=3)}"
                  f", duration {skill.plan.duration:6.3f} s ({skill.retimings} re-timings), largest reference "
                  f"step between cycles {step * 1e3:.2f} mm")


def push_case(rng: np.random.Generator, n_key: int):
    """Key positions, their offline timing, a switch state in the first two segments and pushed rest keys."""
    if n_key == 5:
        keys = np.array([[0.45, 0.0, 0.45], [0.55, -0.25, 0.20], [0.55, -0.25, 0.08], [0.45, 0.30, 0.30],
                         [0.45, 0.30, 0.15]]) + rng.normal(size=(5, 3)) * [0.03, 0.03, 0.01]
    else:
        keys = np.array([0.4, 0.0, 0.4]) + np.cumsum(rng.normal(size=(n_key, 3)) * 0.08, axis=0)
    timing = time_optimal_timing(keys, 0.15, 2.0)
    basis = OptimalBasis(timing.durations, 3)
    w = np.vstack([keys, np.zeros((2, 3))])
    switch = rng.uniform(0.2, 0.9) * basis.knots[1]
    start = basis.rows_at(switch) @ w
    pushed = keys[1:] + np.where(np.arange(n_key - 1)[:, None] < 2, rng.normal(size=3) * 0.04, 0.0)
    guess = np.diff(np.concatenate([[switch], basis.knots[1:]]))
    return start, pushed, guess, basis.duration - switch


def toppra_duration(basis: InitialStateBasis, w: np.ndarray, v0_scale: float = 1.0) -> float:
    """TOPP-RA's shortest traversal of our path (positions over our time as the path parameter)."""
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    toppra.setup_logging("ERROR")
    s = np.concatenate([np.linspace(a, b, 40, endpoint=False) for a, b in zip(basis.knots[:-1], basis.knots[1:])]
                       + [[basis.duration]])
    path = toppra.SplineInterpolator(s, basis.trajectory(w, s), bc_type=((1, basis.trajectory(w, 0.0, 1)), "clamped"))
    limits = [constraint.JointVelocityConstraint(np.full(3, 0.15)),
              constraint.JointAccelerationConstraint(np.full(3, 2.0))]
    solver = algo.TOPPRA(limits, path, gridpoints=np.linspace(0, basis.duration, 1001),
                         parametrizer="ParametrizeSpline")
    trajectory = solver.compute_trajectory(sd_start=v0_scale, sd_end=0.0)
    return float("nan") if trajectory is None else float(trajectory.duration)


def speed_and_toppra_report() -> None:
    from kp_promp import kernels
    compiled = kernels.warm_up()
    rng = np.random.default_rng(0)
    for n_key in (5, 10):
        times, fast_times, ratios, fixed, feasible, broken, worst = [], [], [], [], 0, 0, []
        for _ in range(REPEATS):
            start, pushed, guess, fixed_rest = push_case(rng, n_key)
            begin = time.perf_counter()
            result = retime_rest(start, pushed, 0.15, 2.0, guess=guess)
            times.append(time.perf_counter() - begin)
            if compiled:
                begin = time.perf_counter()
                retime_rest(start, pushed, 0.15, 2.0, guess=guess, compiled=True)
                fast_times.append(time.perf_counter() - begin)
            fixed_peak = np.abs(rest_constraint_ratios(start, pushed, guess, 0.15, 2.0)).max()
            broken += fixed_peak > 1.0
            if not result.feasible:
                worst.append((result.peak_ratio, fixed_peak))
                continue
            feasible += 1
            basis = InitialStateBasis(result.durations, 3)
            w = np.vstack([start[0], pushed, start[1], np.zeros(3), start[2]])
            ours = float(result.durations.sum())
            ratios.append(ours / toppra_duration(basis, w))
            fixed.append(ours / fixed_rest)
        ms, fast = np.array(times) * 1e3, np.array(fast_times) * 1e3
        ratios = np.array(ratios)
        print(f"re-time the rest of a {n_key:2d}-key motion after a push: p50 {np.percentile(ms, 50):6.1f} ms, "
              f"p99 {np.percentile(ms, 99):6.1f} ms ({REPEATS} pushes, {feasible} feasible)"
              + (f"; compiled constraints p50 {np.percentile(fast, 50):5.1f} ms, p99 {np.percentile(fast, 99):6.1f} ms "
                 f"(numpy / compiled p50 {np.percentile(ms, 50) / np.percentile(fast, 50):.1f})" if compiled else ""))
        print(f"  duration of the re-timed rest / TOPP-RA on the same path and limits: median "
              f"{np.nanmedian(ratios):.3f}, range {np.nanmin(ratios):.3f}-{np.nanmax(ratios):.3f}; "
              f"/ the fixed timing's rest: median {np.median(fixed):.3f} (the fixed timing breaks the limits in "
              f"{broken} of {REPEATS})")
        for peak, fixed_peak in worst:
            print(f"  no feasible re-timing: the best breaks the limits by a peak ratio {peak:.3f} "
                  f"(the fixed timing: {fixed_peak:.3f})")


def main() -> None:
    _blas = single_threaded_blas()  # noqa: F841
    sys.path.insert(0, str(ROOT / "test"))
    limits_report()
    speed_and_toppra_report()


if __name__ == "__main__":
    main()
