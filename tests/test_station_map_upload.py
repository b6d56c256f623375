"""One browser's copy of the map (groundstation.map_upload): what it holds is the map, voxel for
voxel and colour for colour, and it gets there by deltas (each new voxel sent once) and a few
whole-chunk re-sends, with at most MAX_PIECES point clouds a chunk."""

from __future__ import annotations

import numpy as np
import pytest
from browser_scene import BrowserScene, map_mismatch

from groundstation.map_upload import (
    MAX_DELAY_S,
    MAX_PIECES,
    MIN_DELTA_VOXELS,
    MapStyle,
    MapUploader,
)
from groundstation.map_worker import SharedMap
from groundstation.mapping.mission_map import MapConfig, MissionMap

VOXEL = 0.02
BIG = 1 << 40  # a byte budget nothing reaches


def new_map(desc, max_voxels: int = 5_000_000) -> SharedMap:
    return SharedMap(MissionMap(desc, MapConfig(voxel_size=VOXEL, max_voxels=max_voxels)))


def surface_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points on three 1.6 m x 1.2 m walls, with LiDAR-like noise (+-30 mm): after the first rounds
    most fall in voxels already hit and a few in new ones, as a sweep over the same surfaces does."""
    wall = rng.integers(0, 3, n)
    u, v = rng.uniform(-0.8, 0.8, n), rng.uniform(0.0, 1.2, n)
    noise = rng.normal(0.0, 0.015, n)
    x = np.where(wall == 0, 1.0 + noise, u)
    y = np.where(wall == 1, 1.0 + noise, np.where(wall == 2, -1.0 + noise, u))
    return np.column_stack((x, y, v))


def insert(shared: SharedMap, points: np.ndarray, values: np.ndarray | None = None) -> None:
    with shared.lock:
        shared.map.voxels.insert(points, values)


def step(up: MapUploader, shared: SharedMap, now: float, flush: bool = False) -> int:
    up.mark(shared.take_dirty(), now)
    return up.run(BIG, now, flush=flush)


def assert_holds_the_map(scene: BrowserScene, shared: SharedMap, style: MapStyle) -> None:
    """The browser holds every voxel of the map once, at its centre, in its colour, and nothing else."""
    why = map_mismatch(scene, shared, style)
    assert why is None, why


def test_a_sweep_over_the_same_surfaces_is_sent_as_deltas_and_held_exactly(desc):
    rng = np.random.default_rng(1)
    shared = new_map(desc)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    now = 0.0
    for _ in range(120):  # a minute of rounds at 2 Hz, 4000 LiDAR points each
        insert(shared, surface_points(rng, 4000))
        step(up, shared, now)
        now += 0.5
        for key, held in up.held.items():
            assert len(held.pieces) <= MAX_PIECES, key
            assert scene.count_under(f"/map/chunk_{'_'.join(str(v) if v >= 0 else f'm{-v}' for v in key)}") \
                == len(held.pieces)
    step(up, shared, now, flush=True)
    assert_holds_the_map(scene, shared, style)
    voxels = len(shared.map.voxels)
    # Each voxel goes once as a delta; whole-chunk re-sends (past MAX_PIECES) cost a little more.
    sent_per_voxel = scene.point_bytes / (9 * voxels)
    assert 1.0 <= sent_per_voxel < 3.0, sent_per_voxel
    lidar_bytes = 120 * 4000 * 9
    assert scene.point_bytes < 0.5 * lidar_bytes, scene.point_bytes / lidar_bytes
    assert up.bytes_sent == scene.point_bytes


def test_small_changes_wait_until_they_are_worth_sending_or_old(desc):
    shared = new_map(desc)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    base = np.column_stack((np.arange(400) % 20, np.arange(400) // 20, np.zeros(400))) * VOXEL + VOXEL / 2
    insert(shared, base)
    step(up, shared, 0.0)
    assert scene.count_under("/map") == 1  # 400 voxels: one piece at once
    insert(shared, base[:10] + [0.0, 0.0, VOXEL])  # ten new voxels
    assert step(up, shared, 0.5) == 0 and up.pending, "ten voxels wait"
    assert step(up, shared, 0.5 + MAX_DELAY_S - 0.1) == 0
    assert step(up, shared, 0.5 + MAX_DELAY_S) == 10 * 9, "sent once they are MAX_DELAY_S old"
    assert scene.count_under("/map") == 2 and not up.pending
    assert_holds_the_map(scene, shared, style)
    many = np.column_stack((np.arange(MIN_DELTA_VOXELS) % 20, np.arange(MIN_DELTA_VOXELS) // 20,
                            np.full(MIN_DELTA_VOXELS, 5))) * VOXEL + VOXEL / 2
    insert(shared, many)
    assert step(up, shared, 10.0) == MIN_DELTA_VOXELS * 9, "enough new voxels go at once"
    assert_holds_the_map(scene, shared, style)


def test_a_chunk_past_max_pieces_is_re_sent_whole_as_one(desc):
    shared = new_map(desc)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    layer = np.column_stack((np.arange(400) % 20, np.arange(400) // 20, np.zeros(400))) * VOXEL + VOXEL / 2
    for i in range(MAX_PIECES + 1):
        insert(shared, layer + [0.0, 0.0, i * VOXEL])
        step(up, shared, float(i), flush=True)
    (held,) = up.held.values()
    assert len(held.pieces) == 1 and up.rebases == 1
    assert scene.count_under("/map") == 1
    assert_holds_the_map(scene, shared, style)


def test_gamma_colouring_follows_rising_values_and_switching_back_and_forth(desc):
    rng = np.random.default_rng(2)
    shared = new_map(desc)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    pts = surface_points(rng, 20_000)
    insert(shared, pts)
    step(up, shared, 0.0, flush=True)
    assert_holds_the_map(scene, shared, style)
    up.set_colour_by("gamma", 1.0)
    step(up, shared, 1.0)  # a change of colouring is sent at once, whole
    assert not up.pending
    assert_holds_the_map(scene, shared, style)
    now = 1.0
    for rate in (3.0, 30.0, 300.0):  # readings that see some voxels, stronger each time
        insert(shared, pts[:5000], np.full(5000, rate))
        now += 0.5
        step(up, shared, now)
        now += MAX_DELAY_S
        step(up, shared, now)  # re-coloured chunks are re-sent once their change is MAX_DELAY_S old
        assert_holds_the_map(scene, shared, style)
    up.set_colour_by("height", now)
    step(up, shared, now)
    assert_holds_the_map(scene, shared, style)


def test_evicted_chunks_leave_the_browser_and_a_seek_back_shows_the_smaller_map(desc):
    rng = np.random.default_rng(3)
    shared = new_map(desc, max_voxels=3000)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    for i in range(8):
        insert(shared, surface_points(rng, 3000) + [3.0 * i, 0.0, 0.0])  # moving on: old chunks evicted
        step(up, shared, float(i), flush=True)
        assert_holds_the_map(scene, shared, style)
    assert shared.map.voxels.evicted_chunks > 0
    earlier = new_map(desc)  # review: the map rebuilt for an earlier time, with fewer voxels
    insert(earlier, surface_points(np.random.default_rng(3), 3000)[:1000] + [21.0, 0.0, 0.0])
    earlier.take_dirty()
    up.show_map(earlier, 10.0)
    step(up, earlier, 10.0)
    assert_holds_the_map(scene, earlier, style)


def test_point_size_reaches_every_piece_and_close_removes_the_map(desc):
    rng = np.random.default_rng(4)
    shared = new_map(desc)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    insert(shared, surface_points(rng, 5000))
    step(up, shared, 0.0, flush=True)
    up.set_point_size(0.035)
    sizes = {n.point_size for name, n in scene.nodes.items() if n.kind == "points"}
    assert sizes == {0.035}
    up.close()
    assert not scene.nodes
    insert(shared, surface_points(rng, 5000) + [5.0, 0.0, 0.0])
    assert step(up, shared, 1.0, flush=True) == 0 and not scene.nodes


@pytest.mark.parametrize("budget", [1, 20_000])
def test_a_small_budget_spreads_the_work_over_rounds_but_loses_nothing(desc, budget):
    rng = np.random.default_rng(5)
    shared = new_map(desc)
    scene, style = BrowserScene(), MapStyle(point_size=VOXEL)
    up = MapUploader(scene, shared, style)
    insert(shared, surface_points(rng, 30_000))
    up.mark(shared.take_dirty(), 0.0)
    rounds = 0
    while up.pending:
        sent = up.run(budget, 100.0 + rounds)
        assert sent <= budget or up.pieces_sent > 0
        rounds += 1
        assert rounds < 10_000
    assert rounds > 1
    assert_holds_the_map(scene, shared, style)


def test_the_comparison_catches_a_missing_piece_a_stray_point_and_a_wrong_colour(desc):
    rng = np.random.default_rng(6)
    shared = new_map(desc)
    style = MapStyle(point_size=VOXEL)
    for spoil in ("missing", "stray", "colour"):
        scene = BrowserScene()
        up = MapUploader(scene, shared, style)
        up.show_map(shared, 0.0)
        insert(shared, surface_points(rng, 5000))
        step(up, shared, 0.0, flush=True)
        assert map_mismatch(scene, shared, style) is None
        name = next(n for n, node in scene.nodes.items() if node.kind == "points")
        node = scene.nodes[name]
        if spoil == "missing":
            del scene.nodes[name]
        elif spoil == "stray":
            node.points = np.concatenate((node.points, node.points[:1] + np.float16(0.5)))
            node.colours = np.concatenate((node.colours, node.colours[:1]))
        else:
            node.colours = node.colours.copy()
            node.colours[0] = 255 - node.colours[0]
        assert map_mismatch(scene, shared, style) is not None, spoil
