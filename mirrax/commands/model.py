"""``mirrax model``: the kinematic model, controllability and balance at one configuration."""

from __future__ import annotations

import argparse
import json
import math

from mirrax.commands import CommandError
from robot_agent.description import DescriptionError, load_description
from robot_agent.model.report import ConfigurationError, ModelReport, model_report


def parse_legs(text: str) -> tuple[float, float]:
    """'PHI1,PHI2' in degrees -> radians; a clear error otherwise."""
    parts = text.split(",")
    if len(parts) != 2:
        raise CommandError(f"--legs takes two angles in degrees, PHI1,PHI2; got {text!r}")
    try:
        deg = [float(p) for p in parts]
    except ValueError:
        raise CommandError(f"--legs takes numbers in degrees, PHI1,PHI2; got {text!r}") from None
    return math.radians(deg[0]), math.radians(deg[1])


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("model", help="kinematics, controllability and balance at one leg configuration")
    p.add_argument("--legs", default="0,0", metavar="PHI1,PHI2", help="leg angles in degrees (default 0,0: the U)")
    p.add_argument("--lift-deg", type=float, default=0.0, metavar="E",
                   help="arm lift: the lever's elevation in degrees (default 0: lowered)")
    p.add_argument("--payload-kg", type=float, default=0.0, metavar="M", help="payload on the arm's end (kg)")
    p.add_argument("--json", action="store_true", help="print one JSON object (the contract other tools read)")
    p.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    phi1, phi2 = parse_legs(args.legs)
    try:
        desc = load_description(args.description)
        report = model_report(desc, phi1, phi2, args.payload_kg, lift_rad=math.radians(args.lift_deg))
    except (DescriptionError, ConfigurationError) as exc:
        raise CommandError(str(exc)) from None
    if args.json:
        print(json.dumps(report.model_dump(mode="json")))
    else:
        print(format_report(report))
    return 0


def format_report(r: ModelReport) -> str:
    kg = "none" if r.counter_mass_per_leg_kg is None else f"{r.counter_mass_per_leg_kg:.3f} kg"
    rows = [
        f"MIRRAX at legs ({r.legs_deg[0]:.1f}, {r.legs_deg[1]:.1f}) deg, arm lift {r.lift_deg:.1f} deg, "
        f"payload {r.payload_kg:g} kg",
        f"  footprint width      {r.footprint_width_m:.4f} m",
        "  GSI                  " + "  ".join(f"{k}={v:.4f}" for k, v in r.gsi.items()),
        f"  |det| min / max      {r.det_min:.4f} / {r.det_max:.4f}",
        f"  CoM (F_b)            ({r.com_xy_m[0]:+.4f}, {r.com_xy_m[1]:+.4f}, {r.com_z_m:+.4f}) m",
        f"  geometric centre     ({r.geometric_centre_xy_m[0]:+.4f}, {r.geometric_centre_xy_m[1]:+.4f}) m",
        f"  support margin       {r.support_margin_m:+.4f} m",
        f"  counter-mass per leg {kg} ({r.counter_mass_status}): {r.counter_mass_reason}",
        "  A (theta = 0, F_b; rows wheel 1..4 rad/s, phi_1', phi_2'):",
    ]
    rows += ["    [" + " ".join(f"{v:+9.4f}" for v in row) + " ]" for row in r.A]
    return "\n".join(rows)
