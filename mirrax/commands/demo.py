"""``mirrax demo``: the simulated MIRRAX in its sealed cell and the ground station, in one process.

Prints one line, the URL to open, and runs until Ctrl-C. The agent listens on loopback
(``--zenoh-port``, default 7447, so ``mirrax record`` or a second station can join; a free port
if 7447 is taken); the station connects to it like any remote station would.
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
from pathlib import Path

from mirrax.commands import CommandError
from mirrax.commands.station import add_web_arguments, start_station, stop_station, wait_for_signal


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the simulated robot and the ground station in one command")
    add_web_arguments(p)
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X", help="simulated seconds per wall second")
    p.add_argument("--world", type=Path, default=None, metavar="FILE", help="world file, folder or name (default: the sealed cell)")
    p.add_argument("--zenoh-port", type=int, default=7447, metavar="PORT",
                   help="loopback port the simulated agent listens on (default 7447; 0: any free port)")
    p.add_argument("--ns", default="mirrax", help="robot namespace (default mirrax)")
    p.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after this many seconds")
    p.add_argument("--verbose", action="store_true", help="log at INFO level (default: warnings only)")
    p.set_defaults(func=run)


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def run(args: argparse.Namespace) -> int:
    from mirrax.commands.agent import build_agent
    from robot_agent.wire.session import Bus, SessionError, ZenohOptions, free_tcp_port

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    log = logging.getLogger("mirrax.demo")
    zport = args.zenoh_port
    if zport == 0 or not _port_free(zport):
        if zport:
            log.warning("zenoh port %d is taken; the demo's agent listens on a free port instead", zport)
        zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    agent_args = argparse.Namespace(
        sim=True, servos=None, world=args.world, description=args.description, time_scale=args.time_scale,
        slip=0.0, odometry_noise=0.0, seed=0, pose_source=None, rate=None,
    )
    try:
        wire = Bus.open(ZenohOptions.agent(listen=[endpoint]), args.ns)
    except (SessionError, ValueError) as exc:
        raise CommandError(str(exc).splitlines()[0]) from None
    agent = None
    link = app = recording = None
    try:
        agent = build_agent(agent_args, wire)
        agent.start()
        link, app, recording = start_station(args, ZenohOptions.tool(connect=[endpoint]), agent.desc)
        print(f"MIRRAX demo: open {app.url}", flush=True)
        log.info("simulated agent on %s, namespace %r", endpoint, args.ns)
        if recording is not None:
            print(f"mirrax demo: recording to {recording.recorder.path}", file=sys.stderr, flush=True)
        wait_for_signal(args.duration)
    finally:
        stop_station(link, app, recording)
        if agent is not None:
            agent.stop()
        wire.close()
    return 0
