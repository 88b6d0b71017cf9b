//! Encoding and decoding of the recording's messages (CDR bodies of the standard channels).
//!
//! Encoders clear and fill a caller-owned buffer (no allocation once it has grown); decoders
//! read a borrowed slice (no allocation at all).

use crate::cdr::{CdrError, Decoder, Encoder};
use crate::schema::TROLLEY_FRAME_ID;
use nalgebra::Vector3;
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::time::TimestampNs;

const ZERO9: [f64; 9] = [0.0; 9];
/// `orientation_covariance`: element 0 = −1 means "no orientation estimate".
const NO_ORIENTATION: [f64; 9] = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];

/// Encode a raw IMU sample as `sensor_msgs/msg/Imu` (frame id `imu1`/`imu2`, zero orientation
/// with `orientation_covariance[0] = -1`, other covariances zero).
#[inline]
pub fn encode_imu(buf: &mut Vec<u8>, imu: ImuId, s: &ImuSample) {
    let mut e = Encoder::new(buf);
    e.header(s.t, imu.name());
    e.f64_array(&[0.0, 0.0, 0.0, 0.0]);
    e.f64_array(&NO_ORIENTATION);
    e.f64_array(s.gyro_body_rad_s.as_slice());
    e.f64_array(&ZERO9);
    e.f64_array(s.accel_body_m_s2.as_slice());
    e.f64_array(&ZERO9);
}

/// Decode `sensor_msgs/msg/Imu` into a raw sample (`t` = `header.stamp`) and the frame id.
/// Orientation and covariances are checked for presence and skipped.
#[inline]
pub fn decode_imu(data: &[u8]) -> Result<(ImuSample, &str), CdrError> {
    let mut d = Decoder::new(data)?;
    let (t, frame_id) = d.header()?;
    d.skip_f64s(4 + 9)?;
    let g = d.f64_array::<3>()?;
    d.skip_f64s(9)?;
    let a = d.f64_array::<3>()?;
    d.skip_f64s(9)?;
    Ok((
        ImuSample {
            t,
            gyro_body_rad_s: Vector3::new(g[0], g[1], g[2]),
            accel_body_m_s2: Vector3::new(a[0], a[1], a[2]),
        },
        frame_id,
    ))
}

/// Encode `rims_msgs/msg/EncoderCount` (frame id `trolley`).
#[inline]
pub fn encode_encoder(buf: &mut Vec<u8>, s: &EncoderSample) {
    let mut e = Encoder::new(buf);
    e.header(s.t, TROLLEY_FRAME_ID);
    e.i64(s.count);
}

/// Decode `rims_msgs/msg/EncoderCount`.
#[inline]
pub fn decode_encoder(data: &[u8]) -> Result<EncoderSample, CdrError> {
    let mut d = Decoder::new(data)?;
    let (t, _) = d.header()?;
    Ok(EncoderSample { t, count: d.i64()? })
}

/// Encode `rims_msgs/msg/PlatformState` (frame id `trolley`).
#[inline]
pub fn encode_platforms(buf: &mut Vec<u8>, s: &PlatformSample) {
    let mut e = Encoder::new(buf);
    e.header(s.t, TROLLEY_FRAME_ID);
    e.f64(s.commanded_rate_rad_s[0]);
    e.f64(s.commanded_rate_rad_s[1]);
    e.i64(s.steps[0]);
    e.i64(s.steps[1]);
}

/// Decode `rims_msgs/msg/PlatformState`.
#[inline]
pub fn decode_platforms(data: &[u8]) -> Result<PlatformSample, CdrError> {
    let mut d = Decoder::new(data)?;
    let (t, _) = d.header()?;
    let r1 = d.f64()?;
    let r2 = d.f64()?;
    let s1 = d.i64()?;
    let s2 = d.i64()?;
    Ok(PlatformSample {
        t,
        commanded_rate_rad_s: [r1, r2],
        steps: [s1, s2],
    })
}

/// Encode `rims_msgs/msg/ControlPoint` (frame id `trolley`).
#[inline]
pub fn encode_control_point(buf: &mut Vec<u8>, s: &ControlPointMark) {
    let mut e = Encoder::new(buf);
    e.header(s.t, TROLLEY_FRAME_ID);
    e.u32(s.id);
}

/// Decode `rims_msgs/msg/ControlPoint`.
#[inline]
pub fn decode_control_point(data: &[u8]) -> Result<ControlPointMark, CdrError> {
    let mut d = Decoder::new(data)?;
    let (t, _) = d.header()?;
    Ok(ControlPointMark { t, id: d.u32()? })
}

/// A `geometry_msgs/msg/Pose`: position and orientation quaternion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position `[x, y, z]`, metres, in the header's frame.
    pub position_m: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]` (frame ← body).
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    /// A planar pose: position `(x, y, 0)` and a rotation of `heading_rad` about +z
    /// (counter-clockwise from the frame's x axis, see `rims_core::frames`).
    pub fn planar(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        let (s, c) = (0.5 * heading_rad).sin_cos();
        Self {
            position_m: [x_m, y_m, 0.0],
            orientation_xyzw: [0.0, 0.0, s, c],
        }
    }

    /// The heading about +z of the orientation, radians in (−π, π].
    pub fn heading_rad(&self) -> f64 {
        let [x, y, z, w] = self.orientation_xyzw;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// Encode `geometry_msgs/msg/PoseStamped`.
#[inline]
pub fn encode_pose_stamped(buf: &mut Vec<u8>, t: TimestampNs, frame_id: &str, pose: &Pose) {
    let mut e = Encoder::new(buf);
    e.header(t, frame_id);
    e.f64_array(&pose.position_m);
    e.f64_array(&pose.orientation_xyzw);
}

/// Decode `geometry_msgs/msg/PoseStamped` into stamp, frame id and pose.
#[inline]
pub fn decode_pose_stamped(data: &[u8]) -> Result<(TimestampNs, &str, Pose), CdrError> {
    let mut d = Decoder::new(data)?;
    let (t, frame_id) = d.header()?;
    let position_m = d.f64_array::<3>()?;
    let orientation_xyzw = d.f64_array::<4>()?;
    Ok((
        t,
        frame_id,
        Pose {
            position_m,
            orientation_xyzw,
        },
    ))
}

/// A `rims_msgs/msg/RotationRate`: the live pipeline's counter-rotation estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotationRate {
    /// Sample time of the estimate.
    pub t: TimestampNs,
    /// `ω_rot`, the measured counter-rotation rate, rad/s.
    pub omega_rot_rad_s: f64,
    /// Its smoothed value, which tunes the rotation filter, rad/s.
    pub omega_rot_smoothed_rad_s: f64,
    /// The rotation filter's tuning `f_rot`, Hz.
    pub f_rot_hz: f64,
}

/// Encode `rims_msgs/msg/RotationRate`.
#[inline]
pub fn encode_rotation_rate(buf: &mut Vec<u8>, r: &RotationRate) {
    let mut e = Encoder::new(buf);
    e.time(r.t);
    e.f64(r.omega_rot_rad_s);
    e.f64(r.omega_rot_smoothed_rad_s);
    e.f64(r.f_rot_hz);
}

/// Decode `rims_msgs/msg/RotationRate`.
#[inline]
pub fn decode_rotation_rate(data: &[u8]) -> Result<RotationRate, CdrError> {
    let mut d = Decoder::new(data)?;
    Ok(RotationRate {
        t: d.time()?,
        omega_rot_rad_s: d.f64()?,
        omega_rot_smoothed_rad_s: d.f64()?,
        f_rot_hz: d.f64()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu_sample() -> ImuSample {
        ImuSample {
            t: TimestampNs(1_765_000_000_010_000_000),
            gyro_body_rad_s: Vector3::new(0.01, -0.02, 5.5),
            accel_body_m_s2: Vector3::new(0.1, -0.2, 9.81),
        }
    }

    /// `scripts/interop/imu_golden.py`: mcap_ros2's serialiser on the same values.
    const IMU_GOLDEN_HEX: &str = concat!(
        "0001000040c333698096980005000000696d7531000000000000000000000000",
        "0000000000000000000000000000000000000000000000000000000000000000",
        "0000f0bf00000000000000000000000000000000000000000000000000000000",
        "0000000000000000000000000000000000000000000000000000000000000000",
        "000000007b14ae47e17a843f7b14ae47e17a94bf000000000000164000000000",
        "0000000000000000000000000000000000000000000000000000000000000000",
        "0000000000000000000000000000000000000000000000000000000000000000",
        "000000009a9999999999b93f9a9999999999c9bf1f85eb51b89e234000000000",
        "0000000000000000000000000000000000000000000000000000000000000000",
        "0000000000000000000000000000000000000000000000000000000000000000",
        "00000000",
    );

    #[test]
    fn imu_matches_mcap_ros2_serialiser() {
        let s = ImuSample {
            t: TimestampNs(1_765_000_000_010_000_000),
            gyro_body_rad_s: Vector3::new(0.01, -0.02, 5.5),
            accel_body_m_s2: Vector3::new(0.1, -0.2, 9.81),
        };
        let mut buf = Vec::new();
        encode_imu(&mut buf, ImuId::Imu1, &s);
        let hex: String = buf.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, IMU_GOLDEN_HEX);
    }

    #[test]
    fn imu_layout_byte_by_byte() {
        let mut buf = Vec::new();
        encode_imu(&mut buf, ImuId::Imu1, &imu_sample());
        assert_eq!(buf.len(), 324);
        assert_eq!(&buf[0..4], &[0, 1, 0, 0]);
        // header.stamp.sec, .nanosec
        assert_eq!(&buf[4..8], &1_765_000_000i32.to_le_bytes());
        assert_eq!(&buf[8..12], &10_000_000u32.to_le_bytes());
        // frame_id: length 5 incl. NUL, "imu1\0", then 7 bytes padding to offset 24 (+4).
        assert_eq!(&buf[12..16], &5u32.to_le_bytes());
        assert_eq!(&buf[16..21], b"imu1\0");
        assert!(buf[21..28].iter().all(|&b| b == 0));
        // orientation (4 × f64 zero) at 24, orientation_covariance[0] = -1 at 56.
        assert!(buf[28..60].iter().all(|&b| b == 0));
        assert_eq!(&buf[60..68], &(-1.0f64).to_le_bytes());
        // angular_velocity at 128, linear_acceleration at 224.
        assert_eq!(&buf[4 + 128 + 16..4 + 136 + 16], &5.5f64.to_le_bytes());
        assert_eq!(&buf[4 + 224 + 16..4 + 232 + 16], &9.81f64.to_le_bytes());
        let (back, frame) = decode_imu(&buf).unwrap();
        assert_eq!(back, imu_sample());
        assert_eq!(frame, "imu1");
        assert!(decode_imu(&buf[..300]).is_err());
    }

    #[test]
    fn other_messages_round_trip() {
        let mut buf = Vec::new();
        let t = TimestampNs(1_765_000_000_000_000_001);
        let enc = EncoderSample { t, count: -123_456 };
        encode_encoder(&mut buf, &enc);
        assert_eq!(decode_encoder(&buf).unwrap(), enc);
        let p = PlatformSample {
            t,
            commanded_rate_rad_s: [5.5, -5.5],
            steps: [3200, -3199],
        };
        encode_platforms(&mut buf, &p);
        assert_eq!(decode_platforms(&buf).unwrap(), p);
        let cp = ControlPointMark { t, id: 9 };
        encode_control_point(&mut buf, &cp);
        assert_eq!(decode_control_point(&buf).unwrap(), cp);
        let pose = Pose::planar(1.0, 2.0, 0.5);
        encode_pose_stamped(&mut buf, t, "nav", &pose);
        let (t2, f, p2) = decode_pose_stamped(&buf).unwrap();
        assert_eq!((t2, f, p2), (t, "nav", pose));
        assert!((p2.heading_rad() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn rotation_rate_layout_and_round_trip() {
        let r = RotationRate {
            t: TimestampNs(1_765_000_000_010_000_000),
            omega_rot_rad_s: 6.25,
            omega_rot_smoothed_rad_s: 6.2,
            f_rot_hz: 0.99,
        };
        let mut buf = Vec::new();
        encode_rotation_rate(&mut buf, &r);
        // encapsulation, stamp (sec, nanosec), then three float64 at CDR offsets 8, 16, 24.
        assert_eq!(buf.len(), 4 + 8 + 24);
        assert_eq!(&buf[4..8], &1_765_000_000i32.to_le_bytes());
        assert_eq!(&buf[8..12], &10_000_000u32.to_le_bytes());
        assert_eq!(&buf[12..20], &6.25f64.to_le_bytes());
        assert_eq!(&buf[28..36], &0.99f64.to_le_bytes());
        assert_eq!(decode_rotation_rate(&buf).unwrap(), r);
        assert!(decode_rotation_rate(&buf[..30]).is_err());
    }
}
