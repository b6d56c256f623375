"""``mirrax station``: the ground station web app, connected to a robot over Zenoh."""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

from mirrax.commands import CommandError, SignalStop
from mirrax.commands.agent import add_zenoh_arguments, say_waiting, zenoh_options


def add_access_arguments(p: argparse.ArgumentParser) -> None:
    """Where the web app listens and who may open it (shared with ``mirrax review``)."""
    p.add_argument("--host", default="127.0.0.1", help="web server address (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="web server port (default 8080; the next free one if taken)")
    p.add_argument("--no-token", action="store_true",
                   help="let any browser on this machine in without the operator token (loopback only)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="also accept websockets from this origin, e.g. https://station.site behind a TLS proxy "
                        "(repeatable; the station's own origins are always accepted)")


def add_web_arguments(p: argparse.ArgumentParser) -> None:
    add_access_arguments(p)
    p.add_argument("--voxel-size", type=float, default=0.02, metavar="M", help="map voxel size (default 0.02 m)")
    p.add_argument("--max-voxels", type=int, default=5_000_000, metavar="N", help="map memory bound (default 5000000)")
    p.add_argument("--no-gamepad", action="store_true", help="ignore gamepads in the browsers (keyboard only)")
    p.add_argument("--record", type=Path, default=Path("missions"), metavar="DIR",
                   help="record the mission to a new MCAP file in DIR (default ./missions)")
    p.add_argument("--no-record", action="store_true", help="do not record the mission")
    p.add_argument("--operator", default="", help="operator name for the mission record")
    p.add_argument("--site", default="", help="site or world name for the mission record")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("station", help="the operator's ground station (web app) for a robot on Zenoh")
    add_web_arguments(p)
    add_zenoh_arguments(p, listen_default=False)
    p.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    p.add_argument("--world", type=Path, default=None, metavar="FILE",
                   help="the site's solids and materials (a world file): the gamma estimate attenuates through "
                        "them (default: none, free space; the demo's station uses the demo's world)")
    p.set_defaults(func=run)


def map_config(args: argparse.Namespace):
    from groundstation.mapping.mission_map import MapConfig

    if not 0.005 <= args.voxel_size <= 0.5:
        raise CommandError(f"--voxel-size must be in [0.005, 0.5] m, got {args.voxel_size}")
    if args.max_voxels < 1000:
        raise CommandError(f"--max-voxels must be at least 1000, got {args.max_voxels}")
    return MapConfig(voxel_size=args.voxel_size, max_voxels=args.max_voxels)


def access_settings(args: argparse.Namespace, command: str) -> dict:
    """StationApp's access keywords from the arguments; warns on stderr when not on loopback."""
    from groundstation.access import AccessError, is_loopback, normalise_origin

    token = None if getattr(args, "no_token", False) else "new"
    origins = tuple(getattr(args, "allow_origin", None) or ())
    try:
        for origin in origins:
            normalise_origin(origin)
    except AccessError as exc:
        raise CommandError(f"--allow-origin: {exc}") from None
    if not is_loopback(args.host):
        if token is None:
            raise CommandError(f"--host {args.host} is reachable from other machines: refusing to serve it "
                               "without a token (drop --no-token, or bind 127.0.0.1)")
        print(f"mirrax {command}: warning: serving on {args.host}, not on loopback: anyone who can reach this "
              "machine can try the token (plain HTTP: put a TLS proxy in front on an untrusted network)",
              file=sys.stderr, flush=True)
    return {"token": token, "allow_origins": origins}


def start_station(args: argparse.Namespace, options, desc):
    """Start the link, the recording and the web app with its map (shared with ``mirrax demo``);
    returns (link, app, recording), recording None with ``--no-record``."""
    from groundstation.app import StationApp
    from groundstation.link import RobotLink
    from groundstation.recording.writer import RecordingError, check_destination
    from mirrax.commands.export import site_model
    from robot_agent.wire.session import SessionError

    if not 0 <= args.port <= 65535:
        raise CommandError(f"--port must be in [0, 65535], got {args.port}")
    if not args.no_record:  # a read-only or full folder is said now, not once the robot is up
        try:
            check_destination(args.record, directory=True)
        except RecordingError as exc:
            raise CommandError(f"cannot record: {exc} (--no-record runs without)") from None
    link = RobotLink(options, args.ns, desc)
    # The app subscribes its map to the link's telemetry: made before the link starts, it misses nothing.
    access = access_settings(args, getattr(args, "command", "station"))
    # The demo's robot is in its world (None: the default cell), so the demo's station knows it;
    # a station is told with --world, or estimates in free space.
    demo = getattr(args, "command", "station") == "demo"
    world = getattr(args, "world", None)
    site = site_model(world, desc) if demo or world is not None else None
    app = StationApp(desc, link, map_config=map_config(args), host=args.host, port=args.port,
                     gamepad=not args.no_gamepad, site=site, **access)
    try:
        link.start(wait_s=math.inf, on_wait=say_waiting)
    except (SessionError, ValueError) as exc:
        raise CommandError(str(exc).splitlines()[0]) from None
    recording = None if args.no_record else start_recording(args, link)
    if recording is not None:
        app.recording_health = recording.recorder.health  # shown to every browser
    try:
        app.start()
    except OSError as exc:
        stop_station(link, None, recording)
        raise CommandError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
    return link, app, recording


def start_recording(args: argparse.Namespace, link):
    """Record everything under the namespace from the station's own session (on by default)."""
    from groundstation.recording.live import NamespaceRecorder
    from groundstation.recording.writer import MissionMetadata, MissionRecorder
    from robot_agent.description import DEFAULT_DESCRIPTION

    urdf = link.bus.get_latched("robot_description", timeout=2.0)
    toml_path = Path(args.description) if getattr(args, "description", None) else DEFAULT_DESCRIPTION
    meta = MissionMetadata("MIRRAX", operator=args.operator, site=args.site, namespace=args.ns,
                           robot_description=urdf.data if urdf is not None else "",
                           description_toml=toml_path.read_text())
    try:
        recorder = MissionRecorder(args.record, meta, directory=True)
    except OSError as exc:  # RecordingError: one line naming the file
        link.close()
        raise CommandError(f"cannot record: {exc} (--no-record runs without)") from None
    return NamespaceRecorder(link.bus.session, args.ns, recorder)


def stop_station(link, app, recording) -> None:
    """Close in order: the web app, the recording (while the session is open), the link."""
    if app is not None:
        app.close()
    try:
        if recording is not None:
            recording.close()
            recording.recorder.close()  # never raises: a full disk's error stays in its health
    finally:
        if link is not None:
            link.close()


POLL_S = 0.5  # how soon a watched condition (e.g. the demo's agent died) is noticed


def stop_on_signals() -> SignalStop:
    """From now on SIGINT and SIGTERM set the stop returned. Call it before printing the URL: a
    client told the URL may signal at once, and before the handler is in, a SIGTERM kills."""
    return SignalStop().install()


def wait_for_signal(stop: SignalStop, duration: float | None = None, *,
                    until: Callable[[], bool] | None = None) -> bool:
    """Wait for ``stop`` (:func:`stop_on_signals`) or ``duration`` seconds: True. False as soon as
    ``until()`` holds."""
    if until is None:
        stop.wait(duration)
        return True
    end = None if duration is None else time.monotonic() + duration
    while not stop.wait(POLL_S):
        if until():
            return False
        if end is not None and time.monotonic() >= end:
            break
    return True


def run(args: argparse.Namespace) -> int:
    from robot_agent.description import DescriptionError, load_description

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        desc = load_description(Path(args.description) if args.description else None)
    except DescriptionError as exc:
        raise CommandError(str(exc)) from None
    options = zenoh_options(args, agent=False)
    link, app, recording = start_station(args, options, desc)
    stop = stop_on_signals()
    print(f"MIRRAX station: open {app.url} (robot on {', '.join(options.connect or options.listen)}, "
          f"namespace {args.ns!r})" + (f"; recording to {recording.recorder.path}" if recording else ""), flush=True)
    try:
        wait_for_signal(stop)
    finally:
        stop_station(link, app, recording)
    return 0
