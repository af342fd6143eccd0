# Defaults of kp_controller's ROS parameters (the same as in the code; test_nodes checks it).
# Use: kp_controller --ros-args --params-file config/kp_controller.yaml
# Read-only (start-up) unless marked 'run time'. Ranges: ros2 param describe /kp_controller <name>.
kp_controller:
  ros__parameters:
    # topic of the model document
    model_topic: kp_learner/model
    # objects to subscribe to (<object>/pose); the model's task frames and the objects of its context must be among them [names [A-Za-z_][A-Za-z0-9_]*]
    # (a model with a context, e.g. [plate.x, plate.y], is conditioned on it live: frames: [plate])
    frames: [drill]
    # s: dt of the first cycle, the torque-rate limit's period (a step of 1000 Nm/s times this per command) and the stop timer's period [0.0001 <= value <= 0.01]
    control_period: 0.001
    # s (steady clock) without a plausible new joint state after which the run stops; a state stamped more than this after the previous one is dropped [0.0 < value <= 10.0; larger than control_period]
    joint_state_timeout: 0.5
    # s: ~/start needs a joint state at most this old (a waiting lockstep sim republishes every 0.2 s) [0.0 < value <= 10.0]
    start_state_timeout: 0.5
    # s after which an object pose counts as stale (kept, and reported) [0.0 < value <= 60.0]
    object_pose_timeout: 0.5
    # s: low-pass filter of the object poses (camera noise); 0: none [0.0 <= value <= 10.0]
    pose_filter_time_constant: 0.1
    # publish ~/reference every n-th cycle (a change applies at once) [1 <= value <= 1000000; run time]
    reference_divider: 10
    # s (steady clock) of zero torques published after the stop's ramp to zero; 0: one zero command [0.0 <= value <= 10.0]
    stop_hold_time: 0.5
    # K of eq. 7 (1/s^2); used from the next ~/start [0.0 < value <= 10000.0; run time]
    stiffness: 400.0
    # D of eq. 7 (1/s); negative: critical, 2 sqrt(K); used from the next ~/start [-1.0 <= value <= 1000.0; run time]
    damping: -1.0
    # m: expected position tracking error, Sigma_y = std^2 I [0.0 < value <= 1.0; run time]
    tracking_std: 0.01
    # m/s: expected velocity tracking error [0.0 < value <= 10.0; run time]
    velocity_tracking_std: 0.02
    # rad: expected orientation control error (eq. 10) [0.0 < value <= 3.141592653589793; run time]
    orientation_error_std: 0.17453292519943295
    # K_ori of eq. 10 (1/s) [0.0 <= value <= 100.0; run time]
    orientation_gain: 4.0
    # D_ori (1/s) [0.0 <= value <= 1000.0; run time]
    orientation_damping: 40.0
    # rad/s: clipping of eq. 10 [0.0 < value <= 10.0; run time]
    max_angular_velocity: 1.0
    # s the arm rests at a key position while the gripper acts [0.0 <= value <= 60.0; run time]
    gripper_dwell: 1.0
    # kg carried after a grasp (the robot's load setting) [0.0 <= value <= 3.0; the Panda carries at most 3 kg; run time]
    payload_mass: 0.0
    # fraction of the nominal joint friction fed forward [0.0 <= value <= 1.0; run time]
    friction_compensation: 0.8
    # Mahalanobis distance d_0 of the TCP from the reference's distribution (with Sigma_y) at which the skill's phase runs at half speed, rate 1 / (1 + (d / d_0)^2): the reference waits while the arm is pushed off (phase slowing, kp_promp.phase; an extension); 0: off, the phase runs with the clock as in the paper; used from the next ~/start [0.0 <= value <= 100.0; run time]
    phase_slowing_distance: 0.0
    # s: low-pass filter of the phase rate (it changes by at most 1/T per s, the reference's acceleration by at most v / T); used from the next ~/start [0.001 <= value <= 10.0; run time]
    phase_rate_time_constant: 0.1
    # re-time the rest of the motion from the current reference when a new object pose moves the remaining key positions (eq. 3's exact limits); false: the offline timing, as in the paper; used from the next ~/start [run time]
    retiming: false
    # m: a remaining key position moved this far (on some axis) from those the timing was computed for re-times the rest; set it large against what camera noise and the skill itself move the keys by (a live context, the plate: 1.0, only the limits re-time); used from the next ~/start [0.0 <= value <= 1.0; run time]
    retiming_threshold: 0.005
    # fraction: the re-timed rest keeps the limits times 1 - margin, so that a noisy pose does not break a re-timed plan (on its limits) again and re-time it at every frame (a live context: 0.03); costs about that fraction of the rest's time; used from the next ~/start [0.0 <= value <= 0.5; run time]
    retiming_margin: 0.0
    # a re-timing whose rest would be longer than this times the offline timing's rest from the same point of the motion is not used (the current timing is kept); used from the next ~/start [1.0 <= value <= 100.0; run time]
    retiming_max_stretch: 3.0
    # fuse a new object pose (eq. 5-6, the key orientations) and re-time on a worker thread, the latest pose winning: every cycle within budget (a real arm); false: in the pose callback, deterministic for lockstep runs and replays (read-only)
    background_fusion: false
    # SCHED_FIFO priority of the thread that takes the joint states and object poses and runs the cycle (1-99), as a real arm's control loop runs (libfranka, franka_ros2: a PREEMPT_RT kernel and an rtprio limit for the user); 0: the normal policy. Not permitted by the system: a warning, and the normal policy [0 <= value <= 99; read-only]
    realtime_priority: 0
    # us: while the node runs, no CPU enters an idle state slower than this to wake from (a PM QoS request on /dev/cpu_dma_latency, as cyclictest makes; 0: the CPUs poll instead of halting, the fastest wake-up for the 1 kHz thread, and the most power); it holds for the whole machine; -1: no request. Not permitted by the system: a warning [-1 <= value <= 2000000000; read-only]
    cpu_dma_latency: -1
    # CPU numbers that every thread of the node's process runs on (the middleware's too), as ros2_control's cpu_affinity: a core of its own (isolcpus) keeps other 1 kHz processes off the cycle's CPU and caches; empty: any CPU. Not permitted (a CPU outside the process's set): a warning [read-only]
    cpu_affinity: []
    # prefix of the joint and link names: panda or fr3 (franka_ros2's FR3) (read-only)
    joint_prefix: panda
    # the robot's URDF; empty: the robot_description topic when one is published, else the bundled Panda (read-only)
    robot_description: ''
    # the end-effector frame; empty: <joint_prefix>_hand_tcp (read-only)
    ee_frame: ''
