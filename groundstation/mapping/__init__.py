"""The ground station's data layer: pure numpy, no viser, no zenoh, no threads.

- :mod:`.poses`: a short history of odometry and joint states, interpolated to a sensor stamp.
- :mod:`.scans`: LaserScan ranges to points in odom.
- :mod:`.voxels`: a sparse, chunked voxel map that reports which chunks changed.
- :mod:`.colour`: colour maps (height, log gamma rate) as small built-in tables.
- :mod:`.gamma`: gamma readings and a maximum-likelihood single point-source estimator.
- :mod:`.mission_map`: all of the above as one mission's map, fed one telemetry message at a time
  (the live view, review and export all build theirs with it).

None of these classes lock: the caller owns them from one thread, or locks around them
(:mod:`groundstation.map_worker`).
"""

from groundstation.mapping.colour import ColourStop, gamma_colour_scale, height_colours, log_colours
from groundstation.mapping.gamma import GammaArrays, GammaLayer, GammaReading, SourceEstimate, SourceEstimator
from groundstation.mapping.mission_map import LiveScan, MapConfig, MapStats, MissionMap, PendingScan
from groundstation.mapping.poses import PoseBuffer
from groundstation.mapping.scans import scan_message_points, scan_points
from groundstation.mapping.voxels import VoxelMap

__all__ = [
    "ColourStop",
    "GammaArrays",
    "GammaLayer",
    "GammaReading",
    "LiveScan",
    "MapConfig",
    "MapStats",
    "MissionMap",
    "PendingScan",
    "PoseBuffer",
    "SourceEstimate",
    "SourceEstimator",
    "VoxelMap",
    "gamma_colour_scale",
    "height_colours",
    "log_colours",
    "scan_message_points",
    "scan_points",
]
