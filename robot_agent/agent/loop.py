"""The robot agent's control loop: servos in, supervisor and controller, servos out, telemetry.

One tick (100 Hz by default, ``control.rate_hz``):

1. read every servo; on the simulated robot, move the body with what was read;
2. update wheel odometry; pick the pose source the operator selected;
3. apply the commands that arrived since the last tick, at most ``COMMANDS_PER_TICK`` of them
   (each gets an outcome on ``status``);
4. supervisor tick (static-only reconfiguration, watchdog, e-stop), then the feedback law and
   actuator-limit scaling (robot_agent.control);
5. write the servo goals;
6. sample the sensors and publish whatever is due (rates from the wire key table).

Commands arrive in Zenoh's threads and wait in bounded mailboxes (robot_agent.agent.inbox); only
the loop thread touches the state. The exception is the software e-stop: it latches in the
arriving thread, which writes zero wheel goals itself, so a stop never waits for the loop. If a
tick raises, the e-stop latches with the fault and telemetry goes on.

The software e-stop is a fast, latched, always-obeyed command; it is not the safety function.
The robot's safety function is the hardware stop (a power cut behind a physical button), and the
servos' own Bus Watchdog stops the wheels if the agent goes silent.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_agent.agent.clock import Clock, SimClock
from robot_agent.agent.inbox import Arrival, EstopLatch, LocalMailbox, TokenBucket, clip
from robot_agent.agent.odometry import WheelOdometry
from robot_agent.agent.simulated import LEGS, WHEELS, SimulatedMirrax
from robot_agent.control.feedback import FeedbackController
from robot_agent.control.goal import GoalTracker
from robot_agent.control.scan import PanSweep
from robot_agent.control.step import control_step
from robot_agent.control.supervisor import Mode, Supervisor
from robot_agent.control.trajectory import TrajectoryConfig, TrajectoryError
from robot_agent.description import RobotDescription
from robot_agent.model import frames, geometry
from robot_agent.model.controllability import gsi_by_set
from robot_agent.model.kinematics import KinematicParams
from robot_agent.model.urdf import build_urdf
from robot_agent.servos.bus import GoalError, ServoBus, ServoState
from robot_agent.wire import messages as m
from robot_agent.wire.keys import TOPICS
from robot_agent.wire.session import Bus, Mailbox, Received, decode_sample
from robot_agent.wire.status import ServoReport, StatusReport

log = logging.getLogger("mirrax.agent")

POSE_SOURCES = ("ground_truth", "odometry")
# Commands in the order a tick applies them. estop and cmd_mode (which can release a stop) are
# received by callback, to stamp each with the e-stop generation it arrived in; the rest wait in
# Zenoh's own rings. cmd_vel keeps only the newest twist: older ones are dropped, not refused.
COMMAND_TOPICS = ("estop", "cmd_mode", "cmd_vel", "cmd_legs", "cmd_arm", "cmd_scan", "cmd_goal")
CALLBACK_TOPICS = ("estop", "cmd_mode")
MAILBOX_CAPACITY = {"cmd_vel": 1}
DEFAULT_MAILBOX_CAPACITY = 8
COMMANDS_PER_TICK = 8
# Statuses published at once (on a refusal or a fault), at most this many a second; the rest
# wait for the periodic status, and identical refusals are counted (outcome_repeats).
IMMEDIATE_STATUS_PER_S = 20.0
JOINT_NAMES = (*WHEELS, *LEGS, "arm_lift", "pan", "tilt")
# A leg setpoint may lead the measured angle by this much (rad): no wind-up against a stall.
LEG_SETPOINT_LEAD = 0.1
# A fault event (collision, refused goals) stays in status faults this long (s).
FAULT_SHOWN_S = 5.0
# Status geometry (GSI, footprint, margin) is recomputed when a leg moved this much (rad).
GEOMETRY_REFRESH = math.radians(0.5)


@dataclass(frozen=True, slots=True)
class Outcome:
    command: str
    text: str  # "accepted" or "refused: ..."

    @property
    def refused(self) -> bool:
        return self.text != "accepted"


class _Due:
    """A periodic schedule in loop time."""

    def __init__(self, rate_hz: float, start: float) -> None:
        self.period = 1.0 / rate_hz
        self.next = start

    def __call__(self, now: float) -> bool:
        if now + 1e-9 < self.next:
            return False
        # Skip missed slots instead of bursting to catch up.
        self.next = max(self.next + self.period, now + self.period * 0.5)
        return True


class Agent:
    """The agent for one robot. ``sim`` is the simulated robot (None on hardware)."""

    def __init__(
        self,
        desc: RobotDescription,
        servos: ServoBus,
        clock: Clock,
        *,
        wire: Bus | None = None,
        sim: SimulatedMirrax | None = None,
        pose_source: str | None = None,
        start: np.ndarray | None = None,
        rate_hz: float | None = None,
    ) -> None:
        self.desc = desc
        self.servos = servos
        self.clock = clock
        self.wire = wire
        self.sim = sim
        self.rate_hz = rate_hz or desc.control.rate_hz
        self.period = 1.0 / self.rate_hz
        self.kp = KinematicParams.from_description(desc)
        self.supervisor = Supervisor.from_description(desc)
        self.controller = FeedbackController.from_description(desc)
        self.trajectory_config = TrajectoryConfig.from_description(desc)
        self.pose_source = pose_source or ("ground_truth" if sim is not None else "odometry")
        if self.pose_source not in POSE_SOURCES:
            raise ValueError(f"pose source must be one of {POSE_SOURCES}, got {self.pose_source!r}")
        if self.pose_source == "ground_truth" and sim is None:
            raise ValueError("ground truth is only available on the simulated robot; use odometry")
        x0 = np.array(start if start is not None else (sim.start if sim is not None else np.zeros(5)), dtype=float)
        self.odometry = WheelOdometry(self.kp, x0)
        self.x = x0.copy()
        self.states: dict[str, ServoState] = {}
        self.leg_setpoint = x0[3:].copy()
        self.arm = (self.sim.arm_lift.position if sim else 0.0, 0.0, 0.0)
        self.pan_tilt_goal = (0.0, 0.0)
        self.tracker: GoalTracker | None = None
        self.sweep: PanSweep | None = None
        self.latch = EstopLatch()
        self._seen_generation = 0  # the latch generation the supervisor has acted on
        # Serialises servo goal writes between the loop and an e-stop arriving in Zenoh's thread.
        self._actuation = threading.Lock()
        self._local = {t: LocalMailbox(MAILBOX_CAPACITY.get(t, DEFAULT_MAILBOX_CAPACITY)) for t in COMMAND_TOPICS}
        self._remote: dict[str, Mailbox] = {}
        self.outcome = Outcome("", "")
        self.outcome_seq = 0
        self.outcome_repeats = 0
        self._failing: str | None = None  # the tick's exception while it keeps raising
        self.faults: list[tuple[float, str]] = []  # (time, text) of recent fault events
        self._collision: list[str] = []
        self._clamped: tuple[str, ...] = ()
        self._status_now = False
        self._status_urgent = False
        self._last_tick: float | None = None
        self._tick_times: deque[float] = deque(maxlen=int(self.rate_hz) + 1)
        self._lateness: deque[float] = deque(maxlen=1000)
        self._geometry_legs = (math.inf, math.inf)
        self._geometry = (0.0, 0.0, 0.0)
        self._wheel_angles = np.zeros(4)
        now = clock.now()
        # State and status at the wire table's rates; each sensor at its own (the description's).
        sensors = desc.sensors
        rates = {
            "odom": TOPICS["odom"].rate_hz,
            "status": TOPICS["status"].rate_hz,
            "scan_front": sensors.lidar_front.rate_hz,
            "scan_top": sensors.lidar_top.rate_hz,
            "gamma": sensors.gamma.rate_hz,
        }
        self._due = {name: _Due(hz, now) for name, hz in rates.items()}
        self._replies = TokenBucket(IMMEDIATE_STATUS_PER_S, now)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subscriptions: list[Any] = []
        self.urdf = build_urdf(desc)
        self.ticks = 0

    # -- wiring ---------------------------------------------------------------------------------

    def connect(self) -> None:
        """Declare the latched description and subscribe to every command key."""
        if self.wire is None:
            return
        self.wire.declare_latched("robot_description", m.string_msg(self.urdf))
        # rosbags builds a type's decoder on first use (milliseconds): not on the first stop
        decode_sample(TOPICS["estop"], m.encode(m.bool_msg(True)), None)
        for topic in COMMAND_TOPICS:
            if topic in CALLBACK_TOPICS:
                sub = self.wire.subscribe_raw(topic, lambda raw, enc, topic=topic: self._arrived(topic, raw, enc))
            else:
                sub = self.wire.mailbox(topic, MAILBOX_CAPACITY.get(topic, DEFAULT_MAILBOX_CAPACITY))
                self._remote[topic] = sub
            self._subscriptions.append(sub)

    def submit(self, topic: str, msg: Any) -> None:
        """Deliver a command as if it had arrived over Zenoh (for in-process callers and tests)."""
        if topic == "estop":
            self._on_estop(msg, None)
        else:
            self._local[topic].put(Arrival(msg, None, self.latch.generation))

    def _arrived(self, topic: str, raw: bytes, encoding: Any) -> None:
        """A callback topic's payload, in Zenoh's thread: kept cheap (a flood runs through here)."""
        t = TOPICS[topic]
        try:
            msg, error = decode_sample(t, raw, encoding), None
        except Exception as exc:  # noqa: BLE001 - reported as the command's outcome
            msg, error = None, exc
        if topic == "estop":
            self._on_estop(msg, error)
        else:
            self._local[topic].put(Arrival(msg, error, self.latch.generation))

    def _on_estop(self, msg: Any, error: Exception | None) -> None:
        """An estop payload, in the arriving thread: true or unreadable latches the stop now;
        false is a release request, which the loop decides."""
        if error is None and not msg.data:
            self._local["estop"].put(Arrival(msg, None, self.latch.generation))
            return
        reason = "estop" if error is None else f"unreadable estop payload ({clip(str(error), 120)}) taken as a stop"
        if self.latch.latch(reason):
            self._stop_now()

    def _stop_now(self) -> None:
        """Zero the wheels and hold the legs and the pan unit where they were last read, from
        whatever thread latched the stop; the loop's next write keeps them there."""
        goals = {name: s.position for name, s in self.states.items() if math.isfinite(s.position)}
        goals.update({w: 0.0 for w in WHEELS})
        with self._actuation:
            try:
                self.servos.write_goals(goals)
            except Exception:  # noqa: BLE001 - the loop writes the stop again on its next tick
                log.exception("e-stop: immediate servo write failed")

    # -- running ----------------------------------------------------------------------------------

    def start(self) -> None:
        """Run the loop in a background thread until :meth:`stop`."""
        self.connect()
        self._thread = threading.Thread(target=self.run, name="mirrax-agent-loop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._safe_stop()
        for sub in self._subscriptions:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing down; the session may already be gone
                pass
        self._subscriptions.clear()

    def run(self) -> None:
        """The loop, paced by the clock (wall time, or simulated time at its scale)."""
        next_t = self.clock.now()
        while not self._stop.is_set():
            now = self.clock.now()
            self._lateness.append(max(0.0, now - next_t))
            self.tick(now)
            next_t += self.period
            if next_t < self.clock.now() - self.period:
                next_t = self.clock.now()  # fell behind by more than a period: do not burst
            self.clock.sleep_until(next_t, self._stop)

    def run_for(self, seconds: float) -> None:
        """Step a simulated clock through ``seconds`` of ticks, in this thread (tests, batch)."""
        if not isinstance(self.clock, SimClock):
            raise TypeError("run_for needs a SimClock")
        end = self.clock.now() + seconds
        while self.clock.now() < end - 1e-9:
            self.tick(self.clock.now())
            self.clock.advance_to(self.clock.now() + self.period)

    def _power_on(self) -> None:
        states = self.servos.read_all()
        self.leg_setpoint = np.array([states[leg].position for leg in LEGS])
        self.pan_tilt_goal = (states["pan"].position, states["tilt"].position)
        goals = {w: 0.0 for w in WHEELS}
        goals.update({"leg_1": self.leg_setpoint[0], "leg_2": self.leg_setpoint[1]})
        goals.update({"pan": self.pan_tilt_goal[0], "tilt": self.pan_tilt_goal[1]})
        self.servos.write_goals(goals)
        result = self.servos.set_torque(True)
        for joint, why in result.refused.items():
            self._note_fault(f"{joint}: torque refused: {why}")

    def _safe_stop(self) -> None:
        try:
            self.servos.write_goals({w: 0.0 for w in WHEELS})
        except Exception:  # noqa: BLE001 - best effort on the way down
            log.exception("could not stop the wheels")

    # -- the tick -----------------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        """One tick. It does not raise: if the control part fails, the e-stop latches with the
        fault in status, and the telemetry part runs all the same."""
        dt = self.period if self._last_tick is None else max(now - self._last_tick, 0.0)
        self._last_tick = now
        self._tick_times.append(now)
        self.ticks += 1
        try:
            mode = self._control(now, dt)
            self._failing = None
        except Exception as exc:  # noqa: BLE001 - the robot must not run on with a dead loop
            mode = self._control_failed(exc)
        try:
            self._publish(now, mode)
        except Exception:  # noqa: BLE001 - telemetry trouble must not stop control
            log.exception("telemetry failed this tick")

    def _control_failed(self, exc: Exception) -> Mode:
        text = f"agent fault: control tick raised {type(exc).__name__}: {clip(str(exc), 200)}; e-stop latched, reset to release"
        if text != self._failing:  # log a fault once while it repeats, not at 100 Hz
            log.exception("control tick failed; e-stop latched")
            self._note_fault(text)
            self._failing = text
        if self.latch.latch(text):
            self._stop_now()
        self.supervisor.estop()
        self.tracker = None
        self.sweep = None
        return Mode.ESTOP

    def _control(self, now: float, dt: float) -> Mode:
        """Servos in, commands, supervisor and controller, servos out; returns the mode."""
        if self.ticks == 1:
            # Torque on once the loop is about to command: goals start at zero rate and the
            # legs' present angles (leg_setpoint), so nothing jumps.
            self._power_on()

        # 1. servos in; the simulated body moves with what was measured
        self.states = self.servos.read_all()
        wheel_rates = np.array([self.states[w].velocity for w in WHEELS])
        legs = np.array([self.states[leg].position for leg in LEGS])
        leg_rates = np.array([self.states[leg].velocity for leg in LEGS])
        self._wheel_angles = np.array([self.states[w].position for w in WHEELS])
        for event in self.servos.take_events():
            # The servos stopped by themselves (this loop was silent too long): do not drive on
            # from a command that old; the operator's next one starts again.
            self._note_fault(event)
            self._cancel_goal(now)
        if self.sim is not None and dt > 0:
            hit = self.sim.step(dt, self.states)
            if hit and hit != self._collision:
                self._note_fault(f"collision with {', '.join(hit)}: motion stopped")
                self.tracker = None
            self._collision = hit
        lift = self.sim.arm_lift.position if self.sim is not None else 0.0
        self.arm = (lift, self.states["pan"].position, self.states["tilt"].position)

        # 2. pose
        if dt > 0:
            self.odometry.update(dt, wheel_rates, legs, leg_rates)
        self.x = self.sim.ground_truth if self.pose_source == "ground_truth" and self.sim else self.odometry.x.copy()

        # 3. commands: a stop latched in another thread first, then a bounded number of the rest
        self._sync_estop()
        budget = COMMANDS_PER_TICK
        for topic in COMMAND_TOPICS:
            for source in (self._local[topic], self._remote.get(topic)):
                if source is None or budget <= 0:
                    continue
                for item in source.take(budget):
                    budget -= 1
                    # Zenoh's rings carry no release commands: their e-stop generation is moot.
                    generation = item.generation if isinstance(item, Arrival) else self.latch.generation
                    self._handle(now, topic, item, generation)
                    self._sync_estop()

        # 4. supervisor and control
        x_d = xdot_d = None
        if self.tracker is not None:
            x_d, xdot_d = self.tracker.reference(now)
            c, s = math.cos(self.x[2]), math.sin(self.x[2])
            twist = (c * xdot_d[0] + s * xdot_d[1], -s * xdot_d[0] + c * xdot_d[1], xdot_d[2])
            d = self.supervisor.command_twist(now, *twist)
            if not d.accepted:
                self._set_outcome("cmd_goal", f"{d.reason} (goal abandoned)")
                self.tracker = None
        if self.sweep is not None:
            self.supervisor.command_arm(now, pan=self.sweep.target(now))
            if self.sweep.done(now):
                self.sweep = None
        out = self.supervisor.tick(now, tuple(wheel_rates), tuple(legs), self.arm)
        if out.watchdog_fired:
            self._status_now = True
        if out.stop:
            cmd = self.controller.stopped()
            self.tracker = None
            self.sweep = None
        elif self.tracker is not None and x_d is not None:
            x_d[3:] = out.leg_targets
            cmd = self.controller.tick(self.x, x_d, xdot_d)
            if self.tracker.done(now, self.x):
                self.tracker = None
                self.supervisor.command_twist(now, 0.0, 0.0, 0.0)
        else:
            cmd = control_step(self.controller, out, self.x)

        # 5. servos out
        u = cmd.u
        if out.stop:
            self.leg_setpoint = legs.copy()
        else:
            self.leg_setpoint = np.clip(
                self.leg_setpoint + np.asarray(u[4:6]) * dt, legs - LEG_SETPOINT_LEAD, legs + LEG_SETPOINT_LEAD
            )
        if out.arm_targets is not None and not out.stop:
            lift_goal, pan_goal, tilt_goal = out.arm_targets
            if self.sim is not None:
                self.sim.arm_lift.set_goal(lift_goal)
            self.pan_tilt_goal = (pan_goal, tilt_goal)
        elif out.stop:
            self.pan_tilt_goal = (self.arm[1], self.arm[2])
            if self.sim is not None:
                self.sim.arm_lift.set_goal(self.arm[0])
        goals = {w: float(u[i]) for i, w in enumerate(WHEELS)}
        goals.update({"leg_1": float(self.leg_setpoint[0]), "leg_2": float(self.leg_setpoint[1])})
        goals.update({"pan": self.pan_tilt_goal[0], "tilt": self.pan_tilt_goal[1]})
        with self._actuation:
            if self.latch.latched:  # latched in another thread during this tick: it holds
                goals.update({w: 0.0 for w in WHEELS})
                goals.update({"leg_1": float(legs[0]), "leg_2": float(legs[1])})
            try:
                result = self.servos.write_goals(goals)
            except GoalError as exc:
                result = None
                self._safe_stop()
                self._note_fault(f"servo goals refused: {exc}")
        if result is not None:
            clamped = tuple(c.joint for c in result.clamped)
            if clamped != self._clamped:  # report a clamp when it starts, not at 100 Hz
                self._clamped = clamped
                if clamped:
                    self._note_fault("servo goals clamped: " + "; ".join(result.reports))
        return out.mode

    # -- commands ---------------------------------------------------------------------------------

    def _sync_estop(self) -> None:
        """Act on stops latched in other threads since the loop last looked."""
        generation = self.latch.generation
        if generation == self._seen_generation:
            return
        self._seen_generation = generation
        if not self.latch.latched:
            return
        if not self.supervisor.estop_latched:
            self._status_urgent = True  # the operator sees the stop now, whatever else is queued
        self.supervisor.estop()
        self.tracker = None
        self.sweep = None
        reason = self.latch.reason
        if reason != "estop" and not reason.startswith("agent fault"):
            self._note_fault(f"e-stop latched: {reason}")
        self._set_outcome("estop", "accepted")

    def _release(self, generation: int) -> str:
        """A release of the e-stop that arrived at ``generation``. With nothing latched it
        changes nothing (it must not cut short a reconfiguration under way)."""
        if not self.latch.latched:
            return "accepted"
        if not self.latch.release(generation):
            return "refused: an e-stop arrived after this release; send the release again"
        self._seen_generation = self.latch.generation
        return self.supervisor.reset().reason

    def _handle(self, now: float, topic: str, item: Received, generation: int) -> None:
        if item.error is not None:
            self._set_outcome(topic, f"refused: malformed payload: {item.error}")
            return
        try:
            text = self._apply(now, topic, item.msg, generation)
        except Exception as exc:  # noqa: BLE001 - a bad command must never stop the loop
            log.exception("%s: command failed", topic)
            text = f"refused: {topic} could not be applied: {exc}"
        self._set_outcome(topic, text)

    def _apply(self, now: float, topic: str, msg: Any, generation: int) -> str:
        sup = self.supervisor
        if topic == "cmd_vel":
            vx, vy, wz = m.twist_to_tuple(msg)
            decision = sup.command_twist(now, vx, vy, wz)
            if self.tracker is not None:
                # any twist, zero included, is the operator taking over from go-to-goal
                self._cancel_goal(now)
                if not decision.accepted:
                    return f"{decision.reason} (goal cancelled)"
            return decision.reason
        if topic == "cmd_legs":
            given = m.joint_positions(msg)
            unknown = sorted(set(given) - set(LEGS))
            if unknown:
                return f"refused: cmd_legs names {', '.join(unknown)}; only leg_1 and leg_2"
            if not given:
                return "refused: cmd_legs gives no leg_1 or leg_2 position"
            current = self._leg_targets()
            return sup.command_legs(now, given.get("leg_1", current[0]), given.get("leg_2", current[1])).reason
        if topic == "cmd_arm":
            given = m.joint_positions(msg)
            unknown = sorted(set(given) - {"arm_lift", "pan", "tilt"})
            if unknown:
                return f"refused: cmd_arm names {', '.join(unknown)}; only arm_lift, pan and tilt"
            if not given:
                return "refused: cmd_arm gives no arm_lift, pan or tilt position"
            if "arm_lift" in given and self.sim is None:
                return "refused: the arm lift actuator is not connected on this robot"
            return sup.command_arm(now, **given).reason
        if topic == "estop":  # only releases come here: stops latch on arrival
            return self._release(generation)
        if topic == "cmd_mode":
            return self._apply_mode(now, msg, generation)
        if topic == "cmd_scan":
            return self._start_sweep(now, msg)
        if topic == "cmd_goal":
            return self._start_goal(now, msg)
        return f"refused: unknown command topic {topic}"

    def _cancel_goal(self, now: float) -> None:
        """End a go-to-goal and a sweep; the base stops (twist zero)."""
        self.tracker = None
        self.sweep = None
        self.supervisor.command_twist(now, 0.0, 0.0, 0.0)

    def _apply_mode(self, now: float, msg: Any, generation: int) -> str:
        notes = []
        if msg.cancel:
            had = self.tracker is not None or self.sweep is not None
            self._cancel_goal(now)
            notes.append("goal cancelled" if had else "nothing to cancel")
        if msg.pose_source:
            if msg.pose_source not in POSE_SOURCES:
                return f"refused: pose source {msg.pose_source!r} is not one of {', '.join(POSE_SOURCES)}"
            if msg.pose_source == "ground_truth" and self.sim is None:
                return "refused: ground truth exists only on the simulated robot"
            if msg.pose_source == "odometry" and self.pose_source != "odometry" and self.sim is not None:
                # Hand over without a jump: odometry continues from where the truth was.
                self.odometry.x = self.sim.ground_truth
            self.pose_source = msg.pose_source
            notes.append(f"pose source {msg.pose_source}")
        if msg.port_transit in (0, 1):
            self.supervisor.set_port_transit(bool(msg.port_transit))
            notes.append(f"port transit {'on' if msg.port_transit else 'off'}")
        if msg.reset:
            text = self._release(generation)
            if text != "accepted":
                return text
            notes.append("e-stop released")
        return "accepted" if notes else "refused: cmd_mode changes nothing"

    def _start_sweep(self, now: float, msg: Any) -> str:
        lo, hi = (math.radians(v) for v in (self.desc.limits.pan_deg.lo, self.desc.limits.pan_deg.hi))
        for name, v in (("pan_from", msg.pan_from_rad), ("pan_to", msg.pan_to_rad)):
            if not (math.isfinite(v) and lo <= v <= hi):
                return f"refused: scan {name} {v:.3f} rad is outside the pan range [{lo:.3f}, {hi:.3f}] rad"
        rate_max = math.radians(self.desc.limits.pan_tilt_rate_deg)
        if not (math.isfinite(msg.rate_rad_s) and 0 < msg.rate_rad_s <= rate_max):
            return f"refused: scan rate {msg.rate_rad_s:.3f} rad/s must be in (0, {rate_max:.3f}] rad/s"
        d = self.supervisor.command_arm(now, pan=msg.pan_from_rad)
        if not d.accepted:
            return d.reason
        self.sweep = PanSweep(now, self.arm[1], msg.pan_from_rad, msg.pan_to_rad, msg.rate_rad_s)
        return "accepted"

    def _start_goal(self, now: float, msg: Any) -> str:
        if msg.header.frame_id not in ("", "odom"):
            return f"refused: goal frame {msg.header.frame_id!r}; goals are in odom"
        gx, gy, theta = m.pose_stamped_to_xy_yaw(msg)
        if not all(math.isfinite(v) for v in (gx, gy, theta)):
            return "refused: goal pose is not finite"
        reach = self.desc.control.goal_reach_m
        if not math.hypot(gx - self.x[0], gy - self.x[1]) <= reach:  # an overflow to inf is refused too
            return f"refused: goal ({gx:.4g}, {gy:.4g}) m is farther than the {reach:g} m a goal may be from the robot"
        if self.supervisor.mode in (Mode.ESTOP, Mode.RECONFIGURING):
            return f"refused: cannot drive while {self.supervisor.mode.value}"
        try:
            self.tracker = GoalTracker.plan(self.trajectory_config, now, self.x, (gx, gy, theta))
        except TrajectoryError as exc:
            return f"refused: no feasible path to the goal: {exc}"
        return "accepted"

    def _leg_targets(self) -> tuple[float, float]:
        return (float(self.leg_setpoint[0]), float(self.leg_setpoint[1]))

    def _set_outcome(self, command: str, text: str) -> None:
        outcome = Outcome(command, clip(text))
        repeat = outcome == self.outcome
        self.outcome = outcome
        self.outcome_seq += 1
        self.outcome_repeats = self.outcome_repeats + 1 if repeat else 0
        if not outcome.refused or repeat:
            return  # a repeat is counted in outcome_repeats, not sent again
        # At once, before a later command in this tick overwrites the outcome (SPEC 7), unless
        # refusals come faster than IMMEDIATE_STATUS_PER_S: then the next status carries it.
        now = self.clock.now()
        if self.wire is not None and self._replies.take(now):
            log.info("%s %s", command, outcome.text)
            self.wire.publish("status", self.status_message(now, self.supervisor.mode))
        else:
            self._status_now = True

    def _note_fault(self, text: str) -> None:
        log.warning(text)
        self.faults.append((self.clock.now(), text))
        del self.faults[:-20]
        self._status_now = True

    # -- telemetry --------------------------------------------------------------------------------

    @property
    def joints(self) -> frames.JointPositions:
        return frames.JointPositions(self.x[3], self.x[4], *self.arm)

    def _publish(self, now: float, mode: Mode) -> None:
        due = {name: d(now) for name, d in self._due.items()}
        status_due = due["status"] or self._status_urgent or (self._status_now and self._replies.take(now))
        if self.wire is None:
            if status_due:
                self._status_now = self._status_urgent = False
            return
        j = self.joints
        if due["odom"]:
            self._publish_state(now, j)
        if self.sim is not None:
            if due["scan_front"]:
                self._publish_scan(now, "scan_front", "lidar_front", self.sim.lidar_front, self.sim.scan_front(j))
            if due["scan_top"]:
                self._publish_scan(now, "scan_top", "lidar_top", self.sim.lidar_top, self.sim.scan_top(j))
            if due["gamma"]:
                self._publish_gamma(now, j)
        if status_due:
            self._status_now = self._status_urgent = False
            self.wire.publish("status", self.status_message(now, mode))

    def _publish_state(self, now: float, j: frames.JointPositions) -> None:
        x = self.x
        vx, vy, wz = self.odometry.body_twist()
        self.wire.publish("odom", m.odometry(now, x[0], x[1], x[2], vx, vy, wz))
        positions = [*self._wheel_angles, x[3], x[4], *self.arm]
        velocities = [self.states[n].velocity if n in self.states else 0.0 for n in JOINT_NAMES]
        if self.sim is not None:
            velocities[6] = self.sim.arm_lift.velocity
        self.wire.publish("joint_states", m.joint_state(JOINT_NAMES, positions, velocities, stamp_s=now))
        tfs = [m.transform_stamped(now, "odom", "base_link", (x[0], x[1], self.desc.geometry.wheel_radius), m.quaternion_from_yaw(x[2]))]
        for name, t in frames.sensor_frames_in_base(self.desc, j).items():
            q = frames.quaternion_xyzw(t[:3, :3])
            tfs.append(m.transform_stamped(now, "base_link", name, tuple(t[:3, 3]), m.quaternion(*q)))
        self.wire.publish("tf", m.tf_message(tfs))

    def _publish_scan(self, now: float, topic: str, frame: str, model: Any, ranges: np.ndarray) -> None:
        self.wire.publish(
            topic,
            m.laser_scan(now, frame, model.angle_min, model.angle_increment, ranges, model.range_min,
                         model.range_max, scan_time=model.scan_time),
        )

    def _publish_gamma(self, now: float, j: frames.JointPositions) -> None:
        spec = self.desc.sensors.gamma
        reading = self.sim.gamma_reading(j, 1.0 / spec.rate_hz, now)
        # Placed with the published pose (the map's frame), not the hidden truth.
        t = frames.base_in_odom(self.desc, *self.x[:3]) @ frames.gamma_in_base(self.desc, *self.arm)
        q = frames.quaternion_xyzw(t[:3, :3])
        rate = reading.counts / reading.live_time_s if reading.live_time_s > 0 else 0.0
        self.wire.publish(
            "gamma",
            m.gamma_counts(now, reading.counts, reading.interval_s, reading.live_time_s, rate,
                           m.pose(*t[:3, 3], orientation=m.quaternion(*q)), spec.collimator_fwhm_deg),
        )

    def _geometry_figures(self) -> tuple[float, float, float]:
        legs = (float(self.x[3]), float(self.x[4]))
        if max(abs(legs[0] - self._geometry_legs[0]), abs(legs[1] - self._geometry_legs[1])) > GEOMETRY_REFRESH:
            self._geometry_legs = legs
            self._geometry = (
                gsi_by_set(self.kp, *legs)["1234"],
                geometry.balance(self.desc, *legs).support_margin,
                geometry.footprint_width(self.desc, *legs),
            )
        return self._geometry

    def loop_figures(self) -> tuple[float, float]:
        """Achieved loop rate over the last second (Hz) and p99 lateness of tick starts (ms)."""
        times = self._tick_times
        hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
        late = sorted(self._lateness)
        p99 = late[int(0.99 * (len(late) - 1))] * 1e3 if late else 0.0
        return hz, p99

    def status_message(self, now: float, mode: Mode) -> Any:
        health = self.servos.health()
        faults = list(health.faults) + [text for t, text in self.faults if now - t <= FAULT_SHOWN_S]
        if self._collision:
            faults.append(f"in contact with {', '.join(self._collision)}")
        volts = [s.voltage for s in self.states.values() if s.fresh and s.voltage > 0]
        gsi, margin, width = self._geometry_figures()
        hz, jitter = self.loop_figures()
        servos = tuple(
            ServoReport(s.name, s.id, s.position, s.velocity, s.current, s.voltage, s.temperature,
                        int(s.hardware_error), s.torque, "" if s.fault.value == "ok" else s.fault.value)
            for s in self.states.values()
        )
        return StatusReport(
            now, mode.value, estop=self.supervisor.estop_latched, port_transit=self.supervisor.port_transit,
            pose_source=self.pose_source, faults=tuple(faults), battery_v=float(np.mean(volts)) if volts else 0.0,
            gsi=gsi, support_margin_m=margin, footprint_width_m=width, last_command=self.outcome.command,
            last_outcome=self.outcome.text, outcome_seq=self.outcome_seq, outcome_repeats=self.outcome_repeats,
            servos=servos, loop_hz=hz, loop_jitter_ms=jitter,
        ).to_msg()

