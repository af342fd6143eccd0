# Defaults of kp_recorder's ROS parameters (the same as in the code; test_nodes checks it).
# Use: kp_recorder --ros-args --params-file config/kp_recorder.yaml
kp_recorder:
  ros__parameters:
    # folder of the demonstration files (created if missing)
    demo_dir: demos
    # demonstration files are <prefix>NNN.json
    file_prefix: demo_
    # task frames recorded with each demonstration; pose topic /<frame>/pose
    frames: [drill]
    # s: insert_here needs a joint state at most this old
    joint_state_timeout: 0.5
    # s: insert_here needs task frame poses at most this old
    frame_timeout: 1.0
    # m: finger width below which the gripper counts as closed
    gripper_open_width: 0.075
