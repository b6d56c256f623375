"""``mirrax analyze controllability --out DIR``: maps over the joint ranges as PNG and CSV."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mirrax.commands import CommandError
from robot_agent.description import DescriptionError, load_description


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="offline analyses of the robot model")
    what = p.add_subparsers(dest="analysis", required=True, metavar="ANALYSIS")
    c = what.add_parser("controllability", help="GSI and |det| maps over the leg joint ranges")
    c.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the PNG figures and CSV")
    c.add_argument("--step-deg", type=float, default=5.0, help="grid step in degrees (default 5)")
    c.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    c.set_defaults(func=run_controllability)


def run_controllability(args: argparse.Namespace) -> int:
    from robot_agent.analysis.controllability_maps import compute_map, write_csv, write_figures

    if not args.step_deg > 0:
        raise CommandError(f"--step-deg must be positive, got {args.step_deg}")
    try:
        desc = load_description(args.description)
    except DescriptionError as exc:
        raise CommandError(str(exc)) from None
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CommandError(f"cannot create {args.out}: {exc.strerror}") from None

    def progress(done: int, total: int) -> None:
        print(f"\rcontrollability grid: row {done}/{total}", end="", file=sys.stderr, flush=True)

    cmap = compute_map(desc, args.step_deg, progress)
    print(file=sys.stderr)
    csv_path = args.out / "controllability.csv"
    write_csv(cmap, csv_path)
    for path in [csv_path, *write_figures(cmap, args.out)]:
        print(path)
    return 0
