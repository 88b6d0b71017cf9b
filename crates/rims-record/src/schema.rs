//! Topics, schema names and schema texts (`ros2msg`), as rosbag2 writes them: the root
//! definition, then each dependency after a line of 80 `=` and `MSG: pkg/Name`.

/// MCAP profile of every recording.
pub const PROFILE: &str = "ros2";
/// MCAP schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// MCAP message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "cdr";
/// Name of the metadata record carrying the rig description.
pub const SETUP_METADATA_NAME: &str = "rims.setup";
/// Key of the setup TOML inside [`SETUP_METADATA_NAME`].
pub const SETUP_METADATA_KEY: &str = "setup.toml";

/// Channel metadata key of the QoS profiles the publisher offered, as `rosbag2_storage_mcap`
/// writes and expects it (a YAML list in a string).
pub const QOS_METADATA_KEY: &str = "offered_qos_profiles";

/// The QoS profile every RIMS channel carries: keep-last history, reliable, volatile, no
/// deadline, lifespan or lease (rosbag2's YAML with the numeric policy values of `rmw`:
/// history 1 = keep last, reliability 1 = reliable, durability 2 = volatile, liveliness 1 =
/// automatic; infinite durations as rosbag2 writes them). `ros2 bag play` republishes each
/// topic with it.
pub const OFFERED_QOS_PROFILES: &str = "\
- history: 1
  depth: 1000
  reliability: 1
  durability: 2
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: 1
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false
";

/// The metadata of every channel a RIMS writer creates (`offered_qos_profiles`).
pub fn channel_metadata() -> std::collections::BTreeMap<String, String> {
    std::collections::BTreeMap::from([(
        QOS_METADATA_KEY.to_string(),
        OFFERED_QOS_PROFILES.to_string(),
    )])
}

/// Topic of IMU1's raw measurements.
pub const TOPIC_IMU1: &str = "/imu1/data_raw";
/// Topic of IMU2's raw measurements.
pub const TOPIC_IMU2: &str = "/imu2/data_raw";
/// Topic of the wheel encoder.
pub const TOPIC_ENCODER: &str = "/encoder";
/// Topic of the platform state.
pub const TOPIC_PLATFORMS: &str = "/platforms";
/// Topic of the operator's control-point marks.
pub const TOPIC_CONTROL_POINT: &str = "/control_point";
/// Topic of the live navigation solution, the `fused` method (written by the daemon when
/// enabled).
pub const TOPIC_NAV_POSE: &str = "/nav/pose";
/// Topic of the live `rims_pair` solution (written by the daemon beside [`TOPIC_NAV_POSE`]).
pub const TOPIC_NAV_PAIR_POSE: &str = "/nav/rims_pair/pose";
/// Topic of the live rotation-rate estimate that tunes the rotation filter.
pub const TOPIC_NAV_ROTATION_RATE: &str = "/nav/rotation_rate";

/// Channels every analysable recording must have.
pub const REQUIRED_TOPICS: [&str; 3] = [TOPIC_IMU1, TOPIC_IMU2, TOPIC_PLATFORMS];

/// `header.frame_id` of the encoder, platform and control-point messages.
pub const TROLLEY_FRAME_ID: &str = "trolley";
/// `header.frame_id` of `/nav/pose` and `/nav/rims_pair/pose`: the local level navigation
/// frame (x east, y north, z up), named as ROS names a fixed world frame.
pub const NAV_FRAME_ID: &str = "map";

/// Schema name of the IMU channels.
pub const IMU_SCHEMA_NAME: &str = "sensor_msgs/msg/Imu";
/// Schema name of `/encoder`.
pub const ENCODER_SCHEMA_NAME: &str = "rims_msgs/msg/EncoderCount";
/// Schema name of `/platforms`.
pub const PLATFORMS_SCHEMA_NAME: &str = "rims_msgs/msg/PlatformState";
/// Schema name of `/control_point`.
pub const CONTROL_POINT_SCHEMA_NAME: &str = "rims_msgs/msg/ControlPoint";
/// Schema name of `/nav/pose` and `/nav/rims_pair/pose`.
pub const POSE_STAMPED_SCHEMA_NAME: &str = "geometry_msgs/msg/PoseStamped";
/// Schema name of `/nav/rotation_rate`.
pub const ROTATION_RATE_SCHEMA_NAME: &str = "rims_msgs/msg/RotationRate";

/// The topic and schema name of a standard channel.
pub fn schema_name_for_topic(topic: &str) -> Option<&'static str> {
    Some(match topic {
        TOPIC_IMU1 | TOPIC_IMU2 => IMU_SCHEMA_NAME,
        TOPIC_ENCODER => ENCODER_SCHEMA_NAME,
        TOPIC_PLATFORMS => PLATFORMS_SCHEMA_NAME,
        TOPIC_CONTROL_POINT => CONTROL_POINT_SCHEMA_NAME,
        TOPIC_NAV_POSE | TOPIC_NAV_PAIR_POSE => POSE_STAMPED_SCHEMA_NAME,
        TOPIC_NAV_ROTATION_RATE => ROTATION_RATE_SCHEMA_NAME,
        _ => return None,
    })
}

/// The schema text for a schema name this crate knows.
pub fn schema_text(schema_name: &str) -> Option<&'static str> {
    Some(match schema_name {
        IMU_SCHEMA_NAME => IMU_SCHEMA,
        ENCODER_SCHEMA_NAME => ENCODER_SCHEMA,
        PLATFORMS_SCHEMA_NAME => PLATFORMS_SCHEMA,
        CONTROL_POINT_SCHEMA_NAME => CONTROL_POINT_SCHEMA,
        POSE_STAMPED_SCHEMA_NAME => POSE_STAMPED_SCHEMA,
        ROTATION_RATE_SCHEMA_NAME => ROTATION_RATE_SCHEMA,
        _ => return None,
    })
}

macro_rules! sep {
    () => {
        "================================================================================\n"
    };
}

macro_rules! header_deps {
    () => {
        concat!(
            sep!(),
            "MSG: std_msgs/Header\n",
            "# Standard metadata for higher-level stamped data types.\n",
            "builtin_interfaces/Time stamp\n",
            "string frame_id\n",
            sep!(),
            "MSG: builtin_interfaces/Time\n",
            "# Time indicates a specific point in time, relative to a clock's 0 point.\n",
            "int32 sec\n",
            "uint32 nanosec\n",
        )
    };
}

/// `sensor_msgs/msg/Imu` with its dependencies.
pub const IMU_SCHEMA: &str = concat!(
    "# This is a message to hold data from an IMU (Inertial Measurement Unit)\n",
    "#\n",
    "# Accelerations should be in m/s^2 (not in g's), and rotational velocity should be in rad/sec\n",
    "#\n",
    "# If the covariance of the measurement is known, it should be filled in (if all you know is the\n",
    "# variance of each measurement, e.g. from the datasheet, just put those along the diagonal)\n",
    "# A covariance matrix of all zeros will be interpreted as \"covariance unknown\", and to use the\n",
    "# data a covariance will have to be assumed or gotten from some other source\n",
    "#\n",
    "# If you have no estimate for one of the data elements (e.g. your IMU doesn't produce an\n",
    "# orientation estimate), please set element 0 of the associated covariance matrix to -1\n",
    "# If you are interpreting this message, please check for a value of -1 in the first element of each\n",
    "# covariance matrix, and disregard the associated estimate.\n",
    "\n",
    "std_msgs/Header header\n",
    "\n",
    "geometry_msgs/Quaternion orientation\n",
    "float64[9] orientation_covariance # Row major about x, y, z axes\n",
    "\n",
    "geometry_msgs/Vector3 angular_velocity\n",
    "float64[9] angular_velocity_covariance # Row major about x, y, z axes\n",
    "\n",
    "geometry_msgs/Vector3 linear_acceleration\n",
    "float64[9] linear_acceleration_covariance # Row major x, y z\n",
    header_deps!(),
    sep!(),
    "MSG: geometry_msgs/Quaternion\n",
    "# This represents an orientation in free space in quaternion form.\n",
    "\n",
    "float64 x 0\n",
    "float64 y 0\n",
    "float64 z 0\n",
    "float64 w 1\n",
    sep!(),
    "MSG: geometry_msgs/Vector3\n",
    "# This represents a vector in free space.\n",
    "\n",
    "float64 x\n",
    "float64 y\n",
    "float64 z\n",
);

/// `rims_msgs/msg/EncoderCount` with its dependencies.
pub const ENCODER_SCHEMA: &str = concat!(
    "# Cumulative wheel-encoder count of the RIMS trolley.\n",
    "std_msgs/Header header\n",
    "int64 count # cumulative ticks since start, positive forward\n",
    header_deps!(),
);

/// `rims_msgs/msg/PlatformState` with its dependencies.
pub const PLATFORMS_SCHEMA: &str = concat!(
    "# State of the two stepper-driven IMU platforms of the RIMS trolley.\n",
    "std_msgs/Header header\n",
    "float64 commanded_rate_1 # rad/s about platform 1's +z, signed\n",
    "float64 commanded_rate_2 # rad/s about platform 2's +z, signed\n",
    "int64 steps_1 # cumulative signed steps since homing\n",
    "int64 steps_2 # cumulative signed steps since homing\n",
    header_deps!(),
);

/// `rims_msgs/msg/ControlPoint` with its dependencies.
pub const CONTROL_POINT_SCHEMA: &str = concat!(
    "# The operator marks the trolley standing on surveyed control point `id`.\n",
    "std_msgs/Header header\n",
    "uint32 id\n",
    header_deps!(),
);

/// `geometry_msgs/msg/PoseStamped` with its dependencies.
pub const POSE_STAMPED_SCHEMA: &str = concat!(
    "# A Pose with reference coordinate frame and timestamp\n",
    "\n",
    "std_msgs/Header header\n",
    "Pose pose\n",
    header_deps!(),
    sep!(),
    "MSG: geometry_msgs/Pose\n",
    "# A representation of pose in free space, composed of position and orientation.\n",
    "\n",
    "Point position\n",
    "Quaternion orientation\n",
    sep!(),
    "MSG: geometry_msgs/Point\n",
    "# This contains the position of a point in free space\n",
    "float64 x\n",
    "float64 y\n",
    "float64 z\n",
    sep!(),
    "MSG: geometry_msgs/Quaternion\n",
    "# This represents an orientation in free space in quaternion form.\n",
    "\n",
    "float64 x 0\n",
    "float64 y 0\n",
    "float64 z 0\n",
    "float64 w 1\n",
);

/// `rims_msgs/msg/RotationRate` with its dependency (a bare stamp, no frame).
pub const ROTATION_RATE_SCHEMA: &str = concat!(
    "# The counter-rotation estimate driving the live rotation filter (see rims_core::frames).\n",
    "builtin_interfaces/Time stamp\n",
    "float64 omega_rot_rad_s\n",
    "float64 omega_rot_smoothed_rad_s\n",
    "float64 f_rot_hz\n",
    sep!(),
    "MSG: builtin_interfaces/Time\n",
    "int32 sec\n",
    "uint32 nanosec\n",
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separators_are_80_equals_then_msg_line() {
        for name in [
            IMU_SCHEMA_NAME,
            ENCODER_SCHEMA_NAME,
            PLATFORMS_SCHEMA_NAME,
            CONTROL_POINT_SCHEMA_NAME,
            POSE_STAMPED_SCHEMA_NAME,
        ] {
            let text = schema_text(name).unwrap();
            let lines: Vec<&str> = text.lines().collect();
            let mut deps = 0;
            for (i, l) in lines.iter().enumerate() {
                if l.starts_with('=') {
                    assert_eq!(*l, "=".repeat(80), "{name}");
                    assert!(lines[i + 1].starts_with("MSG: "), "{name}");
                    deps += 1;
                }
            }
            assert!(deps >= 2, "{name}");
            assert!(text.contains("MSG: std_msgs/Header\n"));
            assert!(text.contains("MSG: builtin_interfaces/Time\n"));
        }
    }

    #[test]
    fn rotation_rate_schema_has_its_time_dependency() {
        let text = schema_text(ROTATION_RATE_SCHEMA_NAME).unwrap();
        let (root, dep) = text.split_once(&format!("{}\n", "=".repeat(80))).unwrap();
        assert!(root.contains("builtin_interfaces/Time stamp\n"));
        assert!(dep.starts_with("MSG: builtin_interfaces/Time\n"));
        assert!(!dep.contains('='));
    }

    #[test]
    fn topics_map_to_schemas() {
        assert_eq!(schema_name_for_topic(TOPIC_IMU2), Some(IMU_SCHEMA_NAME));
        for pose in [TOPIC_NAV_POSE, TOPIC_NAV_PAIR_POSE] {
            assert_eq!(schema_name_for_topic(pose), Some(POSE_STAMPED_SCHEMA_NAME));
        }
        assert_eq!(
            schema_name_for_topic(TOPIC_NAV_ROTATION_RATE),
            Some(ROTATION_RATE_SCHEMA_NAME)
        );
        assert_eq!(schema_name_for_topic("/nope"), None);
    }
}
