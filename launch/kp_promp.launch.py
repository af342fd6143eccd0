"""Start the simulator and the kp_promp nodes on a full ROS 2 install (``ros2 launch``).

The same set as ``kp-promp bringup``: sim_bridge, kp_recorder, kp_learner, kp_controller,
each with its defaults from ``share/kp_promp/config/<node>.yaml``. Arguments: ``mode``
(lockstep or realtime), ``scenario``, ``seed``, ``demo_dir``, ``payload_mass``.

    ros2 launch kp_promp kp_promp.launch.py mode:=realtime scenario:=handover
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("kp_promp"), "config")
    arguments = {"mode": "realtime", "scenario": "demo1", "seed": "0", "demo_dir": "demos", "payload_mass": "1.0"}
    overrides = {
        "sim_bridge": {"mode": LaunchConfiguration("mode"), "scenario": LaunchConfiguration("scenario"),
                       "seed": LaunchConfiguration("seed")},
        "kp_recorder": {"demo_dir": LaunchConfiguration("demo_dir")},
        "kp_learner": {"demo_dir": LaunchConfiguration("demo_dir")},
        "kp_controller": {"payload_mass": LaunchConfiguration("payload_mass")},
    }
    nodes = [Node(package="kp_promp", executable=name, name=name, output="screen",
                  parameters=[os.path.join(config, f"{name}.yaml"), values])
             for name, values in overrides.items()]
    return LaunchDescription([DeclareLaunchArgument(k, default_value=v) for k, v in arguments.items()] + nodes)
