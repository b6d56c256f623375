"""Controllability maps over the leg joint ranges, written as PNG figures and a CSV grid.

The figures follow the paper's determinant/GSI figure: max and min |det| over the four wheel
triplets (top), max and min GSI over the five wheel sets (bottom), against (phi_1, phi_2) in deg.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.controllability import (
    TRIPLETS,
    WHEEL_SETS,
    ControllabilityMap,
    controllability_map,
    grid_angles,
    set_label,
)
from robot_agent.model.kinematics import KinematicParams

Progress = Callable[[int, int], None]


def compute_map(desc: RobotDescription, step_deg: float = 5.0, progress: Progress | None = None) -> ControllabilityMap:
    """The metrics over the full joint ranges of the description at step_deg intervals."""
    kp = KinematicParams.from_description(desc)
    phi1 = grid_angles(desc.limits.leg_1.lo, desc.limits.leg_1.hi, step_deg)
    phi2 = grid_angles(desc.limits.leg_2.lo, desc.limits.leg_2.hi, step_deg)
    if progress is None:
        return controllability_map(kp, phi1, phi2)
    # Row by row so a long run shows progress.
    rows = []
    for i in range(len(phi1)):
        rows.append(controllability_map(kp, phi1[i : i + 1], phi2))
        progress(i + 1, len(phi1))
    return ControllabilityMap(
        phi1,
        phi2,
        {k: np.vstack([r.gsi[k] for r in rows]) for k in rows[0].gsi},
        {k: np.vstack([r.det[k] for r in rows]) for k in rows[0].det},
    )


CSV_COLUMNS = (
    ["phi1_deg", "phi2_deg"]
    + [f"gsi_{set_label(s)}" for s in WHEEL_SETS]
    + [f"det_{set_label(s)}" for s in TRIPLETS]
    + ["gsi_min", "gsi_max", "det_min", "det_max"]
)


def write_csv(cmap: ControllabilityMap, path: Path) -> None:
    """One row per grid point; angles in degrees, metrics as computed."""
    gmin, gmax, dmin, dmax = cmap.gsi_min, cmap.gsi_max, cmap.det_min, cmap.det_max
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for i, a in enumerate(cmap.phi1):
            for j, b in enumerate(cmap.phi2):
                w.writerow(
                    [f"{math.degrees(a):.1f}", f"{math.degrees(b):.1f}"]
                    + [f"{cmap.gsi[set_label(s)][i, j]:.6f}" for s in WHEEL_SETS]
                    + [f"{cmap.det[set_label(s)][i, j]:.6f}" for s in TRIPLETS]
                    + [f"{v[i, j]:.6f}" for v in (gmin, gmax, dmin, dmax)]
                )


def write_figures(cmap: ControllabilityMap, out_dir: Path) -> list[Path]:
    """The paper-style 2x2 figure plus one PNG per panel; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")  # files only; no display on the robot or in CI
    import matplotlib.pyplot as plt

    extent = [
        math.degrees(cmap.phi2[0]),
        math.degrees(cmap.phi2[-1]),
        math.degrees(cmap.phi1[0]),
        math.degrees(cmap.phi1[-1]),
    ]
    panels = [
        ("det_max", "max |det| over wheel triplets", cmap.det_max),
        ("det_min", "min |det| over wheel triplets", cmap.det_min),
        ("gsi_max", "max GSI over wheel sets", cmap.gsi_max),
        ("gsi_min", "min GSI over wheel sets", cmap.gsi_min),
    ]

    def draw(ax, title: str, data: np.ndarray) -> None:
        im = ax.imshow(data, origin="lower", extent=extent, aspect="auto", cmap="viridis")
        ax.set_title(title)
        ax.set_xlabel("phi_2 (deg)")
        ax.set_ylabel("phi_1 (deg)")
        ax.figure.colorbar(im, ax=ax)

    written = []
    fig, axes = plt.subplots(2, 2, figsize=(11, 9), constrained_layout=True)
    for ax, (_, title, data) in zip(axes.flat, panels):
        draw(ax, title, data)
    fig.suptitle("MIRRAX controllability at fixed legs")
    path = out_dir / "controllability.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    for key, title, data in panels:
        fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
        draw(ax, title, data)
        path = out_dir / f"{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
