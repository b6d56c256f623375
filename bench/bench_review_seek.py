"""Review seeks in an hour-long mission: load time, and the slowest of 20 random seeks, forward and back.

The hour is built in process, in simulated time: a simulated survey (stop, sweep, drive, sweep;
both LiDARs and the detector) is recorded once, then tiled end to end to 60 minutes, its header
stamps moved on by one survey length per tile, into one mission file through MissionRecorder.
So that this runs in a few minutes on a shared 2-core machine, the hour is *sparse*: 1 top scan in
10 (4 Hz) and 1 front scan in 5 (2 Hz); odometry, joints, gamma and status at their full rates,
tf left out (review does not read it). A seek's cost is a snapshot restore plus at most one
snapshot interval of messages fed, so the bench also seeks in the dense source survey (every
scan): that is the figure for a full-rate hour, whose map is the same cell's.

    .venv/bin/python bench/bench_review_seek.py [MINUTES] [--dense]

``--dense`` tiles every scan (the real hour: about 8 minutes of indexing here).
"""

from __future__ import annotations

import random
import resource
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

from groundstation.recording.reader import read_messages
from groundstation.recording.writer import MissionMetadata, MissionRecorder
from groundstation.review import MissionReplay
from robot_agent.description import load_description
from robot_agent.model.urdf import build_urdf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from simulated_mission import record_simulated_mission  # noqa: E402  (the tests' mission fixture)

SOURCE_S = 40.0  # one survey: sweep, drive, sweep, drive back
KEEP_EVERY = {"scan_top": 10, "scan_front": 5}  # the sparse hour: 1 scan in N of these
LEFT_OUT = {"tf", "tf_static", "robot_description"}  # not replayed; the writer adds the latched ones itself
SEEKS = 20
_STAMP = struct.Struct("<iI")  # std_msgs/Header.stamp right after the 4-byte CDR header


def tile(source: Path, out: Path, minutes: float, dense: bool) -> tuple[int, float]:
    """Write ``minutes`` of ``source`` repeated, re-stamped; (messages written, tile period s)."""
    rows = []
    for rec in read_messages(source):
        topic = rec.topic.rsplit("/", 1)[-1]
        if topic in LEFT_OUT:
            continue
        sec, nsec = _STAMP.unpack_from(rec.data, 4)
        rows.append((topic, sec * 1_000_000_000 + nsec, rec.data))
    rows.sort(key=lambda r: r[1])
    first, last = rows[0][1], rows[-1][1]
    period_ns = last - first + 20_000_000  # the next tile starts one odom period after this one ends
    seen = dict.fromkeys(KEEP_EVERY, 0)
    desc = load_description()
    meta = MissionMetadata("MIRRAX", operator="bench", site="cell", robot_description=build_urdf(desc))
    written = 0
    with MissionRecorder(out, meta) as recorder:
        tiles = int(minutes * 60e9 // period_ns) + 1
        for k in range(tiles):
            shift = k * period_ns
            flushed = first + shift
            for topic, stamp, data in rows:
                if not dense and topic in KEEP_EVERY:
                    seen[topic] += 1
                    if seen[topic] % KEEP_EVERY[topic]:
                        continue
                ns = stamp + shift
                if ns - first > minutes * 60e9:
                    break
                payload = bytearray(data)
                _STAMP.pack_into(payload, 4, ns // 1_000_000_000, ns % 1_000_000_000)
                recorder.write(topic, bytes(payload), ns)
                written += 1
                if ns - flushed >= 1_000_000_000:  # chunks closed every mission second, as live
                    recorder.flush()
                    flushed = ns
    return written, period_ns / 1e9


def random_seeks(replay: MissionReplay, n: int, rng: random.Random) -> list[float]:
    """Wall seconds of n seeks alternating forward and back, to random times."""
    out = []
    for i in range(n):
        now = replay.t
        t = rng.uniform(now, replay.duration) if i % 2 == 0 else rng.uniform(0.0, now)
        t0 = time.perf_counter()
        replay.seek(t)
        out.append(time.perf_counter() - t0)
    return out


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    minutes = float(args[0]) if args else 60.0
    dense = "--dense" in sys.argv
    desc = load_description()
    rng = random.Random(12)
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "survey.mcap"
        t0 = time.perf_counter()
        record_simulated_mission(desc, source, SOURCE_S)
        print(f"source survey: {SOURCE_S:.0f} s simulated, {source.stat().st_size / 1e6:.1f} MB "
              f"(recorded in {time.perf_counter() - t0:.0f} s)", flush=True)

        hour = Path(tmp) / "hour.mcap"
        t0 = time.perf_counter()
        written, period = tile(source, hour, minutes, dense)
        kind = "dense: every scan" if dense else "sparse: top scans 4 Hz, front scans 2 Hz"
        print(f"{minutes:.0f}-minute mission ({kind}; the survey tiled every {period:.1f} s, no tf): "
              f"{written:,} messages, {hour.stat().st_size / 1e6:.0f} MB, written in {time.perf_counter() - t0:.0f} s",
              flush=True)

        before = rss_mb()
        t0 = time.perf_counter()
        replay = MissionReplay(hour, desc)
        load = time.perf_counter() - t0
        index = replay.load_s - replay.read_s
        snaps = replay.snapshots
        stored = replay._store.stored_bytes
        print(f"  load {load:.1f} s (read {replay.read_s:.1f} s, index {index:.1f} s = "
              f"{replay.duration / index:.0f}x real time); {len(snaps.snapshots)} snapshots every "
              f"{snaps.interval_s:g} s, {snaps.nbytes / 1e6:.0f} MB; payloads {stored / 1e6:.0f} MB on disk; "
              f"RSS {before:.0f} MB before the load, {rss_mb():.0f} MB after", flush=True)
        times = random_seeks(replay, SEEKS, rng)
        replay.close()
        print(f"  {SEEKS} random seeks, forward and back: slowest {max(times):.2f} s, "
              f"median {statistics.median(times):.2f} s", flush=True)

        replay = MissionReplay(source, desc)
        times = random_seeks(replay, SEEKS, rng)
        replay.close()
        print(f"dense source survey ({replay.duration:.0f} s, every scan), {SEEKS} random seeks: "
              f"slowest {max(times):.2f} s, median {statistics.median(times):.2f} s")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
