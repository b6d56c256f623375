"""KCM rank maps over the leg joint ranges (paper Eq 22), written as PNG figures and a CSV grid.

Beside the controllability maps (controllability_maps.py, same grid and plotting): the rank of
the Kalman controllability matrix for all four wheels in contact (the paper's figure of merit: 10
everywhere) and for each three-wheel subset, whose rank drops exactly where that subset's Borisov
determinant vanishes; and the smallest relative singular value behind each rank.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.controllability import TRIPLETS, WHEEL_SETS, borisov_dets, grid_angles, set_label
from robot_agent.model.dynamics import DynamicParams, ViscousFriction
from robot_agent.model.kcm import STATE_DIM, KcmMap, Progress, kcm_map

SET_LABELS = tuple(set_label(s) for s in WHEEL_SETS)
TRIPLET_LABELS = tuple(set_label(s) for s in TRIPLETS)


def compute_map(
    desc: RobotDescription,
    step_deg: float = 5.0,
    friction: ViscousFriction | None = None,
    progress: Progress | None = None,
) -> tuple[KcmMap, dict[str, np.ndarray]]:
    """The KCM map over the description's joint ranges at step_deg, and the Borisov |det| per triplet."""
    params = DynamicParams.from_description(desc)
    phi1 = grid_angles(desc.limits.leg_1.lo, desc.limits.leg_1.hi, step_deg)
    phi2 = grid_angles(desc.limits.leg_2.lo, desc.limits.leg_2.hi, step_deg)
    kmap = kcm_map(params, phi1, phi2, friction, progress)
    dets = {k: np.zeros((len(phi1), len(phi2))) for k in TRIPLET_LABELS}
    for i, a in enumerate(phi1):
        for j, b in enumerate(phi2):
            for k, v in borisov_dets(params.kin, float(a), float(b)).items():
                dets[k][i, j] = v
    return kmap, dets


CSV_COLUMNS = (
    ["phi1_deg", "phi2_deg"]
    + [f"rank_{k}" for k in SET_LABELS]
    + [f"sigma_min_{k}" for k in SET_LABELS]
    + [f"rank_Bx_{k}" for k in SET_LABELS]
    + [f"det_{k}" for k in TRIPLET_LABELS]
    + ["rank_min_triplets"]
)


def write_csv(kmap: KcmMap, dets: dict[str, np.ndarray], path: Path) -> None:
    """One row per grid point: angles in degrees, ranks, relative sigma_10, rank of B_x, Borisov |det|."""
    worst = np.min(np.stack([kmap.rank[k] for k in TRIPLET_LABELS]), axis=0)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for i, a in enumerate(kmap.phi1):
            for j, b in enumerate(kmap.phi2):
                w.writerow(
                    [f"{math.degrees(a):.1f}", f"{math.degrees(b):.1f}"]
                    + [str(int(kmap.rank[k][i, j])) for k in SET_LABELS]
                    + [f"{kmap.sigma_min[k][i, j]:.3e}" for k in SET_LABELS]
                    + [str(int(kmap.rank_bx[k][i, j])) for k in SET_LABELS]
                    + [f"{dets[k][i, j]:.6e}" for k in TRIPLET_LABELS]
                    + [str(int(worst[i, j]))]
                )


def write_figures(kmap: KcmMap, out_dir: Path) -> list[Path]:
    """A 2x3 overview (rank per wheel set, log10 of the smallest relative singular value) and one
    PNG per panel; grid points where the rank drops are ringed in red. Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")  # files only; no display on the robot or in CI
    import matplotlib.pyplot as plt

    extent = [
        math.degrees(kmap.phi2[0]),
        math.degrees(kmap.phi2[-1]),
        math.degrees(kmap.phi1[0]),
        math.degrees(kmap.phi1[-1]),
    ]
    sigma_floor = 1e-18  # exact zeros come out near 1e-17: keep the log finite
    worst_sigma = np.min(np.stack([kmap.sigma_min[k] for k in TRIPLET_LABELS]), axis=0)
    panels = [(f"kcm_rank_{k}", f"KCM rank, wheels {k} in contact", kmap.rank[k], k) for k in SET_LABELS]
    panels.append(
        ("kcm_sigma_min", "log10 smallest relative singular value (min over triplets)",
         np.log10(np.maximum(worst_sigma, sigma_floor)), None)
    )

    def draw(ax, title: str, data: np.ndarray, label: str | None) -> None:
        if label is None:
            im = ax.imshow(data, origin="lower", extent=extent, aspect="auto", cmap="viridis")
        else:
            im = ax.imshow(data, origin="lower", extent=extent, aspect="auto", cmap="viridis",
                           vmin=STATE_DIM - 3, vmax=STATE_DIM)
            pts = kmap.drops(label)
            if pts:
                ax.scatter([math.degrees(b) for _, b in pts], [math.degrees(a) for a, _ in pts],
                           s=80, facecolors="none", edgecolors="red", linewidths=1.5)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("phi_2 (deg)")
        ax.set_ylabel("phi_1 (deg)")
        ax.figure.colorbar(im, ax=ax)

    written = []
    fig, axes = plt.subplots(2, 3, figsize=(15, 9), constrained_layout=True)
    for ax, (_, title, data, label) in zip(axes.flat, panels):
        draw(ax, title, data, label)
    fig.suptitle("MIRRAX kinematic controllability (KCM rank of the linearised dynamics, state dim 10)")
    path = out_dir / "kcm.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    for key, title, data, label in panels:
        fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
        draw(ax, title, data, label)
        path = out_dir / f"{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
