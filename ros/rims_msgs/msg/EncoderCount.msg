# Cumulative wheel-encoder count of the RIMS trolley.
std_msgs/Header header
int64 count # cumulative ticks since start, positive forward
