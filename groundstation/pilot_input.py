"""What the input page sends (validated at the boundary) and the twist it asks for.

The page reports raw intent, not velocities: the drive keys held, Shift, the pad's sticks and
deadman; the station turns that into a twist with its own limits and the pilot's speed scale, so
a tampered page can ask for no more than the keys can. Every message is also the heartbeat.

Keys (physical positions, any layout): W/S forward/back, A/D left/right, Q/E yaw left/right,
Shift the fine speed, Space the software stop. Pad (the browser's standard mapping, PS4 or Xbox):
left stick v_x / v_y, right stick yaw, L1/LB the deadman, Circle/B the software stop.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from groundstation.drive import Twist
from groundstation.presets import DRIVE_LIMITS, DriveLimits

# The heartbeat comes from the page's worker (a thread of its own: measured on a 2-core machine
# at load 9, the page's own timers ran up to 2 s late while it rendered, the worker's 0.34 s). At
# 10 Hz, a 0.6 s timeout leaves room for that lateness and still stops the robot within 1 s
# (0.6 s + a 50 ms watchdog tick + the robot's ~0.2 s to stop).
BEAT_PERIOD_S = 0.1  # the worker's heartbeat when nothing is held (10 Hz)
ACTIVE_BEAT_PERIOD_S = 0.05  # while a key or the deadman is held (20 Hz, the cmd_vel rate)
HEARTBEAT_TIMEOUT_S = 0.6  # no message from the pilot's page for this long: everything stops
MAIN_THREAD_GRACE_S = 3.0  # the page itself (not only its worker) silent this long: everything stops
HELD_FRESH_S = 1.0  # the worker reports held keys only while the page posted this recently (input_worker.js)
FINE_FACTOR = 0.25  # Shift: a quarter of the speed
PAD_DEADZONE = 0.08

DriveKey = Literal["forward", "back", "left", "right", "yaw_left", "yaw_right"]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PadState(_Message):
    """The pad's sticks as fractions of full deflection (+ forward, + left, + yaw left)."""

    vx: float = Field(ge=-1.0, le=1.0, allow_inf_nan=False)
    vy: float = Field(ge=-1.0, le=1.0, allow_inf_nan=False)
    yaw: float = Field(ge=-1.0, le=1.0, allow_inf_nan=False)
    deadman: bool
    name: str = Field(default="", max_length=200)


class InputBeat(_Message):
    """The page's state, sent at least every BEAT_PERIOD_S and at once on every change."""

    type: Literal["beat"]
    seq: int = Field(ge=0)
    visible: bool
    main_age_ms: int = Field(default=0, ge=0)  # since the page's main thread last reported to its worker
    keys: tuple[DriveKey, ...] = Field(default=(), max_length=6)
    fine: bool = False
    pad: PadState | None = None


class StopPress(_Message):
    """Space or the pad's Circle/B: the software stop (from any browser, as the STOP button)."""

    type: Literal["stop"]
    source: Literal["keyboard", "gamepad"]


InputMessage = Annotated[InputBeat | StopPress, Field(discriminator="type")]
_ADAPTER: TypeAdapter[InputBeat | StopPress] = TypeAdapter(InputMessage)


class InputError(ValueError):
    """A message from the input page that is not one (one line)."""


def parse_input(text: str | bytes) -> InputBeat | StopPress:
    if len(text) > 4096:
        raise InputError(f"input message: {len(text)} bytes, more than 4096")
    try:
        return _ADAPTER.validate_json(text)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "message"
        raise InputError(f"input message: {where}: {err['msg']}") from None


def _deadzone(v: float) -> float:
    return 0.0 if abs(v) < PAD_DEADZONE else v


def input_twist(beat: InputBeat, *, scale: float, gamepad: bool = True,
                limits: DriveLimits = DRIVE_LIMITS) -> Twist | None:
    """The twist the page asks for (None: nothing held). Held keys win over the pad; the pad
    counts only while its deadman is held. ``scale`` is the pilot's speed scale, already bounded."""
    v = limits.max_linear * scale
    w = math.radians(limits.max_yaw_rate_deg) * scale
    if beat.keys:
        held = set(beat.keys)
        f = FINE_FACTOR if beat.fine else 1.0

        def axis(plus: str, minus: str) -> float:
            return float((plus in held) - (minus in held))

        return (axis("forward", "back") * v * f, axis("left", "right") * v * f, axis("yaw_left", "yaw_right") * w * f)
    pad = beat.pad
    if gamepad and pad is not None and pad.deadman:
        return (_deadzone(pad.vx) * v, _deadzone(pad.vy) * v, _deadzone(pad.yaw) * w)
    return None
