"""Control tables of Dynamixel models, kept as data: one TOML file per model beside this module.

A table lists every register of the model: address and size in bytes, access, memory area (EEPROM
or RAM), power-on value, signedness and the values a write may carry, all in raw register units
(the robot description gives the units' physical sizes). The driver takes addresses, sizes and
signedness from it; the emulator serves all of it. The description's ``servos.model`` selects the
file: ``XM430-W350-T`` is ``xm430_w350_t.toml``.

>>> table = load_control_table("XM430-W350-T")
>>> table["goal_position"].address, table["goal_position"].size, table.model_number
(116, 4, 1020)
"""

from __future__ import annotations

import functools
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from types import MappingProxyType
from typing import Any

from robot_agent.description import DescriptionError, Servos

__all__ = ["ControlTable", "ControlTableError", "Register", "control_table_for", "load_control_table"]

REGISTER_SIZES = frozenset({1, 2, 4})
ACCESS_MODES = {"R": False, "RW": True}  # access -> writable
MEMORY_AREAS = {"eeprom": True, "ram": False}  # the file's sections -> Register.eeprom
_ROW_KEYS = frozenset({"address", "size", "access", "initial", "signed", "range", "values", "limit"})


class ControlTableError(ValueError):
    """A control table file that is missing or malformed; the message names the model and the row."""


@dataclass(frozen=True)
class Register:
    """One register of a control table (raw register units)."""

    name: str
    address: int
    size: int  # bytes: 1, 2 or 4
    writable: bool
    eeprom: bool  # EEPROM area: writable only with torque off; kept over a reboot
    initial: int = 0  # the value at power-on
    signed: bool = False  # two's complement
    range: tuple[int, int] | None = None  # inclusive bounds of a write (None: anything of its size)
    values: frozenset[int] | None = None  # the only values a write may carry
    limit: str | None = None  # the register whose present value v bounds a write to [-v, v]

    @property
    def end(self) -> int:
        """The first address after this register."""
        return self.address + self.size


@dataclass(frozen=True)
class ControlTable:
    """The registers of one model, by name and by every byte address they cover."""

    model: str
    size: int  # bytes of the table, reserved addresses included
    registers: Mapping[str, Register]
    baud_codes: Mapping[int, int]  # bits per second -> Baud Rate register value
    by_address: Mapping[int, Register]

    def __getitem__(self, name: str) -> Register:
        try:
            return self.registers[name]
        except KeyError:
            raise KeyError(f"the {self.model} control table has no register {name!r}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.registers

    def __iter__(self) -> Iterator[Register]:
        return iter(self.registers.values())

    @property
    def model_number(self) -> int:
        """What the Model Number register of this model reads."""
        return self.registers["model_number"].initial

    def span(self, first: str, last: str) -> tuple[int, int]:
        """(address, length) of the contiguous bytes from register ``first`` through ``last``."""
        start, end = self[first].address, self[last].end
        if end <= start:
            raise ValueError(f"register {last!r} lies before {first!r} in the {self.model} control table")
        return start, end - start


def _table_file_name(model: str) -> str:
    return model.lower().replace("-", "_") + ".toml"


@functools.cache
def load_control_table(model: str) -> ControlTable:
    """The control table of ``model`` (e.g. ``"XM430-W350-T"``), read once from this package."""
    name = _table_file_name(model)
    source = resources.files(__package__).joinpath(name)
    if not source.is_file():
        have = sorted(p.name for p in resources.files(__package__).iterdir() if p.name.endswith(".toml"))
        raise ControlTableError(
            f"no control table for servo model {model!r} (no {name}; have {', '.join(have)})"
        )
    try:
        data = tomllib.loads(source.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ControlTableError(f"{name}: {exc}") from None
    return _parse(name, model, data)


def control_table_for(servos: Servos) -> ControlTable:
    """The table of the description's servo model, checked against its ``model_number``."""
    try:
        table = load_control_table(servos.model)
    except ControlTableError as exc:
        raise DescriptionError(f"servos.model: {exc}") from None
    if table.model_number != servos.model_number:
        raise DescriptionError(
            f"servos.model_number: {servos.model_number}, but a {servos.model} reports {table.model_number}"
        )
    return table


# -- reading the file ----------------------------------------------------------------------------


def _parse(file: str, model: str, data: dict[str, Any]) -> ControlTable:
    if data.get("model") != model:
        raise ControlTableError(f"{file}: model is {data.get('model')!r}, expected {model!r}")
    size = data.get("size")
    if not isinstance(size, int) or size <= 0:
        raise ControlTableError(f"{file}: size must be a positive number of bytes, got {size!r}")
    registers: dict[str, Register] = {}
    for area, eeprom in MEMORY_AREAS.items():
        for name, row in data.get(area, {}).items():
            if name in registers:
                raise ControlTableError(f"{file}: register {name!r} is listed twice")
            registers[name] = _register(file, name, row, eeprom)
    by_address: dict[int, Register] = {}
    for r in registers.values():
        if r.end > size:
            raise ControlTableError(f"{file}: {r.name} ends at {r.end}, past the table's {size} bytes")
        for a in range(r.address, r.end):
            if a in by_address:
                raise ControlTableError(f"{file}: {r.name} overlaps {by_address[a].name} at address {a}")
            by_address[a] = r
    for r in registers.values():
        if r.limit is not None and r.limit not in registers:
            raise ControlTableError(f"{file}: {r.name}.limit names no register ({r.limit!r})")
    if "model_number" not in registers:
        raise ControlTableError(f"{file}: no model_number register")
    try:
        baud_codes = {int(bps): int(code) for code, bps in data.get("baud_rate_bps", {}).items()}
    except (TypeError, ValueError):
        raise ControlTableError(f"{file}: baud_rate_bps maps register values to bits per second") from None
    return ControlTable(
        model,
        size,
        MappingProxyType(dict(sorted(registers.items(), key=lambda kv: kv[1].address))),
        MappingProxyType(baud_codes),
        MappingProxyType(by_address),
    )


def _register(file: str, name: str, row: Any, eeprom: bool) -> Register:
    where = f"{file}: register {name}"
    if not isinstance(row, dict):
        raise ControlTableError(f"{where}: expected a table of address, size, access...")
    unknown = sorted(set(row) - _ROW_KEYS)
    if unknown:
        raise ControlTableError(f"{where}: unknown field {unknown[0]!r}")
    address, size, access = row.get("address"), row.get("size"), row.get("access")
    if not isinstance(address, int) or address < 0:
        raise ControlTableError(f"{where}: address must be a non-negative integer, got {address!r}")
    if size not in REGISTER_SIZES:
        raise ControlTableError(f"{where}: size must be 1, 2 or 4 bytes, got {size!r}")
    if access not in ACCESS_MODES:
        raise ControlTableError(f"{where}: access must be 'R' or 'RW', got {access!r}")
    bounds = row.get("range")
    if bounds is not None and not (len(bounds) == 2 and bounds[0] <= bounds[1]):
        raise ControlTableError(f"{where}: range must be [lo, hi], got {bounds!r}")
    values = row.get("values")
    return Register(
        name,
        address,
        size,
        ACCESS_MODES[access],
        eeprom,
        int(row.get("initial", 0)),
        bool(row.get("signed", False)),
        (int(bounds[0]), int(bounds[1])) if bounds is not None else None,
        frozenset(int(v) for v in values) if values is not None else None,
        row.get("limit"),
    )
