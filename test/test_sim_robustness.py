"""sim_bridge against absurd inputs and diverging physics; its names, parameters and viewer.

The node runs as a separate process (the ``launch`` fixture) over real DDS, except where a test
must reach into the physics to make it diverge: no input the node accepts can (a bounded hand
wrench and saturated torques keep MuJoCo stable), so those tests set a velocity no physics
reaches, on the scene in this process or on a node spun by the test's own executor.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger
from test_sim_node import RELIABLE, JointStates, command, publisher

from sim_bridge.node import PARAMETERS, SimBridgeNode
from sim_bridge.scenarios import make_scenario
from sim_bridge.sim import PandaScene

#: Joints of an arm at rest in gravity compensation move less than this (rad) in a second: the
#: Coulomb friction holds it (test_sim_physics: under 1e-3 rad in 5 s). A 200 N push held for
#: one 0.1 s hold moves it by centimetres, a 1e6 N one makes MuJoCo reset it to all zeros.
AT_REST = 1e-4


def wrench_message(force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), frame="panda_link0") -> WrenchStamped:
    message = WrenchStamped()
    message.header.frame_id = frame
    (message.wrench.force.x, message.wrench.force.y, message.wrench.force.z) = map(float, force)
    (message.wrench.torque.x, message.wrench.torque.y, message.wrench.torque.z) = map(float, torque)
    return message


def subscribe(ros, message_type, topic, convert=lambda message: message) -> list:
    received = []
    ros.node.create_subscription(message_type, topic, lambda message: received.append(convert(message)), RELIABLE)
    return received


def parameter_value(value) -> ParameterMsg:
    return Parameter("x", value=value).to_parameter_msg().value


def set_parameter(ros, name: str, value, node: str = "/sim_bridge"):
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=parameter_value(value))])
    return ros.call(SetParameters, f"{node}/set_parameters", request).results[0]


# ---------------------------------------------------------------------- 1. absurd wrenches, divergence
def test_absurd_hand_wrenches_are_refused_and_the_arm_stays_where_it_was(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=realtime", "-p", "scenario:=demo2")
    states = JointStates(ros)
    statuses = subscribe(ros, String, "/sim/drill/status", lambda m: json.loads(m.data))
    poses = subscribe(ros, PoseStamped, "/drill/pose")
    pub = publisher(ros, WrenchStamped, "/sim/hand_wrench")
    states.wait()
    start, start_time = states.position, states.time
    assert np.abs(start[:7] - make_scenario("demo2").start_configuration).max() < AT_REST
    too_big = "rejected hand wrench: {0}: |{0}| = {1} exceeds the bound max_hand_{0} = {2}"
    bursts = [([wrench_message(force=(1e308, 0.0, 0.0)), wrench_message(torque=(0.0, 0.0, 1e4))],
               [too_big.format("force", "1e+308 N", "200 N"), too_big.format("torque", "1e+04 Nm", "20 Nm")]),
              ([wrench_message(force=(0.0, 1e6, 0.0), frame="panda_hand_tcp")],
               [too_big.format("force", "1e+06 N", "200 N")])]
    for messages, warnings in bursts:
        for _ in range(300):  # as a fuzzer would: over and over (the warnings come once a second per kind)
            for message in messages:
                pub.publish(message)
            ros.spin_for(0.01)
            if all(text in sim.output() for text in warnings):
                break
        assert all(text in sim.output() for text in warnings), sim.output()
    assert "more like this suppressed" in sim.output()
    refused_at, count, poses_before = states.time, len(statuses), len(poses)
    # sim time runs on (realtime) and the camera keeps delivering: nothing was reset
    assert ros.spin_until(lambda: states.time > refused_at + 0.3 and len(poses) > poses_before + 3, 10.0)
    assert states.time > start_time
    assert np.abs(states.position - start).max() < AT_REST, "a refused wrench moved the arm"
    assert len(statuses) > count and not any(s["diverged"] for s in statuses)
    assert all(s["divergences"] == 0 for s in statuses)
    assert "Nan, Inf or huge value" not in sim.output() and "diverged" not in sim.output()
    # the bound is a bound, not a ban: a person's push is applied and moves the arm
    for _ in range(30):
        pub.publish(wrench_message(force=(30.0, 0.0, 0.0)))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: np.abs(states.position - start).max() > 10 * AT_REST, 5.0)
    assert sim.alive()


def test_the_scene_restarts_at_the_scenario_start_when_the_physics_diverges():
    scene = PandaScene("handover")
    start = make_scenario("handover").start_configuration
    assert np.abs(start).max() > 0.5, "MuJoCo's own reset (all joints 0) would pass for this start"
    for _ in range(2000):  # 2 s: the pusher is on its way and the arm sags off its start
        scene.step(np.array([1.0, 0, 0, 0, 0, 0, 0]))
    assert np.abs(scene.state().position[:7] - start).max() > 0.05
    pusher_start = scene.scenario.push.position(0.0)
    assert np.linalg.norm(scene.pusher_position() - pusher_start) > 0.01
    before = scene.time
    scene.data.qvel[1] = 1e12  # no force the scene accepts gets here; MuJoCo calls it unstable
    state = scene.step(np.zeros(7))
    assert len(scene.divergences) == 1
    divergence = scene.divergences[0]
    assert "QVEL" in divergence.reason and "panda_joint2" in divergence.reason
    assert "scenario 'handover'" in divergence.reason
    # time runs on by one control period (to the rounding of the sum), the arm is at its start
    assert divergence.time == state.time and abs(state.time - (before + scene.control_period)) < 1e-12
    assert np.abs(state.position[:7] - start).max() < 1e-12 and np.abs(state.velocity).max() == 0.0
    assert scene.braked and np.linalg.norm(scene.pusher_position() - pusher_start) < 1e-12
    assert np.allclose(scene.drill_pose().position, scene.scenario.drill.position, atol=1e-12)
    assert [m.stamp for m in scene.camera_measurements()][-1] == state.time, "the camera sees the new scene"
    for _ in range(200):  # braked: the torque is ignored
        state = scene.step(np.full(7, 10.0))
    assert np.abs(state.position[:7] - start).max() < 1e-3 and len(scene.divergences) == 1
    scene.data.qpos[3] = np.nan  # a NaN is caught the same way
    scene.step()
    assert len(scene.divergences) == 2 and "QPOS" in scene.divergences[1].reason
    assert np.isfinite(scene.state().position).all()
    before = scene.time
    scene.reset()
    assert scene.divergences == [] and not scene.braked
    assert abs(scene.time - (before + scene.control_period)) < 1e-12, "a reset runs the clock on, one period"


def test_the_scene_refuses_wrenches_beyond_its_bounds_and_applies_nothing():
    scene = PandaScene("demo1", max_hand_force=50.0, max_hand_torque=5.0)
    scene.set_hand_wrench([10.0, 0.0, 0.0])
    for force, torque, what in (([1e308, 0.0, 0.0], [0.0] * 3, "|force| = 1e+308 N"),
                                ([1.5e308] * 3, [0.0] * 3, "|force| = inf N"),  # beyond the doubles
                                ([40.0, 40.0, 0.0], [0.0] * 3, "|force| = 56.6 N"),
                                ([0.0] * 3, [0.0, 4.0, 4.0], "|torque| = 5.66 Nm")):
        with pytest.raises(ValueError, match=re.escape(what)):
            scene.set_hand_wrench(force, torque)
    assert np.array_equal(scene.data.xfrc_applied[scene._hand_body, :3], [10.0, 0.0, 0.0]), "the held one stays"
    scene.set_hand_wrench([0.0, 0.0, 50.0], [0.0, 5.0, 0.0], frame="panda_hand_tcp")  # on the bound: accepted
    with pytest.raises(ValueError, match="max_hand_force"):
        PandaScene(max_hand_force=np.inf)


@pytest.fixture
def sim_here(ros):
    """A sim_bridge node in this process, spun by the test's executor (over DDS like any other)."""
    nodes = []

    def start(**parameters):
        node = SimBridgeNode(context=ros.context,
                             parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
        ros.executor.add_node(node)
        nodes.append(node)
        return node

    yield start
    for node in nodes:
        node.close()
        ros.executor.remove_node(node)
        node.destroy_node()


def test_the_node_reports_a_divergence_restarts_and_brakes(ros, sim_here, capfd):
    sim = sim_here(mode="lockstep", scenario="demo3")
    states = JointStates(ros)
    statuses = subscribe(ros, String, "/sim/drill/status", lambda m: json.loads(m.data))
    pub = publisher(ros, Float64MultiArray, "/effort_controller/commands")
    states.wait()
    start = make_scenario("demo3").start_configuration
    for _ in range(300):  # lockstep: one command per state
        stamp = states.time
        pub.publish(command([20.0, 0, 0, 0, 0, 0, 0]))
        assert ros.spin_until(lambda: states.time > stamp, 5.0)
    assert abs(states.position[0] - start[0]) > 0.05
    before = states.time
    with sim._lock:  # between two steps, as the executor would run them
        sim.scene.data.qvel[0] = 1e12
    pub.publish(command(np.zeros(7)))
    assert ros.spin_until(lambda: any(s["diverged"] for s in statuses), 5.0)
    report = next(s for s in statuses if s["diverged"])
    assert "QVEL" in report["divergence"] and "scenario 'demo3'" in report["divergence"]
    assert report["divergences"] == 1 and report["stamp"] > before
    assert ros.spin_until(lambda: states.time > before, 5.0)
    assert abs(states.time - (before + 0.001)) < 1e-6, "the clock runs on (stamps in whole ns)"
    assert np.abs(states.position[:7] - start).max() < 1e-9, "not the scenario's start"
    assert sim.scene.braked
    assert "physics diverged at t = " in capfd.readouterr().err
    pub.publish(command(np.zeros(7)))  # the next valid command releases the brakes, as after the watchdog
    assert ros.spin_until(lambda: states.time > before + 0.0015, 5.0)
    assert not sim.scene.braked
    count = len(statuses)
    for _ in range(40):
        stamp = states.time
        pub.publish(command(np.zeros(7)))
        assert ros.spin_until(lambda: states.time > stamp, 5.0)
    assert ros.spin_until(lambda: len(statuses) > count, 5.0)
    assert statuses[-1]["diverged"] is False and statuses[-1]["divergences"] == 1
    before = states.time
    assert ros.call(Trigger, "/sim_bridge/reset").success
    assert ros.spin_until(lambda: states.time > before, 5.0)
    assert abs(states.time - (before + 0.001)) < 1e-6, "a reset runs the clock on by one period"
    assert sim.scene.divergences == []


# ---------------------------------------------------------------------- 2. names in a namespace
def test_every_name_is_relative_to_the_namespace_but_the_clock(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-r", "__ns:=/robot1", "-p", "mode:=lockstep")
    states = subscribe(ros, JointState, "/robot1/joint_states")
    clocks = subscribe(ros, Clock, "/clock")
    poses = subscribe(ros, PoseStamped, "/robot1/drill/pose")
    statuses = subscribe(ros, String, "/robot1/sim/drill/status")
    truths = subscribe(ros, PoseStamped, "/robot1/sim/drill/true_pose")
    commands = publisher(ros, Float64MultiArray, "/robot1/effort_controller/commands")
    publisher(ros, WrenchStamped, "/robot1/sim/hand_wrench")
    assert ros.spin_until(lambda: states and clocks, 15.0)  # republished while the lockstep sim waits
    stamp = lambda message: message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec  # noqa: E731
    for _ in range(150):  # 0.15 s of lockstep: camera estimates (30 Hz, 40 ms late) and ground truth
        last = stamp(states[-1])
        commands.publish(command(np.zeros(7)))
        assert ros.spin_until(lambda: stamp(states[-1]) > last, 5.0)
    assert ros.spin_until(lambda: poses and statuses and truths, 5.0)
    assert ros.call(SetBool, "/robot1/gripper/command", SetBool.Request(data=True)).success
    before = stamp(states[-1])
    assert ros.call(Trigger, "/robot1/sim_bridge/reset").success
    assert ros.spin_until(lambda: stamp(states[-1]) > before, 5.0)  # the clock runs on across the reset
    graph = dict(ros.node.get_topic_names_and_types())
    for name in ("/joint_states", "/drill/pose", "/sim/drill/status", "/effort_controller/commands"):
        assert ros.node.count_publishers(name) == 0 and ros.node.count_subscribers(name) == 0, name
    assert "/clock" in graph and "/robot1/clock" not in graph
    services = {name for name, _ in ros.node.get_service_names_and_types()}
    assert {"/robot1/gripper/command", "/robot1/sim_bridge/reset"} <= services
    assert "/gripper/command" not in services and sim.alive()


# ---------------------------------------------------------------------- 3. parameters
def test_parameters_have_ranges_take_integers_and_refuse_bad_changes(ros, launch):
    sim = launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "max_hand_force:=150",
                 "-p", "grasp_force:=50")  # integers where doubles are expected
    states = JointStates(ros)
    wrenches = publisher(ros, WrenchStamped, "/sim/hand_wrench")
    states.wait()
    names = ["max_hand_force", "mode", "camera_dropout", "seed"]
    described = ros.call(DescribeParameters, "/sim_bridge/describe_parameters",
                         DescribeParameters.Request(names=names)).descriptors
    force, mode, dropout, seed = described
    assert force.type == ParameterType.PARAMETER_DOUBLE and not force.read_only
    assert (force.floating_point_range[0].from_value, force.floating_point_range[0].to_value) == (0.0, 1000.0)
    assert mode.read_only and "one of lockstep, realtime" in mode.additional_constraints
    assert "value < 1" in dropout.additional_constraints and seed.integer_range[0].from_value == 0
    values = ros.call(GetParameters, "/sim_bridge/get_parameters",
                      GetParameters.Request(names=["max_hand_force", "grasp_force"])).values
    assert [(v.type, v.double_value) for v in values] == [(ParameterType.PARAMETER_DOUBLE, 150.0),
                                                          (ParameterType.PARAMETER_DOUBLE, 50.0)]
    # the reasons: rclpy's (read-only, type, the descriptor's range) or the node's
    refused = {"mode": ("realtime", "read-only"), "control_period": (0.002, "read-only"),
               "viewer": (True, "read-only"), "seed": (-1, "seed out of range"),
               "camera_dropout": (1.0, "camera_dropout: must be < 1"), "grasp_force": (float("nan"), ""),
               "max_hand_force": (1e6, "max_hand_force out of range"),
               "scenario": ("nowhere", "scenario: must be one of demo1"), "ground_truth_rate": ("fast", "type")}
    for name, (value, reason) in refused.items():
        result = set_parameter(ros, name, value)
        assert not result.successful and reason in result.reason, (name, result.reason)
    # applied at once: the hand wrench bound, given as an integer
    assert set_parameter(ros, "max_hand_force", 5).successful
    wrenches.publish(wrench_message(force=(6.0, 0.0, 0.0)))
    assert ros.spin_until(lambda: "|force| = 6 N exceeds the bound max_hand_force = 5 N" in sim.output(), 5.0)
    # read at the next reset: the scenario
    assert set_parameter(ros, "scenario", "demo4").successful
    assert ros.call(Trigger, "/sim_bridge/reset").message == "reset to scenario 'demo4' (seed 0)"
    start = make_scenario("demo4").start_configuration
    assert ros.spin_until(lambda: np.abs(states.position[:7] - start).max() < 1e-9, 5.0)
    assert sim.alive()


def _run_sim(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(Path(sys.executable).parent / "sim_bridge"), *args], capture_output=True, text=True,
                          timeout=60, env=env if env is not None else dict(os.environ))


@pytest.mark.parametrize("arguments, message", [
    (["seed:=-1"], "parameter seed: must be >= 0, got -1"),
    (["max_hand_force:=0"], "parameter max_hand_force: must be > 0.0, got 0.0"),
    (["grasp_force:=strong"], "parameter grasp_force: expected double"),
    (["control_period:=0.02"], "control_period / physics_substeps = 0.02 s per MuJoCo step: expected 1e-05..0.01 s"),
])
def test_bad_start_up_values_stop_the_node_with_one_line(arguments, message):
    result = _run_sim("--ros-args", *[a for argument in arguments for a in ("-p", argument)])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and "configuration error: " + message in lines[0], result.stderr


def test_the_config_yaml_holds_the_node_defaults_and_every_parameter_has_a_range_or_choices():
    import yaml
    document = yaml.safe_load((Path(__file__).parents[1] / "config" / "sim_bridge.yaml").read_text())
    assert document["sim_bridge"]["ros__parameters"] == {name: spec.default for name, spec in PARAMETERS.items()}
    for name, spec in PARAMETERS.items():
        if not isinstance(spec.default, bool):
            assert spec.choices or spec.check or spec.low is not None, f"{name} has no range"


# ---------------------------------------------------------------------- 4. MuJoCo's viewer
HEADLESS = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


@pytest.mark.parametrize("how, env, reason", [
    (["--ros-args", "-p", "viewer:=true"], HEADLESS, "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"),
    (["--viewer", "--ros-args"], HEADLESS, "no display"),  # the flag is the parameter
    (["--viewer", "--ros-args"], {**HEADLESS, "DISPLAY": ":97", "MUJOCO_GL": "glfw"},
     "cannot open the display ':97'"),  # a display that is not there: GLFW cannot start
    (["--viewer", "--ros-args"], {**HEADLESS, "DISPLAY": ":97", "MUJOCO_GL": "osmesa"},
     "MuJoCo's viewer needs MUJOCO_GL=glfw (or unset), not 'osmesa'"),
])
def test_without_a_display_the_viewer_is_skipped_and_the_sim_runs_headless(ros, launch, how, env, reason):
    sim = launch("sim_bridge", *how, "-p", "mode:=realtime", env=env)
    states = JointStates(ros)
    states.wait()
    assert ros.spin_until(lambda: f"viewer: {reason}" in sim.output() and "running headless" in sim.output(), 10.0)
    first = states.time
    assert ros.spin_until(lambda: states.time > first + 0.1, 10.0), "the headless sim runs in real time"
    values = ros.call(GetParameters, "/sim_bridge/get_parameters", GetParameters.Request(names=["viewer"])).values
    assert values[0].bool_value is True and sim.alive()


def test_the_viewer_keys_call_the_recorder_services(ros, sim_here, capfd, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    captured, calls = [], []

    def log() -> str:
        captured.append(capfd.readouterr().err)
        return "".join(captured)

    def service(name, success):
        def handle(request, response):
            calls.append(name)
            response.success, response.message = success, f"{name} answered"
            return response
        ros.node.create_service(Trigger, f"/kp_recorder/{name}", handle)

    sim = sim_here(mode="realtime", viewer=True)  # no display: headless, but the keys' clients are there
    assert "viewer: no display" in log() and sim._viewer is None
    service("insert_here", True)
    service("finish_demo", False)
    clients = sim._recorder_clients
    assert ros.spin_until(lambda: clients["insert_here"].service_is_ready() and
                          clients["finish_demo"].service_is_ready(), 10.0)
    sim._on_viewer_key(260)  # Insert, as MuJoCo's viewer thread passes it on
    sim._on_viewer_key(ord("A"))  # not one of ours: ignored
    assert ros.spin_until(lambda: "viewer key Insert: insert_here: insert_here answered" in log(), 5.0)
    sim._on_viewer_key(269)  # End: the recorder refuses, which the log says
    assert ros.spin_until(lambda: "viewer key End: finish_demo: finish_demo answered" in log(), 5.0)
    assert calls == ["insert_here", "finish_demo"]
    sim._on_viewer_key(268)  # Home: there is no start_demo service
    assert "viewer key Home: service /kp_recorder/start_demo is not available" in log()
