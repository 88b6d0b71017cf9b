#!/usr/bin/env python3
"""Write a recording in the RIMS format with the reference ROS 2 writer
(`mcap_ros2.writer`), as a user's own tool would, and print the values written as JSON.

The message definitions below are written out independently of the Rust code, in the
layout rosbag2 uses (root definition, then each dependency after a line of 80 '=' and
'MSG: pkg/Name'), so the test checks that RIMS reads what a ROS 2 tool writes.

Output (stdout): one JSON object per message written:
{"topic", "log_time", "fields": {...}}; floats as repr() strings (exact).

Usage: write_ros2.py OUT.mcap SETUP.toml
"""

import json
import math
import sys

from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"

HEADER_DEPS = (
    SEP
    + "MSG: std_msgs/Header\n"
    + "builtin_interfaces/Time stamp\n"
    + "string frame_id\n"
    + SEP
    + "MSG: builtin_interfaces/Time\n"
    + "int32 sec\n"
    + "uint32 nanosec\n"
)

IMU = (
    "std_msgs/Header header\n"
    "geometry_msgs/Quaternion orientation\n"
    "float64[9] orientation_covariance\n"
    "geometry_msgs/Vector3 angular_velocity\n"
    "float64[9] angular_velocity_covariance\n"
    "geometry_msgs/Vector3 linear_acceleration\n"
    "float64[9] linear_acceleration_covariance\n"
    + HEADER_DEPS
    + SEP
    + "MSG: geometry_msgs/Quaternion\n"
    + "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    + SEP
    + "MSG: geometry_msgs/Vector3\n"
    + "float64 x\nfloat64 y\nfloat64 z\n"
)
ENCODER = "std_msgs/Header header\nint64 count\n" + HEADER_DEPS
PLATFORMS = (
    "std_msgs/Header header\n"
    "float64 commanded_rate_1\n"
    "float64 commanded_rate_2\n"
    "int64 steps_1\n"
    "int64 steps_2\n" + HEADER_DEPS
)
CONTROL_POINT = "std_msgs/Header header\nuint32 id\n" + HEADER_DEPS

T0_NS = 1_765_000_000_000_000_000
N = 250  # 2.5 s at 100 Hz


def stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def main(out_path, setup_path):
    with open(setup_path) as f:
        setup_toml = f.read()
    written = []
    with open(out_path, "wb") as f:
        writer = Writer(f)
        writer.add_metadata("rims.setup", {"setup.toml": setup_toml})
        imu = writer.register_msgdef("sensor_msgs/msg/Imu", IMU)
        enc = writer.register_msgdef("rims_msgs/msg/EncoderCount", ENCODER)
        plat = writer.register_msgdef("rims_msgs/msg/PlatformState", PLATFORMS)
        cp = writer.register_msgdef("rims_msgs/msg/ControlPoint", CONTROL_POINT)
        for i in range(N):
            t = T0_NS + i * 10_000_000
            log_time = t + 123_456
            for k, topic in ((1, "/imu1/data_raw"), (2, "/imu2/data_raw")):
                gyro = [0.001 * i, -0.002 * k, (1.0 if k == 1 else -1.0) * 2 * math.pi]
                accel = [0.1 * math.sin(i / 7.0), 0.2 / k, 9.80665 + 1e-5 * i]
                t_k = t + (k - 1) * 3_000_000  # IMU2 sampled 3 ms later
                writer.write_message(
                    topic,
                    imu,
                    {
                        "header": {"stamp": stamp(t_k), "frame_id": f"imu{k}"},
                        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0},
                        "orientation_covariance": [-1.0] + [0.0] * 8,
                        "angular_velocity": dict(zip("xyz", gyro)),
                        "angular_velocity_covariance": [0.0] * 9,
                        "linear_acceleration": dict(zip("xyz", accel)),
                        "linear_acceleration_covariance": [0.0] * 9,
                    },
                    log_time=log_time,
                    publish_time=log_time,
                    sequence=i,
                )
                written.append(
                    {
                        "topic": topic,
                        "log_time": log_time,
                        "fields": {
                            "stamp_ns": t_k,
                            "frame_id": f"imu{k}",
                            "gyro": [repr(v) for v in gyro],
                            "accel": [repr(v) for v in accel],
                        },
                    }
                )
            rates = [2 * math.pi, -2 * math.pi]
            steps = [32 * i, -32 * i]
            writer.write_message(
                "/platforms",
                plat,
                {
                    "header": {"stamp": stamp(t), "frame_id": "trolley"},
                    "commanded_rate_1": rates[0],
                    "commanded_rate_2": rates[1],
                    "steps_1": steps[0],
                    "steps_2": steps[1],
                },
                log_time=log_time,
                publish_time=log_time,
                sequence=i,
            )
            written.append(
                {
                    "topic": "/platforms",
                    "log_time": log_time,
                    "fields": {
                        "stamp_ns": t,
                        "rates": [repr(v) for v in rates],
                        "steps": steps,
                    },
                }
            )
            if i % 10 == 0:
                count = 64 * i - 5
                writer.write_message(
                    "/encoder",
                    enc,
                    {"header": {"stamp": stamp(t), "frame_id": "trolley"}, "count": count},
                    log_time=log_time,
                    publish_time=log_time,
                    sequence=i // 10,
                )
                written.append(
                    {
                        "topic": "/encoder",
                        "log_time": log_time,
                        "fields": {"stamp_ns": t, "count": count},
                    }
                )
            if i in (50, 200):
                cp_id = 1 if i == 50 else 2
                writer.write_message(
                    "/control_point",
                    cp,
                    {"header": {"stamp": stamp(t), "frame_id": "trolley"}, "id": cp_id},
                    log_time=log_time,
                    publish_time=log_time,
                )
                written.append(
                    {
                        "topic": "/control_point",
                        "log_time": log_time,
                        "fields": {"stamp_ns": t, "id": cp_id},
                    }
                )
        writer.finish()
    for w in written:
        print(json.dumps(w))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
