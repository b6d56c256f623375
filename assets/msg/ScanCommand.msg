# Stop-and-scan: with the base stationary, sweep the pan joint from pan_from_rad to
# pan_to_rad at rate_rad_s (magnitude) while the top LiDAR and the gamma detector record.
float64 pan_from_rad
float64 pan_to_rad
float64 rate_rad_s
