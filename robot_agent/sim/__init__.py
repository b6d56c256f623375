"""The simulated facility and the robot's sensor models (world, ray casting, LiDAR, gamma)."""
