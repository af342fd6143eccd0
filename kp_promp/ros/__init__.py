"""ROS 2 side of kp_promp: thin rclpy nodes over the core, message conversions, MCAP I/O."""
