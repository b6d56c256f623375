"""The simulated MIRRAX in its simulated facility: what stands in for the hardware.

The agent drives it through the same servo-bus interface as the real robot (a
:class:`~robot_agent.servos.sim.SimServoBus` on the agent's clock); after each bus read the loop
calls :meth:`SimulatedMirrax.step`, which moves the body with the measured rates (slip and
collisions included). The sensors sample the world from the true pose, as real ones would.
"""

from __future__ import annotations

import math

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model import frames
from robot_agent.model.detector import GammaReading
from robot_agent.servos.bus import ServoBus, ServoState
from robot_agent.servos.sim import SimServoBus
from robot_agent.sim.body import SimulatedBody, SlipModel
from robot_agent.sim.gamma import GammaModel
from robot_agent.sim.lidar import LidarModel
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import World

WHEELS = ("wheel_1", "wheel_2", "wheel_3", "wheel_4")
LEGS = ("leg_1", "leg_2")


class SimArmLift:
    """The arm's linear actuator: rate-limited travel of the lever to its goal (not a Dynamixel)."""

    def __init__(self, desc: RobotDescription) -> None:
        lim = desc.limits
        self.lo, self.hi = math.radians(lim.arm_lift_deg.lo), math.radians(lim.arm_lift_deg.hi)
        self.rate = math.radians(lim.arm_lift_rate_deg)
        self.position = self.lo
        self.goal = self.lo
        self.velocity = 0.0

    def set_goal(self, value: float) -> None:
        self.goal = min(max(value, self.lo), self.hi)

    def step(self, dt: float) -> None:
        err = self.goal - self.position
        move = max(-self.rate * dt, min(self.rate * dt, err))
        self.position += move
        self.velocity = move / dt if dt > 0 else 0.0


class SimulatedMirrax:
    """Servo bus, body, arm lift and sensors of one simulated robot in one world."""

    def __init__(
        self,
        desc: RobotDescription,
        world: World,
        clock_now,
        *,
        slip: SlipModel | None = None,
        seed: int = 0,
        bus: ServoBus | None = None,
    ) -> None:
        self.desc = desc
        self.world = world
        s = world.start
        start = np.array([s.x, s.y, s.theta, s.legs[0], s.legs[1]])
        # The servos: in process, or any other bus (e.g. the real driver on the bus emulator).
        self.bus = bus or SimServoBus(desc, clock=clock_now, initial={"leg_1": s.legs[0], "leg_2": s.legs[1]})
        self.body = SimulatedBody(desc, start, collides=world.collides, slip=slip, rng=np.random.default_rng(seed))
        self.arm_lift = SimArmLift(desc)
        self.raycaster = Raycaster(world)
        rng = np.random.default_rng(seed + 1)
        self.lidar_front = LidarModel(desc.sensors.lidar_front, self.raycaster, rng)
        self.lidar_top = LidarModel(desc.sensors.lidar_top, self.raycaster, rng)
        self.gamma = GammaModel(world, self.raycaster, desc.sensors.gamma)
        self.rng = np.random.default_rng(seed + 2)

    @property
    def start(self) -> np.ndarray:
        s = self.world.start
        return np.array([s.x, s.y, s.theta, s.legs[0], s.legs[1]])

    def step(self, dt: float, states: dict[str, ServoState]) -> list[str]:
        """Move the body by dt with the servos' measured state; returns the solids hit (if any)."""
        self.arm_lift.step(dt)
        wheels = np.array([states[w].velocity for w in WHEELS])
        legs = np.array([states[leg].position for leg in LEGS])
        leg_rates = np.array([states[leg].velocity for leg in LEGS])
        return self.body.step(dt, wheels, legs, leg_rates).collided_with

    @property
    def ground_truth(self) -> np.ndarray:
        return self.body.x.copy()

    def _in_world(self, local: np.ndarray) -> np.ndarray:
        x = self.body.x
        return frames.base_in_odom(self.desc, x[0], x[1], x[2]) @ local

    def scan_front(self, joints: frames.JointPositions) -> np.ndarray:
        return self.lidar_front.scan(self._in_world(frames.front_lidar_in_base(self.desc, joints.leg_2)))

    def scan_top(self, joints: frames.JointPositions) -> np.ndarray:
        t = frames.top_lidar_in_base(self.desc, joints.arm_lift, joints.pan, joints.tilt)
        return self.lidar_top.scan(self._in_world(t))

    def gamma_reading(self, joints: frames.JointPositions, dt: float, stamp: float) -> GammaReading:
        """Counts over the last dt seconds, with the detector's true pose (world frame)."""
        t = self._in_world(frames.gamma_in_base(self.desc, joints.arm_lift, joints.pan, joints.tilt))
        counts, live = self.gamma.sample(t[:3, 3], t[:3, 0], dt, self.rng)
        return GammaReading(stamp, counts, live, dt, t[:3, 3].copy(), t[:3, 0].copy())
