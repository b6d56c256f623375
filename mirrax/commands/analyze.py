"""``mirrax analyze controllability|kcm``: offline analyses of the robot model.

- ``controllability --out DIR``: GSI and |det| maps over the joint ranges as PNG and CSV.
- ``kcm --legs PHI1,PHI2 [--json]``: the KCM rank (paper Eq 22) at one configuration, per wheel set;
  ``kcm --out DIR [--step-deg 5]``: its map over the joint ranges as CSV and PNG.
"""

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
    k = what.add_parser("kcm", help="KCM rank of the linearised dynamics (paper Eq 22): one configuration or a map")
    k.add_argument("--legs", default=None, metavar="PHI1,PHI2", help="leg angles in degrees: report this configuration")
    k.add_argument("--json", action="store_true", help="with --legs: print one JSON object")
    k.add_argument("--out", default=None, type=Path, metavar="DIR", help="folder for the map's CSV and PNG figures")
    k.add_argument("--step-deg", type=float, default=5.0, help="map grid step in degrees (default 5)")
    k.add_argument("--no-friction", action="store_true", help="viscous friction off (A_L's velocity block zero)")
    k.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    k.set_defaults(func=run_kcm)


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


def run_kcm(args: argparse.Namespace) -> int:
    from robot_agent.model.dynamics import ViscousFriction

    if (args.legs is None) == (args.out is None):
        raise CommandError("give exactly one of --legs PHI1,PHI2 (one configuration) or --out DIR (the map)")
    if args.out is not None and not args.step_deg > 0:
        raise CommandError(f"--step-deg must be positive, got {args.step_deg}")
    try:
        desc = load_description(args.description)
    except DescriptionError as exc:
        raise CommandError(str(exc)) from None
    friction = ViscousFriction.off() if args.no_friction else ViscousFriction()
    if args.legs is not None:
        return _kcm_at(desc, args.legs, friction, args.json)
    return _kcm_map(desc, args.out, args.step_deg, friction)


def _kcm_at(desc, legs: str, friction, as_json: bool) -> int:
    import json
    import math

    from mirrax.commands.model import parse_legs
    from robot_agent.model.controllability import borisov_dets
    from robot_agent.model.dynamics import DynamicParams
    from robot_agent.model.kcm import kcm_by_set
    from robot_agent.model.report import ConfigurationError, check_legs

    phi1, phi2 = parse_legs(legs)
    try:
        check_legs(desc, phi1, phi2)
    except ConfigurationError as exc:
        raise CommandError(str(exc)) from None
    params = DynamicParams.from_description(desc)
    by_set = kcm_by_set(params, phi1, phi2, friction)
    dets = borisov_dets(params.kin, phi1, phi2)
    report = {
        "legs_deg": [math.degrees(phi1), math.degrees(phi2)],
        "state_dim": by_set["1234"].state_dim,
        "kcm_rank": by_set["1234"].rank,
        "kcm_rank_by_set": {k: r.rank for k, r in by_set.items()},
        "friction": {"wheel": friction.wheel, "leg": friction.leg, "roller": friction.roller},
        "wheel_sets": {
            k: {
                "rank": r.rank,
                "rank_Bx": r.rank_bx,
                "sigma_min": r.sigma_min,
                "singular_values": list(r.singular_values[: r.state_dim]),  # relative to the largest
                "tolerance": r.tolerance,
            }
            for k, r in by_set.items()
        },
        "det": dets,
        "det_min": min(dets.values()),
        "det_max": max(dets.values()),
    }
    if as_json:
        print(json.dumps(report))
        return 0
    print(f"MIRRAX KCM at legs ({report['legs_deg'][0]:.1f}, {report['legs_deg'][1]:.1f}) deg, state dim 10")
    for k, r in by_set.items():
        det = f"  |det| {dets[k]:.4g}" if k in dets else ""
        print(f"  wheels {k:<5} rank {r.rank:>2}  rank B_x {r.rank_bx}  sigma_min/sigma_max {r.sigma_min:.3g}{det}")
    return 0


def _kcm_map(desc, out: Path, step_deg: float, friction) -> int:
    from robot_agent.analysis.kcm_map import compute_map, write_csv, write_figures

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CommandError(f"cannot create {out}: {exc.strerror}") from None

    def progress(done: int, total: int) -> None:
        print(f"\rkcm grid: row {done}/{total}", end="", file=sys.stderr, flush=True)

    kmap, dets = compute_map(desc, step_deg, friction, progress)
    print(file=sys.stderr)
    csv_path = out / "kcm.csv"
    write_csv(kmap, dets, csv_path)
    for path in [csv_path, *write_figures(kmap, out)]:
        print(path)
    return 0
