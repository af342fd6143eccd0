"""Start the simulator and the kp_promp nodes on a full ROS 2 install (``ros2 launch``).

The same set as ``kp-promp bringup``: sim_bridge, kp_recorder, kp_learner, kp_controller, each
with its defaults from ``share/kp_promp/config/<node>.yaml`` plus the arguments below.

    ros2 launch kp_promp kp_promp.launch.py mode:=realtime scenario:=handover
    ros2 launch kp_promp kp_promp.launch.py sim:=false namespace:=kp    # against a robot

Arguments:

- ``namespace`` (empty: the root): every node starts in it. Node names, ``~/`` names and the
  names a node gives relative move with it; absolute names (``/clock`` always, and the
  interface names a node spells absolute) stay. The set's own links follow the namespace: the
  controller reads the model of the learner beside it (``model_topic`` relative) and the
  learner the events of the recorder beside it (``/kp_recorder/events`` remapped to the
  relative name).
- ``sim`` (``true``): start ``sim_bridge``; ``false`` runs the nodes against a robot.
- ``use_sim_time`` (default: the value of ``sim``): every node but the sim takes its time
  from ``/clock``, which the sim publishes. The sim itself is the clock: its own timers run
  on the wall clock (a lockstep sim that waits for commands publishes no new ``/clock``, so
  timers on that clock would never fire), hence ``use_sim_time`` false for it.
- ``mode`` (``lockstep`` or ``realtime``), ``scenario``, ``seed``: the sim's; ``demo_dir``:
  the recorder's and the learner's; ``payload_mass``: the controller's (kg after a grasp).

- ``viewer`` (``false``): also start ``kp_viewer``, the live view for Foxglove (a Foxglove
  WebSocket server on ``ws://127.0.0.1:<viewer_port>``, ``viewer_port`` 8765; the layout is
  ``docs/foxglove/kp_promp.json``).
- ``scene`` (``auto``): the objects the viewer draws, ``drill``, ``peg_in_hole`` or
  ``plate_pushing``; ``auto``: the task of ``scenario`` (as ``kp-promp bringup`` derives it).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from kp_promp.ros.bringup import SCENE_NAMES, scene_of

PACKAGE = "kp_promp"


def _viewer(context, config, namespace, use_sim_time):
    """kp_viewer, drawing the scene of the ``scene`` argument (``auto``: of the scenario's task)."""
    scene = context.launch_configurations["scene"]
    if scene == "auto":
        scene = scene_of(context.launch_configurations["scenario"])
    return [Node(package=PACKAGE, executable="kp_viewer", name="kp_viewer", namespace=namespace, output="screen",
                 condition=IfCondition(LaunchConfiguration("viewer")),
                 parameters=[os.path.join(config, "kp_viewer.yaml"),
                             {"port": ParameterValue(LaunchConfiguration("viewer_port"), value_type=int),
                              "scene": scene, "use_sim_time": use_sim_time}])]


def generate_launch_description():
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    namespace = LaunchConfiguration("namespace")
    use_sim_time = ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool)
    arguments = [
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of every node (empty: the root namespace)"),
        DeclareLaunchArgument("sim", default_value="true", choices=["true", "false"],
                              description="start the MuJoCo sim (sim_bridge); false: a robot provides the interface"),
        DeclareLaunchArgument("use_sim_time", default_value=LaunchConfiguration("sim"), choices=["true", "false"],
                              description="the nodes take their time from /clock (default: true with the sim)"),
        DeclareLaunchArgument("mode", default_value="realtime", choices=["lockstep", "realtime"],
                              description="sim mode"),
        DeclareLaunchArgument("scenario", default_value="demo1", description="sim scenario"),
        DeclareLaunchArgument("seed", default_value="0", description="sim seed"),
        DeclareLaunchArgument("demo_dir", default_value="demos", description="folder of the demonstrations"),
        DeclareLaunchArgument("payload_mass", default_value="1.0", description="kg carried after a grasp"),
        DeclareLaunchArgument("viewer", default_value="false", choices=["true", "false"],
                              description="start kp_viewer, the live view for Foxglove"),
        DeclareLaunchArgument("viewer_port", default_value="8765",
                              description="TCP port of kp_viewer's Foxglove WebSocket server (on 127.0.0.1)"),
        DeclareLaunchArgument("scene", default_value="auto", choices=["auto", *SCENE_NAMES],
                              description="objects the viewer draws; auto: the task of scenario"),
    ]
    nodes = [
        Node(package=PACKAGE, executable="sim_bridge", name="sim_bridge", namespace=namespace, output="screen",
             condition=IfCondition(LaunchConfiguration("sim")),
             parameters=[os.path.join(config, "sim_bridge.yaml"),
                         {"mode": LaunchConfiguration("mode"), "scenario": LaunchConfiguration("scenario"),
                          "seed": ParameterValue(LaunchConfiguration("seed"), value_type=int),
                          "use_sim_time": False}]),  # the clock itself: see the module docstring
        Node(package=PACKAGE, executable="kp_recorder", name="kp_recorder", namespace=namespace, output="screen",
             parameters=[os.path.join(config, "kp_recorder.yaml"),
                         {"demo_dir": LaunchConfiguration("demo_dir"), "use_sim_time": use_sim_time}]),
        Node(package=PACKAGE, executable="kp_learner", name="kp_learner", namespace=namespace, output="screen",
             remappings=[("/kp_recorder/events", "kp_recorder/events")],
             parameters=[os.path.join(config, "kp_learner.yaml"),
                         {"demo_dir": LaunchConfiguration("demo_dir"), "use_sim_time": use_sim_time}]),
        Node(package=PACKAGE, executable="kp_controller", name="kp_controller", namespace=namespace,
             output="screen",
             parameters=[os.path.join(config, "kp_controller.yaml"),
                         {"payload_mass": ParameterValue(LaunchConfiguration("payload_mass"), value_type=float),
                          "model_topic": "kp_learner/model", "use_sim_time": use_sim_time}]),
        OpaqueFunction(function=_viewer, args=[config, namespace, use_sim_time]),
    ]
    return LaunchDescription(arguments + nodes)
