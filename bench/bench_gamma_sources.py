"""Multi-source gamma estimate in the default cell: time and errors, with and without the site model.

Simulates the stop-and-scan survey of tests/test_gamma_sources.py (11 stops inside the cell, a full
pan sweep at two tilts each: 1980 readings from the simulator's GammaModel), then times the
estimate (best of 3) and prints, per true source, the nearest estimate's position error and
activity ratio, and the BIC of every order fitted. "forced" fits one more order than the
significance bar lets in, to show its BIC.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from groundstation.mapping.attenuation import SiteModel
from groundstation.mapping.gamma_sources import SourcesEstimator
from robot_agent.description import load_description
from robot_agent.sim.world import load_world

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_gamma_sources import cell_map, survey  # noqa: E402  (the tests' survey)


def report(label: str, estimator: SourcesEstimator, layer, world) -> None:
    times, est = [], None
    for _ in range(3):
        t0 = time.perf_counter()
        est = estimator.estimate(layer, cell_map())
        times.append(time.perf_counter() - t0)
    print(f"{label}: order {est.model_order} of {len(est.bic) - 1} fitted, best {min(times):.2f} s "
          f"(median {sorted(times)[1]:.2f} s), {est.n_candidates} lattice candidates, n = {est.n_readings}")
    print("  BIC by order: " + ", ".join(f"k={k}: {b:.1f}" for k, b in enumerate(est.bic)))
    for src in world.sources:
        if not est.sources:
            print(f"  {src.name}: not found")
            continue
        e = min(est.sources, key=lambda e: float(np.linalg.norm(e.position - src.position)))
        err = float(np.linalg.norm(e.position - src.position))
        ratio = e.activity_bq / src.activity_bq
        print(f"  {src.name}: error {err:.3f} m, activity {e.activity_bq:.3g} Bq = {ratio:.3f} x true, 95 % "
              f"region {e.region_count} points at {e.spacing_m:.3f} m, 2 sigma {2 * e.std_xyz.max():.3f} m")


def main() -> None:
    desc = load_description()
    world = load_world(None, desc)
    t0 = time.perf_counter()
    layer = survey(desc, world)
    print(f"survey: {len(layer)} readings, {int(layer.arrays().counts.sum())} counts, simulated in "
          f"{time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    site = SiteModel.from_world(world)
    print(f"site model: {site} in {1e3 * (time.perf_counter() - t0):.0f} ms")
    report("attenuated", SourcesEstimator(desc, site), layer, world)
    report("forced k<=3", SourcesEstimator(desc, site, min_significance=-math.inf), layer, world)
    report("free space", SourcesEstimator(desc), layer, world)


if __name__ == "__main__":
    main()
