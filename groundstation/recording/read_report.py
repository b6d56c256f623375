"""What a read of a mission file found: messages kept, byte ranges damaged, what was lost and when."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(slots=True)
class DamagedRange:
    """Bytes ``start`` to ``end`` (exclusive) could not be read; reading resumed at ``end``."""

    start: int
    end: int
    reason: str
    in_summary: bool = False  # in the summary or end records: no message is stored there
    chunks_lost: int | None = None  # chunks the summary indexes in the range; None: no summary to say
    # Log time lost: the lost chunks' own bounds from the summary's index; without an index, from the
    # latest message read before the range to the first read after it (None: none was).
    lost_from_ns: int | None = None
    lost_to_ns: int | None = None

    @property
    def loses_messages(self) -> bool:
        return not self.in_summary and self.chunks_lost != 0


@dataclass(slots=True)
class ReadReport:
    path: Path
    messages: int = 0  # messages read (kept)
    finished: bool = False  # the footer was reached: the writer finished the file
    error: str | None = None  # the first thing that went wrong (damage, or where the file ends early)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)  # ROS topic -> msgtype
    damaged: list[DamagedRange] = field(default_factory=list)
    truncated_at: int | None = None  # where an unfinished tail (a killed writer's last record) begins
    messages_expected: int | None = None  # the summary's statistics, when it passes its CRC
    messages_orphaned: int = 0  # read, but their channel is defined nowhere readable: lost
    start_ns: int | None = None  # mission start in log time (statistics, else the first message read)
    end_ns: int | None = None

    @property
    def complete(self) -> bool:
        """Finished by its writer and every byte read: nothing to repair."""
        return self.finished and not self.damaged

    @property
    def messages_lost(self) -> int | None:
        """Messages that were in the file and could not be read; None when that cannot be known."""
        if self.messages_expected is not None:
            return max(0, self.messages_expected - self.messages)
        if any(d.loses_messages for d in self.damaged):
            return None
        return self.messages_orphaned

    @property
    def lost_anything(self) -> bool:
        lost = self.messages_lost
        return lost is None or lost > 0

    def seconds(self, ns: int | None) -> float | None:
        """Log time as seconds from the mission start."""
        if ns is None or self.start_ns is None:
            return None
        return (ns - self.start_ns) / 1e9

    def lost_time_ranges_s(self) -> list[tuple[float | None, float | None]]:
        """(from, to) s from the mission start of each gap that lost messages; None: the start / the end."""
        return [(self.seconds(d.lost_from_ns), self.seconds(d.lost_to_ns))
                for d in self.damaged if d.loses_messages]

    def lost_spans(self) -> list[str]:
        """The lost time ranges as text, ``12.0-13.1`` (s from the mission start)."""
        return [f"{format_s(a, 'start')}-{format_s(b, 'end')}" for a, b in self.lost_time_ranges_s()]

    def describe_loss(self) -> str:
        """One line: what was lost and when, or that nothing was."""
        lost = self.messages_lost
        if lost == 0:
            text = "nothing lost"
            if any(d.in_summary for d in self.damaged):
                text += " (the summary section is damaged; every message read)"
            elif self.damaged:
                text += " (the damaged bytes held no chunk)"
        else:
            of = f" of {self.messages_expected}" if self.messages_expected is not None else ""
            text = f"lost {'an unknown number of' if lost is None else lost}{of} messages"
            if spans := self.lost_spans():
                text += " at " + ", ".join(spans) + " s"
            if self.messages_orphaned:
                text += f" ({self.messages_orphaned} of them read but on a channel defined nowhere readable)"
            bad = [d for d in self.damaged if d.loses_messages]
            if bad:
                text += "; damaged bytes " + ", ".join(f"{d.start}-{d.end}" for d in bad)
        return text

    def summary(self) -> str:
        if self.complete:
            state = "complete"
        elif self.damaged:
            state = f"damaged: kept {self.messages}, {self.describe_loss()}"
            if not self.finished:
                tail = self.truncated_at
                state += "; no footer" if tail is None else f"; unfinished tail from byte {tail}"
        else:
            state = f"truncated ({self.error})"
        return f"{self.path}: {self.messages} messages on {len(self.topics)} topics, {state}"


def format_s(value: float | None, missing: str) -> str:
    return missing if value is None else f"{value:.1f}"


class MissionFileError(ValueError):
    """A file that is not a MIRRAX mission at all (not MCAP, unreadable)."""
