"""The survey through the real commands, per pose source, and the exported cloud held against the
world's own meshes. Plain script.

    .venv/bin/python bench/bench_survey.py [SOURCE ...] [--time-scale X] [--seed N] [--slip F]
                                           [--noise F] [--out DIR]

For each pose source (default: ground_truth odometry scan_matching): ``mirrax agent --sim --slip 0.05
--odometry-noise 0.02 --pose-source SOURCE`` on a free loopback port, ``mirrax record`` in its own
process, and a Zenoh client here that flies the survey (tests/survey.py): the port-transit
assistant into the default cell, then four go-to-goal stops, each with the station's default
stop-and-scan sweep (-90 to 90 deg at 15 deg/s); then SIGTERM to the recorder and ``mirrax export
FILE --cloud OUT.ply``. A source the agent refuses is reported and skipped; a failed transit is
reported and the next source flown.

Figures: each exported point's distance to the nearest surface of the world's solids and floor
(Open3D RaycastingScene.compute_distance): p50, p95, % beyond 10 cm. Localization: the estimate's
trajectory error (RMSE, max) against the simulator's true pose, which the simulated agent
publishes on tf as map -> ``base_link_truth`` (robot_agent/agent/telemetry.py), and at the end of
every run the resting robot's estimate against the truth (ground truth selected as the pose
source after the recorder stopped).
The goal for a new source: p95 within 1.1x the ground-truth run's, at most 0.5% beyond 10 cm.
The exported points are voxel means (groundstation/export.py). With voxel centres, as export gave
them before, the p95 depended on where the 2 cm grid fell against the world's axis-aligned walls
more than on the pose: ground truth's map, laid on the grid exactly, measured 5.2-5.3 cm, and the
same scans 1 cm off it 7.0 cm; with means both measure 5.9-6.1 cm.

Time scale: the agent's simulated clock is stepped tick by tick whatever the scale, so a scale the
agent cannot keep up with only runs slower. Measured on a shared 2-core machine: 3 kept up (3.0x),
8 did not (4.4-4.7x); 0 (as fast as it can) gave 2.5x while the machine was busy, as 4 did then.
With 0 the agent also localizes in its loop's thread (robot_agent/agent/pose.py), so a run does not
depend on how busy the machine is; at other scales its localizer thread drops the scans it has
no time for, which a scale above 1 makes more likely than on the robot.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from survey import (  # noqa: E402  (tests/survey.py: the survey's driver and figures)
    BEYOND_M,
    ROUTES,
    SurveyRun,
    cloud_figures,
    load_cloud,
    run_survey,
    surface_distances,
)

from robot_agent.model.trajectory_metrics import trajectory_error  # noqa: E402
from robot_agent.sim.world import load_world  # noqa: E402

SOURCES = ("ground_truth", "odometry", "scan_matching")
GOAL_P95_RATIO = 1.1
GOAL_BEYOND_PCT = 0.5


def say(line: str) -> None:
    print(line, flush=True)


def cm(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{100 * v:.1f} cm"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sources", nargs="*", default=list(SOURCES))
    ap.add_argument("--time-scale", type=float, default=0.0,
                    help="the agent's --time-scale (default 0: as fast as it can, and repeatable)")
    ap.add_argument("--route", choices=tuple(ROUTES), default="straight",
                    help="the four stops (tests/survey.py ROUTES; default straight)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--slip", type=float, default=0.05)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--out", type=Path, default=None, help="keep the recordings, logs and clouds here")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # unwind: every process started is stopped
    world = load_world()
    with tempfile.TemporaryDirectory(prefix="mirrax-survey-") as tmp:
        out = args.out or Path(tmp)
        stops = ROUTES[args.route]
        say(f"survey: port transit, then {len(stops)} stop-and-scan sweeps (route {args.route}: "
            f"{', '.join(f'({s.x:g}, {s.y:g}, {s.yaw_deg:g} deg)' for s in stops)}); slip {args.slip}, odometry "
            f"noise {args.noise}, seed {args.seed}, time scale {args.time_scale:g}; files in {out}")
        runs: list[SurveyRun] = []
        figures = {}
        for source in args.sources:
            say(f"[{source}] starting")
            run = run_survey(source, out, slip=args.slip, noise=args.noise, seed=args.seed,
                             time_scale=args.time_scale, stops=stops, say=say)
            runs.append(run)
            if run.refused:
                say(f"[{source}] the agent refuses it: {run.refused}")
                continue
            if run.cloud is not None:
                t0 = time.perf_counter()
                d = surface_distances(load_cloud(run.cloud), world)
                figures[source] = cloud_figures(d)
                f = figures[source]
                say(f"[{source}] {f.points} points: p50 {cm(f.p50_m)}, p95 {cm(f.p95_m)}, "
                    f"{f.beyond_pct:.1f}% beyond {BEYOND_M * 100:g} cm (distances in {time.perf_counter() - t0:.1f} s)")
            state = "done" if run.ok else f"FAILED: {run.failed}"
            say(f"[{source}] {state} in {run.wall_s.get('total', 0):.0f} s wall")
    report(runs, figures, args.time_scale)
    return 0


def report(runs: list[SurveyRun], figures: dict, time_scale: float) -> None:
    say("")
    say(f"exported cloud against the world's meshes (slip and odometry noise in the simulator, time scale "
        f"{time_scale:g}):")
    say("| pose the map was built from | points | p50 | p95 | points beyond 10 cm | survey |")
    say("|---|---|---|---|---|---|")
    for run in runs:
        f = figures.get(run.source)
        if run.refused:
            say(f"| {run.source} | refused by the agent | | | | |")
        elif f is None:
            say(f"| {run.source} | no cloud: {run.failed} | | | | |")
        else:
            state = "ok" if run.ok else f"incomplete: {run.failed}"
            say(f"| {run.source} | {f.points} | {cm(f.p50_m)} | {cm(f.p95_m)} | {f.beyond_pct:.1f}% | {state} |")
    gt = figures.get("ground_truth")
    for source, f in figures.items():
        if source in ("ground_truth", "odometry") or gt is None:
            continue
        ratio = f.p95_m / gt.p95_m
        ok = ratio <= GOAL_P95_RATIO and f.beyond_pct <= GOAL_BEYOND_PCT
        say(f"goal for {source}: p95 {ratio:.2f}x ground truth's (<= {GOAL_P95_RATIO}), {f.beyond_pct:.2f}% beyond "
            f"10 cm (<= {GOAL_BEYOND_PCT}%): {'MET' if ok else 'NOT MET'}")
    say("")
    say("localization against the simulator's truth:")
    say("| pose source | trajectory RMSE | max | samples | at the end (estimate - truth) |")
    say("|---|---|---|---|---|")
    for run in runs:
        if run.refused:
            continue
        if run.source == "ground_truth":
            track = "0 (the estimate is the truth)"
            tail = "-"
        else:
            e = trajectory_error(run.estimate, run.truth)
            track = (f"{cm(e.rmse_m)} | {cm(e.max_m)} | {e.samples}" if e.samples
                     else "no truth on the wire (needs tf base_link_truth) | - | -")
            tail = "-"
            if run.end_pose is not None:
                (ex, ey, eth), (tx, ty, tth) = run.end_pose
                tail = (f"{cm(math.hypot(ex - tx, ey - ty))} ({100 * (ex - tx):+.1f}, {100 * (ey - ty):+.1f}) cm, "
                        f"{math.degrees(math.remainder(eth - tth, math.tau)):+.1f} deg")
        if run.source == "ground_truth":
            say(f"| {run.source} | {track} | - | - | {tail} |")
        else:
            say(f"| {run.source} | {track} | {tail} |")
    say("")
    say("wall time per run (s):")
    for run in runs:
        if run.refused:
            continue
        w = run.wall_s
        say(f"  {run.source:14s} survey {w.get('survey', math.nan):6.1f} ({run.robot_s:.1f} s robot time, "
            f"{run.robot_s / w['survey'] if w.get('survey') else math.nan:.2f}x real time)   "
            f"export {w.get('export', math.nan):5.1f}   total {w.get('total', math.nan):6.1f}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
