//! Time: every sample carries an integer-nanosecond timestamp on the recording's common
//! clock (nanoseconds since the UNIX epoch). Durations are `i64` nanoseconds.

use serde::{Deserialize, Serialize};

/// Nanoseconds in one second.
pub const NS_PER_S: i64 = 1_000_000_000;

/// A point in time: nanoseconds since the UNIX epoch on the recording's common clock.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(transparent)]
pub struct TimestampNs(pub u64);

impl TimestampNs {
    /// From seconds since the epoch (rounded to the nearest nanosecond; negative clamps to 0).
    pub fn from_secs_f64(s: f64) -> Self {
        Self((s * 1e9).round().max(0.0) as u64)
    }

    /// Seconds since the epoch as `f64` (loses sub-microsecond precision at epoch scale; use
    /// [`TimestampNs::seconds_since`] for differences).
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// Signed duration `self - earlier` in nanoseconds.
    pub fn ns_since(self, earlier: TimestampNs) -> i64 {
        self.0 as i64 - earlier.0 as i64
    }

    /// Signed duration `self - earlier` in seconds, exact to the nanosecond before conversion.
    pub fn seconds_since(self, earlier: TimestampNs) -> f64 {
        self.ns_since(earlier) as f64 * 1e-9
    }

    /// This timestamp shifted by `ns` nanoseconds (saturating at 0).
    pub fn offset_ns(self, ns: i64) -> Self {
        Self((self.0 as i64).saturating_add(ns).max(0) as u64)
    }

    /// Split into ROS `builtin_interfaces/Time` seconds and nanoseconds.
    pub fn to_ros(self) -> (i32, u32) {
        (
            (self.0 / 1_000_000_000) as i32,
            (self.0 % 1_000_000_000) as u32,
        )
    }

    /// From ROS `builtin_interfaces/Time` seconds and nanoseconds (negative seconds clamp to 0).
    pub fn from_ros(sec: i32, nanosec: u32) -> Self {
        Self((sec.max(0) as u64) * 1_000_000_000 + nanosec as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_round_trip_and_differences() {
        let t = TimestampNs(1_765_000_000_123_456_789);
        let (s, ns) = t.to_ros();
        assert_eq!(TimestampNs::from_ros(s, ns), t);
        let later = t.offset_ns(2_500_000_000);
        assert_eq!(later.ns_since(t), 2_500_000_000);
        assert!((later.seconds_since(t) - 2.5).abs() < 1e-12);
        assert!((t.seconds_since(later) + 2.5).abs() < 1e-12);
    }
}
