# Robot status, published at 5 Hz and at once on every refusal or fault (SPEC section 7).
std_msgs/Header header

# Operating mode of the agent (e.g. "idle", "driving", "reconfiguring", "scanning", "estop").
string mode
# True while an e-stop is latched (released only by ModeCommand reset or estop false).
bool estop
# True while port-transit mode (straight-line legs) is on.
bool port_transit
# Source of the published pose: "scan_matching", "odometry" or "ground_truth" (simulator only).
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

# The robot's own pose estimate (front scans matched to its map, fused with odometry; it runs
# whatever pose_source says): "tracking", "odometry" (no usable match lately: dead reckoning),
# "lost" (none for a while), or "" on a robot without a front LiDAR.
string localization
# The last scan match: share of the scan's points matched, and their RMS distance to the map (m).
float64 match_fitness
float64 match_rmse_m
# 1-sigma of the estimate: position (m, the larger axis) and heading (rad).
float64 pose_std_m
float64 pose_std_rad
# True while a stop-and-scan sweep is measured: the top LiDAR's scans that build the 3D map.
bool sweeping
