# State of the two stepper-driven IMU platforms of the RIMS trolley.
std_msgs/Header header
float64 commanded_rate_1 # rad/s about platform 1's +z, signed
float64 commanded_rate_2 # rad/s about platform 2's +z, signed
int64 steps_1 # cumulative signed steps since homing
int64 steps_2 # cumulative signed steps since homing
