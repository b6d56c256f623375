"""SIGINT and SIGTERM stop the mirrax commands (mirrax.commands.SignalStop), whatever the main
thread is doing when they land."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

from mirrax.commands import SignalStop

CHILD = """
from mirrax.commands import SignalStop
stop = SignalStop().install()
print("ready", flush=True)
stop.wait()
print("stopped by", stop.signalled, flush=True)
"""


def test_the_handler_takes_no_lock_the_waiting_thread_may_hold():
    # A signal can land while the main thread is inside Event.wait, holding its condition's lock:
    # a handler that called Event.set there waited for that lock for ever (an orphaned agent that
    # never stopped). Ours only records the signal. (_cond is CPython's Event internals.)
    stop = SignalStop()
    done = threading.Event()

    def land_inside_the_wait() -> None:
        with stop._event._cond:
            stop._handle(signal.SIGTERM, None)
        done.set()

    worker = threading.Thread(target=land_inside_the_wait, daemon=True)
    worker.start()
    assert done.wait(10.0), "the handler blocked on the lock"
    assert stop.is_set() and stop.wait(0) and stop.signalled == signal.SIGTERM


def test_wait_times_out_and_another_thread_can_stop_it():
    stop = SignalStop(poll_s=0.01)
    assert stop.wait(0.05) is False and not stop.is_set()
    threading.Timer(0.05, stop.set).start()
    assert stop.wait(10.0) is True and stop.signalled is None


def test_a_burst_of_sigterms_stops_a_waiting_process():
    for _ in range(5):
        proc = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "ready"
            for _ in range(20):
                proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0
            assert proc.stdout.read().strip() == f"stopped by {int(signal.SIGTERM)}"
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
