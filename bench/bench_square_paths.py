"""The paper's mass-balance experiments from the simulator's traction model. Plain script.

    .venv/bin/python bench/bench_square_paths.py [--side M] [--length M]

The paper (Experimental Evaluation: Mass Balance; Figs. mass_0_0 and mas_45_45) tracks
- a square at the U (0, 0), counter-clockwise and clockwise, open- and closed-loop, with and
  without counter-mass: the CoM to the right of F_r makes the CW and CCW runs differ, and the
  counter-mass (2.72 kg per leg in the paper) brings both back;
- a straight line at (45, -45), where "the robot becomes incapable of straight line motion since
  both the left most wheels lost a sufficient amount of traction" unweighted, and tracks again
  weighted or in the Z shape (45, -135), unweighted.

What runs: robot_agent.sim.body.SimulatedBody with ``traction=TractionOptions`` (the description's
``[traction]`` coefficients, robot_agent/model/traction.py), stepped at the control rate (100 Hz)
by the paper's feedback law (robot_agent.control.feedback: x_c' = x_d' + K_p (x_d - x), then the
limit scaling) on a minimum-snap trajectory (robot_agent.control.trajectory), the wheels following
their goals first order with the simulated XM430's time constant. Open loop is K_p = 0 on the base
(the feed-forward alone). Feedback is the true pose (the paper's VICON). The heading is held at 0
throughout (the robot translates). Counter-mass is the model's balancing mass per leg
(robot_agent.model.geometry.counter_mass_per_leg), at each leg's end.

Figures per run (robot_agent.model.trajectory_metrics): ATE (SE(2)-aligned RMSE against the
reference), the largest position error, the end error (position and heading), the largest wheel
slip. For the squares also the distance between the CW and CCW runs' end points (Borenstein's
UMBmark reading, which the paper cites). For the straight line the end's lateral drift off the
line, its heading and how far along the line it got.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from robot_agent.description import RobotDescription, load_description  # noqa: E402
from robot_agent.model.geometry import counter_mass_per_leg  # noqa: E402
from robot_agent.model.traction import TractionParams  # noqa: E402
from robot_agent.sim.body import TractionOptions  # noqa: E402
from robot_agent.sim.tracking_run import TrackingRun, track_waypoints  # noqa: E402

DEG = math.pi / 180


def drive(desc: RobotDescription, legs_deg: tuple[float, float], waypoints: list[tuple[float, float, float]], *,
          closed: bool = True, counter_mass_kg: float = 0.0, payload_kg: float = 0.0, lift_rad: float = 0.0,
          params: TractionParams | None = None) -> TrackingRun:
    """Track (x, y, theta) waypoints at fixed legs with the body's traction model (module docstring)."""
    options = TractionOptions.from_description(desc, payload_kg=payload_kg, counter_mass_kg=counter_mass_kg)
    if params is not None:
        options = dataclasses.replace(options, params=params)
    return track_waypoints(desc, legs_deg, waypoints, traction=options, closed=closed, lift_rad=lift_rad)


def square(side: float, clockwise: bool) -> list[tuple[float, float, float]]:
    """A square from the origin, heading held at 0: CCW goes +x first, CW +y first."""
    corners = [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side), (0.0, 0.0)]
    if clockwise:
        corners = [(y, x) for x, y in corners]
    return [(x, y, 0.0) for x, y in corners]


def line(length: float, direction_deg: float) -> list[tuple[float, float, float]]:
    a = direction_deg * DEG
    return [(0.0, 0.0, 0.0), (length * math.cos(a), length * math.sin(a), 0.0)]


def squares(desc: RobotDescription, side: float) -> None:
    balance = counter_mass_per_leg(desc, 0.0, 0.0).kg_per_leg or 0.0
    print(f"## Square, {side:g} m, at (0, 0); counter-mass {balance:.2f} kg per leg (paper: 2.72)\n")
    print("| counter-mass | loop | direction | ATE, m | max error, m | end error, m | end heading, deg | "
          "max slip, m/s |")
    print("|---|---|---|---|---|---|---|---|")
    for mass in (0.0, balance):
        for closed in (False, True):
            ends = {}
            for clockwise in (False, True):
                run = drive(desc, (0, 0), square(side, clockwise), closed=closed, counter_mass_kg=mass)
                ends[clockwise] = run.poses[-1]
                print(f"| {mass:.2f} kg | {'closed' if closed else 'open'} | {'CW' if clockwise else 'CCW'} | "
                      f"{run.ate:.4f} | {run.max_error:.4f} | {run.end_error:.4f} | "
                      f"{math.degrees(run.end_heading):+.3f} | {run.max_slip:.4f} |")
            gap = float(np.hypot(*(ends[True][:2] - ends[False][:2])))
            turn = math.degrees(math.remainder(float(ends[True][2] - ends[False][2]), math.tau))
            print(f"| {mass:.2f} kg | {'closed' if closed else 'open'} | CW - CCW | | | {gap:.4f} | {turn:+.3f} | |")
    print()


def straight_lines(desc: RobotDescription, length: float) -> None:
    balance = counter_mass_per_leg(desc, 45 * DEG, -45 * DEG).kg_per_leg or 0.0
    print(f"## Straight line, {length:g} m, at (45, -45) and the Z (45, -135); counter-mass {balance:.2f} kg per leg\n")
    print("| legs | counter-mass | loop | along | got along, m | lateral drift, m | heading, deg | ATE, m | "
          "max slip, m/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    cases = [((45, -45), 0.0), ((45, -45), balance), ((45, -135), 0.0)]
    for legs, mass in cases:
        for closed in (False, True):
            for name, direction in (("y_b", 90.0), ("x_b", 0.0)):
                run = drive(desc, legs, line(length, direction), closed=closed, counter_mass_kg=mass)
                u = np.array([math.cos(direction * DEG), math.sin(direction * DEG)])
                end = run.poses[-1, :2]
                along, lateral = float(end @ u), float(end @ np.array([-u[1], u[0]]))
                print(f"| {legs} | {mass:.2f} kg | {'closed' if closed else 'open'} | {name} | {along:.3f} | "
                      f"{lateral:+.4f} | {math.degrees(run.end_heading):+.2f} | {run.ate:.4f} | {run.max_slip:.3f} |")
    print()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", type=float, default=1.0, help="square side, m (default 1)")
    parser.add_argument("--length", type=float, default=1.0, help="straight line length, m (default 1)")
    args = parser.parse_args()
    desc = load_description()
    t = desc.traction
    print(f"# Mass balance from the traction model (mu {t.friction}, roller resistance {t.roller_resistance}, "
          f"rolling resistance {t.rolling_resistance}, contact stiffness {t.contact_stiffness:g} N/m, "
          f"radius per load {t.radius_per_load:g} m/N)\n")
    start = time.perf_counter()
    squares(desc, args.side)
    straight_lines(desc, args.length)
    print(f"({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
