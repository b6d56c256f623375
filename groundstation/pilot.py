"""One pilot at a time: the browser that may command the robot. Every other browser observes.

The lock is keyed by viser client id. Taking control succeeds only when nobody holds it; the
pilot releases it explicitly or by disconnecting. Listeners hear every change (to re-enable or
disable each browser's controls and, on losing the pilot, to stop the robot).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

ChangeListener = Callable[[int | None, int | None], None]  # (old pilot, new pilot)


class PilotLock:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pilot: int | None = None
        self._listeners: list[ChangeListener] = []

    @property
    def pilot(self) -> int | None:
        with self._lock:
            return self._pilot

    def is_pilot(self, client_id: int | None) -> bool:
        with self._lock:
            return client_id is not None and self._pilot == client_id

    def on_change(self, listener: ChangeListener) -> None:
        self._listeners.append(listener)

    def take(self, client_id: int) -> bool:
        """Become the pilot; False if another client holds control."""
        with self._lock:
            if self._pilot is not None and self._pilot != client_id:
                return False
            old, self._pilot = self._pilot, client_id
        if old != client_id:
            self._notify(old, client_id)
        return True

    def release(self, client_id: int) -> bool:
        """Give up control (a no-op, False, for a client that is not the pilot)."""
        with self._lock:
            if self._pilot != client_id:
                return False
            self._pilot = None
        self._notify(client_id, None)
        return True

    def _notify(self, old: int | None, new: int | None) -> None:
        for listener in list(self._listeners):
            listener(old, new)
