"""Online re-timing (kp_promp.retiming): the initial-state basis, exact limits after a push, the switch, threads."""

import threading
import time

import numpy as np
import pytest
from synthetic import demo_set, drill_pose

import kp_promp.skill as skill_module
from kp_promp.basis import InitialStateBasis, OptimalBasis
from kp_promp.model import learn
from kp_promp.retiming import Superseded, rest_constraint_ratios, retime_rest
from kp_promp.robot import READY_CONFIGURATION, PandaModel
from kp_promp.skill import SkillController
from kp_promp.transforms import Pose
from kp_promp.timing import time_optimal_timing
from kp_promp.worker import LatestRequestWorker

V_MAX, A_MAX = 0.15, 2.0
START_DRILL = drill_pose(0.5, -0.3, 0.3)
PUSHED_DRILL = drill_pose(0.72, -0.55, 0.3)  # beyond the demonstrations: the fixed timing breaks v_max
PUSH_CYCLE = 800


def random_case(rng, n_seg, d=3, rest=()):
    h = rng.uniform(0.3, 2.0, n_seg)
    w = np.vstack([rng.normal(size=(n_seg + 1, d)), rng.normal(size=d), np.zeros(d), rng.normal(size=d)])
    return InitialStateBasis(h, d, rest), w


def brute_force_trajectory(h, w, t):
    """The spline of InitialStateBasis by one dense solve for the raw polynomial coefficients (1 DoF)."""
    n_seg = len(h)
    size = 5 + 4 * (n_seg - 1)
    offsets = [0] + [5 + 4 * k for k in range(n_seg - 1)]
    degree = [4] + [3] * (n_seg - 1)

    def row(seg, tau, derivative):
        out = np.zeros(size)
        for k in range(derivative, degree[seg] + 1):
            out[offsets[seg] + k] = np.prod(range(k - derivative + 1, k + 1)) * tau ** (k - derivative)
        return out

    keys, v0, vn, a0 = w[:n_seg + 1], w[n_seg + 1], w[n_seg + 2], w[n_seg + 3]
    rows, rhs = [row(0, 0.0, 0), row(0, 0.0, 1), row(0, 0.0, 2), row(n_seg - 1, h[-1], 1)], [keys[0], v0, a0, vn]
    for seg in range(n_seg):
        rows.append(row(seg, h[seg], 0))
        rhs.append(keys[seg + 1])
        if seg > 0:
            rows.append(row(seg, 0.0, 0))
            rhs.append(keys[seg])
            for derivative in (1, 2):
                rows.append(row(seg - 1, h[seg - 1], derivative) - row(seg, 0.0, derivative))
                rhs.append(0.0)
    coefficients = np.linalg.solve(np.array(rows), np.array(rhs))
    knots = np.concatenate([[0.0], np.cumsum(h)])
    seg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, n_seg - 1)
    return np.array([row(s, x - knots[s], 0) @ coefficients for s, x in zip(seg, t)])


def test_initial_state_basis_matches_a_brute_force_solve_and_finite_differences():
    rng = np.random.default_rng(0)
    for n_seg in (1, 2, 4):
        basis, w = random_case(rng, n_seg, d=1)
        t = np.linspace(0.0, basis.duration, 2001)
        np.testing.assert_allclose(basis.trajectory(w, t)[:, 0], brute_force_trajectory(basis.durations, w[:, 0], t),
                                   atol=1e-9)
        np.testing.assert_allclose(basis.rows_at(0.0) @ w, w[[0, n_seg + 1, n_seg + 3]], atol=1e-12)
        np.testing.assert_allclose(basis.trajectory(w, basis.knots), w[:n_seg + 1], atol=1e-12)
        # velocity and acceleration rows are the derivatives of the position rows
        for tau in rng.uniform(0.0, basis.duration, 20):
            step = 1e-6
            rows = [basis.rows_at(float(np.clip(x, 0.0, basis.duration))) for x in (tau - step, tau, tau + step)]
            if np.searchsorted(basis.knots, tau - step) != np.searchsorted(basis.knots, tau + step):
                continue  # straddles a knot
            np.testing.assert_allclose((rows[2][0] - rows[0][0]) / (2 * step), rows[1][1], atol=1e-6)
            np.testing.assert_allclose((rows[2][1] - rows[0][1]) / (2 * step), rows[1][2], atol=1e-5)
        # C2 at every interior knot
        for knot in basis.knots[1:-1]:
            left = basis.rows_at(float(np.nextafter(knot, 0.0))) @ w
            np.testing.assert_allclose(left, basis.rows_at(float(knot)) @ w, atol=1e-6)


def test_it_is_the_paper_spline_when_the_start_acceleration_is_the_spline_s_own():
    rng = np.random.default_rng(1)
    h, keys, v0 = rng.uniform(0.5, 2.0, 4), rng.normal(size=(5, 3)), rng.normal(size=3)
    paper = OptimalBasis(h, 3)
    w = np.vstack([keys, v0, np.zeros(3)])
    a0 = paper.rows_at(0.0)[2] @ w
    ours = InitialStateBasis(h, 3)
    t = np.linspace(0.0, paper.duration, 500)
    np.testing.assert_allclose(ours.trajectory(np.vstack([w, a0]), t), paper.trajectory(w, t), atol=1e-12)


def test_extrema_are_exact_on_the_quartic_and_the_cubics():
    rng = np.random.default_rng(2)
    for _ in range(30):
        n_seg = int(rng.integers(1, 5))
        basis, w = random_case(rng, n_seg, rest=(1,) if n_seg > 2 else ())
        max_v, max_a = basis.extrema(w)
        for n in range(n_seg):
            tau = np.linspace(0.0, basis.durations[n], 3001)
            powers = np.array([[0, 1, 2 * x, 3 * x * x, 4 * x**3] for x in tau]), \
                np.array([[0, 0, 2, 6 * x, 12 * x * x] for x in tau])
            v, a = (np.abs(p @ basis.coefficients[n] @ w).max(axis=0) for p in powers)
            assert np.all(v <= max_v[n] * (1 + 1e-12) + 1e-12) and np.all(a <= max_a[n] * (1 + 1e-12) + 1e-12)
            np.testing.assert_allclose(max_v[n], v, rtol=1e-6)
            np.testing.assert_allclose(max_a[n], a, rtol=1e-6)


def pushed_rest(seed):
    """A 5-key motion timed offline, the state at a switch in its first segment, the rest keys pushed."""
    rng = np.random.default_rng(seed)
    keys = np.array([[0.45, 0.0, 0.45], [0.55, -0.25, 0.20], [0.55, -0.25, 0.08], [0.45, 0.30, 0.30],
                     [0.45, 0.30, 0.15]])
    timing = time_optimal_timing(keys, V_MAX, A_MAX)
    basis = OptimalBasis(timing.durations, 3)
    switch = rng.uniform(0.3, 0.8) * basis.knots[1]
    start = basis.rows_at(switch) @ np.vstack([keys, np.zeros((2, 3))])
    pushed = keys[1:] + np.where(np.arange(4)[:, None] < 2, [0.06, -0.08, 0.0], 0.0)
    fixed = np.diff(np.concatenate([[switch], basis.knots[1:]]))
    return start, pushed, fixed


@pytest.mark.parametrize("seed", range(4))
def test_the_retimed_rest_meets_the_limits_exactly_where_the_fixed_timing_breaks_them(seed):
    start, pushed, fixed = pushed_rest(seed)
    w = np.vstack([start[0], pushed, start[1], np.zeros(3), start[2]])
    assert np.max(np.abs(rest_constraint_ratios(start, pushed, fixed, V_MAX, A_MAX))) > 1.01
    result = retime_rest(start, pushed, V_MAX, A_MAX, guess=fixed)
    assert result.feasible
    basis = InitialStateBasis(result.durations, 3)
    max_v, max_a = basis.extrema(w)  # analytic
    peak = max(np.max(max_v) / V_MAX, np.max(max_a) / A_MAX)
    assert 1 - 1e-6 <= peak <= 1 + 1e-12, "exactly on the limits, never beyond"
    t = np.linspace(0.0, basis.duration, 40001)  # dense
    assert np.abs(basis.trajectory(w, t, 1)).max() <= V_MAX * (1 + 1e-12)
    assert np.abs(basis.trajectory(w, t, 2)).max() <= A_MAX * (1 + 1e-12)
    np.testing.assert_allclose(basis.trajectory(w, basis.knots[1:]), pushed, atol=1e-12)  # the same keys
    np.testing.assert_allclose(basis.rows_at(0.0) @ w, start, atol=1e-12)  # from the switch state


def test_the_runs_after_the_first_rest_knot_keep_the_limits_with_the_rest_knots_they_were_timed_for():
    """As the plate's rest: a run to a rest knot, a stop (a repeated key), a push through a key that is
    not a rest, a retract. The runs after the first rest knot are timed rest to rest (as offline); the
    basis built with the returned rest knots must meet the limits exactly there too (a rest knot
    shifted by one between the timing and the basis broke v_max by 2.7 % on the plate)."""
    start = np.array([[0.50, -0.05, 0.30], [0.0, -0.06, 0.02], [0.0, 0.3, 0.0]])
    keys = np.array([[0.52, -0.20, 0.20], [0.52, -0.20, 0.20], [0.52, -0.20, 0.10], [0.53, -0.07, 0.10],
                     [0.53, -0.07, 0.22], [0.55, 0.00, 0.30]])
    result = retime_rest(start, keys, V_MAX, A_MAX, rest_knots=[1, 2, 3])
    assert result.feasible and result.rest_knots == (1, 2, 3)
    basis = InitialStateBasis(result.durations, 3, result.rest_knots)
    w = np.vstack([start[0], keys, start[1], np.zeros(3), start[2]])
    max_v, max_a = basis.extrema(w)
    assert max(np.max(max_v) / V_MAX, np.max(max_a) / A_MAX) <= 1 + 1e-9
    later = basis.knots >= basis.knots[3]
    assert np.max(max_v[later[:-1]] / V_MAX) >= 1 - 1e-6, "the run after the last rest knot is on its limits"
    t = np.linspace(0.0, basis.duration, 40001)
    assert np.abs(basis.trajectory(w, t, 1)).max() <= V_MAX * (1 + 1e-9)
    np.testing.assert_allclose(basis.trajectory(w, basis.knots[1:]), keys, atol=1e-12)


@pytest.fixture(scope="module")
def model():
    return learn(demo_set(0, 8), V_MAX, A_MAX)


@pytest.fixture(scope="module")
def robot():
    return PandaModel()


def run_push(model, robot, retiming, cycles=3000, before_push=None):
    """The arm held still (open loop: the reference does not depend on it), the drill pushed at PUSH_CYCLE."""
    controller = SkillController(model, robot=robot, retiming=retiming)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": START_DRILL})
    states = []
    for i in range(cycles):
        if i == PUSH_CYCLE:
            if before_push is not None:
                before_push(controller)
            controller.set_frames({"drill": PUSHED_DRILL})
        controller.step(q, dq, 0.001)
        states.append(controller.reference_state())
    return controller, np.array(states)


def test_after_a_push_the_skill_keeps_the_limits_the_fixed_timing_breaks(model, robot):
    fixed, fixed_states = run_push(model, robot, retiming=False)
    assert np.abs(fixed_states[:, 1]).max() > 1.1 * V_MAX, "the scenario must break the limits with the fixed timing"
    controller, states = run_push(model, robot, retiming=True)
    plan = controller.plan
    assert len(plan.links) == 2, "one re-timing, at the push"
    link, weights = plan.links[-1], controller._active.link_weights[-1]
    # per cycle (dense) and analytically over the whole re-timed rest
    assert np.abs(states[:, 1]).max() <= V_MAX * (1 + 1e-9) and np.abs(states[:, 2]).max() <= A_MAX * (1 + 1e-9)
    max_v, max_a = link.basis.extrema(weights.mean)
    assert np.max(max_v) <= V_MAX * (1 + 1e-9) and np.max(max_a) <= A_MAX * (1 + 1e-9)
    t = np.linspace(0.0, link.basis.duration, 20001)
    assert np.abs(link.basis.trajectory(weights.mean, t, 1)).max() <= V_MAX * (1 + 1e-9)
    # the same key positions reached: the fused ones, at the new key times
    keys = controller.weights.mean[:15].reshape(5, 3)
    reached = link.basis.trajectory(weights.mean, plan.key_times[link.first_key:] - link.start)
    np.testing.assert_allclose(reached, keys[link.first_key:], atol=1e-12)
    assert max(np.max(max_v) / V_MAX, np.max(max_a) / A_MAX) >= 1 - 1e-6, "the shortest: a limit binds"


def test_the_switch_is_continuous_in_position_velocity_and_acceleration(model, robot):
    seen = {}

    def before(controller):
        seen["phase"], seen["state"] = controller.phase, controller.reference_state()

    controller, states = run_push(model, robot, retiming=True, cycles=PUSH_CYCLE + 3, before_push=before)
    plan, weights = controller.plan, controller._active.link_weights[-1]
    link = plan.links[-1]
    assert link.start == seen["phase"]
    np.testing.assert_allclose(link.basis.rows_at(0.0) @ weights.mean.reshape(-1, 3), seen["state"], rtol=0, atol=1e-12)
    # the first cycles after the push move the reference by what the motion does in a cycle, no more
    step = np.abs(np.diff(states[PUSH_CYCLE - 2:PUSH_CYCLE + 2], axis=0))
    assert step[:, 0].max() < 2 * V_MAX * 1e-3 and step[:, 1].max() < 2 * A_MAX * 1e-3
    fixed, fixed_states = run_push(model, robot, retiming=False, cycles=PUSH_CYCLE + 3)
    assert np.abs(np.diff(fixed_states[PUSH_CYCLE - 1:PUSH_CYCLE + 1], axis=0))[:, 0].max() > 1e-3, \
        "with the fixed timing the same push makes the reference jump"


def test_without_a_move_the_offline_timing_is_kept_bit_for_bit(model, robot):
    runs = []
    for retiming in (False, True):
        controller = SkillController(model, robot=robot, retiming=retiming)
        q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
        controller.start(q, dq, {"drill": START_DRILL})
        torques = []
        for i in range(300):
            if i % 33 == 0:
                controller.set_frames({"drill": START_DRILL})
            torques.append(controller.step(q, dq, 0.001).torque)
        assert len(controller.plan.links) == 1
        runs.append(np.array(torques))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_running_computation_is_superseded_not_queued():
    started, gate, results, calls = threading.Event(), threading.Event(), [], []

    def compute(request, checkpoint):
        calls.append(request)
        if request == "a":
            started.set()
            gate.wait()
        checkpoint()
        results.append(request)

    worker = LatestRequestWorker(compute)
    try:
        worker.submit("a")
        assert started.wait(10)
        worker.submit("b")  # waiting behind "a" ...
        worker.submit("c")  # ... and replaced by "c" before it ever ran
        gate.set()
        assert worker.wait_idle(10)
        assert calls == ["a", "c"] and results == ["c"]
        assert worker.superseded == 1 and worker.completed == 1 and worker.error is None
    finally:
        worker.close()


def test_a_retiming_running_when_the_next_pose_arrives_is_superseded(model, robot, monkeypatch):
    started, gate, real = threading.Event(), threading.Event(), skill_module.retimed_plan

    def blocking(*args, **kwargs):
        if not started.is_set():
            started.set()
            gate.wait()
        return real(*args, **kwargs)  # its checkpoint raises at once when superseded

    monkeypatch.setattr(skill_module, "retimed_plan", blocking)
    controller = SkillController(model, robot=robot, retiming=True, background=True)
    try:
        q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
        controller.start(q, dq, {"drill": START_DRILL})
        for _ in range(100):
            controller.step(q, dq, 0.001)
        controller.set_frames({"drill": PUSHED_DRILL})
        assert started.wait(30), "the push starts a re-timing"
        second = drill_pose(0.7, -0.52, 0.3)
        controller.set_frames({"drill": second})
        active_before = controller._active
        controller.step(q, dq, 0.001)
        assert controller._active is active_before, "nothing new is published while the computation runs"
        gate.set()
        assert controller._worker.wait_idle(60)
        assert controller._worker.superseded == 1 and controller._worker.completed == 1
        controller.step(q, dq, 0.001)
        reference = SkillController(model, robot=robot, retiming=False)
        reference.start(q, dq, {"drill": START_DRILL})
        # the worker fuses with the compiled kernels (test/conftest.py warms them up), replan with numpy:
        # the same to rounding (test_the_compiled_fusion_equals_the_numpy_one), the first pose's centimetres away
        np.testing.assert_allclose(controller.weights.mean, reference.replan({"drill": second}).weights.mean,
                                   rtol=1e-12, atol=1e-12)
        assert len(controller.plan.links) == 2, "the second pose's re-timing is in force"
    finally:
        controller.close()


def test_the_threaded_hand_over_is_race_free(model, robot):
    controller = SkillController(model, robot=robot, retiming=True, background=True)
    stop = threading.Event()
    try:
        q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
        controller.start(q, dq, {"drill": START_DRILL})
        rng = np.random.default_rng(0)
        poses = [drill_pose(0.5 + 0.2 * s, -0.3 - 0.2 * s, 0.3) for s in rng.uniform(0.0, 1.0, 50)]

        def camera():
            for pose in poses:
                if stop.is_set():
                    return
                controller.set_frames({"drill": pose})
                controller._worker.wait_idle(5) if rng.random() < 0.3 else None

        thread = threading.Thread(target=camera)
        thread.start()
        seen, cycles = set(), 0
        # cycles until the camera is through and several updates were taken over (on a loaded machine
        # the worker may finish few of them per 1000 cycles); at most 5 s of phase, before the first grasp
        # (5.5 s: the poses are frozen from a grasp on, and no update would be taken over after it)
        while (thread.is_alive() or len(seen) <= 3) and cycles < 10_000:
            cycles += 1
            controller.step(q, dq, 0.0005)
            time.sleep(0)  # yield the interpreter lock, as a node's executor does waiting for the next state
            seen.add(id(controller._active))
            active = controller._active
            assert len(active.link_weights) == len(active.plan.links)
            for link, weights in zip(active.plan.links, active.link_weights):
                assert weights.mean.size == 3 * link.basis.n_weights
            np.testing.assert_array_equal(active.plan.links[-1].weights(active.weights).mean,
                                          active.link_weights[-1].mean)
            assert np.all(np.diff(active.plan.key_times) > 0)
            state = controller.reference_state()
            assert np.all(np.isfinite(state))
        stop.set()
        thread.join(30)
        assert len(seen) > 3, "updates were handed over while the cycles ran"
        assert controller._worker.error is None
    finally:
        stop.set()
        controller.close()


def test_superseded_is_what_a_checkpoint_raises():
    worker = LatestRequestWorker(lambda request, checkpoint: None)
    worker.close()
    with pytest.raises(RuntimeError):
        worker.submit(1)
    assert issubclass(Superseded, Exception)


def test_the_compiled_fusion_equals_the_numpy_one(model):
    from kp_promp import kernels
    if not kernels.warm_up():
        pytest.skip("numba is not installed (or KP_PROMP_NUMBA=0): the numpy fusion runs")
    rng = np.random.default_rng(3)
    for _ in range(10):
        pose = {"drill": drill_pose(rng.uniform(0.36, 0.64), rng.uniform(-0.48, -0.2), rng.uniform(-0.9, 1.0))}
        numpy_weights, compiled_weights = (model.weight_distribution(pose, compiled=c) for c in (False, True))
        scale = np.abs(numpy_weights.covariance).max()
        np.testing.assert_allclose(compiled_weights.mean, numpy_weights.mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(compiled_weights.covariance, numpy_weights.covariance, rtol=0, atol=1e-12 * scale)
        for a, b in zip(model.key_orientations(pose), model.key_orientations(pose, compiled=True)):
            np.testing.assert_allclose(b.mean, a.mean, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.covariance, a.covariance, rtol=0, atol=1e-12 * np.abs(a.covariance).max())


def test_the_orientation_target_runs_on_across_the_switch(model, robot):
    targets = []

    def record(controller):
        targets.append(controller._orientation_target(controller._active).mean)

    controller = SkillController(model, robot=robot, retiming=True)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": START_DRILL})
    for i in range(PUSH_CYCLE + 50):
        if i == PUSH_CYCLE:
            controller.set_frames({"drill": PUSHED_DRILL})
        controller.step(q, dq, 0.001)
        record(controller)
    assert controller.retimings == 1
    steps = [np.linalg.norm(a - b) for a, b in zip(targets[:-1], targets[1:])]
    # the pose moved the key orientations (a jump, as with the fixed timing); around it the target moves smoothly
    assert max(steps[:PUSH_CYCLE - 1]) < 1e-3 and max(steps[PUSH_CYCLE + 1:]) < 1e-3


def test_a_switch_ahead_changes_nothing_before_it(model, robot):
    """As with a background worker: the re-timing's switch lies ahead of the phase at adoption."""
    from kp_promp.retiming import retimed_plan
    controller = SkillController(model, robot=robot, retiming=True)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": START_DRILL})
    for _ in range(PUSH_CYCLE):
        controller.step(q, dq, 0.001)
    old = controller._active
    fused = controller.replan({"drill": PUSHED_DRILL}).weights
    switch = controller.phase + 0.05
    plan, _, first = retimed_plan(old.plan, old.link_weights, fused, switch, model.v_max, model.a_max,
                                  model.timing.rest_knots, model.timing.stops, now=controller.phase)
    new_link = plan.links[-1]
    new_weights = new_link.weights(fused)
    for t in np.linspace(controller.phase, switch, 7):
        assert plan.link_index(t) == (len(plan.links) - 1 if t >= switch else 0)
        np.testing.assert_allclose(plan.fraction(t)[1], old.plan.fraction(t)[1], rtol=0, atol=1e-12)
    before = old.plan.links[0].basis.rows_at(switch) @ old.link_weights[0].mean.reshape(-1, 3)
    np.testing.assert_allclose(new_link.basis.rows_at(0.0) @ new_weights.mean.reshape(-1, 3), before, atol=1e-12)


def test_the_compiled_rest_constraints_equal_the_numpy_ones():
    from kp_promp import kernels
    from kp_promp.retiming import _RestConstraints
    if not kernels.warm_up():
        pytest.skip("numba is not installed (or KP_PROMP_NUMBA=0)")
    rng = np.random.default_rng(4)
    for _ in range(50):
        n_seg, d = int(rng.integers(1, 8)), int(rng.integers(1, 4))
        start, keys = rng.normal(size=(3, d)) * [[0.3], [0.1], [0.5]], rng.normal(size=(n_seg, d)) * 0.3
        numpy_rows, compiled_rows = (_RestConstraints(start, keys, np.zeros(d), np.full(d, V_MAX), np.full(d, A_MAX),
                                                      compiled=c) for c in (False, True))
        assert compiled_rows.compiled
        h = rng.uniform(0.3, 3.0, n_seg)
        (values, jac), (fast_values, fast_jac) = numpy_rows.ratios(h), compiled_rows.ratios(h)
        np.testing.assert_allclose(fast_values, values, rtol=0, atol=1e-12 * max(1.0, np.abs(values).max()))
        np.testing.assert_allclose(fast_jac, jac, rtol=0, atol=1e-12 * max(1.0, np.abs(jac).max()))
    start, pushed, fixed = pushed_rest(0)
    slow, fast = (retime_rest(start, pushed, V_MAX, A_MAX, guess=fixed, compiled=c) for c in (False, True))
    np.testing.assert_allclose(fast.durations, slow.durations, rtol=1e-6)
    assert fast.feasible and fast.peak_ratio <= 1.0


def test_without_a_feasible_timing_it_breaks_the_limits_least_and_less_than_the_fixed_one():
    """A push right before a key position: v_z near its limit, the key now 10 cm up; the quartic cannot turn in time."""
    start = np.array([[0.375191, 0.005763, 0.431714], [-0.082095, 0.031376, 0.149531],
                      [-0.210851, 0.018439, 0.043934]])
    keys = np.array([[0.347552, 0.035027, 0.536685], [0.27537, 0.035098, 0.530759], [0.311201, 0.008577, 0.459592]])
    fixed = np.array([0.268017, 0.733259, 0.44389])
    result = retime_rest(start, keys, V_MAX, A_MAX, guess=fixed, rest_knots=[2])
    fixed_peak = np.abs(rest_constraint_ratios(start, keys[:2], fixed[:2], V_MAX, A_MAX)).max()
    assert not result.feasible and fixed_peak > 3.0
    assert result.peak_ratio < 1.01, "within 1 % where the fixed timing breaks them by a factor of 3"
    ratios = rest_constraint_ratios(start, keys[:2], result.durations[:2], V_MAX, A_MAX)
    np.testing.assert_allclose(np.abs(ratios).max(), result.peak_ratio, rtol=1e-12)


def test_phase_slowing_and_retiming_compose_in_phase_time(model, robot):
    """Issue 16: a shove slows the phase (kp_promp.phase) while the drill is pushed (a re-timing, in phase time).

    Closed loop on Pinocchio's Panda: the re-timing switches while the phase runs slower than the clock,
    and the reference in time, the re-timed plan through the chain rule, stays continuous in position and
    velocity and within the limits (v <= v_max as r <= 1; a <= a_max r^2 + v_max |dr/dt|), its plan
    meets the limits exactly in phase time, passes through the fused key positions, and the arm reaches
    the grasp there.
    """
    from synthetic import GRASP_IN_DRILL

    from kp_promp.skill import ControllerGains
    gains = ControllerGains(phase_slowing_distance=1.0, phase_rate_time_constant=0.1)
    controller = SkillController(model, gains, robot=robot, retiming=True)
    pushed = drill_pose(0.56, -0.36, 0.3)
    shove_at, shove_for, force, push_at = 0.5, 0.4, np.array([0.0, 40.0, -20.0]), 0.75
    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    controller.start(q, dq, {"drill": START_DRILL})
    states, rates, switched_at, grasp = [], [], [], None
    for i in range(12000):
        if i == round(push_at / dt):
            assert controller.set_frames({"drill": pushed})
        result = controller.step(q, dq, dt)
        assert result.torque is not None, result.reason
        states.append(controller.reference_state())
        rates.append(controller.phase_rate)
        if result.retimed:
            switched_at.append(i)
        if any(e.action == "close" for e in result.events):
            grasp = result.position
            break
        jacobian = robot.kinematics(q, dq)[2]
        shoved = shove_at <= i * dt < shove_at + shove_for
        ddq = robot.forward_dynamics(q, dq, result.torque + (jacobian[:3].T @ force if shoved else 0.0))
        dq = dq + ddq * dt
        q = q + dq * dt
    states, rates = np.array(states), np.array(rates)
    assert grasp is not None, "the grasp was reached"
    assert switched_at == [round(push_at / dt)] and controller.retimings == 1
    assert rates[switched_at[0], 0] < 0.5, "the re-timing switched while the phase was slowed"
    # the reference in time: continuous (per cycle it moves by at most its derivative's bound times dt)
    v_bound, a_bound = V_MAX, A_MAX + V_MAX / gains.phase_rate_time_constant
    assert np.abs(np.diff(states[:, 0], axis=0)).max() <= v_bound * dt * 1.01
    assert np.abs(np.diff(states[:, 1], axis=0)).max() <= a_bound * dt * 1.01
    # within the limits: the velocity below v_max, the acceleration below a_max r^2 + v_max |dr/dt|
    assert np.abs(states[:, 1]).max() <= V_MAX * (1 + 1e-9)
    assert np.all(np.abs(states[:, 2]) <= (A_MAX * rates[:, :1]**2 + V_MAX * np.abs(rates[:, 1:])) * (1 + 1e-9))
    # the plan in phase time: exact extrema within the limits, through the fused key positions
    plan, weights = controller.plan, controller._active.link_weights[-1]
    link = plan.links[-1]
    max_v, max_a = link.basis.extrema(weights.mean)
    assert np.max(max_v) <= V_MAX * (1 + 1e-9) and np.max(max_a) <= A_MAX * (1 + 1e-9)
    keys = controller.weights.mean[:15].reshape(5, 3)
    reached = link.basis.trajectory(weights.mean, plan.key_times[link.first_key:] - link.start)
    np.testing.assert_allclose(reached, keys[link.first_key:], atol=1e-12)
    np.testing.assert_allclose(keys[2], pushed.apply(GRASP_IN_DRILL), atol=2e-3)
    assert np.linalg.norm(grasp - keys[2]) < 0.003


def run_noisy_camera(model, robot, options, push_at=800, cycles=4000, seed=0):
    """The drill seen at 30 Hz with 2 mm noise per axis (as the plate's camera), pushed beyond the
    demonstrations at ``push_at``; the arm held still. Re-timing cycles and the reference states."""
    controller = SkillController(model, robot=robot, retiming=options)
    rng = np.random.default_rng(seed)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": START_DRILL})
    switched, states = [], []
    for i in range(cycles):
        if i % 33 == 0:
            drill = PUSHED_DRILL if i >= push_at else START_DRILL
            controller.set_frames({"drill": Pose(drill.position + rng.normal(0.0, 0.002, 3) * [1, 1, 0],
                                                 drill.orientation)})
        if controller.step(q, dq, 0.001).retimed:
            switched.append(i)
        states.append(controller.reference_state())
    return controller, switched, np.array(states)


def test_a_noisy_camera_does_not_re_time_every_frame_with_a_margin_and_a_real_push_still_does(model, robot):
    """RetimingOptions.margin and threshold against a context that moves by camera noise (issue 16).

    With the defaults (5 mm, a re-timed rest on its limits) the noise re-times the rest at many
    camera frames after the push; with a 2 cm threshold and a 3 % margin only the push re-times, the
    rest stays within the limits (a noisy pose moves the plan by less than the margin) and is at
    most the margin slower than the re-timing without it."""
    _, noisy, _ = run_noisy_camera(model, robot, skill_module.RetimingOptions())
    assert len([i for i in noisy if i > PUSH_CYCLE]) > 10, "the noise re-times the default's plan on its limits"
    options = skill_module.RetimingOptions(threshold=0.02, margin=0.03)
    controller, switched, states = run_noisy_camera(model, robot, options)
    assert switched and PUSH_CYCLE <= switched[0] <= PUSH_CYCLE + 33, "the push re-times at its first frame"
    assert len(switched) <= 3, f"re-timed at cycles {switched}: the noise must not re-time"
    assert np.abs(states[:, 1]).max() <= V_MAX * (1 + options.limit_tolerance)
    assert np.abs(states[:, 2]).max() <= A_MAX * (1 + options.limit_tolerance)
    exact, _, _ = run_noisy_camera(model, robot, skill_module.RetimingOptions(threshold=0.02))
    assert controller.plan.duration <= exact.plan.duration * 1.03 + 0.05


def test_a_re_timing_that_would_stretch_the_rest_beyond_the_bound_is_not_switched_to(model, robot):
    """RetimingOptions.max_stretch: the push beyond the demonstrations re-times a rest longer than the
    offline one (the limits need it); with the bound at 1 the current timing is kept."""
    stretched, _ = run_push(model, robot, retiming=True)
    assert stretched.retimings == 1 and stretched.plan.duration > model.timing.total
    kept, states = run_push(model, robot, retiming=skill_module.RetimingOptions(max_stretch=1.0))
    assert kept.retimings == 0 and kept.plan.offline
    with pytest.raises(ValueError, match="max_stretch"):
        skill_module.RetimingOptions(max_stretch=0.5)
    with pytest.raises(ValueError, match="margin"):
        skill_module.RetimingOptions(margin=float("nan"))
