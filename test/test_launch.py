"""launch/kp_promp.launch.py and ``kp-promp bringup``: arguments, namespace, use_sim_time, the same set.

ROS 2 launch is not installed here (no PyPI wheel of ``launch`` or ``launch_ros`` for Jazzy;
the ``launch`` project on PyPI is an unrelated tool). The launch file is therefore run with
stand-ins of the classes it uses, which record what they are given and accept exactly the
keyword arguments of the real ones (launch 3.4 and launch_ros 0.26, Jazzy): a misspelt or
unknown argument fails here as it would under ``ros2 launch``. What the real launch then does
with them (substitutions, ``--ros-args``) is not exercised.

``kp-promp bringup``'s command lines are checked by rcl itself: the ``--ros-args`` of each
process initialise an rclpy context, and the names its nodes resolve must meet (the
controller's model subscription and the learner's model, the learner's events subscription
and the recorder's events), in the root namespace and in another.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import types
from pathlib import Path

import pytest

from kp_promp.ros import bringup

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILE = ROOT / "launch" / "kp_promp.launch.py"
SHARE = "/opt/ros/jazzy/share/kp_promp"


class Recorded:
    """A stand-in's instance: the arguments it was built with."""

    def __init__(self, kind: str, args: tuple, kwargs: dict):
        self.kind, self.args, self.kwargs = kind, args, kwargs

    def __eq__(self, other):
        return isinstance(other, Recorded) and (self.kind, self.args, self.kwargs) == (
            other.kind, other.args, other.kwargs)

    def __repr__(self):
        return f"{self.kind}{self.args}{self.kwargs}"


def _stand_in(kind: str, signature):
    """A class whose constructor has ``signature``'s parameters (a function) and records them."""
    def construct(*args, **kwargs):
        signature(*args, **kwargs)  # TypeError for what the real class would refuse
        return Recorded(kind, args, kwargs)
    return construct


# The real constructors' parameters (launch and launch_ros of Jazzy). Node passes its other
# keywords to ExecuteProcess, ExecuteLocal and Action.
def _declare_launch_argument(name, *, default_value=None, description=None, choices=None, condition=None):
    if choices is not None and isinstance(default_value, str) and default_value not in choices:
        raise RuntimeError(f"default_value {default_value!r} is not in choices {choices}")


def _node(*, executable, package=None, name=None, namespace=None, exec_name=None, parameters=None,
          remappings=None, ros_arguments=None, arguments=None, prefix=None, cwd=None, env=None,
          additional_env=None, shell=False, sigterm_timeout=None, sigkill_timeout=None, emulate_tty=False,
          output="log", output_format=None, cached_output=False, log_cmd=False, on_exit=None, respawn=False,
          respawn_delay=None, respawn_max_retries=-1, condition=None):
    pass


def _launch_configuration(variable_name, *, default=None):
    pass


def _parameter_value(value, *, value_type=None):
    pass


def _if_condition(predicate_expression):
    pass


def _launch_description(initial_entities=None, *, deprecated_reason=None):
    pass


def _opaque_function(*, function, args=None, kwargs=None, condition=None):
    pass


def launch_configuration(name: str) -> Recorded:
    return Recorded("LaunchConfiguration", (name,), {})


@pytest.fixture
def description(monkeypatch):
    """What ``generate_launch_description()`` returns, built from the stand-ins."""
    modules = {
        "ament_index_python": {}, "launch_ros": {},
        "ament_index_python.packages": {"get_package_share_directory": lambda pkg: f"/opt/ros/jazzy/share/{pkg}"},
        "launch": {"LaunchDescription": _stand_in("LaunchDescription", _launch_description)},
        "launch.actions": {"DeclareLaunchArgument": _stand_in("DeclareLaunchArgument", _declare_launch_argument),
                           "OpaqueFunction": _stand_in("OpaqueFunction", _opaque_function)},
        "launch.conditions": {"IfCondition": _stand_in("IfCondition", _if_condition)},
        "launch.substitutions": {"LaunchConfiguration": _stand_in("LaunchConfiguration", _launch_configuration)},
        "launch_ros.actions": {"Node": _stand_in("Node", _node)},
        "launch_ros.parameter_descriptions": {"ParameterValue": _stand_in("ParameterValue", _parameter_value)},
    }
    for name, attributes in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("kp_promp_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.generate_launch_description()
    assert result.kind == "LaunchDescription"
    return result.args[0] if result.args else result.kwargs["initial_entities"]


def arguments(entities) -> dict[str, Recorded]:
    return {e.args[0]: e for e in entities if e.kind == "DeclareLaunchArgument"}


def nodes(entities, **configurations: str) -> dict[str, Recorded]:
    """The nodes started, those of OpaqueFunctions run with the arguments' defaults (or ``configurations``)."""
    values = {name: a.kwargs["default_value"] for name, a in arguments(entities).items()} | configurations
    context = types.SimpleNamespace(launch_configurations=values)
    started = [e for e in entities if e.kind == "Node"]
    for e in entities:
        if e.kind == "OpaqueFunction":
            started += e.kwargs["function"](context, *e.kwargs.get("args", ()), **e.kwargs.get("kwargs", {}))
    return {e.kwargs["name"]: e for e in started}


def overrides(node: Recorded) -> dict:
    """The node's parameters after its YAML file: one dict."""
    parameters = node.kwargs["parameters"]
    assert len(parameters) == 2 and isinstance(parameters[1], dict), parameters
    return parameters[1]


def console_scripts() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            return {entry.split("=")[0].strip() for entry in ast.literal_eval(node.value)["console_scripts"]}
    raise AssertionError("no entry_points in setup.py")


def test_launch_declares_its_arguments(description):
    declared = arguments(description)
    expected = {"namespace": "", "sim": "true", "use_sim_time": launch_configuration("sim"), "mode": "realtime",
                "scenario": "demo1", "seed": "0", "demo_dir": "demos", "payload_mass": "1.0", "viewer": "false",
                "viewer_port": "8765", "scene": "auto"}
    assert {name: a.kwargs.get("default_value") for name, a in declared.items()} == expected
    assert declared["mode"].kwargs["choices"] == ["lockstep", "realtime"]
    assert declared["sim"].kwargs["choices"] == declared["use_sim_time"].kwargs["choices"] == ["true", "false"]
    assert declared["viewer"].kwargs["choices"] == ["true", "false"]
    assert declared["scene"].kwargs["choices"] == ["auto", "drill", "peg_in_hole", "plate_pushing"]
    assert all(a.kwargs.get("description") for a in declared.values())


def test_viewer_argument_starts_the_viewer_on_its_port(description):
    """``viewer:=true`` starts ``kp_viewer`` (as ``kp-promp bringup --viewer``) with ``port`` from ``viewer_port``."""
    viewer = nodes(description)["kp_viewer"]
    assert viewer.kwargs["condition"] == Recorded("IfCondition", (launch_configuration("viewer"),), {})
    assert overrides(viewer)["port"] == Recorded("ParameterValue", (launch_configuration("viewer_port"),),
                                                 {"value_type": int})
    assert bringup.bringup_specs(viewer_port=8765)["kp_viewer"].parameters["port"] == 8765
    assert "kp_viewer" not in bringup.bringup_specs()
    assert bringup.bringup_specs(mujoco_viewer=True)["sim_bridge"].parameters["viewer"] is True
    assert "viewer" not in bringup.bringup_specs()["sim_bridge"].parameters


@pytest.mark.parametrize("configurations, scene", [
    ({}, "drill"), ({"scenario": "plate3"}, "plate_pushing"), ({"scenario": "pegtest2"}, "peg_in_hole"),
    ({"scenario": "plate3", "scene": "drill"}, "drill")])
def test_the_viewer_draws_the_scenarios_scene_or_the_scene_argument(description, configurations, scene):
    """As ``kp-promp bringup``: the scene of the scenario's task, unless ``scene`` (``--scene``) names one."""
    assert overrides(nodes(description, **configurations)["kp_viewer"])["scene"] == scene
    specs = bringup.bringup_specs(scenario=configurations.get("scenario", "demo1"), record="bag.mcap",
                                  viewer_port=8765, scene=configurations.get("scene"))
    assert specs["kp_viewer"].parameters["scene"] == specs["mcap_recorder"].parameters["scene"] == scene
    with pytest.raises(ValueError, match="scene must be one of drill, peg_in_hole, plate_pushing"):
        bringup.bringup_specs(scene="kitchen")


def test_every_node_is_in_the_namespace_and_on_the_right_clock(description):
    started = nodes(description)
    assert set(started) == set(bringup.bringup_specs(viewer_port=8765)), \
        "the launch file and kp-promp bringup start the same set"
    sim_time = Recorded("ParameterValue", (launch_configuration("use_sim_time"),), {"value_type": bool})
    for name, node in started.items():
        assert node.kwargs["package"] == "kp_promp" and node.kwargs["executable"] == name
        assert name in console_scripts()
        assert node.kwargs["namespace"] == launch_configuration("namespace"), name
        assert node.kwargs["parameters"][0] == f"{SHARE}/config/{name}.yaml", name
        assert (ROOT / "config" / f"{name}.yaml").is_file()
        # the sim publishes /clock and keeps its wall-clock timers; every other node follows /clock
        assert overrides(node)["use_sim_time"] == (False if name == "sim_bridge" else sim_time), name
    assert started["sim_bridge"].kwargs["condition"] == Recorded("IfCondition", (launch_configuration("sim"),), {})
    assert all("condition" not in node.kwargs for name, node in started.items() if name not in ("sim_bridge",
                                                                                                "kp_viewer"))


def test_launch_passes_what_bringup_passes(description):
    """The same overrides and remappings as ``kp-promp bringup`` (use_sim_time aside: a launch argument)."""
    started = nodes(description)
    for name, spec in bringup.bringup_specs(viewer_port=8765).items():
        node = started[name]
        assert set(overrides(node)) == set(spec.parameters), name
        assert dict(node.kwargs.get("remappings") or []) == spec.remappings, name
        for key in ("mode", "scenario", "demo_dir"):
            if key in spec.parameters:
                assert overrides(node)[key] == launch_configuration(key), (name, key)
    assert overrides(started["kp_controller"])["model_topic"] == bringup.bringup_specs()["kp_controller"].parameters[
        "model_topic"] == "kp_learner/model"


def test_bringup_sets_use_sim_time_for_every_node_but_the_sim():
    specs = bringup.bringup_specs(record="bag.mcap", viewer_port=8765)
    assert {name: spec.parameters["use_sim_time"] for name, spec in specs.items()} == {
        "sim_bridge": False, "kp_recorder": True, "kp_learner": True, "kp_controller": True, "mcap_recorder": True,
        "kp_viewer": True}
    assert "-p" in specs["kp_controller"].ros_arguments()
    assert "use_sim_time:=true" in specs["kp_controller"].ros_arguments()
    assert "use_sim_time:=false" in specs["sim_bridge"].ros_arguments()


@pytest.mark.parametrize("text, expected", [("", "/"), ("/", "/"), ("kp", "/kp"), ("/kp/", "/kp"),
                                            ("robot_1/kp", "/robot_1/kp"), ("_a", "/_a")])
def test_namespace_is_made_absolute(text, expected):
    assert bringup.ros_namespace(text) == expected


@pytest.mark.parametrize("text", ["1kp", "kp-1", "a//b", "k p", "kp/2x", "~kp"])
def test_namespace_refuses_what_ros_refuses(text):
    with pytest.raises(ValueError, match="invalid ROS namespace"):
        bringup.ros_namespace(text)


def test_bringup_refuses_a_bad_namespace_on_the_command_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        bringup.main(["--namespace", "1kp"])
    assert exit_.value.code == 2 and "invalid ROS namespace '1kp'" in capsys.readouterr().err


def test_bringup_command_puts_the_namespace_first():
    plain = bringup.bringup_specs()["kp_recorder"].ros_arguments()
    assert not any(a.startswith("__ns:=") for a in plain)
    for name, spec in bringup.bringup_specs(namespace="/kp/", record="out.mcap").items():
        assert spec.ros_arguments()[:2] == ["-r", "__ns:=/kp"], name


def _resolved_names(spec: bringup.NodeSpec, node_name: str) -> dict[str, str]:
    """The names a node of ``spec``'s command line resolves, with rcl's own rules."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    context = Context()
    rclpy.init(args=["--ros-args", *spec.ros_arguments()], context=context)
    try:
        node = rclpy.create_node(node_name, context=context)
        names = {"namespace": node.get_namespace(),
                 "~/model": node.create_publisher(String, "~/model", 1).topic_name,
                 "~/events": node.create_publisher(String, "~/events", 1).topic_name,
                 "/kp_recorder/events": node.create_subscription(String, "/kp_recorder/events", print, 1).topic_name}
        if spec.parameters.get("model_topic"):
            topic = node.declare_parameter("model_topic", "/kp_learner/model").value
            names["model_topic"] = node.create_subscription(String, topic, print, 1).topic_name
            names["use_sim_time"] = node.get_parameter("use_sim_time").value
        node.destroy_node()
        return names
    finally:
        rclpy.shutdown(context=context)


@pytest.mark.parametrize("namespace", ["", "kp", "lab/kp"])
def test_bringup_links_meet_in_any_namespace(namespace):
    specs = bringup.bringup_specs(namespace=namespace)
    recorder = _resolved_names(specs["kp_recorder"], "kp_recorder")
    learner = _resolved_names(specs["kp_learner"], "kp_learner")
    controller = _resolved_names(specs["kp_controller"], "kp_controller")
    prefix = "" if not namespace else f"/{namespace}"
    assert recorder["namespace"] == learner["namespace"] == controller["namespace"] == (prefix or "/")
    assert controller["model_topic"] == learner["~/model"] == f"{prefix}/kp_learner/model"
    assert learner["/kp_recorder/events"] == recorder["~/events"] == f"{prefix}/kp_recorder/events"
    assert controller["use_sim_time"] is True
