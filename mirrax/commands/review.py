"""``mirrax review``: a recorded mission in the ground station web app, with a timeline."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from mirrax.commands import CommandError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("review", help="replay a recorded mission (MCAP) in the ground station web app")
    from mirrax.commands.station import add_access_arguments

    p.add_argument("file", type=Path, metavar="FILE", help="mission file (.mcap), finished or truncated")
    add_access_arguments(p)
    p.add_argument("--voxel-size", type=float, default=0.02, metavar="M", help="map voxel size (default 0.02 m)")
    p.add_argument("--max-voxels", type=int, default=5_000_000, metavar="N", help="map memory bound (default 5000000)")
    p.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mirrax.commands.station import access_settings, map_config, wait_for_signal
    from robot_agent.description import DescriptionError, load_description

    if not 0 <= args.port <= 65535:
        raise CommandError(f"--port must be in [0, 65535], got {args.port}")
    config = map_config(args)
    access = access_settings(args, "review")
    from groundstation.review import ReviewError, open_replay

    try:
        desc = load_description(Path(args.description) if args.description else None)
    except DescriptionError as exc:
        raise CommandError(str(exc)) from None
    try:
        replay = open_replay(args.file, desc, map_config=config, progress=sys.stderr)
    except ReviewError as exc:
        raise CommandError(str(exc).splitlines()[0]) from None
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from groundstation.app import StationApp

    for notice in replay.load_notices:
        print(f"mirrax review: {notice.title.lower()}: {notice.body}", file=sys.stderr)
    replay.start()
    app = StationApp(desc, replay, host=args.host, port=args.port, gamepad=False, review=True, **access)
    try:
        app.start()
    except OSError as exc:
        replay.close()
        raise CommandError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
    state = "complete" if replay.report.complete else "truncated"
    print(f"MIRRAX review: open {app.url} ({args.file.name}: {replay.duration:.1f} s, "
          f"{replay.report.messages:,} messages, {state})", flush=True)
    try:
        wait_for_signal()
    finally:
        app.close()
        replay.close()
    return 0
