"""An optional PS4 pad (as in the paper) read by the station process through evdev.

Optional by design: without the ``evdev`` package or without a pad plugged in, the station says
so in its UI and log and runs without it (no heavy dependency is added for it). With one, the
left stick gives v_x / v_y, the right stick's x the yaw rate, L1 is the deadman (nothing moves
unless it is held) and Circle is the software stop. The pad drives only for the browser that holds control.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

log = logging.getLogger("mirrax.station.gamepad")

PAD_NAMES = ("wireless controller", "dualshock", "sony", "ps4")
DEADZONE = 0.08


def _axis(value: int, lo: int, hi: int) -> float:
    mid = (lo + hi) / 2
    v = (value - mid) / ((hi - lo) / 2)
    return 0.0 if abs(v) < DEADZONE else max(-1.0, min(1.0, v))


class Gamepad:
    """Reads the pad in a thread. :meth:`demand` is (vx, vy, wz) as fractions of full scale while
    the deadman is held, else None (polled by the station at its drive rate); ``on_stop()`` runs
    on Circle."""

    def __init__(self, on_stop: Callable[[], None]) -> None:
        self.on_stop = on_stop
        self._deadman = False
        self._axes = (0.0, 0.0, 0.0)
        self.status = "Gamepad: not probed"
        self.available = False
        self._device = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def probe(self) -> str:
        try:
            import evdev  # type: ignore[import-not-found]
        except ImportError:
            self.status = "Gamepad: unavailable (the optional `evdev` package is not installed)"
            return self.status
        try:
            devices = [evdev.InputDevice(p) for p in evdev.list_devices()]
        except OSError as exc:
            self.status = f"Gamepad: cannot list input devices ({exc})"
            return self.status
        for dev in devices:
            if any(n in dev.name.lower() for n in PAD_NAMES):
                self._device = dev
                self.available = True
                self.status = f"Gamepad: {dev.name} — hold L1 to drive, Circle = software stop"
                return self.status
        self.status = "Gamepad: none found (plug in a PS4 pad and restart the station)"
        return self.status

    def start(self) -> None:
        if self._device is None:
            return
        self._thread = threading.Thread(target=self._run, name="station-gamepad", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._device is not None:
            try:
                self._device.close()
            except OSError:
                pass

    def _run(self) -> None:  # pragma: no cover - needs a pad
        import evdev  # type: ignore[import-not-found]

        ecodes = evdev.ecodes
        dev = self._device
        caps = {code: info for code, info in dev.capabilities(absinfo=True).get(ecodes.EV_ABS, [])}
        axes = {ecodes.ABS_X: 0.0, ecodes.ABS_Y: 0.0, ecodes.ABS_RX: 0.0}
        deadman = False
        try:
            for event in dev.read_loop():
                if self._stop.is_set():
                    return
                if event.type == ecodes.EV_ABS and event.code in axes and event.code in caps:
                    info = caps[event.code]
                    axes[event.code] = _axis(event.value, info.min, info.max)
                elif event.type == ecodes.EV_KEY:
                    if event.code == ecodes.BTN_TL:
                        deadman = event.value != 0
                    elif event.code == ecodes.BTN_EAST and event.value:
                        self.on_stop()
                self._axes = (-axes[ecodes.ABS_Y], -axes[ecodes.ABS_X], -axes[ecodes.ABS_RX])
                self._deadman = deadman
        except OSError as exc:
            log.warning("gamepad: %s; the pad is ignored from now on", exc)
            self.status = f"Gamepad: lost ({exc})"
        finally:
            self._deadman = False

    def demand(self) -> tuple[float, float, float] | None:
        return self._axes if self._deadman else None
