"""The ground station's data layer: pure numpy, no viser, no zenoh, no threads.

- :mod:`.poses`: a short history of odometry and joint states, interpolated to a sensor stamp.
- :mod:`.scans`: LaserScan ranges to points in odom.
- :mod:`.voxels`: a sparse, chunked voxel map that reports which chunks changed.
- :mod:`.colour`: colour maps (height, log gamma rate) as small built-in tables.
- :mod:`.gamma`: gamma readings and a maximum-likelihood single point-source estimator.

None of these classes lock: the caller (the app) owns them from one thread, or locks around them.
"""

from groundstation.mapping.colour import ColourStop, gamma_colour_scale, height_colours, log_colours
from groundstation.mapping.gamma import GammaArrays, GammaLayer, GammaReading, SourceEstimate, SourceEstimator
from groundstation.mapping.poses import PoseBuffer
from groundstation.mapping.scans import scan_message_points, scan_points
from groundstation.mapping.voxels import VoxelMap

__all__ = [
    "ColourStop",
    "GammaArrays",
    "GammaLayer",
    "GammaReading",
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
