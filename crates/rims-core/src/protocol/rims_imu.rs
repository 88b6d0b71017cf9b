//! The `rims` IMU protocol: one frame per sample from a microcontroller-based IMU, in the
//! project's framing ([`super::framing`]: COBS, `0x00` delimiter, CRC-16/CCITT-FALSE).
//!
//! Packet (35 bytes before COBS; 37 on the wire with COBS overhead and delimiter):
//!
//! | offset | size | field | type | unit |
//! |---|---|---|---|---|
//! | 0 | 1 | header `0x11` (version 1, kind 1) | u8 | |
//! | 1 | 4 | `seq` | u32 LE | +1 per sample, wrapping |
//! | 5 | 4 | `t_device_us` | u32 LE | device clock, µs, wrapping (≈ 71.6 min period) |
//! | 9 | 12 | `accel_body_m_s2` x, y, z | 3 × f32 LE | m/s² (specific force) |
//! | 21 | 12 | `gyro_body_rad_s` x, y, z | 3 × f32 LE | rad/s |
//! | 33 | 2 | CRC-16/CCITT-FALSE of bytes 0–32 | u16 LE | |
//!
//! Axes and signs: body frame of [`crate::frames`]. Values are SI `f32`: range unlimited
//! (whatever the sensor's full scale), resolution better than 1 µm/s² at 9.81 m/s² and than
//! 0.01 µrad/s at 0.1 rad/s, far below any MEMS noise floor. NaN and infinities are rejected
//! ([`FrameError::NonFinite`]). At 1 kHz the stream needs 37 kB/s: use ≥ 460 800 baud.
//!
//! ```
//! use rims_core::protocol::{rims_imu::ImuFrame, framing::{RimsFramer, Message}};
//! let frame = ImuFrame { seq: 7, t_device_us: 1_000_000,
//!     accel_body_m_s2: [0.0, 0.0, 9.80665], gyro_body_rad_s: [0.0, 0.0, 0.5] };
//! let wire = frame.encode();
//! let mut rx = RimsFramer::new();
//! let got: Vec<_> = wire.as_bytes().iter().filter_map(|&b| rx.push(b)).collect();
//! assert_eq!(got, vec![Ok(Message::Imu(frame))]);
//! ```

use super::framing::{kind, BodyReader, FrameError, PacketWriter, WireFrame};
use crate::sample::ImuSample;
use crate::time::TimestampNs;
use nalgebra::Vector3;

/// Body length of an IMU sample (after the header, before the CRC).
pub const BODY_LEN: usize = 32;

/// One IMU sample as sent by the device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuFrame {
    /// Sequence counter (+1 per sample, wrapping).
    pub seq: u32,
    /// Device clock at the sample instant, µs (wrapping).
    pub t_device_us: u32,
    /// Specific force, body frame, m/s².
    pub accel_body_m_s2: [f32; 3],
    /// Angular rate, body frame, rad/s.
    pub gyro_body_rad_s: [f32; 3],
}

impl ImuFrame {
    /// Encode for the wire.
    pub fn encode(&self) -> WireFrame {
        let mut w = PacketWriter::new(kind::IMU_SAMPLE);
        w.u32(self.seq).u32(self.t_device_us);
        for v in self
            .accel_body_m_s2
            .iter()
            .chain(self.gyro_body_rad_s.iter())
        {
            w.f32(*v);
        }
        w.finish()
    }

    /// Decode a body (after the header, CRC removed).
    pub fn decode_body(body: &[u8]) -> Result<Self, FrameError> {
        let mut r = BodyReader::new(kind::IMU_SAMPLE, body, BODY_LEN)?;
        let seq = r.u32();
        let t_device_us = r.u32();
        let accel_body_m_s2 = [r.f32(), r.f32(), r.f32()];
        let gyro_body_rad_s = [r.f32(), r.f32(), r.f32()];
        if accel_body_m_s2
            .iter()
            .chain(gyro_body_rad_s.iter())
            .any(|v| !v.is_finite())
        {
            return Err(FrameError::NonFinite {
                kind: kind::IMU_SAMPLE,
            });
        }
        Ok(Self {
            seq,
            t_device_us,
            accel_body_m_s2,
            gyro_body_rad_s,
        })
    }

    /// The sample as the pipeline's [`ImuSample`], stamped `t` (e.g. from
    /// [`crate::clock::ClockMapper`]).
    pub fn to_imu_sample(&self, t: TimestampNs) -> ImuSample {
        let a = self.accel_body_m_s2;
        let g = self.gyro_body_rad_s;
        ImuSample {
            t,
            gyro_body_rad_s: Vector3::new(g[0] as f64, g[1] as f64, g[2] as f64),
            accel_body_m_s2: Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64),
        }
    }

    /// Build a frame from a pipeline sample (emulators), rounding to `f32`.
    pub fn from_imu_sample(seq: u32, t_device_us: u32, s: &ImuSample) -> Self {
        let a = s.accel_body_m_s2;
        let g = s.gyro_body_rad_s;
        Self {
            seq,
            t_device_us,
            accel_body_m_s2: [a.x as f32, a.y as f32, a.z as f32],
            gyro_body_rad_s: [g.x as f32, g.y as f32, g.z as f32],
        }
    }
}
