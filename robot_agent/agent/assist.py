"""Assists the robot flies by itself inside the agent's loop: the port-transit assistant
(robot_agent.control.port_transit) with the front LiDAR's port finder (robot_agent.model.port_finder).

It runs on the robot, so the station may come and go. ModeCommand ``assist = "transit_port"``
starts it; ModeCommand ``cancel``, the e-stop, a failing tick, a servo watchdog trip and any
motion command of the pilot's (cmd_vel, cmd_legs, cmd_arm, cmd_scan, cmd_goal: the pilot takes
over) end it at once, and the base is commanded still. A zero twist (a stick at rest, the one a
station sends when its drive stops) asks for nothing to move and does not end it.

Nothing here gets around the agent's rules: each tick the assistant's twist, leg and arm targets
and port-transit mode go to the supervisor as the pilot's would (static-only reconfiguration, the
command limits, the e-stop), the twist every tick (a silent assistant is stopped by the cmd_vel
watchdog), and a refusal ends the assist with its reason. Status carries ``assist``,
``assist_active`` and ``assist_step`` (RobotStatus.msg).

Frames and units: poses in odom, m and rad; scans are the front LiDAR's, placed with the leg
angle they were taken at and the agent's pose then.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from robot_agent.control.port_transit import Inputs, PortTransit, TransitConfig
from robot_agent.control.supervisor import Supervisor
from robot_agent.description import RobotDescription
from robot_agent.model import frames
from robot_agent.model.port_finder import PlanarScan, PortSpec, find_port, observe_tunnel
from robot_agent.sensors import LidarScan
from robot_agent.wire.messages import TRANSIT_PORT, twist_to_tuple

log = logging.getLogger("mirrax.agent")

# The sensor the port-transit assistant reads (robot_agent.wire.keys topic).
FRONT_SCAN = "scan_front"
# Operator commands that, arriving during an assist, end it: the pilot takes over.
PILOT_COMMANDS = ("cmd_vel", "cmd_legs", "cmd_arm", "cmd_scan", "cmd_goal")


class AssistHook:
    """The running assist (at most one) and what the status says of the last one."""

    def __init__(self, desc: RobotDescription) -> None:
        self.desc = desc
        self.config = TransitConfig.from_description(desc)
        self.spec: PortSpec = self.config.port
        self.machine: PortTransit | None = None
        self.name = ""

    @property
    def active(self) -> bool:
        return self.machine is not None and self.machine.active

    def status(self) -> tuple[str, bool, str]:
        """(assist, assist_active, assist_step) for RobotStatus."""
        if self.machine is None:
            return "", False, ""
        return self.name, self.machine.active, self.machine.status()

    def milestone(self) -> tuple[str, str | None]:
        """The step and how it ended: a change is worth a status at once (the detail is not)."""
        m = self.machine
        return ("", None) if m is None else (m.step.value, m.ended)

    def start(self, now: float, name: str, *, estop: bool, sensors: Sequence[object]) -> str:
        """Start ``name``; the outcome for ModeCommand."""
        if name != TRANSIT_PORT:
            return f"refused: unknown assist {name!r}"
        if estop:
            return "refused: cannot start transit_port while the e-stop is latched"
        if self.active:
            return f"refused: {self.name} is already running ({self.machine.status()}); cancel it first"  # type: ignore[union-attr]
        if not any(getattr(s, "topic", "") == FRONT_SCAN for s in sensors):
            return "refused: transit_port needs the front LiDAR, and this robot has none"
        self.machine = PortTransit(self.config, now)
        self.name = name
        log.info("assist %s started", name)
        return "accepted"

    def taken_over(self, topic: str, msg: Any) -> bool:
        """End the running assist if ``msg`` on ``topic`` is the pilot's motion command (a zero
        twist asks for nothing to move and is not); True if it ended it."""
        if not self.active or topic not in PILOT_COMMANDS:
            return False
        if topic == "cmd_vel" and twist_to_tuple(msg) == (0.0, 0.0, 0.0):
            return False
        return self.end(f"{topic} from the pilot: the pilot takes over")

    def end(self, reason: str, how: str = "cancelled") -> bool:
        """End the running assist (if any) with ``reason``; True if one was running."""
        if not self.active:
            return False
        self.machine.cancel(reason, how)  # type: ignore[union-attr]
        log.info("assist %s %s: %s", self.name, how, reason)
        return True

    def tick(self, now: float, sup: Supervisor, x: np.ndarray, arm_lift: float, contacts: Sequence[str]) -> None:
        """One control tick of the assist: its commands to the supervisor, as the pilot's would go."""
        m = self.machine
        if m is None or not m.active:
            return
        cmd = m.tick(Inputs(now, x.copy(), sup.mode.value, arm_lift, tuple(contacts)))
        if cmd.port_transit is not None:
            sup.set_port_transit(cmd.port_transit)
        if cmd.arm_lift is not None and m.active:
            d = sup.command_arm(now, arm_lift=cmd.arm_lift)
            if not d.accepted:
                m.refused("cmd_arm", d.reason)
        if cmd.legs is not None and m.active:
            d = sup.command_legs(now, *cmd.legs)
            if not d.accepted:
                m.refused("cmd_legs", d.reason)
        twist = cmd.twist if m.active else (0.0, 0.0, 0.0)
        d = sup.command_twist(now, *twist)
        if not d.accepted:
            m.refused("cmd_vel", d.reason)
            sup.command_twist(now, 0.0, 0.0, 0.0)
        if not m.active:
            log.info("assist %s: %s", self.name, m.status())

    def scan(self, now: float, reading: LidarScan, x: np.ndarray, joints: frames.JointPositions) -> None:
        """A front scan taken at pose x with these joints: what the assistant asks of it."""
        m = self.machine
        if m is None or not m.active:
            return
        mount = frames.front_lidar_in_base(self.desc, joints.leg_2)
        scan = PlanarScan.from_laser(self.desc, reading.ranges, reading.angle_min, reading.angle_increment,
                                     mount, (float(x[0]), float(x[1]), float(x[2])))
        finding = find_port(scan, self.spec) if m.wants_port() else None
        axis = m.fusion.axis
        tunnel = observe_tunnel(scan, axis, self.spec) if axis is not None and m.wants_tunnel() else None
        m.on_scan(now, scan, finding, tunnel)
