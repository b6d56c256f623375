# Robot status, published at 5 Hz and at once on every refusal or fault (SPEC section 7).
std_msgs/Header header

# Operating mode of the agent (e.g. "idle", "driving", "reconfiguring", "scanning", "estop").
string mode
# True while an e-stop is latched (released only by ModeCommand reset or estop false).
bool estop
# True while port-transit mode (straight-line legs) is on.
bool port_transit
# Source of the published pose: "ground_truth" or "odometry".
string pose_source
# The assist started by ModeCommand assist ("" before any), whether it is running, and its step:
# while running "find", "align", "fold", "approach", "straighten", "pass" or "open", each maybe
# followed by ": " and what it is doing; once over "done: in <s> s", "failed: <step>: <reason>"
# (refused, blocked, lost, timed out), "cancelled: <step>: <reason>" (the pilot took over, or
# cmd_mode cancel) or "stopped: <step>: <reason>" (the e-stop, an agent fault, the servos' own stop).
string assist
bool assist_active
string assist_step
# Active faults, one human-readable line each; empty when healthy.
string[] faults

# Battery voltage (V).
float64 battery_v
# Global sensitivity index of the current leg configuration (all four wheels).
float64 gsi
# Static stability: distance from the centre of mass to the support polygon's edge (m).
float64 support_margin_m
# Minimum plan-view width of the current configuration (m).
float64 footprint_width_m

# Key of the last command received (e.g. "cmd_legs") and its outcome:
# "accepted", or "refused: " followed by the reason.
string last_command
string last_outcome
# Increments on every command outcome, so that a client can match its command to its outcome.
uint32 outcome_seq
# How many times in a row the same command has had this same outcome (0: once). Repeats of a
# refusal are counted here, not each published at once.
uint32 outcome_repeats

# Every actuator, in joint_states order.
mirrax_msgs/ServoStatus[] servos

# Achieved control loop rate (Hz) and its jitter (ms).
float64 loop_hz
float64 loop_jitter_ms
