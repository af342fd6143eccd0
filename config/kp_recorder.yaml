# Defaults of kp_recorder's ROS parameters (the same as in the code; test_nodes checks it).
# Use: kp_recorder --ros-args --params-file config/kp_recorder.yaml
# Ranges and read-only flags: kp_promp/ros/recorder.py PARAMETER_SPECS (also in each descriptor).
kp_recorder:
  ros__parameters:
    # folder of the demonstration files (created if missing; read-only)
    demo_dir: demos
    # demonstration files are <prefix>NNN.json: letters, digits, _ - . (read-only)
    file_prefix: demo_
    # task frames recorded with each demonstration; pose topic <frame>/pose (read-only)
    frames: [drill]
    # task context recorded with each demonstration (at its first key position): components <object>.<field>
    # of the pose on <object>/pose in panda_link0, field x, y or z (m), e.g. [plate.x, plate.y]; [] none (read-only)
    context: []
    # s (> 0): start_demo and insert_here need a joint state at most this old
    joint_state_timeout: 0.5
    # s (> 0): insert_here needs task frame poses at most this old
    frame_timeout: 1.0
    # m (0 < w <= 0.08): finger width below which the gripper counts as closed
    gripper_open_width: 0.075
    # m (>= 0): an insert_here at most this far from the previous key position (and turned from it by at most
    # stop_angle) repeats that pose: a stop; 0: only the same pose
    stop_distance: 0.002
    # rad (>= 0): see stop_distance
    stop_angle: 0.02
    # prefix of the joint and link names: panda or fr3 (franka_ros2's FR3) (read-only)
    joint_prefix: panda
    # the robot's URDF; empty: the robot_description topic when one is published, else the bundled Panda (read-only)
    robot_description: ''
    # the end-effector frame; empty: <joint_prefix>_hand_tcp (read-only)
    ee_frame: ''
