# Defaults of mcap_recorder (see kp_promp/ros/mcap_recorder.py).
# Use: mcap_recorder --ros-args --params-file config/mcap_recorder.yaml
# Every parameter is read-only (set at start-up); ranges: kp_promp/ros/mcap_recorder.py PARAMETER_SPECS.
mcap_recorder:
  ros__parameters:
    # "*.mcap": one file; otherwise a directory that receives a rosbag2 bag directory
    # rosbag2_YYYY_MM_DD-HH_MM_SS/ (<name>_0.mcap + metadata.yaml). "": the current directory.
    output: ""
    # topics to record; leave unset (commented) to record every topic discovered. Example:
    # topics: ["/joint_states", "/drill/pose", "/effort_controller/commands", "/kp_recorder/events"]
    exclude_regex: ""            # topics matching this (re.search) are not recorded
    compression: "zstd"          # zstd | lz4 | none (none is rosbag2's default)
    chunk_size: 786432           # bytes of uncompressed chunk (rosbag2's default, 768 KiB), 1 .. 2^30
    queue_depth: 0               # subscription history: 0 keeps all (pauses of the recorder lose nothing), n > 0 keeps the last n
    discovery_period: 0.5        # seconds (> 0) between searches for new topics
    flush_period: 5.0            # close a chunk at least this often (s) so a crash loses little; 0: when full
    use_sim_time: false          # true: log times from /clock, recording starts at the first /clock
    log_time: "receive"          # receive (when taken: receive time, /clock time with use_sim_time) | sim (header stamp, else newest /clock)
    # /tf (forward kinematics of the recorded joint states), /tf_static, robot_description and markers
    # for Foxglove, derived from the recorded messages (kp_promp/ros/visualization.py). false: record
    # the graph's /tf, /tf_static and robot_description instead (robot_state_publisher on a full install)
    derived_channels: true
    tf_divider: 10               # derived /tf of the arm every n-th joint state, 1 .. 100000
    robot_meshes: "file"         # file (file:// paths of this install) | box (boxes, drawn anywhere) | package
    scene: "drill"               # the objects of kp_viz/scene: drill | peg_in_hole | plate_pushing (the sim's task)
