"""The sim_bridge node (and sim_teacher) as separate processes, over real DDS."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from ros_testing import (PIN_CPU, cpu_latency_permitted, fifo_priorities, holds_cpu_latency_request,
                         realtime_permitted, thread_cpus)

from kp_promp.robot import PandaModel
from sim_bridge.camera import CameraConfig
from sim_bridge.lockstep import LockstepDriver
from sim_bridge.node import PARAMETERS, _CommandTiming
from sim_bridge.scenarios import START_CONFIGURATIONS, make_scenario
from sim_bridge.sim import PandaScene
from sim_bridge.teacher import teaching_plan

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
TARGET = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5])


def pd_policy(state) -> np.ndarray:
    """A deterministic joint PD controller towards TARGET (torques, gravity excluded)."""
    return 40.0 * (TARGET - state.position[:7]) - 5.0 * state.velocity[:7]


class JointStates:
    """Keeps the latest /joint_states message of the test node."""

    def __init__(self, ros):
        self.latest = None
        self.count = 0
        self._ros = ros
        ros.node.create_subscription(JointState, "/joint_states", self._on_state, RELIABLE)

    def _on_state(self, message):
        self.latest, self.count = message, self.count + 1

    @property
    def time(self) -> float:
        return self.latest.header.stamp.sec + 1e-9 * self.latest.header.stamp.nanosec

    @property
    def position(self) -> np.ndarray:
        return np.array(self.latest.position)

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self.latest.velocity)

    def wait(self, timeout: float = 15.0) -> None:
        assert self._ros.spin_until(lambda: self.latest is not None, timeout), "no joint states from the sim"


def publisher(ros, message_type, topic):
    pub = ros.node.create_publisher(message_type, topic, RELIABLE)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0, 15.0), f"nobody subscribes to {topic}"
    return pub


def command(values) -> Float64MultiArray:
    return Float64MultiArray(data=[float(v) for v in values])


def test_lockstep_runs_are_bit_identical_over_dds(ros, launch):
    """A fresh node's run is PandaScene's, bit for bit; after a reset (the clock runs on) the same run
    again, its stamps shifted by the reset's time, its values the same to the rounding of the time."""
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=handover", "-p", "seed:=3",
           "-p", "camera_dropout:=0.2")
    poses = []
    ros.node.create_subscription(PoseStamped, "/drill/pose", poses.append, qos_profile_sensor_data)
    driver = LockstepDriver(ros.node, pd_policy, record=True)
    driver.wait_for_sim(ros.executor)
    runs = []
    for attempt in range(2):
        if attempt:
            before = driver.latest.time
            assert ros.call(Trigger, "/sim_bridge/reset").success
            assert ros.spin_until(lambda: driver.latest.time > before, 10.0)
            assert driver.latest.time == pytest.approx(before + 0.001, abs=1e-9), "the clock runs on"
        start = driver.latest.time
        driver.states.clear()
        poses.clear()
        driver.run(ros.executor, steps=600)
        ros.spin_for(0.3)  # the last camera frames
        # (the estimate a reset delivers at once, stamped at the start, may arrive before or after the clear)
        stamp = lambda p: p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec  # noqa: E731
        runs.append((start, np.array([np.concatenate([[s.time], s.position, s.velocity, s.effort])
                                      for s in driver.states]),
                     [(stamp(p), p.pose.position.x, p.pose.orientation.w) for p in poses if stamp(p) > start]))
        assert {p.header.frame_id for p in poses} == {"panda_link0"}
    (start_a, states_a, poses_a), (start_b, states_b, poses_b) = runs
    assert start_a == 0.0 and len(states_a) >= 600 and states_a.shape == states_b.shape
    # stamps are whole nanoseconds; the values follow a clock that differs by rounding (1e-16 s)
    np.testing.assert_allclose(states_b[:, 0] - start_b, states_a[:, 0], atol=2e-9)
    np.testing.assert_allclose(states_b[:, 1:], states_a[:, 1:], rtol=0, atol=1e-9)
    assert len(poses_a) == len(poses_b) and 10 < len(poses_a) < 0.6 * 30  # 0.6 s at 30 Hz, 20 % dropped
    np.testing.assert_allclose([(t - start_b, x, w) for t, x, w in poses_b], poses_a, rtol=0, atol=2e-9)
    # and the fresh node's run is PandaScene's in this process, bit for bit
    scene = PandaScene("handover", seed=3, camera=CameraConfig(dropout=0.2))
    assert [m.stamp for m in scene.camera_measurements()] == [0.0], "a reset delivers one estimate at once"
    for row in states_a:
        state = scene.step(pd_policy(scene.state()))
        assert state.time == pytest.approx(row[0], abs=1e-9)  # stamps are whole nanoseconds
        assert np.array_equal(np.concatenate([state.position, state.velocity, state.effort]), row[1:])
    camera = [(m.pose.position[0], m.pose.orientation[3]) for m in scene.camera_measurements()]
    assert camera == [(x, w) for _, x, w in poses_a]


def test_invalid_commands_are_rejected_and_never_applied_in_lockstep(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "lockstep_republish_period:=0.05")
    states = JointStates(ros)
    pub = publisher(ros, Float64MultiArray, "/effort_controller/commands")
    states.wait()
    start_time, start = states.time, states.position
    for bad in ([np.nan] + [50.0] * 6, [50.0] * 6, [50.0] * 8, [50.0] * 6 + [np.inf], []):
        pub.publish(command(bad))
        ros.spin_for(0.1)
    received = states.count
    ros.spin_for(0.3)
    assert states.count > received, "the waiting sim republishes its state"
    assert states.time == start_time and np.array_equal(states.position, start), "a bad command moved the sim"
    assert ros.spin_until(lambda: "rejected effort command" in sim.output(), 5.0)
    assert "non-finite" in sim.output() or "instead of 7" in sim.output()
    pub.publish(command(np.zeros(7)))
    assert ros.spin_until(lambda: states.time == pytest.approx(start_time + 0.001, abs=1e-9), 5.0)
    assert sim.alive()
    output = sim.output()
    code = sim.stop(signal.SIGTERM)
    assert code == 0, f"exit code {code} on SIGTERM:\n{sim.log_path.read_text()[len(output):]}"


def test_invalid_commands_do_not_move_the_arm_in_realtime(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=realtime")
    states = JointStates(ros)
    pub = publisher(ros, Float64MultiArray, "/effort_controller/commands")
    states.wait()
    start = states.position
    for _ in range(40):  # strong torques with one bad value, and strong torques of the wrong length
        pub.publish(command([20.0, 20.0, 20.0, np.nan, 5.0, 5.0, 5.0]))
        pub.publish(command([20.0] * 6))
        ros.spin_for(0.01)
    ros.spin_for(0.1)
    assert np.abs(states.position - start).max() < 1e-4
    for _ in range(30):  # the same torques, valid, do move it
        pub.publish(command([20.0, 0, 0, 0, 0, 0, 0]))
        ros.spin_for(0.01)
    assert states.position[0] - start[0] > 0.01
    assert "rejected effort command" in sim.output()


def test_command_timing_counts_each_state_once():
    """sim/control_stats' accounting: a state is answered by the first command after it, else missed."""
    timing = _CommandTiming()
    timing.command_arrived(0.5)  # before any state: nothing to answer
    for wall, kind in ((1.0, "state"), (1.0004, "command"), (1.0006, "command"), (1.001, "state"),
                       (1.002, "state"), (1.0021, "command"), (1.003, "state")):
        (timing.state_published if kind == "state" else timing.command_arrived)(wall)
    window = timing.take_window()
    assert (window["periods"], window["missed"]) == (3, 1)  # the state of 1.003 is still open
    np.testing.assert_allclose(window["latency_us"], [400.0, 100.0], atol=0.1)
    timing.command_arrived(1.0035)  # the open state, answered in the next window: counted there
    timing.state_published(1.004)
    window = timing.take_window()
    assert (window["periods"], window["missed"]) == (1, 0)
    np.testing.assert_allclose(window["latency_us"], [500.0], atol=0.1)


def test_realtime_sim_publishes_how_the_controller_kept_up(ros, launch):
    launch("sim_bridge", "--ros-args", "-p", "mode:=realtime", "-p", "report_period:=0.2")
    windows = []
    ros.node.create_subscription(String, "/sim/control_stats", lambda m: windows.append(json.loads(m.data)), RELIABLE)
    assert ros.spin_until(lambda: windows, 15.0), "no sim/control_stats"
    idle = windows[-1]
    assert idle["periods"] > 50 and idle["missed"] == idle["periods"] and idle["latency_us"] == []
    pub = publisher(ros, Float64MultiArray, "/effort_controller/commands")
    ros.node.create_subscription(JointState, "/joint_states", lambda m: pub.publish(command(np.zeros(7))), RELIABLE)
    count = len(windows)
    assert ros.spin_until(lambda: len(windows) > count + 1, 15.0)
    answered = windows[-1]  # a whole window with a responder: each answered state has its latency
    assert len(answered["latency_us"]) == answered["periods"] - answered["missed"] > 0
    begin, end = answered["window"]
    assert all(0.0 < latency < 1e6 * (end - begin) for latency in answered["latency_us"])


def test_the_physics_and_command_threads_run_at_the_realtime_priority_cpu_latency_and_cpus_asked_for(ros, launch):
    """realtime_priority:=5: the physics thread and the command thread are SCHED_FIFO 5 (no other thread is);
    cpu_dma_latency:=0: the sim holds a PM QoS request; or for each, the sim warns that the system does not
    permit it and runs on; cpu_affinity: every thread of the process on that CPU."""
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=realtime", "-p", "realtime_priority:=5",
                 "-p", "cpu_dma_latency:=0", "-p", f"cpu_affinity:=[{PIN_CPU}]")
    JointStates(ros).wait()
    assert thread_cpus(sim.pid) == {(PIN_CPU,)}, sim.output()
    if realtime_permitted():
        assert ros.spin_until(lambda: fifo_priorities(sim.pid) == [5, 5], 15.0), sim.output()
    else:
        assert ros.spin_until(lambda: sim.output().count("runs under the normal policy") == 2, 15.0), sim.output()
        assert fifo_priorities(sim.pid) == []
    if cpu_latency_permitted():
        assert holds_cpu_latency_request(sim.pid), sim.output()
        assert ros.spin_until(lambda: "CPU wake-up latency held at 0 us" in sim.output(), 15.0), sim.output()
    else:
        assert ros.spin_until(lambda: "the CPUs may halt between cycles" in sim.output(), 15.0), sim.output()
        assert not holds_cpu_latency_request(sim.pid)
    assert sim.stop(signal.SIGINT) == 0, sim.output()


def test_watchdog_brakes_when_commands_stop(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=realtime", "-p", "watchdog_timeout:=0.05")
    states = JointStates(ros)
    pub = publisher(ros, Float64MultiArray, "/effort_controller/commands")
    states.wait()
    accelerated = False
    for _ in range(1000):  # every 10 ms until joint 1 is fast (about 40 idle; a loaded host may trip the watchdog
        pub.publish(command([4.0, 0, 0, 0, 0, 0, 0]))  # between two, and the next command releases it again)
        ros.spin_for(0.01)
        accelerated = states.velocity[0] > 0.2
        if accelerated:
            break
    assert accelerated, "the command should have accelerated joint 1"
    # the sim holds the last command: without the watchdog joint 1 would keep accelerating
    trips = sim.output().count("communication watchdog")
    assert ros.spin_until(lambda: sim.output().count("communication watchdog") > trips, 3.0)
    ros.spin_for(0.3)
    assert np.abs(states.velocity[:7]).max() < 0.01
    braked_at = states.position
    ros.spin_for(0.3)
    assert np.abs(states.position - braked_at).max() < 1e-3
    pub.publish(command(np.zeros(7)))
    assert ros.spin_until(lambda: "brakes released" in sim.output(), 3.0)


def test_hand_wrench_moves_the_arm_and_lockstep_time_follows_the_hand(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep")
    states = JointStates(ros)
    pub = publisher(ros, WrenchStamped, "/sim/hand_wrench")
    states.wait()
    model = PandaModel()
    start, _ = model.forward_kinematics(states.position[:7])
    wrench = WrenchStamped()
    wrench.header.frame_id = "panda_link0"
    wrench.wrench.force.x = 6.0
    for _ in range(60):
        pub.publish(wrench)
        ros.spin_for(0.01)
    moved = model.forward_kinematics(states.position[:7])[0] - start
    assert moved[0] > 0.01 and abs(moved[0]) > 2 * np.linalg.norm(moved[1:]), f"TCP moved {moved}"
    assert states.time > 0.3, "with hand wrenches the lockstep sim runs in real time"
    ros.spin_for(0.5)  # the hand lets go: time stops again
    stopped = states.time
    ros.spin_for(0.5)
    assert states.time == stopped
    wrench.header.frame_id = "world"  # no such frame here: refused with the reason, time stands still
    pub.publish(wrench)
    assert ros.spin_until(lambda: "rejected hand wrench: frame: expected one of" in sim.output(), 5.0)
    ros.spin_for(0.3)
    assert states.time == stopped


def test_gripper_reset_and_ground_truth(ros, launch):
    launch("sim_bridge", "--ros-args", "-p", "mode:=realtime", "-p", "scenario:=demo2")
    states = JointStates(ros)
    statuses, truths = [], []
    ros.node.create_subscription(String, "/sim/drill/status", lambda m: statuses.append(json.loads(m.data)), RELIABLE)
    ros.node.create_subscription(PoseStamped, "/sim/drill/true_pose", truths.append, RELIABLE)
    states.wait()
    assert ros.spin_until(lambda: len(statuses) > 3 and truths, 5.0)
    status = statuses[-1]
    assert status["held"] is False and status["box"] is None and status["touching"] == ["table"]
    truth = truths[-1].pose.position
    drill = make_scenario("demo2").drill.position
    assert np.allclose([truth.x, truth.y, truth.z], drill, atol=1e-3)
    width = lambda: states.position[7] + states.position[8]  # noqa: E731
    assert ros.call(SetBool, "/gripper/command", SetBool.Request(data=True)).success
    assert ros.spin_until(lambda: width() < 0.002, 3.0)
    assert ros.call(SetBool, "/gripper/command", SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: width() > 0.079, 3.0)

    def set_scenario(name):
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=name)
        request = SetParameters.Request(parameters=[Parameter(name="scenario", value=value)])
        return ros.call(SetParameters, "/sim_bridge/set_parameters", request).results[0]

    assert not set_scenario("nowhere").successful
    assert set_scenario("demo3").successful
    ros.spin_for(0.5)
    assert states.time > 0.5
    before = states.time
    response = ros.call(Trigger, "/sim_bridge/reset")
    assert response.success and "demo3" in response.message
    # the clock runs on across the reset: the next stamps are later, the arm is at the new start
    assert ros.spin_until(lambda: np.abs(states.position[:7] - START_CONFIGURATIONS[2]).max() < 1e-3, 3.0)
    assert states.time > before


def test_sim_teacher_teaches_through_the_recorder_services(ros, launch):
    model = PandaModel()
    states = JointStates(ros)
    calls = []

    def service(name):
        def handle(request, response):
            q = states.position
            calls.append((name, model.forward_kinematics(q[:7])[0], q[7] + q[8]))
            response.success, response.message = True, name
            return response
        ros.node.create_service(Trigger, f"/kp_recorder/{name}", handle)

    for name in ("start_demo", "insert_here", "finish_demo"):
        service(name)
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep")
    states.wait()  # the recorder's services read the latest joint state
    teacher = launch("sim_teacher", "--ros-args", "-p", "scenarios:=[demo5]", "-p", "style.speed:=0.3",
                     "-p", "style.dwell:=[0.2, 0.3]", "-p", "style.hesitation_probability:=0.0",
                     "-p", "style.correction_probability:=0.0")
    assert ros.spin_until(lambda: calls and calls[-1][0] == "finish_demo", 90.0), teacher.output()
    assert [c[0] for c in calls] == ["start_demo"] + ["insert_here"] * 5 + ["finish_demo"]
    keys = calls[1:6]
    plan = [w for w in teaching_plan(make_scenario("demo5")) if w.key]
    for (_, position, _), waypoint in zip(keys[1:], plan):
        assert np.linalg.norm(position - waypoint.pose.position) < 0.02, waypoint.name
    widths = [width for _, _, width in keys]
    assert widths[0] > 0.079 and widths[1] > 0.079 and widths[4] > 0.079, "open at start, pre-grasp, release"
    assert 0.04 < widths[2] < 0.06 and 0.04 < widths[3] < 0.06, "closed on the drill's 50 mm barrel"
    assert teacher.popen.wait(10) == 0


def test_the_yaml_holds_the_node_defaults():
    path = Path(__file__).parents[1] / "config" / "sim_bridge.yaml"
    parameters = yaml.safe_load(path.read_text())["sim_bridge"]["ros__parameters"]
    assert parameters == {name: spec.default for name, spec in PARAMETERS.items()}


def _run_sim(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    executable = Path(sys.executable).parent / "sim_bridge"
    return subprocess.run([str(executable), *args], capture_output=True, text=True, timeout=30,
                          env=env if env is not None else dict(os.environ))


def test_bad_parameters_stop_the_node_with_a_message():
    result = _run_sim("--ros-args", "-p", "mode:=fast")
    assert result.returncode == 2 and "parameter mode: must be one of lockstep, realtime" in result.stderr
    result = _run_sim("--ros-args", "-p", "camera_dropout:=1.5")
    assert result.returncode == 2 and "parameter camera_dropout: must be <= 1.0" in result.stderr
