# The counter-rotation estimate driving the live rotation filter (see rims_core::frames).
builtin_interfaces/Time stamp
float64 omega_rot_rad_s
float64 omega_rot_smoothed_rad_s
float64 f_rot_hz
