"""ROS 2 interop: roomhear's state as ROS 2 messages, recordings as rosbag2 (MCAP), their replay."""
