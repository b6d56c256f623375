"""Reading mission files, whole, truncated or damaged, and repairing them into a new file.

Reading walks the records in order (:mod:`~groundstation.recording.recovery`): a truncated file
yields every message of its complete chunks, and damage is read past, not stopped at; the
:class:`ReadReport` says what was lost (damaged byte ranges, the log-time ranges either side,
how many messages) and where an unfinished tail begins. :func:`repair` writes what could be read
as a new finished file, ``NAME.repaired.mcap``; it never writes over the original.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, McapRecord, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from groundstation.recording.read_report import DamagedRange, MissionFileError, ReadReport
from groundstation.recording.recovery import walk_file
from groundstation.recording.writer import PROFILE

__all__ = ["DamagedRange", "MissionFileError", "ReadReport", "RecordedMessage", "RepairError", "inspect",
           "read_messages", "read_records", "repair", "repair_target", "repaired_path"]


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    topic: str  # ROS topic, /<ns>/<name>
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class RepairError(ValueError):
    """A repair that cannot be done as asked (its output exists); one line."""


def read_records(path: Path, report: ReadReport | None = None) -> Iterator[McapRecord]:
    """Every Schema, Channel, Message, Metadata and Attachment record that can be read, in file order.

    A message comes after its channel (and schema) are yielded; one whose channel is defined only
    later in the file waits for it. A file that is not MCAP raises :class:`MissionFileError`.
    """
    path = Path(path)
    return walk_file(path, report if report is not None else ReadReport(path))


def read_messages(path: Path, report: ReadReport | None = None,
                  on_record: Callable[[object], None] | None = None) -> Iterator[RecordedMessage]:
    """Every message that can be read, in file order. Fills ``report`` as it goes.

    Damage is read past (``report.damaged``); a truncated tail ends the iteration
    (``report.error`` says where); a file that is not MCAP raises :class:`MissionFileError`.
    ``on_record`` sees every record :func:`read_records` yields.
    """
    path = Path(path)
    report = report if report is not None else ReadReport(path)
    channels: dict[int, Channel] = {}
    for record in read_records(path, report):
        if on_record is not None:
            on_record(record)
        if isinstance(record, Message):
            ch = channels[record.channel_id]
            yield RecordedMessage(ch.topic, report.topics.get(ch.topic, ""), record.log_time,
                                  record.publish_time, record.data)
        elif isinstance(record, Channel):
            channels[record.id] = record


def inspect(path: Path) -> ReadReport:
    """Read the whole file for its report (counts, metadata, what was lost, whether it was finished)."""
    report = ReadReport(Path(path))
    for _ in read_records(path, report):
        pass
    return report


def repaired_path(path: Path) -> Path:
    """Where a repair goes by default: ``NAME.repaired.mcap`` next to the original."""
    path = Path(path)
    return path.with_name(f"{path.stem}.repaired.mcap")


def repair_target(path: Path, out: Path | None = None) -> Path:
    """Where :func:`repair` will write; :class:`RepairError` if that file exists (it is never overwritten)."""
    target = Path(out) if out is not None else repaired_path(path)
    if target.exists():
        hint = "" if out is not None else "; give --out NEW.mcap"
        raise RepairError(f"{target}: exists; a repair never overwrites a file{hint}")
    return target


def repair(path: Path, out: Path | None = None) -> ReadReport:
    """Write what can be read of ``path`` as a finished MCAP (summary, footer, end metadata) to ``out``.

    ``out`` defaults to :func:`repaired_path`; the original is never written, and an existing
    output is refused (:class:`RepairError`). The ``mission_end`` metadata of the new file says it
    was repaired and what was lost. Returns the report of the read.
    """
    path = Path(path)
    target = repair_target(path, out)
    report = ReadReport(path)
    records = read_records(path, report)
    first = next(records, None)  # a file that is not MCAP fails here, before anything is written
    try:
        f = target.open("xb")  # "x": never over a file that appeared meanwhile
    except OSError as exc:
        raise RepairError(f"{target}: cannot create: {exc.strerror}") from None
    try:
        with f:
            _write_repaired(f, path, report, records if first is None else _chain(first, records))
    except BaseException:
        target.unlink(missing_ok=True)  # no half-written repair left behind
        raise
    return report


def _write_repaired(f: io.BufferedWriter, path: Path, report: ReadReport, records: Iterator[McapRecord]) -> None:
    w = Writer(f, compression=CompressionType.ZSTD)
    w.start(profile=PROFILE, library="mirrax repair")
    new_schema: dict[int, int] = {}
    new_channel: dict[int, int] = {}
    end: dict[str, str] | None = None
    for record in records:
        if isinstance(record, Schema):
            new_schema[record.id] = w.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            new_channel[record.id] = w.register_channel(record.topic, record.message_encoding,
                                                        new_schema.get(record.schema_id, 0), dict(record.metadata))
        elif isinstance(record, Message):
            w.add_message(new_channel[record.channel_id], record.log_time, record.data, record.publish_time,
                          record.sequence)
        elif isinstance(record, Metadata):
            if record.name == "mission_end":
                end = dict(record.metadata)  # rewritten below, with what the repair found
            else:
                w.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
    w.add_metadata("mission_end", _repaired_end(path, report, end))
    w.finish()


def _chain(first: McapRecord, rest: Iterator[McapRecord]) -> Iterator[McapRecord]:
    yield first
    yield from rest


def _repaired_end(path: Path, report: ReadReport, end: dict[str, str] | None) -> dict[str, str]:
    lost = report.messages_lost
    meta = dict(end) if end is not None else {"messages": str(report.messages)}
    meta.update({
        "repaired": "true",
        "repaired_from": path.name,
        "messages_kept": str(report.messages),
        "messages_lost": "unknown" if lost is None else str(lost),
        "lost": report.describe_loss(),
        "damaged_bytes": ", ".join(f"{d.start}-{d.end}" for d in report.damaged),
        "lost_time_s": ", ".join(report.lost_spans()),
        "reason": report.error or ("finished without an end record" if end is None else "finished"),
    })
    if report.truncated_at is not None:
        meta["unfinished_tail_from_byte"] = str(report.truncated_at)
    return meta
