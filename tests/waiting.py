"""Waiting on a condition with a deadline, never a fixed sleep (the machines are shared and busy)."""

from __future__ import annotations

import time
from collections.abc import Callable


def until(pred: Callable[[], object], timeout: float = 5.0, step: float = 0.005) -> bool:
    """Poll ``pred`` every ``step`` s until it is true (True) or ``timeout`` s pass (its last value)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())
