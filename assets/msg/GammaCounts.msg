# One counting interval of the collimated CZT gamma detector (SPEC section 6).
# header.frame_id is "odom"; header.stamp is the END of the counting interval.
std_msgs/Header header

# Raw events registered in the interval.
uint32 counts
# Length of the interval (s).
float64 interval_s
# Live time of the interval: interval_s less the dead time of the registered events (s).
float64 live_time_s
# Dead-time corrected count rate estimate, counts / live_time_s (counts per second).
float64 rate_cps

# Detector pose in odom at the end of the interval; the boresight is the pose's +x axis.
geometry_msgs/Pose detector_pose
# Full width at half maximum of the collimator's angular response (deg).
float64 collimator_fwhm_deg
