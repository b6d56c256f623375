"""When the robot measured a stop-and-scan sweep: the intervals its status marks ``sweeping``.

The paper builds the 3D map by stop-and-scan: the base stands still while the pan unit turns the
top LiDAR's scan plane about the vertical. A top scan taken while driving lies along the path
as the base moved under it, so only the scans of a stationary sweep enter the 3D map. The robot
knows when that is (robot_agent.control.scan.PanSweep.sweeping) and says so in
RobotStatus.sweeping, in a status published at once when a sweep starts and when it ends, so
the intervals are exact to the tick on the robot's clock: the stamps the scans carry.

A mission recorded before the status had the field has no such intervals: every top scan is
kept then, as it was (``known`` stays False).
"""

from __future__ import annotations

from bisect import bisect_right


class SweepTimeline:
    """Sweep intervals [start, end] from the status stream, in stamp order."""

    def __init__(self) -> None:
        self.starts: list[float] = []
        self.ends: list[float] = []
        self.known = False  # a status with the field has been seen

    def note(self, stamp: float, sweeping: bool) -> None:
        """One status: its stamp (s, robot clock) and its ``sweeping``."""
        self.known = True
        measuring = len(self.starts) > len(self.ends)
        if sweeping and not measuring:
            self.starts.append(stamp)
        elif not sweeping and measuring:
            self.ends.append(max(stamp, self.starts[-1]))

    def covers(self, stamp: float) -> bool:
        """Whether a top scan at ``stamp`` belongs in the 3D map."""
        if not self.known:
            return True
        i = bisect_right(self.starts, stamp) - 1
        return i >= 0 and (i >= len(self.ends) or stamp <= self.ends[i])
