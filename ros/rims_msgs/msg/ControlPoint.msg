# The operator marks the trolley standing on surveyed control point `id`.
std_msgs/Header header
uint32 id
