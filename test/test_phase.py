"""Phase slowing (kp_promp.phase, an extension): the law, the chain rule, and a pushed Panda."""

from dataclasses import replace

import numpy as np
import pytest
from synthetic import demo_set, drill_pose

from kp_promp.basis import OptimalBasis
from kp_promp.controller import TrajectoryTracker
from kp_promp.model import learn
from kp_promp.phase import PhaseRate, mahalanobis, scale_rows, target_rate
from kp_promp.robot import READY_CONFIGURATION, PandaModel
from kp_promp.skill import ControllerGains, SkillController

DT = 0.001
SLOWING = ControllerGains(phase_slowing_distance=1.0, phase_rate_time_constant=0.1)


def test_the_target_rate_is_one_on_the_mean_and_falls_with_the_distance():
    assert target_rate(0.0, 2.0) == 1.0
    assert target_rate(2.0, 2.0) == pytest.approx(0.5, rel=1e-15)
    rates = [target_rate(d, 2.0) for d in np.linspace(0.0, 50.0, 101)]
    assert np.all(np.diff(rates) < 0.0) and 0.0 < rates[-1] < 0.002
    covariance = np.diag([4.0, 1.0, 0.25])
    assert mahalanobis([2.0, 0.0, 0.0], covariance) == pytest.approx(1.0, rel=1e-15)
    assert mahalanobis([0.0, 0.0, 1.0], covariance) == pytest.approx(2.0, rel=1e-15)


def test_the_filtered_rate_is_continuous_bounded_monotone_in_the_phase_and_recovers():
    rng = np.random.default_rng(3)
    law = PhaseRate(scale=1.0, time_constant=0.05)
    distances = np.concatenate([np.zeros(100), rng.uniform(0.0, 30.0, 400), np.zeros(1000)])
    rates, derivatives = np.array([law.update(d, DT) for d in distances]).T
    assert np.all(rates[:100] == 1.0), "on the mean the phase runs with the clock"
    assert np.all((rates > 0.0) & (rates <= 1.0)), "the phase never goes backwards"
    # |dr/dt| <= (1 - exp(-dt/T)) / dt <= 1/T: the change of the rate is bounded, i.e. no jump
    assert np.abs(derivatives).max() <= 1.0 / law.time_constant * (1.0 + 1e-12)
    np.testing.assert_allclose(np.diff(rates), derivatives[1:] * DT, rtol=1e-12, atol=1e-15)
    assert rates[499] < 0.1, "pushed far off, the phase almost waits"
    # back on the mean, 1 - r decays by exp(-t / T): after 1 s by e^-20
    assert 1.0 - rates[-1] <= (1.0 - rates[499]) * np.exp(-1.0 / law.time_constant) * (1.0 + 1e-6)
    with pytest.raises(ValueError, match="distance scale"):
        PhaseRate(scale=0.0, time_constant=0.1)
    with pytest.raises(ValueError, match="time constant"):
        PhaseRate(scale=1.0, time_constant=float("nan"))


def test_the_scaled_rows_are_the_chain_rule_of_the_phase_in_time():
    """For tau(t) = t - 0.3 sin(t): x(tau(t))'s time derivatives by finite differences (h = 1e-4: error ~h^2)."""
    basis = OptimalBasis(np.array([1.5, 1.0, 1.5]), 1)
    weights = np.array([0.0, 0.2, 0.3, 0.5, 0.0, 0.0])

    def tau(t):
        return t - 0.3 * np.sin(t)

    def position(t):
        return basis.rows_at(tau(t))[0] @ weights

    h = 1e-4
    for t in (0.4, 1.2, 2.0, 3.1):
        rate, rate_derivative = 1.0 - 0.3 * np.cos(t), 0.3 * np.sin(t)
        x, xd, xdd = scale_rows(basis.rows_at(tau(t)), rate, rate_derivative) @ weights
        assert x == pytest.approx(position(t), abs=1e-15)  # the position is not scaled
        assert xd == pytest.approx((position(t + h) - position(t - h)) / (2 * h), abs=1e-7)
        assert xdd == pytest.approx((position(t + h) - 2 * x + position(t - h)) / h**2, abs=1e-4)
    tracker = TrajectoryTracker(basis, np.eye(1), np.eye(1), np.eye(1), np.eye(1))
    np.testing.assert_allclose(tracker.basis_matrices(1.2, rate=(1.0, 0.0))[2], tracker.basis_matrices(1.2)[2],
                               rtol=1e-15, atol=0.0)


@pytest.fixture(scope="module")
def model():
    return learn(demo_set(0, 8), 0.15, 2.0)


def pushed_run(model, gains, push_at, push_for, force, seconds):
    """The skill on Pinocchio's Panda (1 kHz), ``force`` (N) at the TCP from ``push_at`` for ``push_for`` s."""
    robot = PandaModel()
    controller = SkillController(model, gains, robot=robot)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    log = {"phase": [], "rate": [], "reference": [], "position": []}
    for i in range(int(round(seconds / DT))):
        result = controller.step(q, dq, DT)
        assert result.torque is not None, result.reason
        jacobian = robot.kinematics(q, dq)[2]
        pushed = push_at <= i * DT < push_at + push_for
        ddq = robot.forward_dynamics(q, dq, result.torque + (jacobian[:3].T @ force if pushed else 0.0))
        dq = dq + ddq * DT
        q = q + dq * DT
        log["phase"].append(result.phase)
        log["rate"].append(np.nan if controller.phase_rate is None else controller.phase_rate[0])
        log["reference"].append(controller.reference_state())
        log["position"].append(result.position)
    return {k: np.array(v) for k, v in log.items()}


def test_a_pushed_skill_waits_continuously_and_recovers(model):
    push_at, push_for, force = 0.6, 0.3, np.array([0.0, 40.0, -20.0])
    seconds = push_at + push_for + 1.5
    on = pushed_run(model, SLOWING, push_at, push_for, force, seconds)
    off = pushed_run(model, ControllerGains(), push_at, push_for, force, seconds)
    calm = pushed_run(model, SLOWING, push_at, push_for, np.zeros(3), seconds)
    t = np.arange(len(on["phase"])) * DT
    np.testing.assert_allclose(off["phase"], t + DT, rtol=0.0, atol=1e-12)  # off: the phase is the clock
    assert np.all(np.isnan(off["rate"]))
    # on the distribution (not pushed) the phase runs at nearly the clock's rate
    assert calm["rate"].min() > 0.9 and calm["phase"][-1] > 0.95 * seconds
    before, during = t < push_at, (t >= push_at) & (t < push_at + push_for)
    np.testing.assert_allclose(on["rate"][before], calm["rate"][before], atol=1e-12)
    assert on["rate"][during].min() < 0.5, "pushed off the distribution, the phase slows"
    phase_steps = np.diff(on["phase"])
    assert np.all(phase_steps >= 0.0), "the phase never goes backwards"
    np.testing.assert_allclose(phase_steps, on["rate"][1:] * DT, rtol=1e-9)
    assert on["phase"][-1] < off["phase"][-1] - 0.1, "it waited"
    # continuity of the reference (position and velocity) across the push: per cycle each moves by at most
    # its derivative's bound times dt; the velocity's derivative is x'' r^2 + x' dr/dt (kp_promp.phase)
    reference = on["reference"]
    v_bound = np.abs(calm["reference"][:, 1]).max()
    a_bound = np.abs(calm["reference"][:, 2]).max() + v_bound / SLOWING.phase_rate_time_constant
    assert np.abs(np.diff(reference[:, 0], axis=0)).max() <= v_bound * DT * 1.01
    assert np.abs(np.diff(reference[:, 1], axis=0)).max() <= a_bound * DT * 1.01
    assert np.abs(reference[:, 1]).max() <= v_bound * 1.01, "a slower phase only lowers the velocity"
    # recovery: back near the reference the rate returns to 1
    released = t >= push_at + push_for + 1.0
    assert on["rate"][released].min() > 0.95 and on["rate"][-1] >= calm["rate"].min()
    distance = np.linalg.norm(on["position"] - reference[:, 0], axis=1)
    assert distance[during].max() > 0.01 and distance[-1] < 0.005


def test_with_the_option_off_the_run_is_unchanged(model):
    """With phase_slowing_distance 0 (the default) the time constant alone turns nothing on: the clock's phase."""
    push = (0.3, 0.2, np.array([10.0, 0.0, 0.0]))
    default = pushed_run(model, ControllerGains(), *push, 0.8)
    explicit = pushed_run(model, replace(ControllerGains(), phase_rate_time_constant=0.5), *push, 0.8)
    np.testing.assert_allclose(explicit["reference"], default["reference"], rtol=0.0, atol=1e-12)
