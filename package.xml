<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kp_promp</name>
  <version>0.1.0</version>
  <description>
    Learning adaptive movement primitives from key-position demonstrations: time-optimal
    timing, optimal basis functions, trajectory distributions in several frames and the
    probabilistic adaptive controller for the Franka Emika Panda, with a MuJoCo bridge,
    an MCAP recorder and a full-trajectory ProMP baseline.
  </description>
  <maintainer email="kp-promp@example.org">kp_promp developers</maintainer>
  <license file="LICENSE">BSD-3-Clause</license>

  <!-- Every key below resolves with rosdep for Jazzy on Ubuntu 24.04 (noble); the entries,
       with the rosdistro commit they were read from, are in test/data/rosdep_snapshot.yaml and
       test/test_rosdep.py checks this file against them. Python libraries without a rosdep
       key (mcap, movement_primitives, threadpoolctl, example-robot-data, foxglove-sdk (the live
       view kp_viewer; rosdistro's foxglove-sdk repository releases only the C++ foxglove_bridge), ...) are not listed
       here: pip installs them (README, "not in rosdep"; pinned in requirements/). -->

  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- ROS packages (jazzy/distribution.yaml) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- launch/kp_promp.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- Pinocchio with its Python bindings (import pinocchio) -->
  <exec_depend>pinocchio</exec_depend>

  <!-- Python libraries (rosdep/python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-jsonschema</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <!-- mcap's ROS 2 support (a pip rule): the derived channels' CDR encoder (kp_promp/ros/visualization.py)
       and the tests' independent reader of our bags -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <!-- The tests: pytest with the plugins setup.cfg and the Makefile use, flake8 and colcon
       (test/test_packaging.py runs both) and trajectory_msgs, whose installed interface files
       test/test_mcap_schemas.py compares with msg_schemas/ (so do visualization_msgs's, below) -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-flake8</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>trajectory_msgs</test_depend>
  <!-- visualization_msgs: the markers of the bags and the live view are serialized from the committed
       ros2msg text (kp_promp/ros/visualization.py); the installed interface files are what
       tools/gen_msg_schemas.py builds that text from and what test/test_visualization.py reads it back with -->
  <test_depend>visualization_msgs</test_depend>
  <!-- test/test_viewer.py: the protocol-level Foxglove WebSocket client -->
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
