# Defaults of kp_learner's ROS parameters (the same as in the code; test_nodes checks it).
# Use: kp_learner --ros-args --params-file config/kp_learner.yaml
# Ranges: kp_promp/ros/learner.py PARAMETER_SPECS; all but frames are read at each use (settable at run time).
kp_learner:
  ros__parameters:
    # prefix of the joint and link names (franka_ros2's FR3: fr3): poses and the mean path in <prefix>_link0 (read-only)
    joint_prefix: panda
    # folder of the demonstration files
    demo_dir: demos
    # demonstration files are <prefix>NNN.json
    file_prefix: demo_
    # m/s per axis (1 or 3 values > 0): velocity limit of the timing (paper: 0.15)
    v_max: [0.15, 0.15, 0.15]
    # m/s^2 per axis (1 or 3 values > 0): acceleration limit of the timing (paper: 2)
    a_max: [2.0, 2.0, 2.0]
    # task frames besides the base; empty: every frame all demonstrations carry (read-only)
    frames: [drill]
    # Gaussian mixture components (eq. 4), >= 1
    components: 1
    # strength of the covariance prior (see kp_promp.distribution), >= 0
    regularization: 1.0
    # common timing: stretch (paper's maximum, made feasible) or joint
    timing_method: stretch
    # rest where the gripper acts instead of passing through
    rest_at_gripper_actions: true
    # refuse to learn from fewer demonstrations, >= 1
    min_demos: 2
    # learn after every successful finish_demo of kp_recorder
    learn_on_finish: false
    # if set, also write the model document there
    model_path: ''
    # poses of the published mean path, 2 .. 100000
    path_samples: 200
    # m (>= 0): a frame moving more than this updates the mean path
    path_update_distance: 0.01
