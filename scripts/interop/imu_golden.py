#!/usr/bin/env python3
"""Print the CDR bytes mcap_ros2's own serialiser produces for the example Imu message of
docs/recording-format.md, as one hex string. The Rust unit test
`msg::tests::imu_matches_mcap_ros2_serialiser` (crates/rims-record/src/msg.rs) holds this
string; regenerate it with:

    $(scripts/py-venv) scripts/interop/imu_golden.py
"""

import os
import runpy

from mcap_ros2._dynamic import serialize_dynamic

here = os.path.dirname(os.path.abspath(__file__))
IMU = runpy.run_path(os.path.join(here, "write_ros2.py"))["IMU"]
encode = serialize_dynamic("sensor_msgs/msg/Imu", IMU)["sensor_msgs/msg/Imu"]
data = encode(
    {
        "header": {"stamp": {"sec": 1765000000, "nanosec": 10000000}, "frame_id": "imu1"},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0},
        "orientation_covariance": [-1.0] + [0.0] * 8,
        "angular_velocity": {"x": 0.01, "y": -0.02, "z": 5.5},
        "angular_velocity_covariance": [0.0] * 9,
        "linear_acceleration": {"x": 0.1, "y": -0.2, "z": 9.81},
        "linear_acceleration_covariance": [0.0] * 9,
    }
)
print(bytes(data).hex())
