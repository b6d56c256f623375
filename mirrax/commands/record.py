"""``mirrax record``: record a robot's namespace to MCAP, or ``--repair`` a killed recording."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from mirrax.commands import CommandError, SignalStop
from mirrax.commands.agent import add_zenoh_arguments, say_waiting, zenoh_options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record a robot's messages to an MCAP mission file")
    p.add_argument("--out", type=Path, metavar="FILE",
                   help="mission file to write (.mcap); with --repair, the repaired copy (default NAME.repaired.mcap)")
    p.add_argument("--repair", type=Path, metavar="FILE",
                   help="write what can be read of a killed or damaged recording as a new finished file")
    p.add_argument("--operator", default="", help="operator name for the mission metadata")
    p.add_argument("--site", default="", help="site or world name for the mission metadata")
    p.add_argument("--rotate-mb", type=float, default=None, metavar="MB", help="start a new file past this size")
    p.add_argument("--rotate-min", type=float, default=None, metavar="MIN", help="start a new file after this long")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after this many seconds")
    add_zenoh_arguments(p, listen_default=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.repair is not None:
        return repair(args.repair, args.out)
    if args.out is None:
        raise CommandError("give --out FILE to record, or --repair FILE")
    return record(args)


def repair(path: Path, out: Path | None = None) -> int:
    """Exit 0 when nothing was lost (a killed writer's unfinished tail closed: "repaired, nothing lost"),
    2 with the same one line on stderr when messages were lost or their number cannot be known."""
    from groundstation.recording.reader import MissionFileError, RepairError, inspect, repair_target
    from groundstation.recording.reader import repair as do_repair

    if not path.exists():
        raise CommandError(f"{path}: no such file")
    try:
        target = repair_target(path, out)  # refused before the read, not after
        before = inspect(path)
        if before.complete:
            print(f"{before.summary()}: nothing to repair")
            return 0
        report = do_repair(path, out)
    except (MissionFileError, RepairError) as exc:
        raise CommandError(str(exc)) from None
    line = (f"repaired {path} -> {target}: kept {report.messages} messages on {len(report.topics)} topics, "
            f"{report.describe_loss()}")
    if report.truncated_at is not None:
        line += f"; closed an unfinished tail at byte {report.truncated_at}"
    if report.lost_anything:
        raise CommandError(line)
    print(line)
    return 0


def record(args: argparse.Namespace) -> int:
    from groundstation.recording.live import NamespaceRecorder
    from groundstation.recording.writer import MissionMetadata, MissionRecorder, RecordingError, check_destination
    from robot_agent.description import DEFAULT_DESCRIPTION
    from robot_agent.wire.session import Bus, SessionError

    try:  # before waiting for the robot: an existing mission, a read-only or full folder
        check_destination(args.out, directory=False)
    except RecordingError as exc:
        raise CommandError(f"cannot record: {exc}") from None
    try:
        bus = Bus.open(zenoh_options(args, agent=False), args.ns, wait_s=math.inf, on_wait=say_waiting)
    except (SessionError, ValueError) as exc:
        raise CommandError(str(exc).splitlines()[0]) from None
    urdf = bus.get_latched("robot_description", timeout=2.0)
    meta = MissionMetadata(robot="MIRRAX", operator=args.operator, site=args.site, namespace=args.ns,
                           robot_description=urdf.data if urdf is not None else "",
                           description_toml=DEFAULT_DESCRIPTION.read_text())
    try:
        recorder = MissionRecorder(
            args.out, meta,
            rotate_bytes=int(args.rotate_mb * 1e6) if args.rotate_mb else None,
            rotate_s=args.rotate_min * 60 if args.rotate_min else None,
        )
    except RecordingError as exc:
        bus.close()
        raise CommandError(f"cannot record: {exc}") from None
    live = NamespaceRecorder(bus.session, args.ns, recorder)
    stop = SignalStop().install()
    print(f"mirrax record: {args.ns}/** -> {recorder.path}" + ("" if urdf else " (no robot_description yet)"),
          file=sys.stderr, flush=True)
    t0 = time.monotonic()
    try:
        while not stop.wait(1.0):
            h = recorder.health()
            print(f"\rmirrax record: {h.messages} messages, {h.bytes_written / 1e6:.1f} MB, {h.rate_hz:.0f} msg/s, "
                  f"flushed {h.last_flush_age_s:.1f} s ago, {time.monotonic() - t0:.0f} s -> {h.path}",
                  end="", file=sys.stderr, flush=True)
            if h.error is not None or (args.duration is not None and time.monotonic() - t0 >= args.duration):
                break
    finally:
        live.close()
        recorder.close()
        bus.close()
    h = recorder.health()
    print(f"\nmirrax record: {h.messages} messages in {', '.join(map(str, recorder.paths))}", file=sys.stderr)
    if h.error is not None:
        raise CommandError(f"recording stopped: {h.error}; the file keeps what was written before "
                           f"({h.messages} messages, {h.lost} lost after)")
    return 0
