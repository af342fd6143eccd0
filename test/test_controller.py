"""The control phase (eq. 7-10): double integrator, closed loop on the Pinocchio Panda, safety."""

import os
import subprocess
import sys

import numpy as np
import pytest
from synthetic import GRASP_IN_DRILL, demo_set, drill_pose

from kp_promp import kernels
from kp_promp import quaternion as quat
from kp_promp.basis import OptimalBasis
from kp_promp.controller import TrajectoryTracker
from kp_promp.distribution import Gaussian
from kp_promp.linalg import solve_spd
from kp_promp.model import learn
from kp_promp.orientation import OrientationGaussian, angular_velocity_command
from kp_promp.robot import READY_CONFIGURATION, PandaModel, panda_limits
from kp_promp.safety import TorqueGuard, joint_acceleration_bounds
from kp_promp.skill import ControllerGains, SkillController

KEYS = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 0.0], [0.3, -0.1, 0.1], [0.5, 0.0, 0.0]])
DURATIONS = np.array([1.5, 1.0, 1.5])


def tracker_and_weights(variances):
    """A 3-D double integrator task: key position k has variance variances[k] (m^2)."""
    basis = OptimalBasis(DURATIONS, 3)
    mean = np.concatenate([KEYS.ravel(), np.zeros(6)])
    covariance = np.diag(np.concatenate([np.repeat(variances, 3), np.full(6, 1e-6)]))
    eye = np.eye(3)
    tracker = TrajectoryTracker(basis, 100.0 * eye, 20.0 * eye, 0.002**2 * eye, 0.02**2 * eye)
    return tracker, Gaussian(mean, covariance), basis


def test_on_the_mean_the_command_is_the_reference_acceleration():
    tracker, weights, basis = tracker_and_weights([1e-4, 1e-2, 1e-6, 1e-4])
    for t in np.linspace(0, basis.duration, 13):
        y, yd, ydd = basis.rows_at(t) @ basis.weight_matrix(weights.mean)
        command = tracker.command(weights, t, y, yd)
        np.testing.assert_allclose(command.acceleration, ydd, atol=1e-9)
        np.testing.assert_allclose(command.reference, y, atol=1e-12)


def test_kalman_form_equals_the_information_form_of_notes():
    tracker, weights, basis = tracker_and_weights([1e-4, 1e-2, 1e-6, 1e-4])
    rng = np.random.default_rng(0)
    t = 1.7
    y, yd = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
    phi, phi_d, phi_dd = tracker.basis_matrices(t)
    posterior = tracker.condition(weights, phi, phi_d, y, yd)
    inv_y, inv_yd = np.linalg.inv(tracker.noise[:3, :3]), np.linalg.inv(tracker.noise[3:, 3:])
    sigma = np.linalg.inv(np.linalg.inv(weights.covariance) + phi.T @ inv_y @ phi + phi_d.T @ inv_yd @ phi_d)
    mu = weights.mean
    mean = mu + sigma @ (phi.T @ inv_y @ (y - phi @ mu) + phi_d.T @ inv_yd @ (yd - phi_d @ mu))
    np.testing.assert_allclose(posterior.covariance, sigma, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(posterior.mean, mean, atol=1e-10)
    # eq. 8 with the gains of eq. 9 is the mean of eq. 7 given the state ...
    k_eff, d_eff = tracker.effective_gains(weights, t)
    eq8 = -k_eff @ (y - phi @ mu) - d_eff @ (yd - phi_d @ mu) + phi_dd @ mu
    eq7_mean = (tracker.stiffness @ phi + tracker.damping @ phi_d + phi_dd) @ posterior.mean \
        - tracker.stiffness @ y - tracker.damping @ yd
    np.testing.assert_allclose(eq8, eq7_mean, atol=1e-8)
    # ... and the command is eq. 8 with those gains bounded (symmetric, eigenvalues clipped)
    k_bounded, d_bounded = tracker.effective_gains(weights, t, bounded=True)
    assert np.all(np.linalg.eigvalsh(k_bounded) >= 10.0 - 1e-9) and np.all(np.linalg.eigvalsh(d_bounded) >= 6 - 1e-9)
    command = -k_bounded @ (y - phi @ mu) - d_bounded @ (yd - phi_d @ mu) + phi_dd @ mu
    np.testing.assert_allclose(tracker.command(weights, t, y, yd).acceleration, command, atol=1e-8)


def test_stiffness_is_lower_where_the_demonstrations_vary():
    tracker, weights, basis = tracker_and_weights([1e-6, 1e-6, 5e-2, 1e-6])
    k_agree, _ = tracker.effective_gains(weights, basis.knots[1])
    k_vary, _ = tracker.effective_gains(weights, basis.knots[2])
    stiff = np.linalg.eigvalsh(0.5 * (k_agree + k_agree.T))
    soft = np.linalg.eigvalsh(0.5 * (k_vary + k_vary.T))
    assert stiff.min() > 0.5 * 100.0, "where demos agree K~ stays near the design K"
    assert soft.max() < 0.1 * stiff.min(), "where demos vary the controller is compliant"


@pytest.mark.parametrize("offset", [[0.03, -0.02, 0.01], [-0.05, 0.0, 0.04]])
def test_off_the_mean_it_converges(offset):
    tracker, weights, basis = tracker_and_weights([1e-6, 1e-6, 1e-6, 1e-6])
    y0 = basis.rows_at(0.0)[0] @ basis.weight_matrix(weights.mean) + offset
    y, yd, dt = y0.copy(), np.zeros(3), 0.001
    errors = []
    for t in np.arange(0.0, basis.duration, dt):
        a = tracker.command(weights, t, y, yd).acceleration
        yd = yd + a * dt
        y = y + yd * dt
        errors.append(np.linalg.norm(y - basis.rows_at(min(t + dt, basis.duration))[0]
                                     @ basis.weight_matrix(weights.mean)))
    assert errors[0] > 0.01
    assert errors[-1] < 1e-3 and max(errors[-500:]) < 2e-3


@pytest.fixture(scope="module")
def model():
    return learn(demo_set(0, 8), 0.15, 2.0)


def simulate(controller, robot, q, dq, seconds, dt=0.001, on_step=None):
    """Pinocchio ABA at 1 kHz (gravity compensated, as the Panda), semi-implicit Euler."""
    log = {"t": [], "q": [], "dq": [], "torque": [], "position": [], "planned": [], "events": [], "phase": []}
    for i in range(int(round(seconds / dt))):
        if on_step is not None:
            on_step(i * dt)
        result = controller.step(q, dq, dt)
        assert result.torque is not None, result.reason
        ddq = robot.forward_dynamics(q, dq, result.torque)
        dq = dq + ddq * dt
        q = q + dq * dt
        for key, value in (("t", i * dt), ("q", q), ("dq", dq), ("torque", result.torque),
                           ("position", result.position), ("planned", result.planned_position),
                           ("phase", result.phase)):
            log[key].append(value)
        log["events"] += [(i * dt, e) for e in result.events]
        if result.done:
            break
    return {k: (v if k == "events" else np.array(v)) for k, v in log.items()}


def assert_within_limits(log, limits, dt=0.001):
    assert np.all(np.abs(log["torque"]) <= limits.torque + 1e-9)
    rate = np.abs(np.diff(log["torque"], axis=0)) / dt
    assert rate.max() <= limits.torque_rate * (1 + 1e-9)
    assert np.all(log["q"] >= limits.position_lower) and np.all(log["q"] <= limits.position_upper)
    assert np.all(np.abs(log["dq"]) <= limits.velocity)


def test_closed_loop_follows_the_mean_and_reaches_every_key_position(model):
    robot, limits = PandaModel(), panda_limits()
    controller = SkillController(model, robot=robot)
    drill = {"drill": drill_pose(0.5, -0.3, 0.3)}
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    events = controller.start(q, dq, drill)
    assert [e.action for e in events] == ["open"]
    log = simulate(controller, robot, q, dq, model.timing.total + 5.0)
    errors = np.linalg.norm(log["position"] - log["planned"], axis=1)
    assert np.sqrt(np.mean(errors**2)) < 0.005
    keys = controller.weights.mean[:15].reshape(5, 3)
    for k, knot in enumerate(model.basis.knots):
        at = np.argmin(np.abs(log["phase"] - knot))
        assert np.linalg.norm(log["position"][at] - keys[k]) < 0.002, f"key position {k + 1}"
    assert [(e.key, e.action) for _, e in log["events"]] == [(2, "close"), (4, "open")]
    assert_within_limits(log, limits)


def test_adapts_when_the_drill_jumps_mid_motion(model):
    robot, limits = PandaModel(), panda_limits()
    controller = SkillController(model, robot=robot)
    before, after = drill_pose(0.5, -0.3, 0.3), drill_pose(0.56, -0.36, -0.2)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": before})
    grasp_time = model.basis.knots[2]

    jumped = []

    def jump(t):
        if t >= 0.4 * grasp_time and not jumped:
            jumped.append(t)
            assert controller.set_frames({"drill": after})

    log = simulate(controller, robot, q, dq, grasp_time + 0.5, on_step=jump)
    at_grasp = np.argmin(np.abs(log["phase"] - grasp_time))
    target = after.apply(GRASP_IN_DRILL)
    assert np.linalg.norm(log["position"][at_grasp] - target) < 0.003
    assert np.linalg.norm(before.apply(GRASP_IN_DRILL) - target) > 0.05
    assert_within_limits(log, limits)
    # once the gripper holds the drill, new drill poses are ignored (it moves with the hand)
    assert controller.set_frames({"drill": before}) is False


@pytest.mark.parametrize("degrees", [90.0, 170.0])
def test_orientation_converges_the_short_way(degrees):
    target = OrientationGaussian(np.array([1.0, 0.0, 0.0, 0.0]), 1e-4 * np.eye(3))
    start = quat.multiply(quat.exp([0.0, 0.0, np.deg2rad(degrees)]), target.mean)
    q, omega, dt = start, np.zeros(3), 0.001
    gain, error_cov = 4.0 * np.eye(3), np.deg2rad(2.0) ** 2 * np.eye(3)
    remaining = []
    for _ in range(6000):
        omega_d = angular_velocity_command(q, target, gain, error_cov, 1.0)
        omega = omega + (-40.0 * (omega - omega_d)) * dt
        q = quat.multiply(quat.exp(omega * dt), q)
        remaining.append(quat.relative_rotvec(q, target.mean))
    remaining = np.array(remaining)
    angle = np.linalg.norm(remaining, axis=1)
    assert angle[-1] < np.deg2rad(0.1)
    assert np.all(np.diff(angle) <= 1e-9), "the angle to go only shrinks: never the long way round"
    # the rotation left to do is about -z all along: back the way it came
    assert np.all(remaining[:, 2] <= 1e-9) and np.abs(remaining[:, :2]).max() < 1e-9


def test_panda_turns_back_the_short_way_from_90_degrees_off(model):
    """On the Pinocchio Panda, the hand turned 90 degrees about its axis at the start of a skill."""
    robot, limits = PandaModel(), panda_limits()
    controller = SkillController(model, robot=robot)
    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    q[6] += np.pi / 2  # the last joint turns the hand about its own axis
    controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    errors = []
    for _ in range(2500):
        result = controller.step(q, dq, dt)
        assert result.torque is not None and np.all(np.abs(result.torque) <= limits.torque), result.reason
        dq = dq + robot.forward_dynamics(q, dq, result.torque) * dt
        q = q + dq * dt
        errors.append(quat.relative_rotvec(quat.from_matrix(robot.forward_kinematics(q)[1]),
                                           result.reference_orientation))
    errors = np.array(errors)
    angle = np.linalg.norm(errors, axis=1)
    assert angle[0] > np.deg2rad(85) and angle[-1] < np.deg2rad(2)
    near = np.argmax(angle < np.deg2rad(3))  # from then on it tracks the moving reference
    assert np.all(np.diff(angle[:near + 1]) <= 1e-9), "the angle to the reference only shrinks"
    assert np.all(angle[near:] < np.deg2rad(3))
    assert np.all(errors @ errors[0] > 0), "the rotation left to do keeps its direction: never the long way"


def test_angular_velocity_follows_eq_10_and_is_clipped():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    sigma_d, sigma = a @ a.T * 1e-2 + 1e-3 * np.eye(3), b @ b.T * 1e-3 + 1e-4 * np.eye(3)
    target = OrientationGaussian(quat.exp([0.1, -0.2, 0.05]), sigma_d)
    q = quat.exp([0.0, 0.05, 0.0])
    gain = np.diag([3.0, 4.0, 5.0])
    delta = quat.relative_rotvec(q, target.mean)
    literal = gain @ np.linalg.inv(np.linalg.inv(sigma) + np.linalg.inv(sigma_d)) @ np.linalg.inv(sigma_d) @ delta
    np.testing.assert_allclose(angular_velocity_command(q, target, gain, sigma, 10.0), literal, atol=1e-12)
    clipped = angular_velocity_command(q, target, gain, sigma, 0.05)
    np.testing.assert_allclose(np.linalg.norm(clipped), 0.05)
    np.testing.assert_allclose(clipped / 0.05, literal / np.linalg.norm(literal), atol=1e-12)


def test_joint_bounds_keep_a_joint_off_its_limit():
    limits = panda_limits()
    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    q[3] = limits.position_upper[3] - 0.3
    for _ in range(3000):  # push joint 4 at 20 rad/s^2 towards its upper limit
        lower, upper = joint_acceleration_bounds(q, dq, dt, limits)
        ddq = np.clip(np.array([0, 0, 0, 20.0, 0, 0, 0]), lower, upper)
        dq = dq + ddq * dt
        q = q + dq * dt
        assert q[3] <= limits.position_upper[3] and abs(dq[3]) <= limits.velocity[3]
    assert q[3] > limits.position_upper[3] - 0.06


def test_torque_guard_saturates_rate_limits_and_refuses_nan():
    limits = panda_limits()
    guard = TorqueGuard(limits, 0.001)
    first, _ = guard.apply(np.full(7, 200.0))
    np.testing.assert_allclose(first, 1.0), "rate-limited from zero"
    for _ in range(200):
        torque, _ = guard.apply(np.full(7, 200.0))
    np.testing.assert_allclose(torque, limits.torque)
    assert guard.apply(np.full(7, np.nan)) == (None, "non-finite torque computed")
    assert guard.check_inputs(q=np.array([0.0, np.inf])) == "non-finite q"
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    assert guard.check_state(q, dq, 0.001) is None
    q[3] = limits.position_upper[3] + 0.09  # within the margin of a reading: commanded (and pushed back)
    assert guard.check_state(q, dq, 0.001) is None
    assert "outside the Panda's range" in guard.check_state(np.rad2deg(READY_CONFIGURATION), dq, 0.001)
    dq[6] = 2.01 * limits.velocity[6]
    assert "beyond 2 times" in guard.check_state(READY_CONFIGURATION, dq, 0.001)
    assert guard.check_state(READY_CONFIGURATION, np.zeros(7), np.nan) == "non-finite dt"


def compiled_kernels():
    """Skip unless the numba kernels of the compiled cycle are ready."""
    if not kernels.warm_up():
        pytest.skip("numba is not installed (or KP_PROMP_NUMBA=0): the numpy cycle runs")


@pytest.mark.parametrize("compiled", [False, True])
def test_skill_refuses_non_finite_state(model, compiled):
    if compiled:
        compiled_kernels()
    controller = SkillController(model, compiled=compiled)
    assert controller.compiled == compiled
    assert controller.step(READY_CONFIGURATION, np.zeros(7)).reason == "not started"
    controller.start(READY_CONFIGURATION, np.zeros(7), {"drill": drill_pose(0.5, -0.3, 0.0)})
    bad = READY_CONFIGURATION.copy()
    bad[2] = np.nan
    result = controller.step(bad, np.zeros(7))
    assert result.torque is None and result.reason == "non-finite q"
    assert controller.phase == 0.0, "a refused cycle does not advance the phase"
    with pytest.raises(ValueError, match="needs the pose of"):
        controller.set_frames({})


def test_payload_weight_is_carried_after_the_grasp(model):
    gains = ControllerGains(payload_mass=1.0)
    controller = SkillController(model, gains)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    controller.phase = model.basis.knots[2] - 1e-4
    controller.step(q, dq)  # reaches the grasp knot: the gripper closes, the arm waits
    assert controller._closing and not controller._holding_payload
    for _ in range(int(gains.gripper_dwell / 0.001) + 1):
        controller.step(q, dq)
    assert controller._holding_payload
    _, _, jacobian, _ = controller.robot.kinematics(q, dq)
    np.testing.assert_allclose(controller._payload_torque(jacobian), 9.81 * jacobian[2])


def test_after_the_release_a_moved_object_no_longer_moves_the_reference(model):
    """The object poses are frozen from the grasp to the next start: the released drill lies in the box."""
    controller = SkillController(model)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    for knot, action in ((2, "close"), (4, "open")):  # jump to each gripper knot, then wait out its dwell
        controller.phase = model.basis.knots[knot] - 1e-4
        assert [e.action for e in controller.step(q, dq).events] == [action]
        for _ in range(int(round(controller.gains.gripper_dwell / 0.001))):
            controller.step(q, dq)
    assert controller.done
    before, keys = controller.reference_state(), controller.weights.mean[:15].copy()
    in_the_box = {"drill": drill_pose(0.3, 0.3, -0.5)}
    # fused again, that pose would move the last key position (a drill-frame part of the mixture)
    assert np.linalg.norm(controller.replan(in_the_box).weights.mean[12:15] - keys[12:15]) > 2e-3
    assert not controller.set_frames(in_the_box)
    controller.step(q, dq)
    np.testing.assert_allclose(controller.reference_state(), before, atol=1e-12)
    np.testing.assert_allclose(controller.weights.mean[:15], keys, atol=1e-12)
    controller.start(q, dq, in_the_box)  # the next run follows the object again
    assert controller.set_frames({"drill": drill_pose(0.5, -0.3, 0.3)})


def test_bounded_gains_keep_the_loop_stable_where_eq_9_goes_negative():
    """Where demos vary a lot eq. 9's K~ can turn negative; the command's gains never do."""
    tracker, weights, basis = tracker_and_weights([1e-6, 1e-6, 5e-2, 1e-6])
    times = np.linspace(0.0, basis.duration, 200)
    raw = [np.linalg.eigvalsh(0.5 * (k + k.T)).min() for k, _ in (tracker.effective_gains(weights, t) for t in times)]
    assert min(raw) < 0.0
    for t in times:
        k, d = tracker.effective_gains(weights, t, bounded=True)
        assert np.linalg.eigvalsh(k).min() >= 0.1 * 100.0 - 1e-9 and np.linalg.eigvalsh(d).min() >= 0.3 * 20.0 - 1e-9
    # started 5 cm off the mean, the bounded loop converges
    y, yd, dt = basis.rows_at(0.0)[0] @ basis.weight_matrix(weights.mean) + 0.05, np.zeros(3), 0.001
    for t in np.arange(0.0, basis.duration, dt):
        a = tracker.command(weights, t, y, yd).acceleration
        yd, y = yd + a * dt, y + (yd + a * dt) * dt
    np.testing.assert_allclose(y, basis.rows_at(basis.duration)[0] @ basis.weight_matrix(weights.mean), atol=2e-3)


def test_an_empty_grasp_carries_no_payload(model):
    controller = SkillController(model, ControllerGains(payload_mass=1.0))
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    controller._holding_payload = True
    held = controller.step(q, dq, gripper_width=0.05).torque
    controller.guard.reset(held)
    empty = controller.step(q, dq, gripper_width=0.0).torque
    assert np.abs(held - empty).max() > 0.5, "the 1 kg feedforward is gone when the fingers closed on nothing"


@pytest.mark.parametrize("gripper", ["open", "closed"])  # closed: pushing with closed fingers, nothing grasped
def test_a_moved_plate_mid_run_changes_the_reference_within_a_cycle(gripper):
    """set_context (eq. 5): the next cycle runs on key positions moved with the plate; NaN is refused."""
    from synthetic import plate_demo_set
    model = learn(plate_demo_set(3, gripper=gripper), 0.15, 2.0)
    robot = PandaModel()
    s1, s2 = np.array([0.45, -0.1]), np.array([0.55, 0.1])
    moved, still = SkillController(model, robot=robot), SkillController(model, robot=robot)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    for controller in (moved, still):
        controller.start(q, dq, {}, s1)
    with pytest.raises(ValueError, match="context"):
        moved.set_context([np.nan, 0.1])
    with pytest.raises(ValueError, match="context"):
        moved.set_context([0.5])
    for i in range(400):
        a, b = moved.step(q, dq), still.step(q, dq)
        ddq = robot.forward_dynamics(q, dq, a.torque)
        dq, q = dq + ddq * 0.001, q + (dq + ddq * 0.001) * 0.001
        if i == 299:
            np.testing.assert_allclose(a.planned_position, b.planned_position, atol=1e-12)
            assert moved.set_context(s2)
            np.testing.assert_array_equal(moved.context, s2)
        if i == 300:  # the first cycle after the new context: its reference moved by Phi(t) (w(s2) - w(s1))
            expected = model.weight_distribution({}, s2).mean - model.weight_distribution({}, s1).mean
            rows = model.basis.expand(model.basis.rows(np.array([a.phase])))[0]
            # (both conditioned on the same start observation, which the context barely changes)
            np.testing.assert_allclose(a.planned_position - b.planned_position, rows @ expected, atol=2e-4)
            assert np.linalg.norm(a.planned_position - b.planned_position) > 0.003  # early in segment 1: 5 mm
    keys = moved.weights.mean[:15].reshape(5, 3) - still.weights.mean[:15].reshape(5, 3)
    np.testing.assert_allclose(keys[3], [0.10, 0.20, 0.0], atol=2e-3)


def test_a_moved_context_on_the_background_worker_reaches_the_cycle():
    from synthetic import plate_demo_set
    model = learn(plate_demo_set(3), 0.15, 2.0)
    controller = SkillController(model, background=True)
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    try:
        controller.start(q, dq, {}, [0.45, -0.1])
        controller.step(q, dq)
        before = controller.weights.mean[9:12].copy()
        assert controller.set_context([0.55, 0.1])
        assert controller._worker.wait_idle(60.0) and controller._worker.error is None
        controller.step(q, dq)  # the cycle after the result is published uses it
        np.testing.assert_allclose(controller.weights.mean[9:12] - before, [0.10, 0.20, 0.0], atol=2e-3)
    finally:
        controller.close()


def test_the_start_configuration_selects_the_component_of_its_box():
    """Section III-B in the controller: started from either mode's configuration, it runs that mode's box."""
    from synthetic import MODE_BOXES, MODE_STARTS, drill_pose, two_mode_demo_set
    model = learn(two_mode_demo_set(11), 0.15, 2.0, components=2)
    for mode in (0, 1):
        controller = SkillController(model)
        controller.start(MODE_STARTS[mode], np.zeros(7), {"drill": drill_pose(0.5, -0.3, 0.3)})
        np.testing.assert_allclose(controller.weights.mean[12:15], MODE_BOXES[mode], atol=5e-3)


#: The compiled cycle against the numpy one on the same states. Both do the same arithmetic in another
#: order (loops instead of BLAS, Cholesky in the kernel instead of LAPACK's), so they differ by rounding
#: amplified by the conditioning of the 6 x 6 and 7 x 7 solves (task weights 1e2 against 1e-3): measured
#: at most 1.4e-11 Nm over these runs, 3e-16 m in the references. The bounds leave a factor of about 70
#: (1e-9 Nm, the replays' TORQUE_ROUNDING) and catch any real difference (a torque-rate step is 1 Nm).
COMPILED_TORQUE_TOLERANCE = 1e-9  # Nm
COMPILED_POSITION_TOLERANCE = 1e-12  # m, and of the quaternions


@pytest.mark.parametrize("setting", ["fixed timing", "phase slowing and a payload", "re-timing, pushed"])
def test_the_compiled_cycle_equals_the_numpy_cycle(model, setting):
    compiled_kernels()
    robot = PandaModel()
    gains = ControllerGains(phase_slowing_distance=1.0, payload_mass=1.0) if setting.startswith("phase") \
        else ControllerGains()
    retiming = setting.startswith("re-timing")
    numpy_cycle = SkillController(model, gains, robot=robot, retiming=retiming)
    compiled_cycle = SkillController(model, gains, robot=robot, retiming=retiming, compiled=True)
    assert compiled_cycle.compiled and not numpy_cycle.compiled
    q, dq = READY_CONFIGURATION.copy(), np.zeros(7)
    for controller in (numpy_cycle, compiled_cycle):
        controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    holds = 0
    for i in range(30000):  # up to the grasp and through half its dwell (a hold)
        if i == 1000:
            for controller in (numpy_cycle, compiled_cycle):
                controller.set_frames({"drill": drill_pose(0.54, -0.28, 0.3)})
        expected, result = numpy_cycle.step(q, dq, 0.001, gripper_width=0.04), compiled_cycle.step(q, dq, 0.001, 0.04)
        assert (result.phase, result.events, result.done, result.retimed) == \
            (expected.phase, expected.events, expected.done, expected.retimed), i
        np.testing.assert_allclose(result.torque, expected.torque, rtol=0, atol=COMPILED_TORQUE_TOLERANCE)
        for name in ("reference_position", "planned_position", "reference_orientation"):
            np.testing.assert_allclose(getattr(result, name), getattr(expected, name), rtol=0,
                                       atol=COMPILED_POSITION_TOLERANCE, err_msg=name)
        holds += numpy_cycle._hold
        ddq = robot.forward_dynamics(q, dq, expected.torque)
        dq = dq + ddq * 0.001
        q = q + dq * 0.001
        if holds == 500:
            break
    assert holds == 500  # the grasp's dwell ran too
    assert compiled_cycle.retimings == numpy_cycle.retimings == (1 if retiming else 0)


def test_the_compiled_kernels_equal_their_numpy_references_on_random_inputs():
    compiled_kernels()
    rng = np.random.default_rng(5)
    tracker, weights, basis = tracker_and_weights([1e-4, 1e-2, 1e-6, 1e-4])
    for _ in range(20):
        factor = rng.normal(size=(weights.mean.size,) * 2) * 10.0 ** rng.uniform(-4, -1)
        random_weights = Gaussian(weights.mean + rng.normal(size=weights.mean.size) * 0.01,
                                  factor @ factor.T + 1e-8 * np.eye(weights.mean.size))
        t, y, yd = rng.uniform(0, basis.duration), rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
        hold, rate = bool(rng.integers(2)), (rng.uniform(0.2, 1.0), rng.normal()) if rng.integers(2) else None
        expected = tracker.command(random_weights, t, y, yd, hold, rate=rate)
        acceleration, reference, prior = kernels._kernels["_tracking_command"](
            tracker.rows(t, hold, rate=rate), random_weights.mean, random_weights.covariance, y, yd,
            *tracker.kernel_constants)
        for name, got in (("acceleration", acceleration), ("reference", reference[:3]),
                          ("reference_velocity", reference[3:]), ("prior_reference", prior[:3])):
            want = getattr(expected, name)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(want).max()), err_msg=name)
    # the solve: Cholesky, and LU where the matrix is not positive definite, as kp_promp.linalg.solve_spd
    for matrix in (np.diag([2.0, 1.0, 3.0]) + 0.1, np.diag([2.0, -1.0, 3.0]) + 0.1):
        rhs = rng.normal(size=(3, 2))
        np.testing.assert_allclose(kernels._kernels["_solve_spd"](matrix, rhs), solve_spd(matrix, rhs), rtol=1e-13)
    for _ in range(20):
        rotation = quat.to_matrix(quat.exp(rng.normal(size=3) * 2.0))
        np.testing.assert_allclose(kernels._kernels["_quat_from_matrix"](rotation), quat.from_matrix(rotation),
                                   rtol=0, atol=1e-15)


def test_without_numba_the_compiled_cycle_is_the_numpy_one():
    """``KP_PROMP_NUMBA=0`` (or numba missing): ``compiled=True`` runs numpy and says so."""
    script = ("from synthetic import demo_set; from kp_promp.model import learn; from kp_promp.skill import "
              "SkillController; print(SkillController(learn(demo_set(0, 4), 0.15, 2.0), compiled=True).compiled)")
    env = dict(os.environ, KP_PROMP_NUMBA="0")
    output = subprocess.run([sys.executable, "-c", script], env=env, cwd=os.path.dirname(__file__), check=True,
                            capture_output=True, text=True).stdout
    assert output.strip() == "False"
