"""The peg-in-hole task: its scene, demonstrations, the CLI on them, shoved reproductions, the sim node."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from kp_promp.demonstration import load_demonstrations
from kp_promp.transforms import Pose
from sim_bridge.control import JointImpedanceIK, LinearMotion
from sim_bridge.lockstep import LockstepDriver
from sim_bridge.peg_in_hole import (ABOVE_HOLE, BLOCK_TOP, CHAMFER, HOLE_CENTER, HOLE_DEPTH, HOLE_RADIUS, INSERTED,
                                    INSERTION_TOLERANCE, OBSTACLE_CENTER, OBSTACLE_HALF_SIZE, PEG_DEMO_SCENARIOS,
                                    PEG_RADIUS, PEG_TEST_SCENARIOS, PEG_TIP_IN_TCP, PegInHoleScene,
                                    diametral_clearance, make_peg_scenario)
from sim_bridge.peg_trials import (DURATION_RANGE, FORCE_RANGE, GAINS, PHASE_SLOWING_DISTANCE, demo_paths, draw_shoves,
                                   learn_peg_model, run_trial)
from sim_bridge.sim import PandaScene
from sim_bridge.tasks import ALL_SCENARIO_NAMES, scene_class, task_of

CLI = str(Path(sys.executable).parent / "kp-promp")


@pytest.fixture(scope="module")
def model():
    return learn_peg_model()


def run_for(scene, seconds, controller=None, target=None):
    for _ in range(int(round(seconds / scene.control_period))):
        state = scene.state()
        scene.step(None if controller is None else controller.torque(state.position[:7], state.velocity[:7],
                                                                     target(scene.time)))


def test_the_hole_is_a_tight_fit_for_the_peg():
    scene = PegInHoleScene("peg1")
    model, data = scene.model, scene.data
    walls = [g for g in range(model.ngeom) if model.geom(g).name.startswith("hole_wall")]
    assert len(walls) == 24
    axis = np.array([*HOLE_CENTER])
    for g in walls:  # the inner face of each wall box lies HOLE_RADIUS from the axis
        centre, rotation, half = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        radial = centre[:2] - axis
        assert np.linalg.norm(radial) - half[0] == pytest.approx(HOLE_RADIUS, abs=1e-12)
        assert abs(rotation[:2, 0] @ radial / np.linalg.norm(radial)) == pytest.approx(1.0, abs=1e-12)
    assert model.geom_size[model.geom("peg").id][0] == PEG_RADIUS == 0.010
    faces, corners = diametral_clearance()
    assert 0.0 < faces < corners <= 0.001


def test_every_chamfer_face_slopes_45_degrees_up_and_towards_the_axis():
    """The hole-side face of each chamfer box (its -x face) faces the hole's axis and up at 45 degrees, and
    lies on the cone of the lead-in: from HOLE_RADIUS at CHAMFER below the top to HOLE_RADIUS + CHAMFER
    at the top. (Tilted about the world's y axis instead of the face's own, the faces at 90 and 270
    degrees stood vertical and the one at 180 degrees overhung the hole.)"""
    scene = PegInHoleScene("peg1")
    model, data = scene.model, scene.data
    faces = [g for g in range(model.ngeom) if model.geom(g).name.startswith("hole_chamfer")]
    assert len(faces) == 24
    for g in faces:
        k = int(model.geom(g).name.removeprefix("hole_chamfer"))
        angle = 2 * np.pi * k / 24
        inwards = -np.array([np.cos(angle), np.sin(angle), 0.0])
        rotation, half = data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        normal = -rotation[:, 0]  # of the face towards the hole
        np.testing.assert_allclose(normal, (inwards + [0.0, 0.0, 1.0]) / np.sqrt(2.0), atol=1e-12,
                                   err_msg=model.geom(g).name)
        centre = data.geom_xpos[g] + half[0] * normal  # the face's centre, midway down the slope
        radial = np.hypot(*(centre[:2] - HOLE_CENTER))
        assert radial == pytest.approx(HOLE_RADIUS + CHAMFER / 2, abs=1e-12)
        assert centre[2] == pytest.approx(BLOCK_TOP - CHAMFER / 2, abs=1e-12)
        assert 2 * half[2] == pytest.approx(CHAMFER * np.sqrt(2.0), abs=1e-12), "the slope spans the chamfer"


def test_the_hand_holds_the_peg_and_the_drill_scene_is_unchanged():
    scene = PegInHoleScene("pegtest3")
    run_for(scene, 0.5)
    np.testing.assert_allclose(scene.tcp_pose().inverse().apply(scene.peg_tip()), [0, 0, PEG_TIP_IN_TCP], atol=1e-9)
    assert 0.015 < scene.gripper_width < 2 * PEG_RADIUS + 1e-4, "the fingers close on the peg"
    drill = PandaScene("demo1")
    assert drill.model.nbody == scene.model.nbody - 3 and drill.model.ngeom < scene.model.ngeom
    assert [drill.model.body(b).name for b in range(drill.model.nbody)] == \
           [scene.model.body(b).name for b in range(scene.model.nbody) if scene.model.body(b).name not in
            ("peg", "hole_block", "obstacle")]


def test_scenarios_belong_to_their_task():
    assert task_of("demo1") == "drill" and task_of("pegtest10") == "peg_in_hole"
    assert scene_class("peg3") is PegInHoleScene and scene_class("handover") is PandaScene
    assert len(set(ALL_SCENARIO_NAMES)) == len(ALL_SCENARIO_NAMES)
    with pytest.raises(ValueError, match="unknown 'peg99'"):
        task_of("peg99")
    with pytest.raises(ValueError, match="unknown peg-in-hole scenario 'demo1'"):
        make_peg_scenario("demo1")
    demo = np.array([s.start_configuration for s in PEG_DEMO_SCENARIOS])
    test = np.array([s.start_configuration for s in PEG_TEST_SCENARIOS])
    assert len(test) >= 10
    assert np.abs(demo[:, None] - test[None]).max(axis=-1).min() > 0.05, "the test starts are no demonstration's"


def test_obstacle_contacts_are_counted():
    """Driving the peg into the obstacle shows up in the status (the detector the trials rely on)."""
    scene = PegInHoleScene("peg2")
    controller = JointImpedanceIK(scene.state().position[:7], scene.control_period)
    start = scene.tcp_pose()
    # the peg's tip into the obstacle's near face, 4 cm below its top
    face = Pose(np.array([OBSTACLE_CENTER[0], OBSTACLE_CENTER[1] + OBSTACLE_HALF_SIZE[1] - 0.005,
                          2 * OBSTACLE_HALF_SIZE[2] - 0.04 + PEG_TIP_IN_TCP]), ABOVE_HOLE.orientation)
    motion = LinearMotion(start, face, 0.2)
    run_for(scene, motion.duration + 0.3, controller, lambda t: motion.pose(t))
    status = scene.peg_status()
    assert status.touching_obstacle and status.obstacle_contacts > 10
    assert not status.inserted and status.depth < 0
    scene.reset()
    assert scene.peg_status().obstacle_contacts == 0


def test_bundled_demonstrations_insert_and_stop_above_the_hole(model):
    demos = load_demonstrations(demo_paths())
    assert len(demos) == 8
    for demo in demos:
        keys = demo.key_positions
        assert len(keys) == 5 and demo.frames == {} and demo.context.size == 0
        assert np.array_equal(keys[2], keys[3]), "a stop above the hole"
        np.testing.assert_allclose(keys[4], INSERTED.position, atol=INSERTION_TOLERANCE)
        assert np.linalg.norm(keys[2][:2] - HOLE_CENTER) < 0.01 and keys[2][2] > BLOCK_TOP + PEG_TIP_IN_TCP
    assert model.frames == ("base",) and model.context_dim == 0 and model.timing.stops == (2,)


def test_cli_learns_predicts_and_plots_from_the_folder(tmp_path):
    folder = Path(demo_paths()[0]).parent
    out = tmp_path / "peg.json"
    learned = subprocess.run([CLI, "learn", str(folder), "-o", str(out), "--v-max", "0.15", "--a-max", "2"],
                             capture_output=True, text=True, timeout=120)
    assert learned.returncode == 0, learned.stderr
    assert json.loads(learned.stdout)["rest_knots"] == [3, 4]
    predicted = subprocess.run([CLI, "predict", str(out)], capture_output=True, text=True, timeout=120)
    keys = json.loads(predicted.stdout)["key_positions"]
    np.testing.assert_allclose(keys[-1]["position"], INSERTED.position, atol=INSERTION_TOLERANCE)
    plotted = subprocess.run([CLI, "plot", str(out), "-o", str(tmp_path / "peg.png")], capture_output=True,
                             text=True, timeout=120)
    assert plotted.returncode == 0 and (tmp_path / "peg.png").stat().st_size > 10_000
    empty = tmp_path / "empty"
    empty.mkdir()
    refused = subprocess.run([CLI, "learn", str(empty), "-o", str(out), "--v-max", "0.15", "--a-max", "2"],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "without demonstration files" in refused.stderr


def test_shoves_are_drawn_within_the_bounds():
    shoves = draw_shoves(np.random.default_rng(4), (0.5, 6.0), 3)
    assert len(shoves) == 3
    for shove, following in zip(shoves, shoves[1:] + (None,)):
        assert FORCE_RANGE[0] <= np.linalg.norm(shove.force) <= FORCE_RANGE[1]
        assert DURATION_RANGE[0] <= shove.duration <= DURATION_RANGE[1] and shove.start >= 0.5
        assert following is None or shove.start + shove.duration <= following.start


@pytest.mark.parametrize("k", [0, 4, 8])
def test_shoved_reproductions_from_unseen_starts_insert_without_touching_the_obstacle(model, k):
    """Three trials of the README's table (same starts, same seeds, so the same shoves)."""
    result = run_trial(model, PEG_TEST_SCENARIOS[k].name, seed=k)
    assert result.reason == ""
    assert result.inserted, result
    assert result.depth == pytest.approx(HOLE_DEPTH, abs=INSERTION_TOLERANCE)
    assert result.lateral_error < HOLE_RADIUS - PEG_RADIUS + 1e-4
    assert result.obstacle_contacts == 0 and result.arm_obstacle_contacts == 0
    assert min(result.max_deviation) > 0.01, "the shoves push the arm off its path"
    assert all(t is not None for t in result.recovery_time), "and it comes back"


@pytest.mark.parametrize("scenario, seed", [("pegtest1", 100), ("pegtest9", 108)])
def test_a_shove_while_inserting_fails_with_the_clock_phase_and_inserts_with_phase_slowing(model, scenario, seed):
    """The table's two failures (``--seed 100``): a shove as the peg leaves its stop above the hole pushes it
    beyond the chamfer while the reference descends with the clock; it ends pressed onto the block's top,
    18-21 mm off the axis, held there by dry friction. With phase slowing (kp_promp.phase) the reference
    waits while the arm is off its distribution, and the same shoves insert."""
    clock = run_trial(model, scenario, seed)
    assert not clock.inserted and abs(clock.depth) < 0.001 and clock.obstacle_contacts == 0
    assert HOLE_RADIUS + CHAMFER < clock.lateral_error < 0.03
    insertion = model.timing.total - model.timing.durations[-1]  # the stop above the hole ends (5.65 s)
    assert insertion < clock.shoves[1]["start"] < insertion + 0.2, "the shove comes as the insertion begins"
    slowed = run_trial(model, scenario, seed, gains=replace(GAINS, phase_slowing_distance=PHASE_SLOWING_DISTANCE))
    assert slowed.shoves == clock.shoves
    assert slowed.success and slowed.inserted and slowed.obstacle_contacts == 0 and slowed.arm_obstacle_contacts == 0
    assert slowed.depth == pytest.approx(HOLE_DEPTH, abs=INSERTION_TOLERANCE)
    assert slowed.lateral_error < HOLE_RADIUS - PEG_RADIUS + 1e-4
    assert max(slowed.max_deviation) > 0.015, "the shoves push the arm off its path"
    assert all(t is not None for t in slowed.recovery_time)


def test_the_sim_node_runs_the_peg_scene_and_publishes_its_status(ros, launch):
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=pegtest2")
    statuses = []
    ros.node.create_subscription(String, "/sim/peg_in_hole/status", lambda m: statuses.append(json.loads(m.data)),
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    driver = LockstepDriver(ros.node, lambda state: np.zeros(7))
    driver.wait_for_sim(ros.executor)
    driver.run(ros.executor, steps=200)
    assert ros.spin_until(lambda: len(statuses) >= 3, 10.0), "no peg status"
    status = statuses[-1]
    assert set(status) >= {"stamp", "tip", "depth", "lateral_error", "inserted", "touching_obstacle",
                           "obstacle_contacts", "arm_obstacle_contacts"}
    assert status["inserted"] is False and status["depth"] < -0.2 and status["obstacle_contacts"] == 0
    assert 0.0 < status["stamp"] <= 0.2 + 1e-9
