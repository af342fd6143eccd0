"""Parameters and names of kp_recorder, kp_learner, mcap_recorder, mcap_player, kp_viewer and sim_teacher, over DDS.

Each node runs as its console script; the test reads and sets its parameters through the node's own
parameter services, as ``ros2 param`` does: descriptors with ranges and read-only flags, run-time
changes checked (refused with the reason, or applied), bad start-up values an exit with code 2 and
one line, and topic and service names relative to the node's namespace.
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from nav_msgs.msg import Path as NavPath
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
from ros_testing import VENV_BIN, node_lines
from std_msgs.msg import String
from std_srvs.srv import Trigger
from synthetic import demo_set
from test_nodes import Publisher, call, wait_for_recorder

from kp_promp.ros import learner, mcap_player, mcap_recorder, recorder, viewer
from kp_promp.ros.bag import BagWriter
from kp_promp.ros.common import LATCHED, RELIABLE
from sim_bridge import teacher_node

ROS_OWN = {"use_sim_time", "start_type_description_service"}  # rclpy's, not the node's


def a_bag(tmp_path: Path) -> Path:
    path = tmp_path / "chatter.mcap"
    with BagWriter(path) as bag:
        bag.write("/chatter", String(data="hello"), 1_000_000_000)
    return path


#: node name -> (executable, start-up arguments, its specs, its string lists without a default)
NODES = {
    "kp_recorder": ("kp_recorder", lambda tmp: ["-p", f"demo_dir:={tmp / 'demos'}", "-p", "joint_state_timeout:=1"],
                    recorder.PARAMETER_SPECS, {}),
    "kp_learner": ("kp_learner", lambda tmp: ["-p", "regularization:=2"], learner.PARAMETER_SPECS, {}),
    "mcap_recorder": ("mcap_recorder", lambda tmp: ["-p", f"output:={tmp / 'x.mcap'}"],
                      mcap_recorder.PARAMETER_SPECS, mcap_recorder.LIST_PARAMETERS),
    # waits for a subscriber to /chatter that never comes: alive for wait_timeout
    "mcap_player": ("mcap_player", lambda tmp: ["-p", f"bag:={a_bag(tmp)}", "-p", "wait_for_subscribers:=true",
                                                "-p", "wait_timeout:=60.0", "-p", "rate:=2"],
                    mcap_player.PARAMETER_SPECS, mcap_player.LIST_PARAMETERS),
    "kp_viewer": ("kp_viewer", lambda tmp: ["-p", "port:=0", "-p", "service_timeout:=60"], viewer.PARAMETER_SPECS,
                  {}),
    # no sim: it waits for joint states for service_timeout
    "sim_teacher": ("sim_teacher", lambda tmp: ["-p", "service_timeout:=60"], teacher_node.PARAMETER_SPECS, {}),
}

#: node name -> [(parameter, value, None if accepted else a phrase of the reason)]
RUN_TIME = {
    "kp_recorder": [("joint_state_timeout", -1.0, "joint_state_timeout out of range"),
                    ("joint_state_timeout", 0.0, "joint_state_timeout: must be > 0.0"),
                    ("joint_state_timeout", float("nan"), "out of range"),
                    ("file_prefix", "../x", "read-only"), ("demo_dir", "/elsewhere", "read-only"),
                    ("context", ["plate.x"], "read-only"),
                    ("gripper_open_width", 0.5, "out of range"), ("frame_timeout", "long", "type"),
                    ("joint_state_timeout", 2, None), ("gripper_open_width", 0.07, None)],
    "kp_learner": [("components", 0, "components out of range"), ("path_samples", -1, "path_samples out of range"),
                   ("timing_method", "fast", "must be one of stretch, joint"), ("frames", ["box"], "read-only"),
                   ("v_max", [0.1, 0.2], "1 or 3"), ("a_max", [2.0, -1.0, 2.0], "1 or 3"),
                   ("file_prefix", "../x", "a file name, not a path"), ("min_demos", 0, "out of range"),
                   ("components", 2, None), ("regularization", 0, None), ("v_max", [0.2], None)],
    "mcap_recorder": [("chunk_size", 1024, "read-only"), ("compression", "lz4", "read-only"),
                      ("topics", ["/a"], "read-only"), ("scene", "plate_pushing", "read-only")],
    "mcap_player": [("rate", 1.0, "read-only"), ("remap", ["/a:=/b"], "read-only")],
    "kp_viewer": [("port", 9000, "read-only"), ("meshes", "box", "read-only"), ("services", ["a"], "read-only"),
                  ("scene", "peg_in_hole", "read-only"),
                  ("service_timeout", 0.0, "must be > 0.0"), ("service_timeout", "long", "type"),
                  ("service_timeout", 5, None)],
    "sim_teacher": [("style.dwell", [2.0, 1.0], "0 <= low <= high"), ("style.speed", 0.0, "must be > 0.0"),
                    ("style.hesitation_probability", 1.5, "out of range"), ("update_rate", 0.0, "must be > 0.0"),
                    ("scenarios", ["demo2"], "read-only"), ("seed", -1, "seed out of range"),
                    ("recorder", "/other", "read-only"), ("update_rate", 100, None), ("style.dwell", [0.1, 0.2], None),
                    ("style.speed", 1, None)],
}


class Remote:
    """A node's parameters through its services, as ``ros2 param`` reaches them."""

    def __init__(self, ros, node: str):
        self.ros, self.node = ros, node

    def names(self) -> set[str]:
        return set(self.ros.call(ListParameters, f"{self.node}/list_parameters").result.names)

    def describe(self, names):
        request = DescribeParameters.Request(names=list(names))
        return dict(zip(names, self.ros.call(DescribeParameters, f"{self.node}/describe_parameters", request)
                        .descriptors))

    def get(self, name):
        """The value (a list for an array) and its type."""
        request = GetParameters.Request(names=[name])
        values = self.ros.call(GetParameters, f"{self.node}/get_parameters", request).values
        if not values:  # declared without a value (a list left unset)
            return None, ParameterType.PARAMETER_NOT_SET
        python = parameter_value_to_python(values[0])
        return (list(python) if not isinstance(python, (str, bool, int, float, type(None))) else python), values[0].type

    def set(self, name, value):
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self.ros.call(SetParameters, f"{self.node}/set_parameters", request).results[0]


def wait_for_node(ros, name: str, namespace: str = "/", timeout: float = 30.0) -> None:
    assert ros.spin_until(lambda: (name, namespace) in ros.node.get_node_names_and_namespaces(), timeout), name


@pytest.mark.parametrize("name", list(NODES))
def test_descriptors_ranges_and_run_time_changes(ros, launch, tmp_path, name):
    executable, arguments, specs, lists = NODES[name]
    process = launch(executable, "--ros-args", *arguments(tmp_path))
    wait_for_node(ros, name)
    remote = Remote(ros, f"/{name}")
    assert remote.names() - ROS_OWN == set(specs) | set(lists)
    descriptors = remote.describe(list(specs) + list(lists))
    for parameter, spec in specs.items():
        descriptor = descriptors[parameter]
        assert descriptor.description == spec.description and descriptor.read_only == spec.read_only, parameter
        ranged = spec.low is not None or spec.high is not None
        assert bool(descriptor.floating_point_range or descriptor.integer_range) == ranged, parameter
        if spec.is_double and ranged:
            low, high = descriptor.floating_point_range[0].from_value, descriptor.floating_point_range[0].to_value
            assert (low, high) == (-np.inf if spec.low is None else spec.low,
                                   np.inf if spec.high is None else spec.high), parameter
    for parameter, (description, _) in lists.items():
        assert descriptors[parameter].description == description and descriptors[parameter].read_only
    # an integer given at start-up where a double is expected is taken as one
    for parameter, value in (("joint_state_timeout", 1.0), ("regularization", 2.0), ("rate", 2.0),
                             ("service_timeout", 60.0)):
        if parameter in specs:
            assert remote.get(parameter) == (value, ParameterType.PARAMETER_DOUBLE)
    for parameter, value, refusal in RUN_TIME[name]:
        before = remote.get(parameter)
        result = remote.set(parameter, value)
        if refusal is None:
            assert result.successful, (parameter, value, result.reason)
            got, kind = remote.get(parameter)
            assert got == (float(value) if isinstance(value, int) and specs[parameter].is_double else value)
            if specs[parameter].is_double:
                assert kind == ParameterType.PARAMETER_DOUBLE  # an integer for a double, at run time too
        else:
            assert not result.successful and refusal in result.reason, (parameter, value, result.reason)
            assert remote.get(parameter) == before
    assert process.alive(), process.output()
    assert "Traceback" not in process.output()


BAD_START_UP = [
    ("kp_recorder", "file_prefix:=../x", "file_prefix: only letters, digits"),
    ("kp_recorder", "joint_state_timeout:=-1.0", "joint_state_timeout: must be > 0.0, got -1.0"),
    ("kp_recorder", "joint_state_timeout:=soon", "joint_state_timeout: expected double"),
    ("kp_recorder", "frames:=[drill, drill]", "frames: a frame is named twice"),
    ("kp_recorder", "context:=[plate.x, plate.w]", "context: context component 'plate.w': unknown field 'w'"),
    ("kp_recorder", "context:=[plate.yaw]", "context: context component 'plate.yaw': unknown field 'yaw'"),
    ("kp_recorder", "context:=[plate]", "context: context component 'plate': expected '<object>.<field>'"),
    ("kp_recorder", "context:=[pl-ate.x]", "context: context component 'pl-ate.x': 'pl-ate' is not an object name"),
    ("kp_recorder", "context:=[plate.x, plate.x]", "context: a component is named twice"),
    ("kp_recorder", "context:=5", "context: expected string[]"),
    ("kp_learner", "components:=0", "components: must be >= 1, got 0"),
    ("kp_learner", "path_samples:=-1", "path_samples: must be >= 2, got -1"),
    ("kp_learner", "v_max:=[0.1, 0.2]", "v_max: expected 1 or 3"),
    ("kp_learner", "timing_method:=fast", "timing_method: must be one of stretch, joint"),
    ("mcap_recorder", "compression:=bz2", "compression: must be one of zstd, lz4, none"),
    ("mcap_recorder", "chunk_size:=0", "chunk_size: must be >= 1, got 0"),
    ("mcap_recorder", "exclude_regex:=(", "exclude_regex: not a regular expression"),
    ("mcap_recorder", "topics:=5", "topics: expected a list of strings"),
    ("mcap_recorder", "tf_divider:=0", "tf_divider: must be >= 1, got 0"),
    ("mcap_recorder", "robot_meshes:=obj", "robot_meshes: must be one of file, box, package"),
    ("mcap_recorder", "scene:=kitchen", "scene: must be one of drill, peg_in_hole, plate_pushing, got 'kitchen'"),
    ("kp_viewer", "port:=70000", "port: must be <= 65535"),
    ("kp_viewer", "meshes:=obj", "meshes: must be one of file, box, package"),
    ("kp_viewer", "topics:=['bad name']", "topics: 'bad name' is not a ROS topic or service name"),
    ("kp_viewer", "frames:=[drill, drill]", "frames: a frame is named twice"),
    ("kp_viewer", "scene:=kitchen", "scene: must be one of drill, peg_in_hole, plate_pushing, got 'kitchen'"),
    ("mcap_player", "rate:=-1.0", "rate: must be >= 0.0"),
    ("mcap_player", "max_gap:=0", "max_gap: must be > 0.0"),
    ("mcap_player", "remap:=['nope']", "remap: remap rule 'nope' is not FROM:=TO"),
    ("sim_teacher", "update_rate:=0", "update_rate: must be > 0.0"),
    ("sim_teacher", "style.dwell:=[2.0, 1.0]", "style.dwell: expected [low, high]"),
    ("sim_teacher", "scenarios:=[nowhere]", "scenarios: scenario: unknown 'nowhere'"),
    ("sim_teacher", "recorder:=bad name!", "recorder: "),
]


def test_bad_start_up_values_exit_with_code_2_and_one_line(launch, tmp_path):
    processes = [(launch(executable, "--ros-args", "-p", f"demo_dir:={tmp_path / str(k)}", "-p", override),
                  phrase) if executable == "kp_recorder" else (launch(executable, "--ros-args", "-p", override), phrase)
                 for k, (executable, override, phrase) in enumerate(BAD_START_UP)]
    for process, phrase in processes:
        code = process.popen.wait(60)
        output = process.output()
        lines = [line for line in output.splitlines() if "configuration error" in line]
        assert code == 2 and len(lines) == 1 and phrase in lines[0], (process.name, phrase, output)
        assert "Traceback" not in output and len(node_lines(output)) == 1, output


def test_run_time_values_take_effect(ros, launch, tmp_path):
    for k, demo in enumerate(demo_set(3, 4)):
        demo.save(tmp_path / f"demo_{k + 1:03d}.json")
    learner_node = launch("kp_learner", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    recorder_node = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path / 'recorded'}")
    models, paths = [], []
    ros.node.create_subscription(String, "/kp_learner/model", models.append, LATCHED)
    ros.node.create_subscription(NavPath, "/kp_learner/mean_path", paths.append, LATCHED)
    events = ros.node.create_publisher(String, "/kp_recorder/events", RELIABLE)
    learner_remote, recorder_remote = Remote(ros, "/kp_learner"), Remote(ros, "/kp_recorder")
    assert ros.call(Trigger, "/kp_learner/learn").success
    assert ros.spin_until(lambda: models and paths, 20)
    # learner: read at each use
    assert learner_remote.set("path_samples", 50).successful
    assert ros.spin_until(lambda: len(paths[-1].poses) == 50, 10)  # republished at once
    assert learner_remote.set("min_demos", 5).successful
    response = ros.call(Trigger, "/kp_learner/learn")
    assert not response.success and "found 4 demonstration(s)" in response.message and "at least 5" in response.message
    assert learner_remote.set("min_demos", 2).successful and learner_remote.set("components", 2).successful
    assert ros.call(Trigger, "/kp_learner/learn").success
    assert ros.spin_until(lambda: len(models) == 2, 20)
    assert len(json.loads(models[-1].data)["components"]) == 2
    assert learner_remote.set("learn_on_finish", True).successful  # switched on at run time
    assert ros.spin_until(lambda: events.get_subscription_count() > 0, 10)
    events.publish(String(data=json.dumps({"event": "finish_demo", "ok": True})))
    assert ros.spin_until(lambda: len(models) == 3, 20), learner_node.output()
    assert learner_remote.set("demo_dir", str(tmp_path / "empty")).successful
    assert "found 0 demonstration(s)" in ros.call(Trigger, "/kp_learner/learn").message
    # recorder: the joint state timeout is read at each call
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 10)
    assert call(ros, "discard_demo").success
    publisher.ros.node.destroy_timer(publisher.timer)  # the robot goes quiet
    assert recorder_remote.set("joint_state_timeout", 0.01).successful

    def refused_as_old():
        response = call(ros, "start_demo")
        if response.success:  # the last state was younger than 10 ms still
            assert call(ros, "discard_demo").success
        return "s old (timeout 0.01 s)" in response.message

    assert ros.spin_until(refused_as_old, 10)
    assert recorder_remote.set("joint_state_timeout", 3600).successful
    assert call(ros, "start_demo").success
    assert learner_node.alive() and recorder_node.alive()


def test_names_resolve_in_the_namespace(ros, launch, tmp_path):
    namespace = ["-r", "__ns:=/arm1"]
    launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}", *namespace)
    launch("kp_learner", "--ros-args", *namespace)
    launch("sim_teacher", "--ros-args", "-p", "service_timeout:=60", *namespace)
    launch("mcap_recorder", "-o", str(tmp_path / "ns.mcap"), "chatter", "--ros-args", *namespace)
    launch("kp_viewer", "--ros-args", "-p", "port:=0", *namespace)
    teach = subprocess.Popen([str(VENV_BIN / "kp-promp-teach"), "--ros-args", *namespace], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    graph = ros.node
    try:
        for name in ("kp_recorder", "kp_learner", "sim_teacher", "mcap_recorder", "kp_teach", "kp_viewer"):
            wait_for_node(ros, name, "/arm1")

        def endpoints(name, kind):
            method = getattr(graph, f"get_{kind}_names_and_types_by_node")
            return {topic for topic, _ in method(name, "/arm1")}

        def has(name, kind, expected):
            return ros.spin_until(lambda: expected <= endpoints(name, kind), 10)

        assert has("kp_recorder", "subscriber", {"/arm1/joint_states", "/arm1/drill/pose", "/arm1/kp_recorder/command"})
        assert has("kp_recorder", "publisher", {"/arm1/kp_recorder/events", "/arm1/kp_recorder/key_positions"})
        assert has("kp_recorder", "service", {"/arm1/kp_recorder/start_demo", "/arm1/kp_recorder/insert_here"})
        assert has("kp_learner", "subscriber", {"/arm1/drill/pose", "/arm1/kp_recorder/events"})
        assert has("kp_learner", "publisher", {"/arm1/kp_learner/model", "/arm1/kp_learner/mean_path"})
        assert has("sim_teacher", "publisher", {"/arm1/sim/hand_wrench"})
        assert has("sim_teacher", "subscriber", {"/arm1/joint_states"})
        assert has("sim_teacher", "client", {"/arm1/kp_recorder/start_demo", "/arm1/kp_recorder/finish_demo",
                                             "/arm1/gripper/command", "/arm1/sim_bridge/reset",
                                             "/arm1/sim_bridge/set_parameters"})
        assert has("kp_teach", "client", {"/arm1/kp_recorder/start_demo", "/arm1/kp_recorder/discard_demo"})
        assert has("kp_teach", "subscriber", {"/arm1/kp_recorder/events", "/arm1/kp_recorder/key_positions"})
        assert has("kp_viewer", "client", {"/arm1/kp_recorder/insert_here", "/arm1/kp_controller/start"})
        # the viewer subscribes to what has a publisher: the recorder's key positions and events
        assert has("kp_viewer", "subscriber", {"/arm1/kp_recorder/key_positions", "/arm1/kp_recorder/events"})
        chatter = graph.create_publisher(String, "/arm1/chatter", RELIABLE)  # mcap_recorder's relative topic
        assert ros.spin_until(lambda: chatter.get_subscription_count() > 0, 10)
    finally:
        teach.stdin.close()  # the end of its input: it quits
        assert teach.wait(10) == 0


def test_the_mcap_recorder_yaml_holds_the_node_defaults():
    document = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "mcap_recorder.yaml").read_text())
    defaults = {name: spec.default for name, spec in mcap_recorder.PARAMETER_SPECS.items()}
    assert document["mcap_recorder"]["ros__parameters"] == {**defaults, "use_sim_time": False}
    assert not set(mcap_recorder.LIST_PARAMETERS) & set(document["mcap_recorder"]["ros__parameters"])  # unset: all


def test_the_kp_viewer_yaml_holds_the_node_defaults():
    document = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "kp_viewer.yaml").read_text())
    defaults = {name: spec.default for name, spec in viewer.PARAMETER_SPECS.items()}
    assert document["kp_viewer"]["ros__parameters"] == {**defaults, "use_sim_time": False}
