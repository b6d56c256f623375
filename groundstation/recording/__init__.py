"""Mission logging: MCAP (ROS 2 profile) recording, tolerant reading, repair."""
