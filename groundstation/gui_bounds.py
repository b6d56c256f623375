"""Server-side ranges for the GUI's numeric controls, and the choices of its option controls.

viser applies whatever a browser sends to a control's state and does not clamp: a client can set
vx = 100 (and can rewrite the control's own min and max as well). So the station keeps the range
it gave each control, here, on the server; every command reads values through
:meth:`GuiBounds.value` (clamped into that range; a non-finite number reads as the last good
value), and a browser's out-of-range value is put back into range in the GUI too.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import Any

log = logging.getLogger("mirrax.station.gui")


@dataclass
class _Range:
    lo: float
    hi: float
    step: float | None
    good: float


class GuiBounds:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ranges: dict[int, _Range] = {}
        self._choices: dict[int, tuple[str, ...]] = {}
        self.clamped = 0  # values a browser sent out of range (or not finite)

    def number(self, handle: Any) -> Any:
        """Keep ``handle``'s range as the station made it (its min, max, step and value now)."""
        lo, hi = float(handle.min), float(handle.max)
        step = getattr(handle, "step", None)
        with self._lock:
            self._ranges[id(handle)] = _Range(lo, hi, step, min(max(float(handle.value), lo), hi))
        handle.on_update(self._snap_back)
        return handle

    def choice(self, handle: Any, options: tuple[str, ...]) -> Any:
        """Keep the options a button group or dropdown was made with."""
        with self._lock:
            self._choices[id(handle)] = tuple(options)
        return handle

    def value(self, handle: Any) -> float:
        """The control's value, within the station's range for it."""
        with self._lock:
            r = self._ranges[id(handle)]
            raw = handle.value
            try:
                v = float(raw)
            except (TypeError, ValueError):
                v = math.nan
            if not math.isfinite(v):
                return r.good
            r.good = min(max(v, r.lo), r.hi)
            return r.good

    def chosen(self, handle: Any) -> str | None:
        """The option chosen, or None if it is not one the control was made with."""
        with self._lock:
            options = self._choices[id(handle)]
        value = handle.value
        return value if isinstance(value, str) and value in options else None

    def _snap_back(self, event: Any) -> None:
        if event.client_id is None:
            return  # the server set it: in range by construction
        handle = event.target
        with self._lock:
            r = self._ranges.get(id(handle))
        if r is None:
            return
        if (float(handle.min), float(handle.max)) != (r.lo, r.hi):
            handle.min, handle.max = r.lo, r.hi  # a client rewrote the range itself
        if r.step is not None and getattr(handle, "step", r.step) != r.step:
            handle.step = r.step
        try:
            v = float(handle.value)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v) or not r.lo <= v <= r.hi:
            self.clamped += 1
            fixed = self.value(handle)
            log.warning("client %s set %r to %r, outside [%g, %g]: clamped to %g", event.client_id,
                        getattr(handle, "label", "?"), handle.value, r.lo, r.hi, fixed)
            handle.value = fixed
