# Defaults of the sim_bridge node (sim_bridge/node.py documents each parameter).
# Use: sim_bridge --ros-args --params-file config/sim_bridge.yaml
sim_bridge:
  ros__parameters:
    # lockstep (one control period per command) or realtime (wall-clock pacing)
    mode: "realtime"
    # scenario preset, one of demo1, demo2, demo3, demo4, demo5, demo6, demo7, demo8, test1, test2, test3, test4, test5, handover, random (read at each reset)
    scenario: "demo1"
    # seed of every random element: camera noise and drop-outs, the random layout (read at reset)
    seed: 0
    # s of physics per step, i.e. per command in lockstep and per joint state
    control_period: 0.001
    # MuJoCo steps per control period
    physics_substeps: 1
    # model the arm joints' Coulomb friction
    joint_friction: true
    # N, force limit of a grasp
    grasp_force: 30.0
    # m/s, opening width speed of the fingers
    gripper_speed: 0.1
    # Hz, drill pose estimates
    camera_rate: 30.0
    # m, standard deviation per axis
    camera_position_noise: 0.002
    # rad, standard deviation per axis
    camera_orientation_noise: 0.01
    # s between capture and publication (sim time)
    camera_latency: 0.04
    # probability that an estimate is lost
    camera_dropout: 0.05
    # lose estimates when the drill is out of the wrist camera's view
    camera_fov_check: false
    # degrees, horizontal field of view of the wrist camera
    camera_hfov_deg: 69.0
    # degrees, vertical field of view of the wrist camera
    camera_vfov_deg: 42.0
    # s of sim time a hand wrench stays applied after its message
    hand_wrench_hold: 0.1
    # s without effort command after which the arm brakes (realtime)
    watchdog_timeout: 0.1
    # Nm s/rad, joint damping while braked
    brake_damping: 500.0
    # s (wall) between republications of an unchanged state (lockstep)
    lockstep_republish_period: 0.2
    # s (wall) without command after which hand wrenches make the sim run in real time (lockstep); 0 disables
    lockstep_idle_timeout: 0.2
    # s (wall) between real-time factor reports (realtime)
    report_period: 5.0
    # Hz (sim time) of /sim/drill/true_pose and /sim/drill/status; 0 disables
    ground_truth_rate: 30.0
