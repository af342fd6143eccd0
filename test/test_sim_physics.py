"""Physics of the MuJoCo scene through PandaScene, without ROS."""

import dataclasses

import mujoco
import numpy as np
import pytest

from kp_promp.robot import READY_CONFIGURATION, TORQUE_LIMITS, PandaModel
from sim_bridge.camera import CameraConfig
from sim_bridge.control import JointImpedanceIK, LinearMotion, solve_ik
from kp_promp.transforms import Pose
from sim_bridge.scenarios import (GRASP_IN_DRILL, HANDOVER_PUSH, PREGRASP_IN_DRILL, SCENARIO_NAMES,
                                  make_scenario)
from sim_bridge.sim import PandaScene


def run(scene: PandaScene, seconds: float, torque=None) -> None:
    for _ in range(int(round(seconds / scene.control_period))):
        scene.step(torque)


@pytest.mark.parametrize("friction", [False, True])
def test_arm_holds_still_under_gravity_compensation(friction):
    scene = PandaScene("demo2", joint_friction=friction)
    start = scene.state().position
    run(scene, 5.0, np.zeros(7))
    drift = np.abs(scene.state().position[:7] - start[:7]).max()
    assert drift < 1e-3, f"arm drifted {drift:.2e} rad in 5 s"
    assert scene.time == pytest.approx(5.0)


def test_without_gravity_compensation_the_arm_falls():
    """The hold-still test above can fail: without gravcomp the same arm sags at once."""
    scene = PandaScene("demo2", joint_friction=False)
    scene.model.body_gravcomp[:] = 0.0
    start = scene.state().position
    run(scene, 0.5, np.zeros(7))
    assert np.abs(scene.state().position[:7] - start[:7]).max() > 1e-2


def test_mujoco_and_pinocchio_forward_kinematics_agree():
    scene, model = PandaScene(), PandaModel()
    rng = np.random.default_rng(3)
    for _ in range(8):
        q = READY_CONFIGURATION + rng.uniform(-0.6, 0.6, 7)
        scene.data.qpos[:7] = q
        mujoco.mj_kinematics(scene.model, scene.data)
        position, rotation = model.forward_kinematics(q)
        tcp = scene.tcp_pose()
        assert np.abs(tcp.position - position).max() < 1e-6
        assert np.abs(tcp.rotation - rotation).max() < 1e-6


def test_torques_are_saturated_and_bad_commands_refused():
    scene = PandaScene()
    scene.step(np.full(7, 1000.0))
    assert np.array_equal(scene.applied_torque, TORQUE_LIMITS)
    time_before, state_before = scene.time, scene.state()
    for bad in ([0.0] * 6, [0.0] * 8, [0.0] * 6 + [np.nan], [np.inf] + [0.0] * 6):
        with pytest.raises(ValueError):
            scene.step(bad)
    assert scene.time == time_before
    assert np.array_equal(scene.state().position, state_before.position)


def _scene_at_pregrasp(scenario_name: str) -> tuple[PandaScene, JointImpedanceIK]:
    scenario = make_scenario(scenario_name)
    model = PandaModel()
    q = solve_ik(model, scenario.drill * PREGRASP_IN_DRILL, READY_CONFIGURATION)
    scene = PandaScene(dataclasses.replace(scenario, start_configuration=q))
    return scene, JointImpedanceIK(q, scene.control_period, model=model)


def _follow(scene: PandaScene, controller: JointImpedanceIK, motion: LinearMotion, settle: float = 0.3) -> float:
    """Track ``motion``; return the largest drill-to-TCP change (m) while the gripper is closed."""
    start_offset = scene.drill_pose().position - scene.tcp_pose().position
    worst = 0.0
    for k in range(int(round((motion.duration + settle) / scene.control_period))):
        state = scene.state()
        scene.step(controller.torque(state.position[:7], state.velocity[:7], motion.pose(k * scene.control_period)))
        offset = scene.drill_pose().position - scene.tcp_pose().position
        worst = max(worst, float(np.linalg.norm(offset - start_offset)))
    return worst


def test_grasp_lifts_the_drill_and_holds_it_through_a_transport():
    scene, controller = _scene_at_pregrasp("demo4")
    drill = scene.drill_pose()
    grasp = drill * GRASP_IN_DRILL
    _follow(scene, controller, LinearMotion(scene.tcp_pose(), grasp, speed=0.1))
    scene.gripper(True)
    _follow(scene, controller, LinearMotion(grasp, grasp, min_duration=0.6), settle=0.0)
    assert scene.drill_status().held
    lifted = grasp.translated([0.0, 0.0, 0.10])
    slip = _follow(scene, controller, LinearMotion(grasp, lifted, speed=0.15))
    status = scene.drill_status()
    assert status.held and "table" not in status.touching
    assert status.pose.position[2] > drill.position[2] + 0.08
    # 0.3 m at the demonstrations' speed (0.15 m/s), towards the boxes
    slip = max(slip, _follow(scene, controller, LinearMotion(lifted, lifted.translated([0.0, 0.3, 0.0]), speed=0.15)))
    status = scene.drill_status()
    assert status.held and status.touching == {"panda_leftfinger", "panda_rightfinger"}
    assert status.pose.position[1] - drill.position[1] > 0.28
    assert slip < 0.01, f"drill slipped {slip * 1e3:.1f} mm in the hand"
    assert status.tilt < np.deg2rad(5)


def test_an_open_hand_does_not_lift_the_drill():
    """The grasp test can fail: without closing the gripper the drill stays on the table."""
    scene, controller = _scene_at_pregrasp("demo4")
    drill = scene.drill_pose()
    grasp = drill * GRASP_IN_DRILL
    _follow(scene, controller, LinearMotion(scene.tcp_pose(), grasp, speed=0.1))
    _follow(scene, controller, LinearMotion(grasp, grasp.translated([0.0, 0.0, 0.10]), speed=0.15))
    status = scene.drill_status()
    assert not status.held and status.pose.position[2] < drill.position[2] + 0.01


def test_pusher_moves_the_drill_along_its_path_with_a_pause():
    scene = PandaScene("handover")
    start = scene.drill_pose()
    positions = {}
    for t in (1.7, 1.8, 2.7, 3.7, 4.5, 5.0):
        run(scene, t - scene.time)
        positions[t] = scene.drill_pose()
        assert np.allclose(scene.pusher_position(), HANDOVER_PUSH.position(scene.time), atol=1e-9)
    path = HANDOVER_PUSH.positions
    first, second = path[0, 0] - path[1, 0], path[2, 0] - path[3, 0]
    moved_first = start.position[0] - positions[1.8].position[0]
    moved_total = start.position[0] - positions[5.0].position[0]
    gap = 0.005  # between the paddle and the drill at the start
    assert moved_first == pytest.approx(first - gap, abs=0.01)
    assert moved_total == pytest.approx(first + second - gap, abs=0.015)
    pause = np.linalg.norm(positions[2.7].position - positions[1.8].position)
    assert pause < 0.002, "the drill moved during the pusher's pause"
    end = positions[5.0]
    assert abs(end.position[1] - start.position[1]) < 0.02
    assert abs(end.yaw() - start.yaw()) < np.deg2rad(10)
    assert not scene.drill_status().toppled
    assert np.linalg.norm(positions[5.0].position - positions[4.5].position) < 0.002, "pusher retreat pulled it"


def test_hand_wrench_moves_the_gravity_compensated_arm():
    scene = PandaScene("demo1")
    start = scene.tcp_pose().position
    scene.set_hand_wrench([6.0, 0.0, 0.0])
    run(scene, 0.5)
    moved = scene.tcp_pose().position - start
    assert moved[0] > 0.01, f"TCP moved {moved} under a 6 N push along x"
    assert abs(moved[0]) > 2 * np.linalg.norm(moved[1:])
    # and the same in the TCP's own axes: its z points down
    scene.reset()
    scene.set_hand_wrench([0.0, 0.0, 6.0], frame="panda_hand_tcp")
    run(scene, 0.5)
    assert scene.tcp_pose().position[2] < start[2] - 0.01
    with pytest.raises(ValueError):
        scene.set_hand_wrench([0.0, 0.0, 1.0], frame="world")


def test_without_a_wrench_the_arm_stays_where_it_is():
    scene = PandaScene("demo1")
    start = scene.tcp_pose().position
    run(scene, 0.5)
    assert np.linalg.norm(scene.tcp_pose().position - start) < 1e-5


def test_brakes_stop_a_moving_arm():
    scene = PandaScene("demo1")
    run(scene, 0.3, [5.0, 0, 0, 0, 0, 0, 0])
    assert abs(scene.state().velocity[0]) > 0.3
    scene.brake(True)
    run(scene, 0.05, [5.0, 0, 0, 0, 0, 0, 0])
    assert np.abs(scene.state().velocity[:7]).max() < 1e-2
    assert np.array_equal(scene.applied_torque, np.zeros(7))


def test_gripper_closes_to_an_empty_hand_and_opens():
    scene = PandaScene("demo1")
    scene.gripper(True)
    run(scene, 1.0)
    assert scene.gripper_width < 0.002
    scene.gripper(False)
    run(scene, 1.0)
    assert scene.gripper_width > 0.079


def _scripted_run(seed: int, scenario: str = "handover") -> tuple[list, list]:
    scene = PandaScene(scenario, seed=seed, camera=CameraConfig(dropout=0.2))
    rng = np.random.default_rng(0)
    states = []
    for k in range(1500):
        if k == 300:
            scene.gripper(True)
        state = scene.step(rng.normal(0.0, 2.0, 7))
        states.append(np.concatenate([[state.time], state.position, state.velocity, state.effort]))
    return states, scene.camera_measurements()


def test_runs_are_bit_identical_for_the_same_seed():
    states_a, camera_a = _scripted_run(seed=5)
    states_b, camera_b = _scripted_run(seed=5)
    assert np.array_equal(np.array(states_a), np.array(states_b))
    assert [m.stamp for m in camera_a] == [m.stamp for m in camera_b]
    assert all(np.array_equal(a.pose.position, b.pose.position) for a, b in zip(camera_a, camera_b))
    _, camera_c = _scripted_run(seed=6)
    assert [m.pose.position.tolist() for m in camera_c] != [m.pose.position.tolist() for m in camera_a]


def test_camera_rate_latency_noise_and_dropouts():
    config = CameraConfig(rate=30.0, latency=0.05, position_noise=0.002)
    scene = PandaScene("demo3", camera=config)
    run(scene, 2.0)
    measurements = scene.camera_measurements()
    stamps = np.array([m.stamp for m in measurements])
    assert len(measurements) == pytest.approx(30 * (2.0 - 0.05), abs=2)
    assert np.allclose(np.diff(stamps), 1 / 30, atol=1.1e-3)
    assert stamps[-1] <= scene.time - 0.05 + 1e-9
    errors = np.array([m.pose.position for m in measurements]) - scene.drill_pose().position
    assert 0.001 < errors.std() < 0.003
    lossy = PandaScene("demo3", camera=dataclasses.replace(config, dropout=0.5))
    run(lossy, 2.0)
    assert 0.3 * len(measurements) < len(lossy.camera_measurements()) < 0.7 * len(measurements)


def test_camera_field_of_view_loses_a_drill_out_of_sight():
    config = CameraConfig(fov_check=True)
    in_sight = PandaScene("demo1", camera=config)  # the drill is below and beside the hand
    out_of_sight = PandaScene("handover", camera=config)  # far ahead of the hand
    run(in_sight, 0.5)
    run(out_of_sight, 0.5)
    assert len(in_sight.camera_measurements()) > 10
    assert out_of_sight.camera_measurements() == []
    assert out_of_sight.camera.stats.out_of_view > 10


def test_scenarios_are_distinct_and_reachable_with_a_top_down_grasp():
    model = PandaModel()
    poses = []
    for name in SCENARIO_NAMES:
        scenario = make_scenario(name, seed=1)
        drill = scenario.drill
        if scenario.push is not None:  # grasped where the pushes leave it
            drill = drill.translated(scenario.push.positions[-1] - scenario.push.positions[0] + [-0.08, 0, 0])
        for target in (drill * PREGRASP_IN_DRILL, drill * GRASP_IN_DRILL):
            solve_ik(model, target, scenario.start_configuration)  # raises if unreachable
        poses.append((*scenario.drill.position[:2], scenario.drill.yaw()))
    poses = np.array(poses)
    distances = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1) + np.eye(len(poses))
    assert distances.min() > 0.05
    assert np.all(poses[:, 1] < -0.15), "pick locations must be on the robot's right"
    assert len(set(np.round(poses[:, 2], 3))) > 8, "drill yaws must differ"


def test_drill_status_finds_the_box():
    scene = PandaScene("demo1")
    scene.set_drill_pose(Pose.from_xyz_yaw(0.30, 0.45, 0.005, 0.0))
    run(scene, 0.3)
    assert scene.drill_status().box == "T1"
    scene.set_drill_pose(Pose.from_xyz_yaw(0.30, 0.20, 0.0, 0.0))
    run(scene, 0.3)
    assert scene.drill_status().box is None
