"""LiDAR throughput: rays per second of LidarModel.scan in the default world, against open3d's raw
cast_rays on the very same rays, in the same run. Plain script:

    .venv/bin/python bench/bench_lidar.py [--seconds 2]

The sensor sits at the robot's start (front LiDAR, level, 0.1 m up) and inside the cell (top
LiDAR, vertical scan plane, panned through the scans), so beams hit walls, clutter, floor and ceiling.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import open3d as o3d

from robot_agent.description import load_description
from robot_agent.sim.lidar import LidarModel, top_lidar_mount_rotation
from robot_agent.sim.raycast import Raycaster
from robot_agent.sim.world import load_world


def yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def timed(fn, seconds: float) -> tuple[int, float]:
    fn(0)  # warm up
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        fn(n)
        n += 1
    return n, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    args = parser.parse_args()
    desc = load_description()
    world = load_world(desc=desc)
    caster = Raycaster(world)
    rng = np.random.default_rng(0)
    s = world.start
    poses = {
        "lidar_front": [(np.array([s.x, s.y, 0.1]), yaw(s.theta + k * 0.01)) for k in range(16)],
        "lidar_top": [(np.array([1.5, 0.0, 0.4]), yaw(math.radians(-90 + 12 * k)) @ top_lidar_mount_rotation())
                      for k in range(16)],
    }
    print(f"world {world.name}: {len(world.solids)} solids + floor, "
          f"{sum(len(x.mesh.faces) for x in world.all_solids())} triangles; open3d {o3d.__version__}")
    print(f"{'sensor':<12} {'beams':>6} {'scan rays/s':>14} {'raw rays/s':>14} {'ratio':>6} {'scans/s':>9} "
          f"{'needed Hz':>9}")
    for name in ("lidar_front", "lidar_top"):
        spec = getattr(desc.sensors, name)
        lidar = LidarModel(spec, caster, rng)
        pose = poses[name]
        n_scan, t_scan = timed(lambda i, lidar=lidar, pose=pose: lidar.scan(*pose[i % len(pose)]), args.seconds)
        # the same rays, prebuilt as the float32 tensor cast_rays takes
        tensors = []
        for p, r in pose:
            o, d = lidar.rays(p, r)
            tensors.append(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))
        n_raw, t_raw = timed(lambda i, tensors=tensors: caster.scene.cast_rays(tensors[i % len(tensors)]),
                             args.seconds)
        scan_rate = n_scan * spec.beams / t_scan
        raw_rate = n_raw * spec.beams / t_raw
        print(f"{name:<12} {spec.beams:>6} {scan_rate:>14,.0f} {raw_rate:>14,.0f} {scan_rate / raw_rate:>6.2f} "
              f"{n_scan / t_scan:>9,.0f} {spec.rate_hz:>9.0f}")


if __name__ == "__main__":
    main()
