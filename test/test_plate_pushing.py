"""Plate pushing: the scene, demonstrations with a context, the skill conditioned on the plate, the sim node."""

import json
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from kp_promp.demonstration import load_demonstrations
from kp_promp.ros.common import LATCHED
from kp_promp.skill import SkillController
from sim_bridge.lockstep import LockstepDriver
from sim_bridge.plate_pushing import (CENTRE, DEMO_SECTORS, PLATE_COMPONENTS, PLATE_MASS, PLATE_RADIUS,
                                      PlatePushingScene, teaching_plan)
from sim_bridge.plate_trials import PLATE_RETIMING, SUCCESS_RADIUS, learn_plate_model, run, run_session
from sim_bridge.tasks import scene_class

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def model():
    return learn_plate_model()


def test_the_plate_slides_under_a_drag_and_rests_without_one():
    scene = PlatePushingScene("plate3")
    assert scene.model.body_mass[scene.model.body("plate").id] == pytest.approx(PLATE_MASS)
    start = scene.plate_position()
    np.testing.assert_allclose(start, [0.60, -0.12], atol=1e-9)
    for _ in range(500):
        scene.step()
    np.testing.assert_allclose(scene.plate_position(), start, atol=1e-4)
    target = np.array([0.52, -0.18])
    scene.drag(target, scene.time + 2.0)
    for _ in range(2500):
        scene.step()
    moved = scene.plate_position()
    assert np.linalg.norm(moved - start) > 0.05
    assert np.linalg.norm(moved - target) < 0.5 * np.linalg.norm(start - target)
    assert scene.task_status()["dragged"] is False and scene_class("plate1") is PlatePushingScene


def test_demonstrations_carry_the_plate_as_context_and_the_keys_follow_it(model):
    folder = Path(__file__).parents[1] / "kp_promp" / "data" / "plate_pushing"
    demos = load_demonstrations(sorted(folder.glob("*.json")))
    assert len(demos) == sum(len(plates) for plates in DEMO_SECTORS.values()) == 38
    for demo in demos:
        assert demo.frames == {} and demo.context.shape == (2,)
        behind = demo.key_positions[3]
        assert np.linalg.norm(behind[:2] - demo.context) == pytest.approx(PLATE_RADIUS + 0.042, abs=0.01)
    assert model.context_dim == 2 and model.n_components == PLATE_COMPONENTS == 4
    # each sector's plates are explained by a component of their own (section III-B): the context chooses it
    chosen = {name: {int(np.argmax(model.component_weights(np.array(xy)))) for xy in plates}
              for name, plates in DEMO_SECTORS.items()}
    assert all(len(c) == 1 for c in chosen.values()) and len(set.union(*chosen.values())) == 4, chosen
    near, far = np.array([0.52, -0.13]), np.array([0.58, -0.20])
    keys = {tuple(s): np.array([k["position"] for k in model.predict({}, s)["key_positions"]]) for s in (near, far)}
    shift = keys[tuple(far)][3, :2] - keys[tuple(near)][3, :2]  # the key behind the plate
    planned = teaching_plan(far)[1].pose.position[:2] - teaching_plan(near)[1].pose.position[:2]
    assert np.linalg.norm(shift - planned) < 0.3 * np.linalg.norm(planned), (shift, planned)
    # whatever the context, also off to the sides in x where no push towards +y helps and past the centre
    # (towards -y), the push goes from behind the plate to where it leaves the plate at the centre
    for s in (near, far, np.array([0.63, -0.03]), np.array([0.47, -0.03]), np.array([0.61, -0.08]),
              np.array([0.55, 0.07]), np.array([0.50, 0.05])):
        predicted = np.array([k["position"] for k in model.predict({}, s)["key_positions"]])
        push = predicted[5, :2] - predicted[3, :2]
        towards = (CENTRE - s) / np.linalg.norm(CENTRE - s)
        assert np.degrees(np.arccos(push @ towards / np.linalg.norm(push))) < 15.0, (s, push)
        plate_end = predicted[5, :2] + push / np.linalg.norm(push) * (PLATE_RADIUS + 0.012)
        assert np.linalg.norm(plate_end - CENTRE) < 0.015, (s, plate_end)


def test_the_push_stays_at_its_height_from_behind_the_plate_to_its_end(model):
    """A stop at the push's end: passed through on the way up to the retract, it made the reference dip
    2 cm below the table between the key behind the plate and it (the fingers pressed on the table)."""
    knots = np.concatenate([[0.0], np.cumsum(model.timing.durations)])
    t = np.linspace(knots[4], knots[5], 200)  # the push: from the key behind the plate to the push's end
    for s in ((0.52, -0.13), (0.63, -0.03), (0.47, -0.03), (0.55, 0.07)):
        height = model.trajectory_distribution(t, {}, np.array(s))[0][:, 2]
        keys = np.array([k["position"][2] for k in model.predict({}, s)["key_positions"]])[[4, 5]]
        # between the two keys' heights (the fingertips 9 mm below the TCP, 3-8 mm above the table)
        assert keys.min() - 5e-4 < height.min() and height.max() < keys.max() + 5e-4, (s, height.min(), keys)


def test_mid_push_the_component_is_the_one_whose_push_the_arm_is_on(model):
    """Section III-B with the robot state at the current phase: a plate pushed past the centre mid-push
    makes another sector's component the more responsible for the context and the start, but the arm,
    behind the plate on the active component's push, is explained by that one only."""
    knots = np.concatenate([[0.0], np.cumsum(model.timing.durations)])
    home = np.array([k["position"] for k in model.predict({}, CENTRE)["key_positions"]])[0]
    before, after = np.array([0.60, -0.01]), np.array([0.54, 0.012])  # pushed towards -x, 1 cm past the centre
    active = int(np.argmax(model.component_weights(before, home)))
    assert int(np.argmax(model.component_weights(after, home))) != active  # what the start alone would switch to
    np.testing.assert_allclose(model.component_weights_at(after, home, 0.0), model.component_weights(after, home),
                               rtol=1e-9, atol=1e-12)  # at phase 0 the start's responsibilities
    t = 0.5 * (knots[4] + knots[5])  # mid-push
    arm = model.trajectory_distribution(t, {}, before, component=active)[0][0]
    assert model.component_weights_at(after, arm, t)[active] > 0.99


def test_the_repeating_skill_recovers_a_drag_and_a_nudge_mid_push_with_the_live_context(model):
    drag, nudge = run_session(model, seed=0, disturbances=2)
    assert (drag.kind, nudge.kind, nudge.during) == ("drag", "nudge", "push")
    for recovery in (drag, nudge):
        assert recovery.reason == "" and recovery.displaced > 0.04, recovery  # the plate left the radius
        assert recovery.recovered and recovery.final_distance <= SUCCESS_RADIUS, recovery
    # mid-push, within the same run (no restart in the nudge's 2 s: the push had more left), the key
    # position where the push begins followed the plate through the camera's context; ignoring the
    # context it would not move at all
    assert nudge.key_shift > 0.5 * nudge.displaced, nudge


def test_with_re_timing_the_live_context_keeps_the_limits_and_the_switches_do_not_jump(model):
    """Issue 16 on the plate: the keys follow the plate the drags and nudges move (seed 1: 8-14 cm), and
    with the fixed timing the tracked mean breaks v_max (1.26 in y); with PLATE_RETIMING (only a fusion
    that would break the limits re-times, 3 % margin) it keeps them and every disturbance is still
    recovered, and on the cycles that switch to a re-timed plan the reference moves no more than the
    limits allow in one cycle (a C2 switch; a jump would be of the order of the keys' move)."""
    fixed = run(model, seed=1, disturbances=4)  # (the fourth breaks v_max with the fixed timing: 1.26 in y)
    assert np.max(fixed.velocity_peak) > 1.1 and fixed.retimings == 0
    result = run(model, seed=1, disturbances=4, retiming=PLATE_RETIMING)
    assert all(r.recovered for r in result.recoveries), result.recoveries
    assert result.retimings >= 1
    tolerance = 1.0 + PLATE_RETIMING.limit_tolerance
    assert np.all(result.velocity_peak <= tolerance) and np.all(result.acceleration_peak <= tolerance), result
    dt = 1e-3  # the scene's control period; the per-axis limits bound the norm of a cycle's change
    position_step, velocity_step, _ = result.changes[0]
    assert position_step <= np.linalg.norm(np.broadcast_to(model.v_max, 3)) * tolerance * dt
    assert velocity_step <= np.linalg.norm(np.broadcast_to(model.a_max, 3)) * tolerance * dt


def test_the_sim_node_publishes_the_plate_pose_and_status(ros, launch):
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=plate5")
    poses, statuses = [], []
    ros.node.create_subscription(PoseStamped, "/plate/pose", poses.append, RELIABLE)
    ros.node.create_subscription(String, "/sim/plate_pushing/status", lambda m: statuses.append(json.loads(m.data)),
                                 RELIABLE)
    driver = LockstepDriver(ros.node, lambda state: np.zeros(7))
    driver.wait_for_sim(ros.executor)
    driver.run(ros.executor, steps=200)
    assert ros.spin_until(lambda: len(poses) >= 3 and len(statuses) >= 3, 10.0), "no plate pose or status"
    pose = poses[-1]
    assert pose.header.frame_id == "panda_link0"
    assert (pose.pose.position.x, pose.pose.position.y) == pytest.approx((0.55, -0.21), abs=1e-3)
    assert statuses[-1]["distance"] == pytest.approx(0.21, abs=1e-3) and statuses[-1]["dragged"] is False


def start_once_the_controller_has_a_plate_pose(ros, driver, controller) -> None:
    """``~/start``, stepping the lockstep sim a camera period further before each retry: the controller's
    best-effort subscription to /plate/pose may match after the poses so far were sent (discovery takes
    0.1 s, sometimes seconds), and a lockstep sim publishes a new pose only when time runs."""
    for _ in range(300):  # a hang guard: 10 s of sim time
        if ros.call(Trigger, "/kp_controller/start").success:
            return
        driver.run(ros.executor, steps=34)
    raise AssertionError(f"kp_controller did not start:\n{controller.output()}")


def test_the_controller_follows_the_plate_the_sim_drags(ros, launch, model):
    """sim_bridge (plate scenario) and kp_controller (frames:=[plate]) as processes: the plate dragged
    through ``sim/plate_pushing/drag`` moves the controller's reference within a few cycles."""
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=plate5")
    controller = launch("kp_controller", "--ros-args", "-p", "frames:=[plate]", "-p", "pose_filter_time_constant:=0.0",
                        "-p", "reference_divider:=1", "-p", "joint_state_timeout:=2.0")
    references, events, plates, states = [], [], [], {}
    ros.node.create_subscription(PoseStamped, "/kp_controller/reference", references.append, RELIABLE)
    ros.node.create_subscription(String, "/kp_controller/events", lambda m: events.append(json.loads(m.data)), RELIABLE)
    ros.node.create_subscription(PoseStamped, "/plate/pose", plates.append, RELIABLE)

    def keep_state(message):  # by stamp: the controller's start state is the one its "started" event names
        stamp = round(message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec, 6)
        states.setdefault(stamp, (np.array(message.position[:7]), np.array(message.velocity[:7])))
    ros.node.create_subscription(JointState, "/joint_states", keep_state, RELIABLE)
    ros.node.create_publisher(String, "/kp_learner/model", LATCHED).publish(String(data=model.to_json()))
    drag = ros.node.create_publisher(PointStamped, "/sim/plate_pushing/drag", RELIABLE)
    driver = LockstepDriver(ros.node)  # a few periods of sim time: the sim publishes the plate's pose
    driver.wait_for_sim(ros.executor)
    driver.run(ros.executor, steps=100)
    assert ros.spin_until(lambda: plates and "model received" in controller.output(), 30), controller.output()
    start_once_the_controller_has_a_plate_pose(ros, driver, controller)
    started = next(e for e in events if e["event"] == "started")
    s0 = np.array(started["context"])
    np.testing.assert_allclose(s0, [0.55, -0.21], atol=1e-3)
    assert ros.spin_until(lambda: len(references) >= 200, 60), controller.output()
    assert ros.spin_until(lambda: drag.get_subscription_count() > 0, 10)
    for frame, x, problem in (("world", 0.50, "frame: 'world'"), ("", float("nan"), "2 finite values"),
                              ("", 1.50, "more than 0.3 m from the centre")):
        bad = PointStamped()
        bad.header.frame_id, bad.point.x, bad.point.y = frame, x, -0.12
        drag.publish(bad)
        assert ros.spin_until(lambda: problem in sim.output(), 20), sim.output()  # refused, nothing applied
    point = PointStamped()
    point.header.frame_id, point.point.x, point.point.y = "panda_link0", 0.50, -0.12
    drag.publish(point)
    assert ros.spin_until(lambda: np.hypot(plates[-1].pose.position.x - s0[0], plates[-1].pose.position.y - s0[1])
                          > 0.02, 60), sim.output()
    assert ros.spin_until(lambda: len(references) >= 200 + 1500, 60)  # a while dragged
    ros.call(Trigger, "/kp_controller/stop")
    assert "dragging the plate towards (0.500, -0.120)" in sim.output()

    # the reference is the model's mean for the start context s0 (eq. 5, conditioned on the start state
    # as the node does it) until the plate moves, then departs from it: the key positions follow the plate
    t0 = started["stamp"]
    skill = SkillController(model)
    skill.start(*states[round(t0, 6)], {}, s0)
    planned = skill.weights.mean

    def stamp(message):
        return message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec

    def moved_by(distance):  # stamp of the first plate pose after the start this far from s0
        return min(stamp(p) for p in plates
                   if stamp(p) > t0 and np.hypot(p.pose.position.x - s0[0], p.pose.position.y - s0[1]) > distance)

    errors = []
    for message in references:
        rows = model.basis.expand(model.basis.rows(np.array([0.001 + stamp(message) - t0])))[0]
        position = message.pose.position
        reference = np.array([position.x, position.y, position.z])
        errors.append((stamp(message), np.linalg.norm(reference - rows @ planned)))
    before = [error for t, error in errors if t < moved_by(1e-5)]
    assert len(before) > 100 and max(before) < 1e-6, max(before)
    departed = next(t for t, error in errors if error > 1e-6)
    # within 10 cycles of the first pose with the plate a millimetre off (a smaller move shifts the
    # reference near the conditioned start by less than the tolerance)
    assert moved_by(1e-5) <= departed <= moved_by(1e-3) + 0.010, (moved_by(1e-5), moved_by(1e-3), departed)
    assert max(error for _, error in errors) > 0.01  # the plate moved by cm, and the reference with it
    assert controller.alive() and sim.alive()


def test_a_run_starts_from_where_a_reset_put_the_plate(ros, launch, model):
    """Idle, kp_controller takes each plate pose as it comes (its low-pass filter, 0.1 s by default, smooths
    during a run only): after the sim's reset put the plate elsewhere (the sim's clock runs on, so time
    going back cannot tell), ``~/start`` conditions on the new place, not on a pose filtered towards it."""
    from test_sim_robustness import set_parameter
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=plate5")
    controller = launch("kp_controller", "--ros-args", "-p", "frames:=[plate]", "-p", "joint_state_timeout:=2.0")
    events, plates = [], []
    ros.node.create_subscription(String, "/kp_controller/events", lambda m: events.append(json.loads(m.data)),
                                 RELIABLE)
    ros.node.create_subscription(PoseStamped, "/plate/pose", plates.append, RELIABLE)
    ros.node.create_publisher(String, "/kp_learner/model", LATCHED).publish(String(data=model.to_json()))
    driver = LockstepDriver(ros.node, lambda state: np.zeros(7))
    driver.wait_for_sim(ros.executor)
    assert ros.spin_until(lambda: any(i.node_name == "kp_controller" for i in  # so that it has poses at plate5
                                      ros.node.get_subscriptions_info_by_topic("/plate/pose")), 30)
    driver.run(ros.executor, steps=300)  # 0.3 s of sim time: the plate's poses at plate5, filtered while idle too
    assert ros.spin_until(lambda: plates and "model received" in controller.output(), 30), controller.output()
    assert set_parameter(ros, "scenario", "plate9").successful
    assert ros.call(Trigger, "/sim_bridge/reset").success
    moved = len(plates)
    driver.run(ros.executor, steps=100)  # about three camera poses at the new place
    # the controller has the first of them once this process has the second (both sent alike, 33 ms apart)
    assert ros.spin_until(lambda: len(plates) >= moved + 2, 20)
    assert (plates[-1].pose.position.x, plates[-1].pose.position.y) == pytest.approx((0.53, -0.06), abs=1e-3)
    start_once_the_controller_has_a_plate_pose(ros, driver, controller)
    started = next(e for e in events if e["event"] == "started")
    # filtered from plate5 (15 cm away) the context would lie 5-10 cm short of the new place
    np.testing.assert_allclose(started["context"], [0.53, -0.06], atol=2e-3)
    ros.call(Trigger, "/kp_controller/stop")
