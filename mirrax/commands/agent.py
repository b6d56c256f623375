"""``mirrax agent``: run the robot agent, on hardware or against the simulated MIRRAX."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from mirrax.commands import CommandError, SignalStop
from robot_agent.wire.messages import POSE_SOURCES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("agent", help="run the robot agent (on the robot, or --sim)")
    p.add_argument("--sim", action="store_true", help="drive the simulated MIRRAX in a simulated facility")
    p.add_argument("--world", type=Path, default=None, metavar="FILE",
                   help="--sim only: world file, folder or name in assets/worlds (default: the sealed cell)")
    p.add_argument("--servos", default=None, metavar="URL",
                   help="servo bus: 'sim' or 'dynamixel:/dev/ttyUSB0[?baud=1000000]' (default: sim with --sim)")
    p.add_argument("--lidar-front", default=None, metavar="URL",
                   help="the front LiDAR over SCIP 2.0: 'scip:/dev/ttyACM0' or 'scip:tcp://HOST:PORT' (with --sim: "
                        "instead of the simulated one, e.g. a `mirrax lidar-emulator --follow`)")
    p.add_argument("--lidar-top", default=None, metavar="URL", help="the top LiDAR over SCIP 2.0, as --lidar-front")
    p.add_argument("--gamma", default=None, metavar="URL",
                   help="the gamma detector's counts from the N42.42 files its own software exports: "
                        "'n42:FOLDER' or 'n42:FILE.n42' (with --sim: instead of the simulated detector)")
    p.add_argument("--arm-lift", default=None, metavar="URL",
                   help="on the robot: the arm lift's Pololu Jrk G2, 'jrk:/dev/ttyACM1[?baud=9600&device=11]' "
                        "(without it arm_lift targets are refused)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control loop rate (default: the description's)")
    p.add_argument("--pose-source", choices=POSE_SOURCES, default=None,
                   help="the pose the robot acts on and publishes (default: scan_matching where the robot has "
                        "a front LiDAR, else odometry; ground_truth only with --sim, for comparisons)")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                   help="--sim only: simulated seconds per wall second (0: as fast as possible)")
    p.add_argument("--slip", type=float, default=0.0, help="--sim only: mean wheel slip fraction, e.g. 0.05")
    p.add_argument("--odometry-noise", type=float, default=0.0, help="--sim only: wheel rate noise, fraction")
    p.add_argument("--seed", type=int, default=0, help="--sim only: random seed of the sensors and slip")
    p.add_argument("--traction", action="store_true",
                   help="--sim only: wheel loads from the CoM, friction-limited slip and roll about the support edge "
                        "(the description's [traction] table)")
    p.add_argument("--counter-mass", type=float, default=0.0, metavar="KG",
                   help="--traction only: counter-mass on each leg's end, kg")
    p.add_argument("--payload", type=float, default=0.0, metavar="KG",
                   help="--traction only: payload on the arm's lever end, kg")
    add_zenoh_arguments(p, listen_default=True)
    p.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after this many seconds")
    p.add_argument("--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"), default="INFO",
                   help="log level on stderr (default INFO)")
    p.set_defaults(func=run)


def add_zenoh_arguments(p: argparse.ArgumentParser, *, listen_default: bool) -> None:
    p.add_argument("--ns", default="mirrax", help="robot namespace: keys are NS/topic (default mirrax)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)" if listen_default
                   else "Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="Zenoh json5 config (TLS, user/password, ACL); our loopback defaults fill what it leaves unset")


def zenoh_options(args: argparse.Namespace, *, agent: bool):
    from robot_agent.wire.session import ZenohOptions

    explicit = {}
    if args.listen is not None:
        explicit["listen"] = args.listen
    if args.connect is not None:
        explicit["connect"] = args.connect
    if args.zenoh_config is not None:
        explicit["config_file"] = args.zenoh_config
    try:
        return ZenohOptions.agent(**explicit) if agent else ZenohOptions.tool(**explicit)
    except ValueError as exc:
        raise CommandError(str(exc).splitlines()[0]) from None


def say_waiting(line: str) -> None:
    """How a tool that waits for the robot says so (stderr: stdout carries the URL)."""
    print(f"mirrax: {line}; Ctrl-C to stop", file=sys.stderr, flush=True)


def open_drivers(args: argparse.Namespace, desc, clock_now) -> dict[str, object]:
    """The sensor drivers the options name (LiDARs over SCIP 2.0, the detector's N42 export), by
    topic; their threads run from here on. A bad URL is a one-line CommandError."""
    from robot_agent.sensors.gamma_n42 import N42GammaSensor
    from robot_agent.sensors.scip.driver import HokuyoLidar

    opened: dict[str, object] = {}
    options = (("--lidar-front", "lidar_front", lambda url: HokuyoLidar.from_url(url, desc, "front", clock_now)),
               ("--lidar-top", "lidar_top", lambda url: HokuyoLidar.from_url(url, desc, "top", clock_now)),
               ("--gamma", "gamma", N42GammaSensor.from_url))
    for flag, name, open_url in options:
        url = getattr(args, name, None)
        if url is None:
            continue
        try:
            driver = open_url(url)
        except ValueError as exc:  # the drivers' URL errors are ValueErrors
            close_sensors(opened.values())
            raise CommandError(f"{flag}: {str(exc).splitlines()[0]}") from None
        opened[driver.topic] = driver
    return opened


def close_sensors(sensors) -> None:
    """Stop the parts that run threads of their own (drivers); simulated ones have none."""
    for sensor in sensors:
        close = getattr(sensor, "close", None)
        if callable(close):
            close()


def open_arm_lift(args: argparse.Namespace, desc):
    """The arm lift's driver the options name (on the robot), or None."""
    from robot_agent.actuators.jrk_g2 import JrkArmLift

    if getattr(args, "arm_lift", None) is None:
        return None
    try:
        return JrkArmLift(args.arm_lift, desc)
    except ValueError as exc:
        raise CommandError(f"--arm-lift: {str(exc).splitlines()[0]}") from None


def build_agent(args: argparse.Namespace, wire=None):
    """The Agent the options ask for (shared with ``mirrax demo``): the simulated robot's parts
    with ``--sim`` (a sensor given by URL replaces its simulated one: the hardware code path),
    else the robot's own: its servo bus and the sensors and arm lift given by URL (without an
    arm lift, arm_lift targets are refused)."""
    import dataclasses

    from robot_agent.agent.clock import SimClock, WallClock
    from robot_agent.agent.loop import Agent
    from robot_agent.agent.robot import Robot
    from robot_agent.description import DescriptionError, load_description
    from robot_agent.servos.bus import ServoError, open_bus

    try:
        desc = load_description(args.description)
    except DescriptionError as exc:
        raise CommandError(str(exc)) from None
    if not args.sim and args.servos in (None, "sim"):
        raise CommandError("on hardware give --servos dynamixel:/dev/ttyUSB0 (or run the simulated robot with --sim)")
    if args.time_scale < 0:
        raise CommandError(f"--time-scale must be >= 0, got {args.time_scale}")
    try:
        if args.sim:  # the simulator (Open3D and all) is imported only for the simulated robot
            from robot_agent.agent.simulated import SimulatedMirrax
            from robot_agent.sim.body import SlipModel, TractionOptions
            from robot_agent.sim.world import load_world  # its WorldError is a ValueError

            # At real speed the wall clock paces the loop (late ticks are skipped, not slowed);
            # other scales run simulated time.
            clock = WallClock() if args.time_scale == 1.0 else SimClock(start=time.time(), time_scale=args.time_scale)
            if getattr(args, "arm_lift", None) is not None:
                raise CommandError("--arm-lift drives the robot's own lift; the simulated robot has its own")
            if args.time_scale != 1.0 and any(getattr(args, k, None) for k in ("lidar_front", "lidar_top", "gamma")):
                raise CommandError("a sensor by URL streams in real time: it needs --time-scale 1")
            traction = None
            if getattr(args, "traction", False):
                traction = TractionOptions.from_description(desc, payload_kg=args.payload,
                                                            counter_mass_kg=args.counter_mass)
            elif getattr(args, "counter_mass", 0.0) or getattr(args, "payload", 0.0):
                raise CommandError("--counter-mass and --payload need --traction")
            world = load_world(args.world, desc)
            bus = None if args.servos in (None, "sim") else open_bus(args.servos, desc)
            sim = SimulatedMirrax(desc, world, clock.now, slip=SlipModel(args.slip, args.odometry_noise),
                                  seed=args.seed, bus=bus, traction=traction)
            drivers = open_drivers(args, desc, clock.now)
            robot = dataclasses.replace(sim.robot, sensors=tuple(drivers.pop(s.topic, s) for s in sim.robot.sensors))
            return Agent(desc, robot, clock, wire=wire, pose_source=args.pose_source, rate_hz=args.rate)
        clock = WallClock()
        robot = Robot(open_bus(args.servos, desc), sensors=tuple(open_drivers(args, desc, clock.now).values()),
                      arm_lift=open_arm_lift(args, desc))
        return Agent(desc, robot, clock, wire=wire, pose_source=args.pose_source or "odometry", rate_hz=args.rate)
    except (ServoError, ValueError) as exc:
        raise CommandError(str(exc).splitlines()[0]) from None


def run(args: argparse.Namespace) -> int:
    from robot_agent.wire.session import Bus, SessionError, effective_endpoints

    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    options = zenoh_options(args, agent=True)
    try:
        wire = Bus.open(options, args.ns)
    except (SessionError, ValueError) as exc:
        raise CommandError(str(exc).splitlines()[0]) from None
    agent = build_agent(args, wire)
    stop = SignalStop().install()
    agent.start()
    listen, connect = effective_endpoints(options)  # a --zenoh-config file's, where it sets them
    where = ", ".join(listen or connect)
    robot = "simulated robot" if args.sim else agent.servos.url
    print(f"mirrax agent: {robot} on {where}, namespace {args.ns!r}", file=sys.stderr, flush=True)
    try:
        stop.wait(args.duration)
    finally:
        agent.stop()
        close_sensors([*agent.robot.sensors, agent.robot.arm_lift])
        wire.close()
    return 0
