"""A Hokuyo SCIP 2.0 sensor emulator: one model's replies, on a pty and/or a TCP port.

The driver (robot_agent.sensors.scip.driver) and third-party clients open the pty's slave (or a
symlink to it) as they would a USB URG, or connect to the TCP port as to an Ethernet model. The
emulator answers SCIP2.0, VV, PP, II, BM, QT, RS, TM0/1/2, GD/GS and MD/MS (2- and 3-character
distances, cluster count, scan interval, number of scans, the echoed string), and ``%ST`` (the
state query of SCIP 2.2's Ethernet models, which hokuyolx sends); anything else gets ``0E``
(undefined command), as a sensor already in SCIP 2.0 answers ``SCIP2.0``.

Scans: ``source(t)`` gives the ranges (m, REP 117, one per step AMIN..AMAX) of a scan taken at
``t`` on the emulator's clock (s, ``time.monotonic`` by default, the agent's clock's base); it is
called once per scan sent, in the serving thread, so it must be quicker than a scan period. An
MD/MS stream sends a scan every scan period (60 / SCAN s) of the model, stamped with the 24-bit
millisecond timer read at the instant the source was sampled; QT, RS and TM0 stop it.

Sensor state (laser, time adjust mode, the timer) is one for the emulator; each connection has its
own stream. TCP serves one client at a time: a new connection replaces the old. Fidelity notes:
a pty has no wire, so there are no baud-rate delays; a stream keeps writing to the pty while no
client reads it, dropping scans once the pty's buffer is full (a client flushes on open). Status
codes the public spec leaves open (a scan or laser command during time adjust mode: ``10``) are
ours. Test hooks: :meth:`corrupt_scans`, :meth:`fail_scans`, ``timer_origin_ms``, ``clock_drift_ppm``.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import select
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_agent.emulated_pty import PtyEndpoint
from robot_agent.sensors.scip import protocol as p

__all__ = ["EmulatorError", "EmulatorStats", "ScanSource", "ScipEmulator"]

ScanSource = Callable[[float], np.ndarray]
IDLE_WAKE_S = 0.2  # how often an idle serving thread looks at its stop flag
MAX_PENDING = 1 << 18  # bytes a slow client may leave unsent before scans are dropped
MAX_LINE = 256  # a request longer than this is garbage: dropped


class EmulatorError(RuntimeError):
    pass


@dataclass
class EmulatorStats:
    requests: int = 0
    scans_sent: int = 0
    scans_dropped: int = 0
    corrupted_blocks: int = 0
    connections: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    by_command: dict[str, int] = field(default_factory=dict)


@dataclass
class _Stream:
    req: p.ScanRequest
    due: float  # clock time of the next scan
    sent: int = 0


class _Conn:
    """One client: its fd, its unsent bytes and its stream."""

    def __init__(self, fd: int, sock: socket.socket | None, name: str) -> None:
        self.fd = fd
        self.sock = sock
        self.name = name
        self.inbuf = bytearray()
        self.out = bytearray()
        self.stream: _Stream | None = None
        self.closed = threading.Event()

    def read(self) -> bytes:
        return self.sock.recv(65536) if self.sock is not None else os.read(self.fd, 65536)

    def write(self, data: bytes) -> int:
        return self.sock.send(data) if self.sock is not None else os.write(self.fd, data)


class ScipEmulator:
    """Serve one SCIP 2.0 sensor. ``model`` is ``"front"`` (URG-04LX class), ``"top"`` (UTM-30LX
    class) or a :class:`~robot_agent.sensors.scip.protocol.ModelTable`; ``link`` a path for a
    symlink to the pty; ``tcp`` a (host, port) to listen on (port 0: a free one, see :attr:`port`).
    Use as a context manager, or :meth:`start` / :meth:`stop`."""

    def __init__(
        self,
        model: str | p.ModelTable,
        source: ScanSource,
        *,
        link: str | os.PathLike[str] | None = None,
        tcp: tuple[str, int] | None = None,
        pty: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
        timer_origin_ms: int = 0,
        clock_drift_ppm: float = 0.0,
    ) -> None:
        if isinstance(model, str):
            if model not in p.MODELS:
                raise EmulatorError(f"unknown sensor {model!r}: expected one of {', '.join(p.MODELS)}")
            model = p.MODELS[model]
        self.table = model
        self.params = model.params
        self.source = source
        self._pty = PtyEndpoint(link, error=EmulatorError, unopened="emulator not serving a pty")
        self.tcp = tcp
        self.serve_pty = pty if pty is not None else (link is not None or tcp is None)
        self.clock = clock
        self.timer_origin_ms = int(timer_origin_ms)
        self.timer_rate = 1.0 + clock_drift_ppm * 1e-6  # a real crystal runs tens of ppm off
        self.stats = EmulatorStats()
        self._lock = threading.RLock()
        self._laser = False
        self._adjusting = False
        self._timer_base = clock()
        self._corrupt = 0
        self._fail: list[tuple[str, int]] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listener: socket.socket | None = None
        self._tcp_conn: _Conn | None = None
        self._pty_conn: _Conn | None = None
        self.port: int | None = None  # the TCP port
        self.started = False

    # -- lifecycle -------------------------------------------------------------------------------

    def start(self) -> ScipEmulator:
        if self.started:
            return self
        self._stop.clear()
        self._pty.open_wake()
        try:
            if self.serve_pty:
                self._pty.open_pty(blocking=False)
                conn = _Conn(self._pty.master, None, self.port_name)
                self._spawn(self._serve, conn, name=f"scip-emulator {self.port_name}")
            if self.tcp is not None:
                ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                ls.bind(self.tcp)
                ls.listen(1)
                self._listener = ls
                self.port = ls.getsockname()[1]
                self._spawn(self._accept, name=f"scip-emulator tcp {self.port}")
        except OSError:
            self.stop()
            raise
        self.started = True
        return self

    def _spawn(self, target: Callable[..., None], *args: object, name: str) -> None:
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        self._pty.wake()
        conn = self._tcp_conn
        if conn is not None:
            conn.closed.set()
        for t in self._threads:
            t.join()
        self._threads.clear()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
            self._listener = None
        if conn is not None and conn.sock is not None:
            with contextlib.suppress(OSError):
                conn.sock.close()
        self._tcp_conn = None
        self._pty.close()
        self.started = False

    def __enter__(self) -> ScipEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def path(self) -> str:
        """What a serial client opens: the link if there is one, else the pty slave."""
        return self._pty.path

    @property
    def link(self) -> Path | None:
        return self._pty.link

    @property
    def port_name(self) -> str | None:
        """The pty slave (None until served; :attr:`port` is the TCP port)."""
        return self._pty.name

    @property
    def url(self) -> str:
        """A driver URL for this emulator (the pty if served, else TCP)."""
        if self.serve_pty:
            return f"scip:{self.path}"
        return f"scip:tcp://{self.tcp[0]}:{self.port}"

    # -- test hooks -------------------------------------------------------------------------------

    def corrupt_scans(self, count: int = 1) -> None:
        """Give one data block of each of the next ``count`` scans sent a wrong checksum."""
        with self._lock:
            self._corrupt += count

    def fail_scans(self, status: str, count: int = 1) -> None:
        """Answer the next ``count`` scans of a stream with ``status`` (e.g. ``"50"``, hardware trouble) and no data."""
        with self._lock:
            self._fail.append((status, count))

    def timer_ms(self, t: float | None = None) -> int:
        """The sensor's 24-bit millisecond timer at clock time ``t`` (default: now)."""
        t = self.clock() if t is None else t
        with self._lock:
            return (int((t - self._timer_base) * 1000.0 * self.timer_rate) + self.timer_origin_ms) % p.TIMER_MODULUS

    # -- protocol ---------------------------------------------------------------------------------

    def handle_line(self, line: bytes, conn: _Conn | None = None) -> bytes:
        """The reply to one request line (without its LF)."""
        now = self.clock()
        req = p.parse_request(line)
        echo = line.rstrip(b"\r")
        with self._lock:
            self.stats.requests += 1
            self.stats.by_command[req.command] = self.stats.by_command.get(req.command, 0) + 1
            return self._dispatch(req, echo, now, conn)

    def _dispatch(self, req: p.Request, echo: bytes, now: float, conn: _Conn | None) -> bytes:
        cmd = req.command
        reply = p.encode_reply
        if len(req.tag) > p.MAX_TAG:
            return reply(echo, "0G")
        if cmd in ("VV", "PP", "II"):
            if req.params:
                return reply(echo, "0D")
            if cmd == "VV":
                return reply(echo, p.OK, self.table.version.lines())
            if cmd == "PP":
                return reply(echo, p.OK, self.params.lines())
            return reply(echo, p.OK, self._state_lines(now))
        if cmd == "TM":
            return self._tm(req, echo, now, conn)
        if cmd in ("QT", "RS"):
            if req.params:
                return reply(echo, "0D")
            self._laser = False
            self._adjusting = False
            self._stop_streams()
            if cmd == "RS":
                self._timer_base = now  # RS zeroes the sensor's timer
            return reply(echo, p.OK)
        if cmd == "BM":
            if self._adjusting:
                return reply(echo, p.GD_LASER_OFF)
            status = p.BM_ALREADY_ON if self._laser else p.OK
            self._laser = True
            return reply(echo, status)
        if cmd in p.ScanRequest.STREAMS or cmd in p.ScanRequest.SINGLE:
            return self._scan_command(req, echo, now, conn)
        if cmd == "%ST":
            streaming = conn is not None and conn.stream is not None
            state = "002" if self._adjusting else "004" if streaming else "003" if self._laser else "000"
            return reply(echo, p.OK, p.sum_line(state.encode("ascii")))
        return reply(echo, p.UNDEFINED_COMMAND)  # SCIP2.0 included: we are in SCIP 2.0 already

    def _state_lines(self, now: float) -> bytes:
        rpm = self.params.scan_rpm
        fields = [
            ("MODL", self.params.model),
            ("LASR", "ON" if self._laser else "OFF"),
            ("SCSP", f"Initial({rpm}[rpm])"),
            ("MESM", "Measuring by Normal Mode" if self._laser else "IDLE"),
            ("SBPS", "USB only"),
            ("TIME", p.encode_int(self.timer_ms(now), 4).decode("ascii")),
            ("STAT", "Sensor works well."),
        ]
        return b"".join(p.info_line(k, v) for k, v in fields)

    def _tm(self, req: p.Request, echo: bytes, now: float, conn: _Conn | None) -> bytes:
        code = req.params
        if code == "0":
            if self._adjusting:
                return p.encode_reply(echo, p.TM_ALREADY_ON)
            self._adjusting = True
            self._laser = False  # adjust mode switches the laser off
            self._stop_streams()
            return p.encode_reply(echo, p.OK)
        if code == "1":
            if not self._adjusting:
                return p.encode_reply(echo, p.TM_NOT_ADJUSTING)
            return p.encode_reply(echo, p.OK, p.encode_timestamp(self.timer_ms(now)))
        if code == "2":
            if not self._adjusting:
                return p.encode_reply(echo, p.TM_ALREADY_OFF)
            self._adjusting = False
            return p.encode_reply(echo, p.OK)
        return p.encode_reply(echo, p.TM_BAD_CODE)

    def _scan_command(self, req: p.Request, echo: bytes, now: float, conn: _Conn | None) -> bytes:
        scan, status = p.parse_scan_request(req, self.params)
        if scan is None:
            return p.encode_reply(echo, status)
        if self._adjusting:
            return p.encode_reply(echo, p.GD_LASER_OFF)
        if not scan.streaming:
            if not self._laser:
                return p.encode_reply(echo, p.GD_LASER_OFF)
            return self._scan_reply(scan, p.OK, None)
        self._laser = True  # MD/MS light the laser themselves
        if conn is not None:
            period = self.params.scan_period
            conn.stream = _Stream(scan, now + period)
        return p.encode_reply(echo, p.OK)

    def _stop_streams(self) -> None:
        for conn in self._conns():
            conn.stream = None

    def _conns(self) -> list[_Conn]:
        return [c for c in (self._pty_conn, self._tcp_conn) if c is not None]

    def _scan_reply(self, scan: p.ScanRequest, status: str, remaining: int | None) -> bytes:
        """One scan, sampled now: its reply bytes."""
        t = self.clock()
        ranges = np.asarray(self.source(t), dtype=float)
        if ranges.shape != (self.params.steps,):
            raise EmulatorError(f"scan source gave {ranges.shape} ranges, expected ({self.params.steps},)")
        ts = self.timer_ms(t)
        values = p.ranges_to_values(ranges, self.table, scan.chars)
        first = scan.start - self.params.amin
        part = values[max(0, first) : scan.end - self.params.amin + 1]
        if first < 0:  # steps before AMIN are not measured
            part = np.concatenate([np.full(-first, self.table.no_return), part])
        part = p.cluster_values(part, scan.group, self.params.dmin)
        payload = p.encode_array(part, scan.chars)
        blocks = bytearray(p.data_blocks(payload))
        if self._corrupt > 0:
            self._corrupt -= 1
            self.stats.corrupted_blocks += 1
            k = min(len(payload), p.BLOCK_CHARS)  # the first block's checksum
            blocks[k] = p.OFFSET + ((blocks[k] - p.OFFSET + 1) & p.MASK)  # another valid character, the wrong one
        body = p.encode_timestamp(ts) + bytes(blocks)
        return p.encode_reply(scan.echo(remaining), status, body)

    def _next_scan(self, conn: _Conn) -> bytes | None:
        """The due scan of ``conn``'s stream (None if it ended), advancing the stream."""
        with self._lock:
            s = conn.stream
            if s is None:
                return None
            period = self.params.scan_period
            s.sent += 1
            step = period * (s.req.interval + 1)
            s.due += step
            now = self.clock()
            if s.due <= now:  # we fell behind (a busy machine): the scans missed are gone, as on a sensor
                s.due += math.ceil((now - s.due) / step) * step
            remaining = max(0, s.req.scans - s.sent) if s.req.scans else 0
            if s.req.scans and s.sent >= s.req.scans:
                conn.stream = None
                self._laser = False  # switched off after the scans asked for
            if self._fail:
                status, count = self._fail[0]
                self._fail = [(status, count - 1)] + self._fail[1:] if count > 1 else self._fail[1:]
                return p.encode_reply(s.req.echo(remaining), status)
            return self._scan_reply(s.req, p.SCAN_DATA, remaining)

    # -- serving ----------------------------------------------------------------------------------

    def _accept(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._listener, self._pty.wake_r], [], [], IDLE_WAKE_S)
            except (OSError, ValueError):
                return
            if self._pty.wake_r in ready or self._stop.is_set():
                return
            if self._listener not in ready:
                continue
            try:
                sock, _addr = self._listener.accept()
            except OSError:
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            old = self._tcp_conn
            if old is not None:
                old.closed.set()  # one client at a time: the newcomer replaces it
            conn = _Conn(sock.fileno(), sock, f"tcp {_addr[0]}:{_addr[1]}")
            with self._lock:
                self._tcp_conn = conn
                self.stats.connections += 1
            self._threads = [t for t in self._threads if t.is_alive()]
            self._spawn(self._serve_tcp, conn, name=f"scip-emulator {conn.name}")

    def _serve_tcp(self, conn: _Conn) -> None:
        try:
            self._serve(conn)
        finally:
            with contextlib.suppress(OSError):
                conn.sock.close()
            with self._lock:
                if self._tcp_conn is conn:
                    self._tcp_conn = None

    def _serve(self, conn: _Conn) -> None:
        if conn.sock is None:
            self._pty_conn = conn
        while not self._stop.is_set() and not conn.closed.is_set():
            s = conn.stream
            wait = IDLE_WAKE_S if s is None else min(IDLE_WAKE_S, max(0.0, s.due - self.clock()))
            try:
                timeout = wait if not conn.out else min(wait, 0.005)
                ready, _, _ = select.select([conn.fd, self._pty.wake_r], [], [], timeout)
            except (OSError, ValueError):
                return
            if self._pty.wake_r in ready:
                return
            if conn.fd in ready:
                try:
                    data = conn.read()
                except BlockingIOError:
                    data = None
                except OSError as exc:
                    # EIO: a pty with no client, which cannot happen while we hold the slave
                    if exc.errno in (errno.EAGAIN, errno.EINTR, errno.EIO):
                        data = None
                    else:
                        return
                if data == b"":
                    return  # the TCP client left
                if data:
                    self._received(conn, data)
            s = conn.stream
            if s is not None and self.clock() >= s.due:
                try:
                    scan = self._next_scan(conn)
                except Exception as exc:  # a failing scan source must not kill the sensor
                    print(f"scip emulator: scan failed: {exc!r}", file=sys.stderr)
                    scan = None
                if scan is not None:
                    if len(conn.out) > MAX_PENDING:
                        self.stats.scans_dropped += 1
                    else:
                        conn.out += scan
                        self.stats.scans_sent += 1
            if conn.out:  # non-blocking: write what the peer takes now, the rest later
                try:
                    n = conn.write(bytes(conn.out))
                except BlockingIOError:
                    n = 0
                except OSError as exc:
                    if exc.errno in (errno.EAGAIN, errno.EINTR):
                        n = 0
                    else:
                        return
                del conn.out[:n]
                self.stats.bytes_out += n

    def _received(self, conn: _Conn, data: bytes) -> None:
        self.stats.bytes_in += len(data)
        conn.inbuf += data
        while True:
            cut = min((i for i in (conn.inbuf.find(b"\n"), conn.inbuf.find(b"\r")) if i >= 0), default=-1)
            if cut < 0:
                if len(conn.inbuf) > MAX_LINE:
                    conn.inbuf.clear()
                return
            line = bytes(conn.inbuf[:cut])
            del conn.inbuf[: cut + 1]
            if not line:
                continue  # the LF of a CR LF, or a blank line
            try:
                conn.out += self.handle_line(line, conn)
            except Exception as exc:  # a bug here must not silently kill the sensor
                print(f"scip emulator: dropped request {line[:40]!r}: {exc!r}", file=sys.stderr)
