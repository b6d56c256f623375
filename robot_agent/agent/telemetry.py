"""The agent's telemetry as wire messages (robot_agent.wire.messages): the robot's state, and its
sensors' readings, turned into messages here and nowhere else.

Frames (SPEC 1 and 7, REP 105): the robot's pose x = [p_x, p_y, theta, phi_1, phi_2] is
map -> base_link (base_link at wheel-centre height), and ``odom`` carries it with frame_id map
(as robot_localization's filtered odometry does). On ``tf`` it is two links: map -> odom (the
pose source's correction, robot_agent.agent.pose) and odom -> base_link (wheel odometry); below
base_link the URDF's tree as robot_state_publisher gives it (robot_agent.model.tf_tree): every
moving joint on ``tf`` with the joint states, every fixed joint once on the latched
``tf_static``, so each link has one parent and hangs from map. A reading is placed with the
published pose, in the map, never with a simulator's hidden truth. Units: m, rad, rad/s;
stamps in s, robot clock.

Stamps: one clock per message source, and the agent is one source. Every header it publishes is
on its clock (a tick's time; ``clock.now()`` for a status sent at once on a refusal; a sensor
driver maps its device's time to it) and strictly increases per topic: a stamp not after its
topic's last is moved 1 us past it (robot_agent.agent.status.TopicStamps), so a log's time order
is its row order. The odom, joint_states and tf of one sample share its stamp.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from robot_agent.agent.robot import JOINT_NAMES
from robot_agent.description import RobotDescription
from robot_agent.localization import se2
from robot_agent.model import frames
from robot_agent.model.detector import GammaReading
from robot_agent.model.tf_tree import (
    MAP_FRAME,
    ODOM_FRAME,
    ROOT_LINK,
    TRUTH_FRAME,
    LinkTransform,
    fixed_transforms,
    joint_tree,
    moving_transforms,
)
from robot_agent.sensors import LidarScan, Reading
from robot_agent.wire import messages as m


def state_messages(
    desc: RobotDescription,
    now: float,
    x: np.ndarray,
    correction: np.ndarray,
    twist: tuple[float, float, float],
    joints: frames.JointPositions,
    wheel_angles: Sequence[float],
    velocities: Sequence[float],
    covariance: np.ndarray | None = None,
    truth: np.ndarray | None = None,
) -> list[tuple[str, Any]]:
    """(topic, message) of odom, joint_states and tf at ``now``: pose x in the map, the map -> odom
    ``correction`` (x, y, theta), body twist (vx, vy, wz), every joint's position and velocity
    (``velocities`` in JOINT_NAMES order), the pose's (3, 3) covariance if it has one, and in
    simulation the true pose, as map -> base_link_truth (what a comparison holds the estimate to)."""
    positions = [*wheel_angles, joints.leg_1, joints.leg_2, joints.arm_lift, joints.pan, joints.tilt]
    o = se2.compose(se2.inverse(correction), x[:3])  # odometry's own pose: odom -> base_link
    map_odom = m.transform_stamped(now, MAP_FRAME, ODOM_FRAME, (correction[0], correction[1], 0.0),
                                   m.quaternion_from_yaw(correction[2]))
    base = m.transform_stamped(now, ODOM_FRAME, ROOT_LINK, (o[0], o[1], desc.geometry.wheel_radius),
                               m.quaternion_from_yaw(o[2]))
    moving = moving_transforms(joint_tree(desc), dict(zip(JOINT_NAMES, positions, strict=True)))
    extra = [] if truth is None else [m.transform_stamped(now, MAP_FRAME, TRUTH_FRAME, (
        truth[0], truth[1], desc.geometry.wheel_radius), m.quaternion_from_yaw(truth[2]))]
    return [
        ("odom", m.odometry(now, x[0], x[1], x[2], *twist, frame_id=MAP_FRAME, pose_covariance=_pose6(covariance))),
        ("joint_states", m.joint_state(JOINT_NAMES, positions, velocities, stamp_s=now)),
        ("tf", m.tf_message([map_odom, base, *transform_messages(now, moving), *extra])),
    ]


def _pose6(covariance: np.ndarray | None) -> np.ndarray | None:
    """The planar (x, y, theta) covariance in Odometry's 6x6 (x, y, z, roll, pitch, yaw) layout."""
    if covariance is None:
        return None
    out = np.zeros((6, 6))
    idx = np.array([0, 1, 5])
    out[np.ix_(idx, idx)] = covariance
    return out.ravel()


def transform_messages(now: float, transforms: Iterable[LinkTransform]) -> list[Any]:
    """geometry_msgs/TransformStamped of each joint's transform, stamped ``now``."""
    return [m.transform_stamped(now, t.parent, t.child, t.translation, m.quaternion(*t.rotation_xyzw))
            for t in transforms]


def static_tf_message(desc: RobotDescription, now: float) -> Any:
    """``tf_static``: every fixed joint of the URDF (the agent's latched value)."""
    return m.tf_message(transform_messages(now, fixed_transforms(joint_tree(desc))))


def reading_message(desc: RobotDescription, frame: str, reading: Reading, x: np.ndarray,
                    joints: frames.JointPositions) -> Any:
    """The message of one sensor reading taken in ``frame``, the robot at pose x with ``joints``."""
    if isinstance(reading, LidarScan):
        return m.laser_scan(reading.stamp, frame, reading.angle_min, reading.angle_increment, reading.ranges,
                            reading.range_min, reading.range_max, scan_time=reading.scan_time)
    if isinstance(reading, GammaReading):
        # The detector sits at its frame's origin looking along +x (robot_agent.sensors): the
        # reading's pose is that frame's, in odom.
        t = frames.base_in_odom(desc, *x[:3]) @ frames.sensor_frames_in_base(desc, joints)[frame]
        q = frames.quaternion_xyzw(t[:3, :3])
        rate = reading.counts / reading.live_time_s if reading.live_time_s > 0 else 0.0
        return m.gamma_counts(reading.stamp, reading.counts, reading.interval_s, reading.live_time_s, rate,
                              m.pose(*t[:3, 3], orientation=m.quaternion(*q)),
                              desc.sensors.gamma.collimator_fwhm_deg, frame_id=MAP_FRAME)
    raise TypeError(f"no wire message for a {type(reading).__name__} reading")
