# Defaults of kp_viewer, the live view for Foxglove (see kp_promp/ros/viewer.py).
# Use: kp_viewer --ros-args --params-file config/kp_viewer.yaml
# Ranges and descriptions: kp_promp/ros/viewer.py PARAMETER_SPECS; all read-only but service_timeout.
# Names are relative to the viewer's namespace.
kp_viewer:
  ros__parameters:
    host: "127.0.0.1"            # address the Foxglove WebSocket server listens on
    port: 8765                   # TCP port, 0 .. 65535 (0: any free port, logged)
    # ROS topics forwarded to Foxglove (and read for the derived /tf, robot_description and markers)
    topics: ["joint_states", "drill/pose", "kp_recorder/key_positions", "kp_recorder/events", "kp_learner/model",
             "kp_learner/mean_path", "kp_controller/reference", "kp_controller/phase", "kp_controller/events",
             "effort_controller/commands", "sim/drill/true_pose"]
    frames: ["drill"]            # <frame>/pose is forwarded and drawn as the tf frame <frame>
    # std_srvs/Trigger services offered as Foxglove services (the service-call panel)
    services: ["kp_recorder/start_demo", "kp_recorder/insert_here", "kp_recorder/finish_demo",
               "kp_recorder/discard_demo", "kp_learner/learn", "kp_controller/start", "kp_controller/stop"]
    tf_divider: 10               # /tf of the arm every n-th joint state, 1 .. 100000
    meshes: "package"            # package (served by the viewer) | file (file:// paths) | box
    scene: "drill"               # the objects of kp_viz/scene: drill | peg_in_hole | plate_pushing; adds its frames
    service_timeout: 10.0        # s a forwarded call waits for the ROS service's answer, (0, 3600]
    use_sim_time: false          # true with the sim: log times and Foxglove's clock are the sim's /clock
