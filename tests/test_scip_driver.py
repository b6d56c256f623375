"""Our SCIP 2.0 driver against our emulator, over a real pty and a real TCP socket on 127.0.0.1."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from mirrax.commands.lidar_emulator import WorldScans
from robot_agent.description import load_description
from robot_agent.sensors.scip import protocol as p
from robot_agent.sensors.scip.driver import SENSORS, HokuyoLidar
from robot_agent.sensors.scip.emulator import ScipEmulator
from robot_agent.sensors.scip.link import LinkUrlError
from robot_agent.sim.world import load_world
from tests.waiting import until

DEADLINE_S = 15.0  # generous: the machines are shared
STAMP_TOLERANCE_S = 0.003  # the 1 ms timer, and half a round trip on loopback
NOISE_SIGMAS = 5.0
RATE_TOLERANCE = 0.15
WRAP_LEAD_MS = 400  # the timer starts this close to its 24-bit wrap


@pytest.fixture(scope="module")
def desc():
    return load_description()


@pytest.fixture(scope="module")
def world(desc):
    return load_world(None, desc)


class Recorded:
    """A scan source that remembers when it was sampled and what it gave (noisy and ideal)."""

    def __init__(self, scans: WorldScans) -> None:
        self.scans = scans
        self.lock = threading.Lock()
        self.taken: list[tuple[float, np.ndarray, np.ndarray]] = []

    def __call__(self, t: float) -> np.ndarray:
        pose = self.scans.sensor_pose() @ self.scans.centre
        ideal = self.scans.model.ideal_ranges(pose)
        noisy = self.scans.model.apply_sensor(ideal)
        with self.lock:
            self.taken.append((t, noisy, ideal))
        return noisy

    def nearest(self, stamp: float) -> tuple[float, np.ndarray, np.ndarray]:
        with self.lock:
            return min(self.taken, key=lambda item: abs(item[0] - stamp))


def collect(driver: HokuyoLidar, count: int, timeout: float = DEADLINE_S) -> list:
    got: list = []
    until(lambda: got.extend(driver.poll(time.monotonic())) or len(got) >= count, timeout)
    return got


@pytest.fixture
def link_path(tmp_path):
    return tmp_path / "lidar"


def serve(sensor, desc, world, **kwargs):
    source = Recorded(WorldScans(desc, world, sensor, p.MODELS[sensor], seed=1))
    return ScipEmulator(sensor, source, **kwargs), source


@pytest.mark.parametrize(("sensor", "transport"), [("top", "pty"), ("front", "tcp"), ("top", "tcp"), ("front", "pty")])
def test_scans_arrive_as_the_world_model_gives_them(sensor, transport, desc, world, link_path):
    where = {"link": link_path} if transport == "pty" else {"tcp": ("127.0.0.1", 0)}
    emu, source = serve(sensor, desc, world, **where)
    spec = getattr(desc.sensors, SENSORS[sensor][2])
    params = p.MODELS[sensor].params
    want = int(2 * spec.rate_hz)  # two seconds of scans
    with emu, HokuyoLidar.from_url(emu.url, desc, sensor, time.monotonic) as driver:
        scans = collect(driver, want)
        assert len(scans) >= want, driver.faults()
        assert driver.faults() == ()
        first, last = scans[0], scans[-1]
        rate = (len(scans) - 1) / (last.stamp - first.stamp)
        assert rate == pytest.approx(spec.rate_hz, rel=RATE_TOLERANCE)
        for s in scans:
            assert s.ranges.shape == (spec.beams,)
            assert s.angle_min == pytest.approx(params.angle(params.amin))
            assert s.angle_increment == pytest.approx(2 * math.pi / params.ares)
            assert (s.range_min, s.range_max) == (params.dmin / 1000, params.dmax / 1000)
            assert s.scan_time == pytest.approx(1 / spec.rate_hz)
            t, noisy, ideal = source.nearest(s.stamp)
            assert abs(s.stamp - t) < STAMP_TOLERANCE_S
            both = np.isfinite(s.ranges) & np.isfinite(noisy)
            assert np.abs(s.ranges[both] - noisy[both]).max() <= 0.0005 + 1e-9  # what was sent, to the mm
            seen = np.isfinite(s.ranges) & np.isfinite(ideal)
            assert seen.mean() > 0.5
            err = np.abs(s.ranges[seen] - ideal[seen])
            assert err.max() < NOISE_SIGMAS * spec.noise_m + 0.001
            if p.near_code(params.model) is not None:  # REP 117 both ways: -inf too near, +inf nothing
                assert np.array_equal(np.isposinf(s.ranges), np.isposinf(noisy))
                assert np.array_equal(np.isneginf(s.ranges), np.isneginf(noisy))
            else:  # the URG has one code for both
                assert np.array_equal(np.isposinf(s.ranges), np.isinf(noisy))
        stamps = np.array([s.stamp for s in scans])
        assert np.all(np.diff(stamps) > 0)


def test_stamps_follow_the_robot_clock_across_the_timer_wrap(desc, world):
    emu, source = serve("top", desc, world, tcp=("127.0.0.1", 0),
                        timer_origin_ms=p.TIMER_MODULUS - WRAP_LEAD_MS)
    spec = desc.sensors.lidar_top
    with emu, HokuyoLidar.from_url(emu.url, desc, "top", time.monotonic) as driver:
        want = int(3 * WRAP_LEAD_MS / 1000 * spec.rate_hz)
        scans = collect(driver, want)
        assert len(scans) >= want
        assert emu.timer_ms() < p.TIMER_MODULUS - WRAP_LEAD_MS  # it wrapped while we streamed
        errors = [abs(s.stamp - source.nearest(s.stamp)[0]) for s in scans]
        assert max(errors) < STAMP_TOLERANCE_S
        assert np.all(np.diff([s.stamp for s in scans]) > 0)
        assert driver.sync is not None and driver.sync.round_trip < STAMP_TOLERANCE_S


def test_unplugged_then_reconnects_over_a_pty(desc, world, link_path):
    emu, _ = serve("front", desc, world, link=link_path)
    emu.start()
    try:
        with HokuyoLidar.from_url(emu.url, desc, "front", time.monotonic, backoff_s=(0.05, 0.2)) as driver:
            assert len(collect(driver, 2)) >= 2
            emu.stop()
            assert not link_path.exists()
            assert until(lambda: any("unplugged" in f or "timeout" in f for f in driver.faults()), DEADLINE_S)
            driver.poll(0.0)
            emu.start()
            assert len(collect(driver, 2)) >= 2, driver.faults()
            assert until(lambda: driver.faults() == (), DEADLINE_S), driver.faults()
            assert driver.stats.connects >= 2
    finally:
        emu.stop()


def test_unplugged_then_reconnects_over_tcp(desc, world):
    emu, _ = serve("top", desc, world, tcp=("127.0.0.1", 0))
    emu.start()
    port = emu.port
    try:
        with HokuyoLidar.from_url(emu.url, desc, "top", time.monotonic, backoff_s=(0.05, 0.2)) as driver:
            assert len(collect(driver, 4)) >= 4
            emu.stop()
            assert until(lambda: any("unplugged" in f for f in driver.faults()), DEADLINE_S), driver.faults()
            driver.poll(0.0)
            emu.tcp = ("127.0.0.1", port)
            emu.start()
            assert len(collect(driver, 4)) >= 4, driver.faults()
            assert until(lambda: driver.faults() == (), DEADLINE_S)
    finally:
        emu.stop()


def test_a_stream_that_stops_is_a_timeout_then_a_reconnect(desc, world, link_path):
    emu, _ = serve("top", desc, world, link=link_path)
    with emu, HokuyoLidar.from_url(emu.url, desc, "top", time.monotonic, backoff_s=(0.05, 0.2)) as driver:
        assert len(collect(driver, 4)) >= 4
        with emu._lock:  # the sensor goes quiet, its link still up (a stalled motor)
            emu._pty_conn.stream = None
        assert until(lambda: any("timeout" in f for f in driver.faults()), DEADLINE_S), driver.faults()
        assert driver.stats.timeouts >= 1
        assert len(collect(driver, 4)) >= 4  # it set the sensor up again
        assert until(lambda: driver.faults() == (), DEADLINE_S)


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_corrupted_scans_are_counted_and_skipped(transport, desc, world, link_path):
    corrupt = 3
    where = {"link": link_path} if transport == "pty" else {"tcp": ("127.0.0.1", 0)}
    emu, _ = serve("top", desc, world, **where)
    with emu, HokuyoLidar.from_url(emu.url, desc, "top", time.monotonic) as driver:
        assert len(collect(driver, 2)) >= 2
        emu.corrupt_scans(corrupt)
        assert until(lambda: driver.stats.checksum_errors >= corrupt, DEADLINE_S)
        assert any("bad checksum" in f for f in driver.faults())
        before = driver.stats.scans
        assert until(lambda: driver.stats.scans > before + 2, DEADLINE_S)  # the stream goes on
        assert driver.stats.checksum_errors == corrupt
        assert emu.stats.corrupted_blocks == corrupt


def test_sensor_error_status_is_a_fault(desc, world, link_path):
    emu, _ = serve("front", desc, world, link=link_path)
    with emu, HokuyoLidar.from_url(emu.url, desc, "front", time.monotonic) as driver:
        assert len(collect(driver, 1)) >= 1
        emu.fail_scans("50", 2)
        assert until(lambda: driver.stats.status_errors >= 2, DEADLINE_S)
        assert any("sensor error status 50" in f for f in driver.faults())
        assert len(collect(driver, 2)) >= 2


def test_a_model_that_is_not_the_described_one_is_refused(desc, world, link_path):
    emu, _ = serve("top", desc, world, link=link_path)
    with emu, HokuyoLidar.from_url(emu.url, desc, "front", time.monotonic) as driver:
        assert until(lambda: any("model mismatch" in f for f in driver.faults()), DEADLINE_S)
        assert "1081 steps, expected 682 beams" in " ".join(driver.faults())
        assert driver.poll(0.0) == []


def test_ms_two_character_distances(desc, world, link_path):
    emu, source = serve("front", desc, world, link=link_path)
    with emu, HokuyoLidar.from_url(emu.url, desc, "front", time.monotonic, chars=2) as driver:
        scans = collect(driver, 3)
        assert len(scans) >= 3
        assert emu.stats.by_command.get("MS") == 1
        limit = ((1 << (2 * p.BITS)) - 1) / 1000.0
        for s in scans:
            _, noisy, _ = source.nearest(s.stamp)
            short = np.isfinite(noisy) & (noisy <= limit)
            assert np.abs(s.ranges[short] - noisy[short]).max() <= 0.0005 + 1e-9
            assert np.all(np.isposinf(s.ranges[np.isfinite(noisy) & (noisy > limit + 0.001)]))


def test_commands_the_driver_does_not_send(desc, world):
    """Unknown commands, SCIP2.0, GD with the laser off and on, and TM out of order, as a sensor answers them."""
    emu, _ = serve("top", desc, world, tcp=("127.0.0.1", 0))
    with emu:
        ask = emu.handle_line
        assert ask(b"XX") == b"XX\n0Ee\n\n"
        assert ask(b"SCIP2.0") == b"SCIP2.0\n0Ee\n\n"
        assert ask(b"GD0000108001") == b"GD0000108001\n10Q\n\n"
        assert ask(b"BM;tag") == b"BM;tag\n00P\n\n"
        assert ask(b"BM") == b"BM\n02R\n\n"
        reply = p.parse_reply(p.split_reply(ask(b"GD0000108003"))[0])
        assert reply.status == p.OK and len(p.decode_scan_reply(reply, 3).values) == -(-1081 // 3)
        assert ask(b"TM1") == b"TM1\n04T\n\n"
        assert ask(b"TM0") == b"TM0\n00P\n\n" and ask(b"TM0") == b"TM0\n02R\n\n"
        assert ask(b"TM2") == b"TM2\n00P\n\n" and ask(b"TM2") == b"TM2\n03S\n\n"
        assert ask(b"TM9") == b"TM9\n01Q\n\n"


def test_bad_url_is_a_one_line_error(desc):
    with pytest.raises(LinkUrlError) as err:
        HokuyoLidar.from_url("scip:tcp://nowhere", desc, "top", time.monotonic)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="unknown LiDAR 'side'"):
        HokuyoLidar.from_url("scip:/dev/null", desc, "side", time.monotonic)


def test_a_missing_device_is_unplugged_and_poll_never_blocks(desc, tmp_path):
    with HokuyoLidar.from_url(f"scip:{tmp_path / 'absent'}", desc, "front", time.monotonic) as driver:
        assert until(lambda: any("unplugged: cannot open" in f for f in driver.faults()), DEADLINE_S)
        t0 = time.monotonic()
        assert driver.poll(0.0) == []
        assert time.monotonic() - t0 < STAMP_TOLERANCE_S


# -- clock drift ---------------------------------------------------------------------------------


def lateness_stream(ppm: float, seconds: float, rate_hz: float, seed: int = 0,
                    fixed_s: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arrival times, the synced (uncorrected) stamps and the true sampling times of scans from a
    sensor whose crystal runs ``ppm`` off: the stamp drifts by -ppm * t, each scan arrives a fixed
    time plus a one-sided (exponential) delay after it was sampled."""
    rng = np.random.default_rng(seed)
    true = np.arange(0.0, seconds, 1.0 / rate_hz)
    nominal = true * (1.0 + ppm * 1e-6)
    arrival = true + fixed_s + rng.exponential(0.002, true.shape)
    return arrival, nominal, true


@pytest.mark.parametrize("ppm", [100.0, -100.0, 1000.0, -1000.0])
def test_drift_tracker_keeps_stamps_true_from_the_scans_alone(ppm):
    from robot_agent.sensors.scip.driver import DriftTracker

    arrival, nominal, true = lateness_stream(ppm, 120.0, 40.0)
    tracker = DriftTracker()
    stamps = np.array([tracker.stamp(n, a) for n, a in zip(nominal, arrival)])
    learnt = true > 2.0  # two of its half-second bins
    assert np.abs(nominal - true)[-1] == pytest.approx(abs(ppm) * 1e-6 * true[-1], rel=0.01)  # 12 or 120 ms
    assert np.abs(stamps - true)[learnt].max() < 0.001 + abs(ppm) * 1e-6 * 2.0  # the learning's own drift
    assert np.abs(stamps - true)[true > 30.0].max() < 0.001
    assert np.all(np.diff(stamps) > 0)


def test_a_stalled_host_moves_the_stamps_by_at_most_the_rate_limit():
    from robot_agent.sensors.scip.driver import DRIFT_MAX_PPM, DriftTracker

    arrival, nominal, true = lateness_stream(0.0, 60.0, 40.0)
    stall = (true > 30.0) & (true < 33.0)
    arrival[stall] += 0.2  # three seconds of every scan 200 ms late
    tracker = DriftTracker()
    errors = np.abs(np.array([tracker.stamp(n, a) for n, a in zip(nominal, arrival)]) - true)
    assert errors[stall].max() < 0.001 + DRIFT_MAX_PPM * 1e-6 * 3.0 + 1e-9  # 6 ms, not 200
    assert errors[true > 50.0].max() < 0.001  # and it comes back


def test_a_drifting_sensor_clock_is_followed_end_to_end(desc, world):
    ppm = -1500.0  # a slow crystal, exaggerated so that seconds show it
    emu, source = serve("top", desc, world, tcp=("127.0.0.1", 0), clock_drift_ppm=ppm)
    spec = desc.sensors.lidar_top
    seconds = 8.0
    with emu, HokuyoLidar.from_url(emu.url, desc, "top", time.monotonic) as driver:
        scans = collect(driver, int(seconds * spec.rate_hz), timeout=DEADLINE_S + seconds)
        first = scans[0].stamp
        late = [s for s in scans if s.stamp - first > 2.0]
        errors = [abs(s.stamp - source.nearest(s.stamp)[0]) for s in late]
        assert max(errors) < STAMP_TOLERANCE_S
        elapsed = scans[-1].stamp - first
        assert -ppm * 1e-6 * elapsed > 2 * STAMP_TOLERANCE_S  # uncorrected, the stamps would be this far off
        assert driver.drift.correction == pytest.approx(-ppm * 1e-6 * elapsed, abs=STAMP_TOLERANCE_S)
