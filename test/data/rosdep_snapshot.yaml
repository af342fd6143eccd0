# The rosdep entries of every key in package.xml, for ROS 2 Jazzy on Ubuntu 24.04 (noble), as
# read from the ros/rosdistro repository at the commit below (rosdep/base.yaml, rosdep/python.yaml
# and, for ROS packages, jazzy/distribution.yaml, whose packages resolve to ros-jazzy-<name> debs).
# Data only: per key, the file it is defined in and its rule for ubuntu/noble ({installer:
# packages}); for ROS packages also the release repository and version. test/test_rosdep.py
# checks package.xml against this file. not_in_rosdep: Python packages kp_promp needs that have
# no rosdep key at that commit (the candidate keys were looked up in all three files); pip
# installs them (README, "not in rosdep").
# To refresh: read the three files at a newer rosdistro commit and update the entries and the
# commit together; a new key in package.xml needs its entry here first.
rosdistro: {repository: ros/rosdistro, commit: 8468e88ccd523427f9131e39d2af0938f1c298b2, commit_date: '2026-08-22T10:22:07-07:00'}
ros_distro: jazzy
os: ubuntu
os_version: noble
keys:
  ament_index_python:
    source: jazzy/distribution.yaml
    repository: ament_index
    release_version: 1.8.4-1
    ubuntu_noble:
      apt: [ros-jazzy-ament-index-python]
  builtin_interfaces:
    source: jazzy/distribution.yaml
    repository: rcl_interfaces
    release_version: 2.0.4-1
    ubuntu_noble:
      apt: [ros-jazzy-builtin-interfaces]
  geometry_msgs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-geometry-msgs]
  launch:
    source: jazzy/distribution.yaml
    repository: launch
    release_version: 3.4.11-1
    ubuntu_noble:
      apt: [ros-jazzy-launch]
  launch_ros:
    source: jazzy/distribution.yaml
    repository: launch_ros
    release_version: 0.26.12-1
    ubuntu_noble:
      apt: [ros-jazzy-launch-ros]
  mcap-ros2-support:
    source: rosdep/python.yaml
    ubuntu_noble:
      pip: [mcap-ros2-support]
  nav_msgs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-nav-msgs]
  pinocchio:
    source: jazzy/distribution.yaml
    repository: pinocchio
    release_version: 4.1.0-1
    ubuntu_noble:
      apt: [ros-jazzy-pinocchio]
  python3-colcon-common-extensions:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-colcon-common-extensions]
  python3-flake8:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-flake8]
  python3-jsonschema:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-jsonschema]
  python3-matplotlib:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-matplotlib]
  python3-mujoco-pip:
    source: rosdep/python.yaml
    ubuntu_noble:
      pip: [mujoco]
  python3-numba:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-numba]
  python3-numpy:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-numpy]
  python3-pil:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-pil]
  python3-pytest:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-pytest]
  python3-pytest-timeout:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-pytest-timeout]
  python3-pytest-xdist:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-pytest-xdist]
  python3-scipy:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-scipy]
  python3-setuptools:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-setuptools]
  python3-sklearn:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-sklearn]
  python3-websockets:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-websockets]
  python3-yaml:
    source: rosdep/python.yaml
    ubuntu_noble:
      apt: [python3-yaml]
  rcl_interfaces:
    source: jazzy/distribution.yaml
    repository: rcl_interfaces
    release_version: 2.0.4-1
    ubuntu_noble:
      apt: [ros-jazzy-rcl-interfaces]
  rclpy:
    source: jazzy/distribution.yaml
    repository: rclpy
    release_version: 7.1.11-1
    ubuntu_noble:
      apt: [ros-jazzy-rclpy]
  rosgraph_msgs:
    source: jazzy/distribution.yaml
    repository: rcl_interfaces
    release_version: 2.0.4-1
    ubuntu_noble:
      apt: [ros-jazzy-rosgraph-msgs]
  sensor_msgs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-sensor-msgs]
  std_msgs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-std-msgs]
  std_srvs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-std-srvs]
  trajectory_msgs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-trajectory-msgs]
  visualization_msgs:
    source: jazzy/distribution.yaml
    repository: common_interfaces
    release_version: 5.3.8-1
    ubuntu_noble:
      apt: [ros-jazzy-visualization-msgs]
not_in_rosdep:
  mcap:
    pip: mcap
    needed_for: 'import mcap (kp_promp/ros/bag: the bag writer and reader)'
    keys_looked_up: [mcap, python3-mcap, python3-mcap-pip]
  zstandard:
    pip: zstandard
    needed_for: mcap's zstd chunk compression (a dependency of the mcap wheel)
    keys_looked_up: [zstandard, python3-zstandard, python3-zstandard-pip, python3-zstd]
  lz4:
    pip: lz4
    needed_for: mcap's lz4 chunk compression (a dependency of the mcap wheel); the key lz4 of rosdep/base.yaml is
      the C library and tool, not the Python binding
    keys_looked_up: [python3-lz4, python3-lz4-pip]
  threadpoolctl:
    pip: threadpoolctl
    needed_for: import threadpoolctl (kp_promp/runtime.py)
    keys_looked_up: [threadpoolctl, python3-threadpoolctl, python3-threadpoolctl-pip]
  movement_primitives:
    pip: movement_primitives
    needed_for: import movement_primitives (kp_promp/promp_baseline.py, the FT-ProMP baseline)
    keys_looked_up: [movement_primitives, movement-primitives, python3-movement-primitives, python3-movement-primitives-pip]
  example-robot-data:
    pip: example-robot-data
    needed_for: the Panda URDF and meshes (data, found on sys.path under cmeel.prefix; kp_promp/robot.py, sim_bridge/model.py)
    keys_looked_up: [example-robot-data, example_robot_data, python3-example-robot-data, python3-example-robot-data-pip]
  foxglove-sdk:
    pip: foxglove-sdk
    needed_for: 'import foxglove (kp_promp/ros/viewer.py: the live view''s Foxglove WebSocket server); the rosdistro
      repository foxglove-sdk releases only the C++ foxglove_bridge and foxglove_msgs'
    keys_looked_up: [foxglove-sdk, foxglove_sdk, python3-foxglove, python3-foxglove-sdk, python3-foxglove-sdk-pip]
