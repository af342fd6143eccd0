# Defaults of the sim_bridge node (sim_bridge/node.py documents each parameter, its range and when
# a change at run time takes effect).
# Use: sim_bridge --ros-args --params-file config/sim_bridge.yaml
sim_bridge:
  ros__parameters:
    # lockstep (one control period per command) or realtime (wall-clock pacing) [one of lockstep, realtime; read-only]
    mode: "realtime"
    # scenario preset of any task: drill demo1.., test1.., handover, random; peg-in-hole peg1.., pegtest1..; plate pushing plate1.. (read at each reset) [one of demo1, demo2, demo3, demo4, demo5, demo6, demo7, demo8, test1, test2, test3, test4, test5, handover, random, peg1, peg2, peg3, peg4, peg5, peg6, peg7, peg8, pegtest1, pegtest2, pegtest3, pegtest4, pegtest5, pegtest6, pegtest7, pegtest8, pegtest9, pegtest10, plate1, plate2, plate3, plate4, plate5, plate6, plate7, plate8]
    scenario: "demo1"
    # seed of every random element: camera noise and drop-outs, the random layout (read at each reset) [0 <= value]
    seed: 0
    # s of physics per step, i.e. per command in lockstep and per joint state [0.0001 <= value <= 0.02; control_period / physics_substeps within 1e-05..0.01 s; read-only]
    control_period: 0.001
    # MuJoCo steps per control period [1 <= value <= 1000; read-only]
    physics_substeps: 1
    # model the arm joints' Coulomb friction
    joint_friction: true
    # N, force limit of a grasp [1.0 <= value <= 140.0]
    grasp_force: 30.0
    # m/s, opening width speed of the fingers [0.001 <= value <= 0.5]
    gripper_speed: 0.1
    # Hz, drill pose estimates (read at each reset) [0.0 < value]
    camera_rate: 30.0
    # m, standard deviation per axis (read at each reset) [0.0 <= value]
    camera_position_noise: 0.002
    # rad, standard deviation per axis (read at each reset) [0.0 <= value]
    camera_orientation_noise: 0.01
    # s between capture and publication, sim time (read at each reset) [0.0 <= value]
    camera_latency: 0.04
    # probability that an estimate is lost (read at each reset) [0.0 <= value <= 1.0; value < 1]
    camera_dropout: 0.05
    # lose estimates when the drill is out of the wrist camera's view (read at each reset)
    camera_fov_check: false
    # degrees, horizontal field of view of the wrist camera (read at each reset) [0.0 < value <= 180.0; value < 180]
    camera_hfov_deg: 69.0
    # degrees, vertical field of view of the wrist camera (read at each reset) [0.0 < value <= 180.0; value < 180]
    camera_vfov_deg: 42.0
    # s of sim time a hand wrench stays applied after its message [0.0 < value]
    hand_wrench_hold: 0.1
    # N, largest hand force accepted (norm); a person pushes with well under 200 N, and 1e6 N make the physics diverge [0.0 < value <= 1000.0]
    max_hand_force: 200.0
    # Nm, largest hand torque accepted (norm); a twisting hand gives a few Nm, the Panda's wrist motors 12 Nm [0.0 < value <= 100.0]
    max_hand_torque: 20.0
    # s without effort command after which the arm brakes (realtime) [0.0 < value]
    watchdog_timeout: 0.1
    # Nm s/rad, joint damping while braked [1.0 <= value <= 100000.0]
    brake_damping: 500.0
    # s (wall) between republications of an unchanged state (lockstep) [0.0 < value]
    lockstep_republish_period: 0.2
    # s (wall) without command after which hand wrenches make the sim run in real time (lockstep); 0 disables [0.0 <= value]
    lockstep_idle_timeout: 0.2
    # s (wall) between real-time factor reports (realtime) [0.0 < value]
    report_period: 5.0
    # Hz (sim time) of sim/drill/true_pose and sim/drill/status; 0 disables [0.0 <= value]
    ground_truth_rate: 30.0
    # SCHED_FIFO priority (1-99) of the physics thread and of the thread that takes the effort commands, as on a real arm's controller (a PREEMPT_RT kernel and an rtprio limit for the user); 0: the normal policy. Not permitted by the system: a warning, and the normal policy [0 <= value <= 99; read-only]
    realtime_priority: 0
    # us: while the node runs, no CPU enters an idle state slower than this to wake from (a PM QoS request on /dev/cpu_dma_latency, as cyclictest makes; 0: the CPUs poll instead of halting, the fastest wake-up for the 1 kHz thread, and the most power); it holds for the whole machine; -1: no request. Not permitted by the system: a warning [-1 <= value <= 2000000000; read-only]
    cpu_dma_latency: -1
    # CPU numbers that every thread of the node's process runs on (the middleware's too), as ros2_control's cpu_affinity: a core of its own (isolcpus) keeps other 1 kHz processes off the cycle's CPU and caches; empty: any CPU. Not permitted (a CPU outside the process's set): a warning [read-only]
    cpu_affinity: []
    # open MuJoCo's passive viewer (needs a display; headless with a warning without) [read-only]
    viewer: false
    # the recorder node whose start_demo, insert_here and finish_demo the viewer's Home, Insert and End keys call [read-only]
    recorder: "kp_recorder"
