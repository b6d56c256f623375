"""The pseudo-terminal side shared by the device emulators (Dynamixel bus, SCIP sensor, Jrk).

Each emulator serves its protocol on a pty whose slave a client opens as it would a USB adapter,
optionally through a symlink at a fixed path. The plumbing is the same for all of them, so it lives
here: open the pty (raw), link its slave atomically (a symlink to a temporary name, then
``os.replace``, so a client never sees the link missing or half made; a path that exists and is not
a symlink is never replaced), a wake pipe that interrupts the serving thread's ``select``, and on
close the fds closed and the link removed if it still points at our pty. :class:`PtyServer` adds
the serving thread's lifecycle for an emulator that serves only a pty.
"""

from __future__ import annotations

import contextlib
import os
import threading
import tty
from pathlib import Path
from typing import Self

__all__ = ["PtyEndpoint", "PtyServer"]


class PtyEndpoint:
    """A raw pty, an optional symlink to its slave and a wake pipe.

    ``error`` is the exception class raised for a link that cannot be made and for :attr:`path`
    before :meth:`open_pty` (with ``unopened`` as its message)."""

    def __init__(
        self,
        link: str | os.PathLike[str] | None,
        *,
        error: type[Exception] = RuntimeError,
        unopened: str = "emulator not started",
    ) -> None:
        self.link = Path(link) if link is not None else None
        self.error = error
        self.unopened = unopened
        self.master = self.slave = -1
        self.wake_r = self.wake_w = -1
        self.name: str | None = None  # the pty slave; kept after close

    def open_wake(self) -> None:
        self.wake_r, self.wake_w = os.pipe()

    def open_pty(self, *, blocking: bool = True) -> str:
        """Open the pty (raw) and make the link; the slave's name."""
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        if not blocking:
            os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)
        if self.link is not None:
            self._make_link()
        return self.name

    def open(self, *, blocking: bool = True) -> str:
        """Open the wake pipe, the pty and the link; the slave's name."""
        self.open_wake()
        return self.open_pty(blocking=blocking)

    def _make_link(self) -> None:
        assert self.link is not None and self.name is not None
        link = self.link
        if link.exists() and not link.is_symlink():
            raise self.error(f"{link} exists and is not a symlink: not replacing it")
        tmp = link.with_name(f".{link.name}.{os.getpid()}.{id(self)}")
        tmp.unlink(missing_ok=True)
        os.symlink(self.name, tmp)
        os.replace(tmp, link)  # atomic: a client never sees the link missing or half made

    def wake(self) -> None:
        """Interrupt a ``select`` on :attr:`wake_r`."""
        if self.wake_w >= 0:
            with contextlib.suppress(OSError):
                os.write(self.wake_w, b"x")

    def close(self) -> None:
        """Close the fds; remove the link if it still points at our pty."""
        for name in ("master", "slave", "wake_r", "wake_w"):
            fd = getattr(self, name)
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
                setattr(self, name, -1)
        if self.link is not None and self.link.is_symlink():
            with contextlib.suppress(OSError):
                if os.readlink(self.link) == self.name:
                    self.link.unlink()

    @property
    def path(self) -> str:
        """What a client should open: the link if there is one, else the pty slave."""
        if self.link is not None:
            return str(self.link)
        if self.name is None:
            raise self.error(self.unopened)
        return self.name


class PtyServer:
    """An emulator that serves one pty from a thread: :meth:`start` opens the pty and runs
    :meth:`_serve` until :meth:`stop` (which wakes it, joins it and closes the pty); a context
    manager. A subclass calls ``super().__init__(endpoint, thread_name)`` and implements
    :meth:`_serve`, which returns once :attr:`_stop` is set."""

    def __init__(self, endpoint: PtyEndpoint, thread_name: str) -> None:
        self._pty = endpoint
        self._thread_name = thread_name
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def _serve(self) -> None:
        raise NotImplementedError

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._pty.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"{self._thread_name} {self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            self._pty.wake()
            thread.join()
        self._pty.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def path(self) -> str:
        """What a client should open: the link if there is one, else the pty slave."""
        return self._pty.path

    @property
    def link(self) -> Path | None:
        return self._pty.link

    @property
    def port(self) -> str | None:
        """The pty slave's name (None before :meth:`start`)."""
        return self._pty.name
