"""The simulated MIRRAX in its simulated facility: what stands in for the hardware.

:attr:`SimulatedMirrax.robot` is every part the agent drives and reads, behind the same
interfaces as the real robot's (robot_agent.agent.robot): a
:class:`~robot_agent.servos.sim.SimServoBus` on the agent's clock (or any other bus, e.g. the real
driver on the bus emulator), the arm lift, and the two LiDARs and the gamma detector as sensors.
Only the simulator has the other two: the ground truth, and the physics step the loop calls after
each bus read, which moves the body with the measured rates (slip and 3D collisions included). The
sensors sample the world from the true pose, as real ones would; odom is the simulator's world
frame, z up, m and rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from robot_agent.agent.clock import Periodic
from robot_agent.agent.robot import LEGS, WHEELS, Robot
from robot_agent.description import RobotDescription
from robot_agent.model import frames
from robot_agent.model.detector import GammaReading
from robot_agent.sensors import DETECTOR_BORESIGHT, DETECTOR_POSITION, LidarScan, Sensor
from robot_agent.servos.bus import ServoBus, ServoState
from robot_agent.servos.sim import SimServoBus
from robot_agent.sim.body import SimulatedBody, SlipModel, TractionOptions
from robot_agent.sim.clearance import RobotClearance
from robot_agent.sim.gamma import GammaModel
from robot_agent.sim.lidar import LidarModel
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import World


class SimArmLift:
    """The arm's linear actuator: rate-limited travel of the lever to its goal (not a Dynamixel)."""

    def __init__(self, desc: RobotDescription) -> None:
        lim = desc.limits
        self.lo, self.hi = math.radians(lim.arm_lift_deg.lo), math.radians(lim.arm_lift_deg.hi)
        self.rate = math.radians(lim.arm_lift_rate_deg)
        self.position = self.lo
        self.goal = self.lo
        self.velocity = 0.0

    def set_goal(self, elevation: float) -> None:
        self.goal = min(max(elevation, self.lo), self.hi)

    def faults(self) -> tuple[str, ...]:
        return ()

    def stall(self, elevation: float) -> None:
        """The lever met something: it stays at ``elevation`` this step."""
        self.position = elevation
        self.velocity = 0.0

    def step(self, dt: float) -> None:
        err = self.goal - self.position
        move = max(-self.rate * dt, min(self.rate * dt, err))
        self.position += move
        self.velocity = move / dt if dt > 0 else 0.0


class _SampledFromTruth(Sensor):
    """A simulated sensor: when due (its rate, on the loop's clock), one sample of the world from
    the sensor's true pose, the body's truth composed with the sensor frame at ``joints``."""

    def __init__(self, desc: RobotDescription, topic: str, frame: str, body: SimulatedBody,
                 rate_hz: float, start: float) -> None:
        self.desc = desc
        self.topic = topic
        self.frame = frame
        self.body = body
        self.schedule = Periodic(rate_hz, start)

    def true_pose(self, joints: frames.JointPositions) -> np.ndarray:
        """T_world_sensor (4x4)."""
        x = self.body.x
        mount = frames.sensor_frames_in_base(self.desc, joints)[self.frame]
        return frames.base_in_odom(self.desc, x[0], x[1], x[2]) @ mount


class SimulatedLidar(_SampledFromTruth):
    """A planar LiDAR (robot_agent.sim.lidar): one ray cast per scan, at the scan rate."""

    def __init__(self, desc: RobotDescription, topic: str, frame: str, model: LidarModel,
                 body: SimulatedBody, start: float) -> None:
        super().__init__(desc, topic, frame, body, model.spec.rate_hz, start)
        self.model = model

    def poll(self, now: float, joints: frames.JointPositions) -> list[LidarScan]:
        if not self.schedule.due(now):
            return []
        lidar = self.model
        return [LidarScan(now, lidar.scan(self.true_pose(joints)), lidar.angle_min, lidar.angle_increment,
                          lidar.range_min, lidar.range_max, lidar.scan_time)]


class SimulatedGammaDetector(_SampledFromTruth):
    """The collimated detector (robot_agent.sim.gamma): the counts of each interval at its rate."""

    def __init__(self, desc: RobotDescription, model: GammaModel, body: SimulatedBody,
                 rng: np.random.Generator, start: float) -> None:
        super().__init__(desc, "gamma", "gamma", body, model.spec.rate_hz, start)
        self.model = model
        self.rng = rng
        self.interval_s = 1.0 / model.spec.rate_hz

    def poll(self, now: float, joints: frames.JointPositions) -> list[GammaReading]:
        if not self.schedule.due(now):
            return []
        t = self.true_pose(joints)
        counts, live = self.model.sample(t[:3, 3], t[:3, 0], self.interval_s, self.rng)
        return [GammaReading(now, counts, live, self.interval_s, DETECTOR_POSITION, DETECTOR_BORESIGHT)]


class SimulatedMirrax:
    """Servo bus, body, arm lift and sensors of one simulated robot in one world; :attr:`robot`
    holds them for the agent, and :meth:`step` is its physics."""

    def __init__(
        self,
        desc: RobotDescription,
        world: World,
        clock_now: Callable[[], float],
        *,
        slip: SlipModel | None = None,
        seed: int = 0,
        bus: ServoBus | None = None,
        traction: TractionOptions | None = None,
    ) -> None:
        self.desc = desc
        self.world = world
        s = world.start
        start = np.array([s.x, s.y, s.theta, s.legs[0], s.legs[1]])
        # The servos: in process, or any other bus (e.g. the real driver on the bus emulator).
        self.bus = bus or SimServoBus(desc, clock=clock_now, initial={"leg_1": s.legs[0], "leg_2": s.legs[1]})
        self.arm_lift = SimArmLift(desc)
        # 3D: wheels, tubes and the sensor head at the arm's lift against the world's solids.
        self.clearance = RobotClearance(desc, world)
        # traction (opt-in): loads, friction-limited slip and roll, the CoM at the arm's present lift
        self.body = SimulatedBody(desc, start, collides=lambda x: self.clearance.collides(x, self.arm_lift.position),
                                  slip=slip, rng=np.random.default_rng(seed), traction=traction,
                                  arm_lift=lambda: self.arm_lift.position)
        self.raycaster = Raycaster(world)
        rng = np.random.default_rng(seed + 1)  # both LiDARs draw their noise from one stream
        now = clock_now()
        spec = desc.sensors
        front, top = (LidarModel(s, self.raycaster, rng) for s in (spec.lidar_front, spec.lidar_top))
        self.lidar_front = SimulatedLidar(desc, "scan_front", "lidar_front", front, self.body, now)
        self.lidar_top = SimulatedLidar(desc, "scan_top", "lidar_top", top, self.body, now)
        detector = GammaModel(world, self.raycaster, spec.gamma)
        self.gamma = SimulatedGammaDetector(desc, detector, self.body, np.random.default_rng(seed + 2), now)
        self.robot = Robot(self.bus, sensors=(self.lidar_front, self.lidar_top, self.gamma),
                           arm_lift=self.arm_lift, ground_truth=self.body, physics=self)

    def step(self, dt: float, states: Mapping[str, ServoState]) -> list[str]:
        """Move the arm lift and the body by dt with the servos' measured state; returns the solids
        hit (if any). A lever that would lift the head into a solid stalls there."""
        lift = self.arm_lift.position
        self.arm_lift.step(dt)
        stalled: list[str] = []
        if self.arm_lift.position != lift:
            stalled = self.clearance.collides(self.body.x, self.arm_lift.position)
            if stalled and not self.clearance.collides(self.body.x, lift):
                self.arm_lift.stall(lift)
            else:
                stalled = []
        wheels = np.array([states[w].velocity for w in WHEELS])
        legs = np.array([states[leg].position for leg in LEGS])
        leg_rates = np.array([states[leg].velocity for leg in LEGS])
        hit = self.body.step(dt, wheels, legs, leg_rates).collided_with
        return sorted({*hit, *stalled})

    @property
    def ground_truth(self) -> np.ndarray:
        return self.body.pose()
