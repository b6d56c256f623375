"""The MIRRAX control layer: pure functions and small state machines, no I/O, no clocks.

- :mod:`.actuation`: u_v = A(x) x' fast (math scalars), held to the kinematics' actuation_matrix.
- :mod:`.feedback`: the feedback law, the closed-form limit scaling, one control tick.
- :mod:`.trajectory`: minimum-snap/jerk 5D trajectories with the paper's time-scaling loop.
- :mod:`.supervisor`: static-only reconfiguration, watchdog, latched e-stop, straight-line guard.
- :mod:`.step`: supervisor output -> feasible actuator rates for one teleoperation tick.
"""

from robot_agent.control.actuation import ActuationModel
from robot_agent.control.feedback import (
    FeedbackController,
    ScaledCommand,
    feedback_velocity,
    scale_to_limits,
    teleop_reference,
)
from robot_agent.control.step import control_step
from robot_agent.control.supervisor import (
    Decision,
    Mode,
    Supervisor,
    SupervisorConfig,
    SupervisorOutput,
)
from robot_agent.control.trajectory import (
    ScalingHistory,
    Trajectory,
    TrajectoryConfig,
    TrajectoryError,
    plan_trajectory,
)

__all__ = [
    "ActuationModel",
    "Decision",
    "FeedbackController",
    "Mode",
    "ScaledCommand",
    "ScalingHistory",
    "Supervisor",
    "SupervisorConfig",
    "SupervisorOutput",
    "Trajectory",
    "TrajectoryConfig",
    "TrajectoryError",
    "control_step",
    "feedback_velocity",
    "plan_trajectory",
    "scale_to_limits",
    "teleop_reference",
]
