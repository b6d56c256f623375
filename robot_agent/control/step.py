"""One teleoperation control tick: the supervisor's decision turned into feasible actuator rates.

The real loop at 100 Hz is ``out = supervisor.tick(now, wheel_rates, legs, arm)`` followed by
``control_step(controller, out, x)``; the arm targets in ``out`` go to the arm servos as they are.
"""

from __future__ import annotations

from collections.abc import Sequence

from robot_agent.control.feedback import FeedbackController, ScaledCommand, teleop_reference
from robot_agent.control.supervisor import SupervisorOutput


def control_step(controller: FeedbackController, out: SupervisorOutput, x: Sequence[float]) -> ScaledCommand:
    """u_v for this tick: all zero under e-stop, else the twist tracked with legs at their targets."""
    if out.stop:
        return controller.stopped()
    x_d, xdot_d = teleop_reference(x, out.twist, out.leg_targets)
    return controller.tick(x, x_d, xdot_d)
