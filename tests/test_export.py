"""Export of a recorded mission: the cloud matches the map the station built live, gamma CSV."""

from __future__ import annotations

import copy
import csv
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from simulated_mission import record_simulated_mission

from groundstation.export import MAP_TOPICS, rebuild_map
from groundstation.map_worker import MapWorker
from groundstation.mapping.mission_map import MapConfig, MissionMap
from groundstation.recording.reader import inspect, read_messages
from robot_agent.wire import messages as m

pytestmark = pytest.mark.timeout(300)
MIRRAX = str(Path(sys.executable).with_name("mirrax"))


@pytest.fixture(scope="module")
def mission(desc, tmp_path_factory):
    """A 25 s simulated survey, recorded, with the station's map built live alongside."""
    path = tmp_path_factory.mktemp("mission") / "survey.mcap"
    live = MissionMap(desc)

    def feed(topic, msg):
        live.add_message(topic, msg)
        if topic == "odom":
            live.insert_ready_scans()

    recorder, _agent = record_simulated_mission(desc, path, 25.0, on_message=feed)
    live.insert_ready_scans(final=True)
    return path, live, recorder


def voxel_set(mission_map: MissionMap) -> set[tuple[int, int, int]]:
    return set(map(tuple, mission_map.voxels.indices().tolist()))


def test_export_matches_the_live_map(desc, mission):
    path, live, _ = mission
    rebuilt = rebuild_map(desc, path)
    assert rebuilt.report.complete
    a, b = voxel_set(live), voxel_set(rebuilt.mission_map)
    assert len(a) > 20_000  # the sweeps mapped the room
    assert a == b  # the same messages through the same MissionMap: the same map
    assert rebuilt.mission_map.stats.scans_placed == live.stats.scans_placed
    assert len(rebuilt.mission_map.gamma) == len(live.gamma)
    assert rebuilt.duration_s == pytest.approx(25.0, abs=0.5)


def test_the_live_worker_builds_the_same_map(desc, mission):
    """The live station's MapWorker, fed as Zenoh's threads would (arrival times, its own thread and
    inbox, scans waiting for their pose), places every scan where the export does."""
    path, live, _ = mission
    # The whole file arrives in a moment, its poses far ahead of the scans: no drops, all poses kept.
    worker = MapWorker(desc, MapConfig(scan_queue=100_000, pose_horizon_s=1e6))
    worker.start()
    try:
        for rec in read_messages(path):
            name = rec.topic.rsplit("/", 1)[-1]
            if name in MAP_TOPICS:
                worker.add_message(name, m.decode(rec.data, rec.msgtype))
        deadline = time.monotonic() + 60.0
        while (st := worker.stats).scans_placed + st.scans_unplaced < live.stats.scans_in:
            assert time.monotonic() < deadline, st
            time.sleep(0.05)
        built = worker.snapshot()
    finally:
        worker.close()
    assert voxel_set(built) == voxel_set(live)
    assert built.stats.scans_placed == live.stats.scans_placed and built.stats.scans_dropped == 0
    assert built.stats.gamma_readings == live.stats.gamma_readings
    assert worker.take_dirty() and worker.all_chunks() == live.all_chunks()


def test_a_deep_copy_is_independent(desc, mission):
    """Review keeps copies of the map as keyframes: feeding one must not change the other."""
    _, live, _ = mission
    copied = copy.deepcopy(live)
    n = len(live.voxels)
    assert voxel_set(copied) == voxel_set(live) and copied.stats == live.stats
    assert copied.update_estimate(0.0, force=True) == (copied.estimate is not None)
    copied.add_odom(1e10, 50.0, 50.0, 0.0)
    copied.add_joints(1e10, {})
    copied.voxels.insert(np.array([[50.0, 50.0, 0.5]]))
    assert len(copied.voxels) == n + 1 and len(live.voxels) == n
    assert live.poses.latest_stamp < 1e10 and live.estimate_seq == 0


def test_cli_writes_ply_pcd_and_gamma_csv(desc, mission, tmp_path):
    path, live, _ = mission
    n_live = len(live.voxels)
    for suffix in (".ply", ".pcd"):
        out = tmp_path / f"cloud{suffix}"
        r = subprocess.run([MIRRAX, "export", str(path), "--cloud", str(out)], capture_output=True, text=True,
                           timeout=240)
        assert r.returncode == 0, r.stderr
        cloud = o3d.io.read_point_cloud(str(out))
        assert len(cloud.points) == n_live
        np.testing.assert_allclose(np.sort(np.asarray(cloud.points)[:, 2]), np.sort(live.voxels.points()[:, 2]),
                                   atol=1e-5)
        # coloured by height: the lowest points and the highest differ in colour
        cols = np.asarray(cloud.colors)
        z = np.asarray(cloud.points)[:, 2]
        assert not np.allclose(cols[np.argmin(z)], cols[np.argmax(z)])
    gamma = tmp_path / "gamma.csv"
    r = subprocess.run([MIRRAX, "export", str(path), "--gamma", str(gamma), "--cloud", str(tmp_path / "g.ply"),
                        "--color", "gamma", "--remove-outliers", "--voxel", "0.05"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "outliers removed" in r.stdout and "reading mission" in r.stderr  # progress bar shown
    lines = gamma.read_text().splitlines()
    assert lines[0].startswith("# source estimate:")
    rows = list(csv.DictReader(line for line in lines if not line.startswith("#")))
    assert len(rows) == len(live.gamma)
    first = rows[0]
    b = np.array([float(first[k]) for k in ("boresight_x", "boresight_y", "boresight_z")])
    assert np.linalg.norm(b) == pytest.approx(1.0, abs=1e-3)
    assert float(first["rate_cps"]) == pytest.approx(int(first["counts"]) / float(first["live_time_s"]), rel=1e-3)
    coarse = o3d.io.read_point_cloud(str(tmp_path / "g.ply"))
    assert 0 < len(coarse.points) < n_live  # 5 cm voxels, outliers removed


def test_truncated_mission_exports_what_it_can(desc, mission, tmp_path):
    path, live, _ = mission
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = subprocess.run([MIRRAX, "export", str(cut), "--cloud", str(tmp_path / "half.ply")], capture_output=True,
                       text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "truncated" in r.stderr
    half = o3d.io.read_point_cloud(str(tmp_path / "half.ply"))
    assert 0 < len(half.points) < len(live.voxels)
    assert not inspect(cut).complete


def test_bad_input_is_one_line(tmp_path, mission):
    path, _, _ = mission
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not mcap at all")
    for args, needle in (([str(bad), "--cloud", str(tmp_path / "o.ply")], "not an MCAP file"),
                         ([str(path), "--cloud", str(tmp_path / "o.xyz")], ".ply or .pcd"),
                         ([str(path)], "nothing to export"),
                         ([str(tmp_path / "missing.mcap"), "--cloud", str(tmp_path / "o.ply")], "no such file")):
        r = subprocess.run([MIRRAX, "export", *args], capture_output=True, text=True, timeout=120)
        assert r.returncode != 0 and needle in r.stderr, (args, r.stderr)
        assert len([ln for ln in r.stderr.splitlines() if ln.startswith("mirrax export")]) == 1
