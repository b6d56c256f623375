# State of one actuator (Dynamixel servo, or the arm's linear actuator), in joint units.
# Joint name as in joint_states: wheel_1..4, leg_1, leg_2, arm_lift, pan, tilt.
string name
# Dynamixel bus ID (0 for an actuator that is not on the Dynamixel bus).
uint8 id

# Joint position (rad) and velocity (rad/s), after the gearing.
float64 position
float64 velocity
# Present current (A), input voltage (V), temperature (deg C).
float64 current_a
float64 voltage_v
float64 temperature_c

# Hardware Error Status register (address 70) as read; 0 when no error bit is set.
uint8 hardware_error
bool torque_on
# Human-readable fault; "" when healthy.
string fault
