"""The robot's sensors as the agent sees them: one small interface (:class:`Sensor`, in
:mod:`.base`) and its typed readings. The simulated LiDARs and gamma detector
(robot_agent.agent.simulated) are its first implementations; drivers for the robot's own sensors
plug in behind the same interface.
"""

from robot_agent.model.detector import GammaReading
from robot_agent.sensors.base import DETECTOR_BORESIGHT, DETECTOR_POSITION, LidarScan, Reading, Sensor

__all__ = ["DETECTOR_BORESIGHT", "DETECTOR_POSITION", "GammaReading", "LidarScan", "Reading", "Sensor"]
