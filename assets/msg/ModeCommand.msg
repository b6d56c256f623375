# Change of operating mode. Every field has an "unchanged" value, so that one message can
# change one thing.
# Pose source: "" = unchanged, "ground_truth" or "odometry".
string pose_source
# Port-transit mode: -1 unchanged, 0 off, 1 on.
int8 PORT_TRANSIT_UNCHANGED=-1
int8 PORT_TRANSIT_OFF=0
int8 PORT_TRANSIT_ON=1
int8 port_transit
# True releases a latched e-stop.
bool reset
# True ends a go-to-goal and a scan sweep at once (the base stops where it is).
bool cancel
