"""Which files are one mission: the parts a rotated recording was split into.

The recorder (:mod:`groundstation.recording.writer`) names a mission's first file ``BASE.mcap``
and the parts after it ``BASE-002.mcap``, ``BASE-003.mcap``...; every part opens with a
``mission`` metadata record that carries the mission's ``start`` and the part's number. A file
is a part of a mission when its name has the mission's base *and* its record the mission's start
(a name alone could be a stale part of an earlier mission recorded under the same name). A file
without that record is a mission of its own.

:func:`find_mission` takes a file (any part) or a folder holding one mission, and gives the parts
in order with the numbers missing between them. Only the head of each file is read (the record
comes before the first message), so looking over a folder of long missions is quick.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.recording.reader import MissionFileError, ReadReport, read_messages

# BASE.mcap or BASE-NNN.mcap; the base is lazy so that "a-b-002" is part 2 of "a-b".
PART_NAME = re.compile(r"^(?P<base>.+?)(?:-(?P<number>\d{3,}))?\.mcap$", re.IGNORECASE)


class ReviewError(ValueError):
    """A mission that cannot be reviewed (no such file, not a mission, no odometry); one line."""


@dataclass(frozen=True, slots=True)
class MissionPart:
    path: Path
    number: int  # 1 for the first part (and for a file that is not a part of anything)
    mission: tuple[str, str, str] | None  # (start, robot, namespace) of its mission record; None: none


@dataclass(slots=True)
class MissionFiles:
    name: str  # the mission's base name
    parts: list[MissionPart]  # present parts, by number
    missing: list[int] = field(default_factory=list)  # part numbers absent before the last present one
    left_out: list[str] = field(default_factory=list)  # files named like parts that are not of this mission

    @property
    def paths(self) -> list[Path]:
        return [p.path for p in self.parts]


def read_part(path: Path) -> MissionPart:
    """The part a file says it is, from its head; MissionFileError when it is not MCAP."""
    report = ReadReport(path)
    messages = read_messages(path, report)
    try:
        next(messages, None)  # the mission record precedes the first message
    finally:
        messages.close()
    record = report.metadata.get("mission")
    if record is None or not record.get("start"):
        return MissionPart(path, 1, None)
    try:
        number = max(1, int(record.get("part", "1")))
    except ValueError:
        number = 1
    return MissionPart(path, number, (record["start"], record.get("robot", ""), record.get("namespace", "")))


def _base_name(part: MissionPart) -> str:
    """The mission's base from a part's name, when the name carries the part's own number."""
    hit = PART_NAME.match(part.path.name)
    if hit is None:
        return part.path.stem
    number = hit.group("number")
    if number is None:
        return hit.group("base") if part.number == 1 else part.path.stem
    return hit.group("base") if int(number) == part.number else part.path.stem


def _expected_name(base: str, number: int) -> str:
    return f"{base}.mcap" if number == 1 else f"{base}-{number:03d}.mcap"


def _named_like(folder: Path, base: str) -> list[Path]:
    out = []
    for p in sorted(folder.glob("*.mcap")):
        hit = PART_NAME.match(p.name)
        if p.name == f"{base}.mcap" or (hit is not None and hit.group("base") == base and hit.group("number")):
            out.append(p)
    return out


def _assemble(name: str, parts: list[MissionPart], left_out: list[str]) -> MissionFiles:
    """Parts by number: one file per number (the one with the recorder's name for it), the gaps."""
    by_number: dict[int, MissionPart] = {}
    for part in sorted(parts, key=lambda p: (p.number, p.path.name != _expected_name(name, p.number), p.path.name)):
        if part.number in by_number:
            kept = by_number[part.number].path.name
            left_out.append(f"{part.path.name}: another copy of part {part.number} ({kept})")
            continue
        by_number[part.number] = part
    numbers = sorted(by_number)
    missing = [n for n in range(1, numbers[-1]) if n not in by_number]
    return MissionFiles(name, [by_number[n] for n in numbers], missing, left_out)


def _mission_of_file(path: Path) -> MissionFiles:
    try:
        given = read_part(path)
    except MissionFileError as exc:
        raise ReviewError(str(exc).splitlines()[0]) from None
    if given.mission is None:
        return MissionFiles(path.stem, [given])
    base = _base_name(given)
    parts, left_out = [given], []
    for other in _named_like(path.parent, base):
        if other.resolve() == path.resolve():
            continue
        try:
            part = read_part(other)
        except (MissionFileError, OSError):
            left_out.append(f"{other.name}: not readable as MCAP")
            continue
        if part.mission != given.mission:
            started = part.mission[0] if part.mission else "at an unrecorded time"
            left_out.append(f"{other.name}: a part of another mission (started {started})")
            continue
        parts.append(part)
    return _assemble(base, parts, left_out)


def _mission_of_folder(folder: Path) -> MissionFiles:
    files = sorted(folder.glob("*.mcap"))
    groups: dict[object, list[MissionPart]] = {}
    unreadable = 0
    for path in files:
        try:
            part = read_part(path)
        except (MissionFileError, OSError):
            unreadable += 1
            continue
        key = part.mission if part.mission is not None else path
        groups.setdefault(key, []).append(part)
    if not groups:
        n = len(files)
        why = f"{n} .mcap file{'s' if n > 1 else ''}, none readable" if files else "no .mcap file in it"
        raise ReviewError(f"{folder}: no mission in the folder ({why})")
    if len(groups) > 1:
        names = sorted(_base_name(min(g, key=lambda p: p.number)) for g in groups.values())
        raise ReviewError(f"{folder}: {len(groups)} missions in the folder ({names[0]} ... {names[-1]}): "
                          "give one of their files")
    (parts,) = groups.values()
    first = min(parts, key=lambda p: p.number)
    return _assemble(_base_name(first), parts, [])


def find_mission(path: Path | str) -> MissionFiles:
    """The mission that ``path`` (a part, or a folder holding one mission) belongs to."""
    path = Path(path)
    if not path.exists():
        raise ReviewError(f"{path}: no such file or folder")
    if path.is_dir():
        return _mission_of_folder(path)
    return _mission_of_file(path)


__all__ = ["MissionFiles", "MissionPart", "ReviewError", "find_mission", "read_part"]
