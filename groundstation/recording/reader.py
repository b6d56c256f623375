"""Reading mission files, whole or truncated, and repairing a file whose writer was killed.

Reading is sequential (the MCAP stream reader, chunk CRCs checked), so it needs no summary
section: a file cut off at any byte yields every message of its complete chunks, and the
:class:`ReadReport` says where and why it stopped.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from groundstation.recording.writer import PROFILE


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    topic: str  # ROS topic, /<ns>/<name>
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(slots=True)
class ReadReport:
    path: Path
    messages: int = 0
    complete: bool = False  # the footer was reached: the writer finished the file
    error: str | None = None  # why reading stopped early
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)  # ROS topic -> msgtype

    def summary(self) -> str:
        state = "complete" if self.complete else f"truncated ({self.error})"
        return f"{self.path}: {self.messages} messages on {len(self.topics)} topics, {state}"


class MissionFileError(ValueError):
    """A file that is not a MIRRAX mission at all (not MCAP, unreadable)."""


def read_messages(path: Path, report: ReadReport | None = None,
                  on_record: Callable[[object], None] | None = None) -> Iterator[RecordedMessage]:
    """Every message that can be read, in file order. Fills ``report`` as it goes.

    A truncated or damaged tail ends the iteration (``report.error`` says why); a file that is
    not MCAP raises :class:`MissionFileError`.
    """
    path = Path(path)
    report = report if report is not None else ReadReport(path)
    try:
        stream = path.open("rb")
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot open: {exc.strerror}") from None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with stream:
        reader = StreamReader(stream, validate_crcs=True)
        records = reader.records
        first = True
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, struct.error, zstandard.ZstdError, ValueError, EOFError, OSError, IndexError,
                    KeyError) as exc:
                if first:
                    raise MissionFileError(f"{path}: not an MCAP file ({type(exc).__name__})") from None
                report.error = _why(exc, stream, path)
                return
            first = False
            if on_record is not None:
                on_record(record)
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                schema = schemas.get(record.schema_id)
                report.topics[record.topic] = schema.name if schema else ""
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is None:
                    continue
                report.messages += 1
                yield RecordedMessage(ch.topic, report.topics.get(ch.topic, ""), record.log_time,
                                      record.publish_time, record.data)
            elif isinstance(record, Metadata):
                report.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                report.attachments[record.name] = record.data
            elif isinstance(record, Footer):
                report.complete = True


def _why(exc: BaseException, stream, path: Path) -> str:
    try:
        where = stream.tell()
        size = os.path.getsize(path)
    except OSError:
        return f"{type(exc).__name__}: {exc}".splitlines()[0]
    return f"unreadable after byte {where} of {size} ({type(exc).__name__})"


def inspect(path: Path) -> ReadReport:
    """Read the whole file for its report (counts, metadata, whether it was finished)."""
    report = ReadReport(Path(path))
    for _ in read_messages(path, report):
        pass
    return report


def repair(path: Path, out: Path | None = None) -> ReadReport:
    """Rewrite what can be read of ``path`` as a finished MCAP (summary, footer, end metadata).

    Writes to ``out`` (default: replace ``path`` via a temporary file next to it, so the
    original is kept until the repaired copy is complete). Returns the report of the read.
    """
    path = Path(path)
    target = out or path.with_suffix(".repairing.mcap")
    report = ReadReport(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with target.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="mirrax repair")
        new_schema: dict[int, int] = {}
        new_channel: dict[int, int] = {}

        def copy(record: object) -> None:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                w.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)

        for _msg in read_messages(path, report, on_record=copy):
            pass
        # Second pass for the messages: channels must be registered before their messages.
        for cid, ch in channels.items():
            s = schemas.get(ch.schema_id)
            if s is not None and s.id not in new_schema:
                new_schema[s.id] = w.register_schema(s.name, s.encoding, s.data)
            new_channel[cid] = w.register_channel(ch.topic, ch.message_encoding, new_schema.get(ch.schema_id, 0),
                                                  dict(ch.metadata))
        replay = ReadReport(path)
        topic_channel = {ch.topic: cid for cid, ch in channels.items()}
        for seq, msg in enumerate(read_messages(path, replay)):
            w.add_message(new_channel[topic_channel[msg.topic]], msg.log_time_ns, msg.data, msg.publish_time_ns, seq)
        if "mission_end" not in report.metadata:
            w.add_metadata("mission_end", {"repaired": "true", "messages": str(report.messages),
                                           "reason": report.error or "finished without an end record"})
        w.finish()
    if out is None:
        os.replace(target, path)
    return report
