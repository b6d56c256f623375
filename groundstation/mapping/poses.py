"""A short history of the robot's pose and joints, interpolated to any sensor stamp.

The agent publishes odom and joint_states at 50 Hz and the scans and gamma readings at their own
rates with their own stamps (SPEC section 7). To place a scan, the station asks for the base pose
and the joints *at the scan's stamp*: :class:`PoseBuffer` keeps the last ``horizon_s`` seconds of
both and interpolates between the two samples around the stamp:

- odom: linear in x and y, theta along the shorter arc (so 179 deg -> -179 deg passes 180 deg);
- joints: linear in each joint (leg_1, leg_2, arm_lift, pan, tilt). The joints are not wrapped:
  a servo at +179 deg and then -179 deg has turned through 0, not through 180.

A stamp at most ``tolerance_s`` (0.1 s) before the oldest or after the newest sample is clamped
to that end sample; farther outside gives None (no pose is better than a wrong one). A sample
older than the newest one is inserted in stamp order (a late packet); one older than the newest
by more than the horizon means the clock restarted (a new agent, a replayed log): that series
starts again from it. Non-finite samples are ignored.

Memory is bounded: samples older than ``newest - horizon_s`` are dropped, and a hard cap of
``max_samples`` per series guards against a publisher with a broken clock.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model import frames
from robot_agent.model.frames import wrap_angle

JOINT_FIELDS = ("leg_1", "leg_2", "arm_lift", "pan", "tilt")
SENSOR_FRAMES = ("base_link", "lidar_front", "lidar_top", "pan_tilt", "gamma")


class _Series:
    """Stamped tuples of floats in stamp order, bounded by a horizon."""

    def __init__(self, horizon_s: float, max_samples: int) -> None:
        self.horizon_s = horizon_s
        self.stamps: deque[float] = deque(maxlen=max_samples)
        self.values: deque[tuple[float, ...]] = deque(maxlen=max_samples)

    def __len__(self) -> int:
        return len(self.stamps)

    def add(self, stamp: float, value: tuple[float, ...]) -> bool:
        if not math.isfinite(stamp) or not all(math.isfinite(v) for v in value):
            return False
        st = self.stamps
        if st and stamp <= st[-1]:
            if stamp < st[-1] - self.horizon_s:
                self.clear()  # the clock went back by more than the horizon: a restart
            elif stamp == st[-1]:
                self.values[-1] = value
                return True
            else:  # out of order within the horizon: insert in place (rare)
                i = bisect.bisect_left(st, stamp)
                if i < len(st) and st[i] == stamp:
                    self.values[i] = value
                else:
                    if len(st) == st.maxlen:  # deque.insert refuses a full deque
                        st.popleft()
                        self.values.popleft()
                        i -= 1
                    if i >= 0:
                        st.insert(i, stamp)
                        self.values.insert(i, value)
                return True
        st.append(stamp)
        self.values.append(value)
        oldest = stamp - self.horizon_s
        while len(st) > 2 and st[0] < oldest:
            st.popleft()
            self.values.popleft()
        return True

    def clear(self) -> None:
        self.stamps.clear()
        self.values.clear()

    def bracket(self, stamp: float, tolerance_s: float) -> tuple[tuple[float, ...], tuple[float, ...], float] | None:
        """(before, after, fraction) around stamp, or None when stamp is too far outside."""
        st = self.stamps
        if not st or not math.isfinite(stamp):
            return None
        if stamp <= st[0]:
            return (self.values[0], self.values[0], 0.0) if st[0] - stamp <= tolerance_s else None
        if stamp >= st[-1]:
            return (self.values[-1], self.values[-1], 0.0) if stamp - st[-1] <= tolerance_s else None
        i = bisect.bisect_right(st, stamp)  # st[i-1] <= stamp < st[i]
        t0, t1 = st[i - 1], st[i]
        return self.values[i - 1], self.values[i], (stamp - t0) / (t1 - t0)


class PoseBuffer:
    """Odometry and joint states over the last ``horizon_s`` seconds, interpolated to a stamp."""

    def __init__(
        self,
        desc: RobotDescription,
        horizon_s: float = 10.0,
        *,
        tolerance_s: float = 0.1,
        max_samples: int = 100_000,
    ) -> None:
        if horizon_s <= 0:
            raise ValueError(f"horizon must be positive, got {horizon_s}")
        self.desc = desc
        self.horizon_s = float(horizon_s)
        self.tolerance_s = float(tolerance_s)
        self._odom = _Series(self.horizon_s, max_samples)
        self._joints = _Series(self.horizon_s, max_samples)
        self._last_joints = dict.fromkeys(JOINT_FIELDS, 0.0)

    # -- input --------------------------------------------------------------------------------

    def add_odom(self, stamp_s: float, x: float, y: float, theta: float) -> None:
        """One odometry sample (odom -> base_link, planar)."""
        self._odom.add(float(stamp_s), (float(x), float(y), float(theta)))

    def add_joints(self, stamp_s: float, positions: Mapping[str, float]) -> None:
        """One joint_states sample, ``{name: position}`` (as wire.messages.joint_positions gives).

        Names other than leg_1, leg_2, arm_lift, pan, tilt (the wheels) are ignored; a joint the
        message leaves out keeps its last value (0 before any)."""
        for name in JOINT_FIELDS:
            if name in positions:
                v = float(positions[name])
                if math.isfinite(v):
                    self._last_joints[name] = v
        self._joints.add(float(stamp_s), tuple(self._last_joints[n] for n in JOINT_FIELDS))

    def clear(self) -> None:
        self._odom.clear()
        self._joints.clear()

    # -- queries ------------------------------------------------------------------------------

    @property
    def latest_stamp(self) -> float | None:
        """The newest odometry stamp, or None before any."""
        return self._odom.stamps[-1] if self._odom.stamps else None

    @property
    def covered_until(self) -> float | None:
        """The newest stamp at which both the pose and the joints can be interpolated (not
        clamped): a scan up to here is placed the same whatever arrives later."""
        if not self._odom.stamps or not self._joints.stamps:
            return None
        return min(self._odom.stamps[-1], self._joints.stamps[-1])

    def __len__(self) -> int:
        """Odometry samples held."""
        return len(self._odom)

    def pose2d_at(self, stamp_s: float) -> tuple[float, float, float] | None:
        """(x, y, theta) at the stamp, interpolated; None when outside the buffer."""
        b = self._odom.bracket(float(stamp_s), self.tolerance_s)
        if b is None:
            return None
        (x0, y0, a0), (x1, y1, a1), f = b
        theta = wrap_angle(a0 + f * wrap_angle(a1 - a0))
        return (x0 + f * (x1 - x0), y0 + f * (y1 - y0), theta)

    def base_at(self, stamp_s: float) -> np.ndarray | None:
        """4x4 T_odom_base at the stamp (frames.base_in_odom), or None."""
        p = self.pose2d_at(stamp_s)
        return None if p is None else frames.base_in_odom(self.desc, *p)

    def joints_at(self, stamp_s: float) -> frames.JointPositions | None:
        """The joints at the stamp, each interpolated linearly, or None."""
        b = self._joints.bracket(float(stamp_s), self.tolerance_s)
        if b is None:
            return None
        v0, v1, f = b
        return frames.JointPositions(*(a + f * (c - a) for a, c in zip(v0, v1)))

    def state_at(self, stamp_s: float) -> tuple[tuple[float, float, float], tuple[float, ...]] | None:
        """((x, y, theta), joints in JOINT_FIELDS order) at the stamp, interpolated as sensor_at
        does it, or None when either is unknown there: :func:`sensor_poses` of many of them gives
        what sensor_at gives one at a time."""
        p = self.pose2d_at(stamp_s)
        if p is None:
            return None
        b = self._joints.bracket(float(stamp_s), self.tolerance_s)
        if b is None:
            return None
        v0, v1, f = b
        return p, tuple(a + f * (c - a) for a, c in zip(v0, v1))

    def sensor_at(self, frame: str, stamp_s: float) -> np.ndarray | None:
        """4x4 T_odom_<frame> at the stamp for frame in SENSOR_FRAMES ("lidar_front",
        "lidar_top", "gamma", also "pan_tilt" and "base_link"), or None when the pose or (for a
        sensor) the joints are not known at that stamp."""
        if frame not in SENSOR_FRAMES:
            raise ValueError(f"unknown frame {frame!r}; one of {', '.join(SENSOR_FRAMES)}")
        base = self.base_at(stamp_s)
        if base is None or frame == "base_link":
            return base
        j = self.joints_at(stamp_s)
        if j is None:
            return None
        d = self.desc
        if frame == "lidar_front":
            t = frames.front_lidar_in_base(d, j.leg_2)
        elif frame == "lidar_top":
            t = frames.top_lidar_in_base(d, j.arm_lift, j.pan, j.tilt)
        elif frame == "pan_tilt":
            t = frames.pan_tilt_in_base(d, j.arm_lift, j.pan, j.tilt)
        else:
            t = frames.gamma_in_base(d, j.arm_lift, j.pan, j.tilt)
        return base @ t


# -- many poses at once ----------------------------------------------------------------------------
# The matrices of robot_agent.model.frames, built for N samples at once. Bit for bit the same:
# cos and sin come from math (numpy's may differ in the last bit), and np.matmul on stacks runs
# the same BLAS product per matrix as on one 4x4 (an einsum would sum in another order).


def _transforms(n: int, rotations: np.ndarray | None = None, translations: Any = None) -> np.ndarray:
    t = np.zeros((n, 4, 4))
    if rotations is None:
        t[:, (0, 1, 2, 3), (0, 1, 2, 3)] = 1.0
    else:
        t[:, :3, :3] = rotations
        t[:, 3, 3] = 1.0
    if translations is not None:
        t[:, :3, 3] = translations
    return t


def _cos_sin(angles: list[float]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([math.cos(a) for a in angles]), np.array([math.sin(a) for a in angles])


def _rot_z(angles: list[float]) -> np.ndarray:
    c, s = _cos_sin(angles)
    r = np.zeros((len(angles), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def _rot_y(angles: list[float]) -> np.ndarray:
    c, s = _cos_sin(angles)
    r = np.zeros((len(angles), 3, 3))
    r[:, 0, 0], r[:, 0, 2], r[:, 1, 1], r[:, 2, 0], r[:, 2, 2] = c, s, 1.0, -s, c
    return r


def _pan_tilt_in_base(desc: RobotDescription, arm_lift: list[float], pan: list[float], tilt: list[float]) -> np.ndarray:
    a, n = desc.arm, len(pan)
    c, s = _cos_sin(arm_lift)
    tip = np.array(a.pivot) + a.lever_length * np.column_stack((c, np.zeros(n), s))
    return (_transforms(n, _rot_z(pan), tip) @ frames.transform(None, (0.0, 0.0, a.pan_to_tilt))
            @ _transforms(n, _rot_y([-t for t in tilt])))


def sensor_poses(desc: RobotDescription, frame: str, poses2d: list[tuple[float, float, float]],
                 joints: list[tuple[float, ...]]) -> np.ndarray:
    """(N, 4, 4) T_odom_<frame> of N (x, y, theta) and joint tuples (JOINT_FIELDS order, as
    PoseBuffer.state_at gives them): the matrices sensor_at gives, bit for bit, faster for many."""
    if frame not in SENSOR_FRAMES:
        raise ValueError(f"unknown frame {frame!r}; one of {', '.join(SENSOR_FRAMES)}")
    n = len(poses2d)
    if n == 0:
        return np.zeros((0, 4, 4))
    x, y, theta = zip(*poses2d)
    base = _transforms(n, _rot_z(list(theta)), np.column_stack((x, y, np.full(n, desc.geometry.wheel_radius))))
    if frame == "base_link":
        return base
    leg_2, arm_lift, pan, tilt = ([j[k] for j in joints] for k in (1, 2, 3, 4))
    g = desc.geometry
    if frame == "lidar_front":  # frames.front_lidar_in_base: leg 2's joint, its end, the mount
        t = (_transforms(n, _rot_z(leg_2), (g.l1, 0.0, 0.0))
             @ frames.transform(None, (0.0, g.l3 + g.counter_mass_offset, 0.0))
             @ frames.transform(None, desc.sensors.lidar_front.offset))
    else:
        t = _pan_tilt_in_base(desc, arm_lift, pan, tilt)
        if frame == "lidar_top":
            up = frames.transform(None, (0.0, 0.0, desc.arm.tilt_to_sensor))
            t = t @ up @ frames.transform(frames.rot_x(math.pi / 2))
        elif frame == "gamma":
            t = t @ frames.transform(None, desc.sensors.gamma.offset)
    return base @ t
