"""Subcommands of ``mirrax``: one module each, registered by mirrax.cli."""

from __future__ import annotations

import signal
import threading
import time


class CommandError(Exception):
    """A user-facing failure: printed as one line on stderr, exit code 2."""


def run_alone(register, name: str, argv: list[str] | None = None) -> int:
    """Run one subcommand, ``python -m mirrax.commands.<module>``, without importing the rest of the
    ``mirrax`` CLI (a benchmark or a test starts it faster so)."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="mirrax")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args([name, *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except CommandError as exc:
        print(f"mirrax {name}: {exc}", file=sys.stderr)
        return 2


class SignalStop:
    """SIGINT and SIGTERM ask the process to stop, safely; an Event's ``set``/``is_set``/``wait``.

    A Python signal handler runs in the main thread between two bytecodes, and that may be inside
    ``threading.Event.wait``, holding the lock of the Event's condition: a handler that called
    ``Event.set`` then waited for that lock for ever (seen: a SIGTERMed agent, orphaned by its
    killed demo, that never stopped). So the handler only records the signal, and :meth:`wait`
    looks for it every ``poll_s``. Other threads may :meth:`set` it as they would an Event.
    """

    def __init__(self, poll_s: float = 0.1) -> None:
        self.poll_s = poll_s
        self.signalled: int | None = None  # the signal that asked, if one did
        self._event = threading.Event()
        self._previous: dict = {}

    def install(self) -> SignalStop:
        """From now on (in the main thread) SIGINT and SIGTERM stop; :meth:`restore` undoes it."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _handle(self, signum: int, _frame: object) -> None:
        self.signalled = signum  # one store, no lock: see the class docstring

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self.signalled is not None or self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """True once stopped; False when ``timeout`` seconds passed first."""
        end = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            left = self.poll_s if end is None else min(self.poll_s, end - time.monotonic())
            if left <= 0:
                return False
            self._event.wait(left)
        return True


def serve_until_stopped(lines: list[str], stop=None, ready=None) -> None:
    """An emulator command's wait: SIGINT and SIGTERM (in the main thread) or ``stop`` (an Event
    another thread sets) end it. The handlers go in first, then the ``lines`` saying where it
    serves are printed and ``ready`` is set (a client told where may signal at once); the previous
    handlers come back after."""
    signals = SignalStop().install()
    try:
        for line in lines:
            print(line, flush=True)
        if ready is not None:
            ready.set()
        while not signals.wait(0.2):
            if stop is not None and stop.is_set():
                break
    finally:
        signals.restore()
