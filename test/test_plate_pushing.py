"""Plate pushing: the scene, demonstrations with a context, the skill conditioned on the plate, the sim node."""

import json
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from kp_promp.demonstration import load_demonstrations
from sim_bridge.lockstep import LockstepDriver
from sim_bridge.plate_pushing import CENTRE, PLATE_MASS, PLATE_RADIUS, PlatePushingScene, teaching_plan
from sim_bridge.plate_trials import learn_plate_model, run_session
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
    assert len(demos) == 8
    for demo in demos:
        assert demo.frames == {} and demo.context.shape == (2,)
        behind = demo.key_positions[3]
        assert np.linalg.norm(behind[:2] - demo.context) == pytest.approx(PLATE_RADIUS + 0.042, abs=0.01)
    assert model.context_dim == 2
    near, far = np.array([0.52, -0.13]), np.array([0.58, -0.20])
    keys = {tuple(s): np.array([k["position"] for k in model.predict({}, s)["key_positions"]]) for s in (near, far)}
    shift = keys[tuple(far)][3, :2] - keys[tuple(near)][3, :2]  # the key behind the plate
    planned = teaching_plan(far)[1].pose.position[:2] - teaching_plan(near)[1].pose.position[:2]
    assert np.linalg.norm(shift - planned) < 0.3 * np.linalg.norm(planned), (shift, planned)
    for predicted in keys.values():  # whatever the context, the push ends with the plate at the centre
        push = predicted[5, :2] - predicted[3, :2]
        plate_end = predicted[5, :2] + push / np.linalg.norm(push) * (PLATE_RADIUS + 0.012)
        assert np.linalg.norm(plate_end - CENTRE) < 0.015


def test_the_skill_pushes_the_dragged_plate_back_with_the_context(model):
    recoveries = run_session(model, seed=0, disturbances=2)
    for recovery in recoveries:
        assert recovery.reason == ""
        offset = np.linalg.norm(np.array(recovery.context) - CENTRE)
        assert recovery.final_distance < min(0.04, offset / 3), recovery
    assert recoveries[0].recovered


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
