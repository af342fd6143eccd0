# Defaults of kp_controller's ROS parameters (the same as in the code; test_nodes checks it).
# Use: kp_controller --ros-args --params-file config/kp_controller.yaml
kp_controller:
  ros__parameters:
    # topic of the model document
    model_topic: /kp_learner/model
    # task frames to subscribe to (/<frame>/pose); the model's frames must be among them
    frames: [drill]
    # s: dt of the first cycle and the torque-rate limit's period
    control_period: 0.001
    # s (steady clock) without a new joint state after which the run stops
    joint_state_timeout: 0.5
    # s: ~/start needs a joint state at most this old (a waiting lockstep sim republishes every 0.2 s)
    start_state_timeout: 0.5
    # s after which an object pose counts as stale (kept, and reported)
    object_pose_timeout: 0.5
    # s: low-pass filter of the object poses (camera noise); 0: none
    pose_filter_time_constant: 0.1
    # publish ~/reference every n-th cycle
    reference_divider: 10
    # K of eq. 7 (1/s^2)
    stiffness: 400.0
    # D of eq. 7 (1/s); negative: critical, 2 sqrt(K)
    damping: -1.0
    # m: expected position tracking error, Sigma_y = std^2 I
    tracking_std: 0.01
    # m/s: expected velocity tracking error
    velocity_tracking_std: 0.02
    # rad: expected orientation control error (eq. 10)
    orientation_error_std: 0.17453292519943295
    # K_ori of eq. 10 (1/s)
    orientation_gain: 4.0
    # D_ori (1/s)
    orientation_damping: 40.0
    # rad/s: clipping of eq. 10
    max_angular_velocity: 1.0
    # s the arm rests at a key position while the gripper acts
    gripper_dwell: 1.0
    # kg carried after a grasp (the robot's load setting)
    payload_mass: 0.0
    # fraction of the nominal joint friction fed forward
    friction_compensation: 0.8
