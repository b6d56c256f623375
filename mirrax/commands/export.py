"""``mirrax export FILE``: the point cloud (PLY/PCD) and the gamma readings (CSV) of a mission.

The source estimate attenuates its rays through a site model: the world file given by --world
(default the sealed cell, where the simulated robot runs), or none with --no-world.

A file part of which could not be read is still exported from what was kept; the command then exits
non-zero with one line saying how many messages were kept and lost (a truncated tail alone is not a
loss: it exits 0 with a note).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mirrax.commands import CommandError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a recorded mission's point cloud and gamma readings")
    p.add_argument("file", type=Path, metavar="FILE", help="mission file (.mcap)")
    p.add_argument("--cloud", type=Path, default=None, metavar="OUT", help="point cloud to write: .ply or .pcd")
    p.add_argument("--voxel", type=float, default=0.02, metavar="M", help="voxel size in metres (default 0.02)")
    p.add_argument("--color", choices=("height", "gamma"), default="height", help="point colours (default height)")
    p.add_argument("--remove-outliers", action="store_true", help="statistical outlier removal (open3d)")
    p.add_argument("--gamma", type=Path, default=None, metavar="OUT.csv",
                   help="every gamma reading and the source estimate")
    p.add_argument("--dose", type=Path, default=None, metavar="OUT.csv",
                   help="the modelled dose rate (uSv/h) at every map point, from the source estimate")
    p.add_argument("--world", type=Path, default=None, metavar="FILE",
                   help="site model for the gamma estimate's attenuation: world file, folder or name in "
                        "assets/worlds (default: the sealed cell, the simulated robot's)")
    p.add_argument("--no-world", action="store_true",
                   help="estimate sources in free space (no site model: shielded sources read weak)")
    p.add_argument("--description", default=None, metavar="FILE", help="robot description (default assets/mirrax.toml)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from groundstation.export import (
        ExportError,
        loss_line,
        map_arrays,
        rebuild_map,
        source_estimate,
        write_cloud,
        write_dose_csv,
        write_gamma_csv,
    )
    from groundstation.recording.reader import MissionFileError
    from robot_agent.description import DescriptionError, load_description

    if args.cloud is None and args.gamma is None and args.dose is None:
        raise CommandError("nothing to export: give --cloud OUT.ply|OUT.pcd, --gamma OUT.csv and/or --dose OUT.csv")
    if args.cloud is not None and args.cloud.suffix.lower() not in (".ply", ".pcd"):
        raise CommandError(f"--cloud must end in .ply or .pcd, got {args.cloud.name!r}")
    if not args.file.exists():
        raise CommandError(f"{args.file}: no such file")
    try:
        desc = load_description(args.description)
    except DescriptionError as exc:
        raise CommandError(str(exc)) from None
    # the world is read before the mission, so a bad --world fails at once
    wants_sources = args.gamma is not None or args.dose is not None
    site = site_model(args.world, desc) if wants_sources and not args.no_world else None
    from tqdm import tqdm

    t0 = time.perf_counter()
    bar = tqdm(desc="reading mission", unit=" msg", file=sys.stderr, mininterval=0.5)
    last = [0]

    def progress(done: int) -> None:
        bar.update(done - last[0])
        last[0] = done

    try:
        rebuilt = rebuild_map(desc, args.file, args.voxel, progress)
    except (MissionFileError, ExportError) as exc:
        raise CommandError(str(exc)) from None
    finally:
        bar.close()
    report = rebuilt.report
    lost = loss_line(report)  # raised once the export is written: what was kept is still exported
    if lost is None and report.truncated_at is not None:
        print(f"mirrax export: {args.file} is truncated ({report.error}); exporting the {report.messages} "
              "messages that could be read", file=sys.stderr)
    elif lost is None and report.damaged:
        print(f"mirrax export: {args.file}: {report.describe_loss()}", file=sys.stderr)
    mission_map = rebuilt.mission_map
    stats = mission_map.stats
    print(f"mission {rebuilt.duration_s:.1f} s: {stats.scans_placed} scans placed "
          f"({stats.scans_unplaced} without a pose), {len(mission_map.voxels)} voxels of {args.voxel} m, "
          f"{len(mission_map.gamma)} gamma readings")
    try:
        if args.cloud is not None:
            pts, vals = map_arrays(mission_map)
            n = write_cloud(args.cloud, pts, vals, args.color, args.remove_outliers)
            print(f"wrote {args.cloud}: {n} points, coloured by {args.color}"
                  + (f" ({len(pts) - n} outliers removed)" if args.remove_outliers else ""))
        if args.gamma is not None or args.dose is not None:
            print("estimating the sources ...", file=sys.stderr)
            estimate = source_estimate(mission_map, site)
            found = "none" if estimate is None or not estimate.sources else "; ".join(
                "{:.2g} Bq at ({:.2f}, {:.2f}, {:.2f}) m".format(e.activity_bq, *e.position) for e in estimate.sources)
            if args.gamma is not None:
                n = write_gamma_csv(args.gamma, mission_map, estimate)
                print(f"wrote {args.gamma}: {n} readings; sources " + found
                      + ("" if site is not None else " (free space)"))
            if args.dose is not None:
                n = write_dose_csv(args.dose, map_arrays(mission_map)[0], estimate, site)
                print(f"wrote {args.dose}: dose rate at {n} map points")
    except ExportError as exc:
        raise CommandError(str(exc)) from None
    print(f"export took {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if lost is not None:
        raise CommandError(lost)
    return 0


def site_model(world: Path | None, desc):
    """The world's solids and materials as the estimate's site model (groundstation.mapping.attenuation)."""
    from groundstation.mapping.attenuation import SiteModel
    from robot_agent.sim.world import load_world  # its WorldError is a ValueError

    try:
        return SiteModel.from_world(load_world(world, desc))
    except ValueError as exc:
        raise CommandError(str(exc)) from None
