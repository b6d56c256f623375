"""The motion model and model parameters of a simulated XM430, shared by both simulations of it:
the in-process :class:`~robot_agent.servos.sim.SimServoBus` (joint units: rad, rad/s) and the
emulator's :class:`~robot_agent.servos.dynamixel.emulated_servo.EmulatedServo` (register units:
ticks, velocity units). The model is the same in any consistent units.

A shaft follows its goal first order with one time constant ``tau`` (s): a velocity goal as
``1 - exp(-t / tau)``; a position goal the same way, but never faster than the rate limit (a
straight line at the limit, then the exponential tail). The numbers here are model choices, not
datasheet figures; the datasheet's (Temperature Limit, Shutdown mask...) are the control table's.
"""

from __future__ import annotations

import math

__all__ = ["AMBIENT_TEMPERATURE_C", "OVERHEAT_TEMPERATURE_C", "TIME_CONSTANT_S", "approach", "relax"]

TIME_CONSTANT_S = 0.05  # s: how fast a simulated shaft follows its goal
AMBIENT_TEMPERATURE_C = 30.0  # degC: Present Temperature of a servo that has not been faulted
OVERHEAT_TEMPERATURE_C = 85.0  # degC: an injected overheating fault, above the default Temperature Limit (80)


def approach(x: float, goal: float, vmax: float, tau: float, dt: float) -> tuple[float, float]:
    """First-order approach of ``x`` to ``goal`` over ``dt`` with the rate capped at ``vmax``.

    Returns the new value and its rate. Exact, so any ``dt`` is fine.
    """
    e = goal - x
    if e == 0.0 or dt <= 0.0:
        return x, 0.0
    s = math.copysign(1.0, e)
    linear_time = max(0.0, (abs(e) - vmax * tau) / vmax) if vmax > 0 else math.inf
    if dt <= linear_time:
        return x + s * vmax * dt, s * vmax
    x += s * vmax * linear_time
    dt -= linear_time
    e = (goal - x) * math.exp(-dt / tau)
    return goal - e, e / tau


def relax(v: float, target: float, tau: float, dt: float) -> tuple[float, float]:
    """Rate ``v`` relaxing to ``target``: returns (new rate, distance covered during dt)."""
    k = math.exp(-dt / tau)
    v_new = target + (v - target) * k
    distance = target * dt + (v - target) * tau * (1.0 - k)
    return v_new, distance
