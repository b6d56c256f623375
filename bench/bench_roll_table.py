"""Table II of the paper (Robot Balance: minimum stable footprint) from the simulator's traction and
roll model. Plain script.

    .venv/bin/python bench/bench_roll_table.py [--length M] [--direction DEG] [--contact-stiffness N_PER_M]

The paper drives the trapezoid series (85, -85) .. (70, -70) and the Z series (85, -95) ..
(70, -120) on a straight run with "the orientation of the robot and inertial frames fixed and
aligned, while the direction of motion was not aligned to the body frame x-axis", and reports the
base's roll (max and standard deviation) and the ATE (Table II). Here each configuration runs the
same way: ``--length`` m (default 1) at ``--direction`` deg from x_b (default 45), heading 0,
closed loop on the true pose at 100 Hz (bench/bench_square_paths.py: ``drive``), no counter-mass,
arm lowered. The roll is robot_agent.model.traction's: the chassis about its support edge, driven
by the wheel motors' counter-torque against gravity and the contacts (the description's
``[traction]``; its contact stiffness was chosen so the trapezoid series lands near the paper's
magnitudes, ``--contact-stiffness`` shows another). Footprint width and support margin are
robot_agent.model.geometry's (the CoM's distance inside the wheels' support polygon).

A second table raises the arm (lift 90 deg) with the 2 kg payload near the straight line: the CoM
rises and the roll grows (paper: the arm lift raises the CoM).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_square_paths import DEG, drive, line  # noqa: E402

from robot_agent.description import load_description  # noqa: E402
from robot_agent.model.geometry import footprint_width, mass_properties, signed_margin, support_polygon  # noqa: E402
from robot_agent.model.traction import TractionParams  # noqa: E402

# Table II: configuration -> (roll max deg, roll std deg, ATE m)
PAPER = {
    (85, -85): (13.79, 3.35, 0.27), (80, -80): (4.82, 0.84, 0.17), (75, -75): (2.46, 0.54, 0.26),
    (70, -70): (1.96, 0.44, 0.12),
    (85, -95): (22.53, 6.99, 0.34), (80, -100): (15.08, 2.35, 0.32), (75, -105): (5.68, 1.20, 0.22),
    (70, -110): (3.42, 1.05, 0.11), (65, -115): (3.74, 0.69, 0.13), (75, -115): (1.93, 0.69, 0.16),
    (70, -120): (1.85, 0.57, 0.16),
}
TRAPEZOID = [(85, -85), (80, -80), (75, -75), (70, -70)]
ZIGZAG = [(85, -95), (80, -100), (75, -105), (70, -110), (65, -115), (75, -115), (70, -120)]
RAISED = [(85, -85), (85, -95), (75, -105)]


def table(desc, configs, length, direction, params, lift_rad=0.0, payload_kg=0.0) -> None:
    print("| configuration | width, m | margin, mm | roll max, deg | roll std, deg | ATE, m | max slip, m/s | "
          "rolled over | paper roll max / std, deg | paper ATE, m |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for legs in configs:
        phi1, phi2 = legs[0] * DEG, legs[1] * DEG
        com = mass_properties(desc, phi1, phi2, lift_rad=lift_rad, payload_kg=payload_kg).com
        margin = signed_margin(com[:2], support_polygon(desc, phi1, phi2))
        run = drive(desc, legs, line(length, direction), params=params, lift_rad=lift_rad, payload_kg=payload_kg)
        roll = np.degrees(run.roll)
        paper = PAPER.get(legs)
        ref = f"{paper[0]:.2f} / {paper[1]:.2f} | {paper[2]:.2f}" if paper else "- | -"
        print(f"| {legs} | {footprint_width(desc, phi1, phi2):.3f} | {margin * 1e3:.1f} | {np.abs(roll).max():.2f} | "
              f"{roll.std():.2f} | {run.ate:.3f} | {run.max_slip:.3f} | {'yes' if run.rolled_over else 'no'} | "
              f"{ref} |")
    print()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--length", type=float, default=1.0, help="straight run length, m (default 1)")
    parser.add_argument("--direction", type=float, default=45.0, help="run direction from x_b, deg (default 45)")
    parser.add_argument("--contact-stiffness", type=float, default=None, metavar="N_PER_M",
                        help="replace the description's contact stiffness (sensitivity)")
    args = parser.parse_args()
    desc = load_description()
    params = TractionParams.from_description(desc)
    if args.contact_stiffness is not None:
        if not args.contact_stiffness > 0:
            print("bench_roll_table: --contact-stiffness must be > 0", file=sys.stderr)
            return 2
        params = dataclasses.replace(params, contact_stiffness=args.contact_stiffness)
    print(f"# Table II from the traction model: {args.length:g} m at {args.direction:g} deg from x_b, closed loop "
          f"(mu {params.friction}, roller resistance {params.roller_resistance}, rolling resistance "
          f"{params.rolling_resistance}, contact stiffness {params.contact_stiffness:g} N/m, damping ratio "
          f"{params.contact_damping_ratio})\n")
    start = time.perf_counter()
    print("## Trapezoid\n")
    table(desc, TRAPEZOID, args.length, args.direction, params)
    print("## Z shape\n")
    table(desc, ZIGZAG, args.length, args.direction, params)
    lift = math.radians(desc.limits.arm_lift_deg.hi)
    print(f"## Arm raised to {desc.limits.arm_lift_deg.hi:g} deg with the {desc.masses.max_payload:g} kg payload\n")
    table(desc, RAISED, args.length, args.direction, params, lift_rad=lift, payload_kg=desc.masses.max_payload)
    print(f"({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
