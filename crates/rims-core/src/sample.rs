//! Typed samples, as they flow from the framers (daemon) or the recording reader (CLI) into
//! the pipeline. Units and frames are in the field names; conventions in [`crate::frames`].

use crate::time::TimestampNs;
use nalgebra::Vector3;

/// Which of the two IMUs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ImuId {
    /// IMU1, turning at `+ω_r` (counter-clockwise).
    Imu1,
    /// IMU2, turning at `−ω_r`.
    Imu2,
}

impl ImuId {
    /// Zero-based index (IMU1 → 0, IMU2 → 1).
    pub fn index(self) -> usize {
        match self {
            ImuId::Imu1 => 0,
            ImuId::Imu2 => 1,
        }
    }

    /// The name used for topics and frame ids: `imu1` or `imu2`.
    pub fn name(self) -> &'static str {
        match self {
            ImuId::Imu1 => "imu1",
            ImuId::Imu2 => "imu2",
        }
    }
}

/// One raw IMU measurement in the body frame, before the calibration model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Sample time on the common clock.
    pub t: TimestampNs,
    /// Angular rate, body frame, rad/s.
    pub gyro_body_rad_s: Vector3<f64>,
    /// Specific force, body frame, m/s² (+9.81 on z when level and still).
    pub accel_body_m_s2: Vector3<f64>,
}

/// Cumulative wheel-encoder count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncoderSample {
    /// Sample time on the common clock.
    pub t: TimestampNs,
    /// Cumulative ticks, positive forward.
    pub count: i64,
}

/// State of both platforms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlatformSample {
    /// Sample time on the common clock.
    pub t: TimestampNs,
    /// Commanded rates of platform 1 and 2, rad/s about each platform's +z.
    pub commanded_rate_rad_s: [f64; 2],
    /// Cumulative signed steps since homing of platform 1 and 2.
    pub steps: [i64; 2],
}

/// The operator marks the trolley standing on a surveyed control point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ControlPointMark {
    /// Time of the mark on the common clock.
    pub t: TimestampNs,
    /// Control point id (as in the setup's `[course]`).
    pub id: u32,
}
