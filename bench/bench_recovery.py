"""Messages kept from a mission with 16 bytes flipped at one third of the file, and what the repair keeps.

Records a ~60 s simulated survey in-process (the tests' fixture, recorded as a live recording at real
speed would be: one clock, a chunk a second), flips 16 bytes at one third of the file, then reads
it, and repairs it into ``NAME.repaired.mcap``. Also
prints what a reader that stops at the first damaged record would have kept (the reader before
resync: 5,769 of 17,352 messages on the 12 MB mission of issue 12).
"""

from __future__ import annotations

import io
import sys
import tempfile
import time
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from groundstation.recording import writer
from groundstation.recording.reader import ReadReport, inspect, read_messages, repair, repaired_path
from robot_agent.description import load_description

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import simulated_mission  # noqa: E402  (the tests' mission fixture)

SECONDS = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
FLIPPED_BYTES = 16


class RealTimeRecorder(writer.MissionRecorder):
    """As a live recording at real speed: a chunk closed every second of mission time (the
    simulation runs faster than the wall clock the writer's own flush follows)."""

    flushed_s: int | None = None

    def write(self, topic: str, payload: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        if log_time_ns is not None and log_time_ns // 10**9 != self.flushed_s:
            if self.flushed_s is not None:
                self.flush()
            self.flushed_s = log_time_ns // 10**9
        super().write(topic, payload, log_time_ns, publish_time_ns)


def main() -> None:
    desc = load_description()
    with tempfile.TemporaryDirectory() as tmp:
        pristine = Path(tmp) / "survey.mcap"
        simulated_mission.MissionRecorder = RealTimeRecorder  # type: ignore[misc]
        t0 = time.perf_counter()
        simulated_mission.record_simulated_mission(desc, pristine, SECONDS, start_time=time.time())
        t_rec = time.perf_counter() - t0
        data = bytearray(pristine.read_bytes())
        total = inspect(pristine).messages
        at = len(data) // 3
        for i in range(at, at + FLIPPED_BYTES):
            data[i] ^= 0xFF
        damaged = Path(tmp) / "damaged.mcap"
        damaged.write_bytes(bytes(data))
        t0 = time.perf_counter()
        report = ReadReport(damaged)
        kept = sum(1 for _ in read_messages(damaged, report))
        t_read = time.perf_counter() - t0
        first = report.damaged[0].start if report.damaged else len(data)
        before_first = _messages_before(pristine, first)
        t0 = time.perf_counter()
        repair(damaged)
        t_repair = time.perf_counter() - t0
        fixed = inspect(repaired_path(damaged))
    print(f"simulated mission: {SECONDS:.0f} s, {total} messages, {len(data) / 1e6:.1f} MB (recorded in {t_rec:.1f} s)")
    print(f"  {FLIPPED_BYTES} bytes flipped at byte {at} (one third)")
    print(f"  read:   kept {kept} / {total} messages ({100 * kept / total:.1f} %), {report.describe_loss()} "
          f"(read in {t_read:.2f} s)")
    print(f"  a reader stopping at the first damaged record keeps {before_first} / {total} "
          f"({100 * before_first / total:.1f} %)")
    print(f"  repair: {fixed.messages} messages in the repaired file, "
          f"{'complete' if fixed.complete else 'NOT complete'} (repaired in {t_repair:.2f} s)")


def _messages_before(path: Path, offset: int) -> int:
    """Messages of the pristine file in chunks that end before ``offset``: what a stop-at-damage reader keeps."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        n = 0
        for ci in summary.chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= offset:
                f.seek(ci.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(ci.chunk_length - 9))))
                n += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
    return n


if __name__ == "__main__":
    main()
