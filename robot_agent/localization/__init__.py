"""Localization from the robot's own sensors: no I/O, no threads (the agent runs it).

- :mod:`.se2`: planar poses (x, y, theta) composed and inverted.
- :mod:`.scan_matching`: the front LiDAR's scans registered against a 2D map of keyframes
  (Open3D's ICP), with the fit's information matrix (point-to-line, so a corridor is seen to
  pin the pose across itself and not along it).
- :mod:`.pose_filter`: wheel odometry fused with the matches (an extended Kalman filter on the
  pose in the map frame), and the ``map -> odom`` correction ROS publishes.
"""

from .pose_filter import FilterHealth, PoseFilter
from .scan_matching import KeyframeMap, Match, ScanMatcher, scan_points_2d

__all__ = ["FilterHealth", "KeyframeMap", "Match", "PoseFilter", "ScanMatcher", "scan_points_2d"]
