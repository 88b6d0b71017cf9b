//! The WitMotion standard serial protocol (WT901, JY901, HWT905, WTGAHRS… families).
//!
//! Every message is an 11-byte frame `0x55 TYPE D0 … D7 SUM`, where `SUM` is the low byte of
//! the sum of bytes 0–9 and `D0…D7` are four little-endian `i16` words. The vendor's datasheets
//! (e.g. WT901 datasheet v20-0702, §5.1) give:
//!
//! | type | content | scaling used here |
//! |---|---|---|
//! | `0x50` | time: `YY MM DD hh mm ss msL msH` | year 2000 + YY, milliseconds u16 |
//! | `0x51` | acceleration x, y, z, temperature | `v/32768 · 16 g` (full scale ±16 g), `T/100` °C |
//! | `0x52` | angular rate x, y, z, (voltage/temp.) | `v/32768 · 2000 °/s` |
//! | `0x53` | angle roll, pitch, yaw, version | `v/32768 · 180°` |
//! | `0x54` | magnetic field x, y, z, temperature | raw counts |
//! | `0x55` | port status D0–D3 | raw |
//! | `0x56` | pressure (i32 Pa), height (i32 cm) | raw |
//! | `0x57` | longitude, latitude (i32) | raw |
//! | `0x58` | GPS height, yaw, ground speed | raw |
//! | `0x59` | quaternion q0…q3 | `v/32768` |
//! | `0x5A` | satellites, PDOP, HDOP, VDOP | raw |
//!
//! `g` is **standard gravity, 9.806 65 m/s²** ([`STANDARD_GRAVITY_M_S2`]): the datasheets
//! write "9.8 m/s²" loosely, but the sensor counts in units of g, so the exact conversion
//! constant is the conventional one. Axes are the sensor's own axes, i.e. the body frame of
//! [`crate::frames`].
//!
//! # Layers
//! * [`WitmotionFramer`] — bytes in, checksum-valid [`RawFrame`]s out. On a bad checksum it
//!   slides **one byte** and looks for the next `0x55`; a `0x55` followed by a type byte outside
//!   `0x50..=0x5F` is not a frame start (counted in [`WitmotionStats::unknown_types`]).
//! * [`RawFrame::decode`] — typed content ([`WitFrame`]) in SI units.
//! * [`WitmotionDecoder`] — pairs the acceleration frame of a sample with the angular-rate
//!   frame that immediately follows it (the device sends its frames in ascending type order)
//!   into one [`WitImuSample`] in m/s² and rad/s; a time frame (`0x50`) immediately before the
//!   acceleration frame is attached as the sample's device time.
//!
//! The device has no sequence counter; the daemon stamps samples from the receive time with
//! [`crate::clock::ReceiveTimeSmoother`] (or from the `0x50` time frames, if enabled, with
//! [`crate::clock::ClockMapper`]).
//!
//! ```
//! use rims_core::protocol::witmotion::WitmotionDecoder;
//! // One sample as a WT901 sends it: acceleration then angular rate.
//! let bytes = [
//!     0x55, 0x51, 0x00, 0x00, 0x00, 0x00, 0x00, 0x08, 0x00, 0x0A, 0xB8, // az = 1 g, 25.60 °C
//!     0x55, 0x52, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xA7, // at rest
//! ];
//! let mut dec = WitmotionDecoder::default();
//! let samples: Vec<_> = bytes.iter().filter_map(|&b| dec.push(b)).collect();
//! assert_eq!(samples.len(), 1);
//! assert!((samples[0].accel_body_m_s2[2] - 9.80665).abs() < 1e-12);
//! assert!((samples[0].temperature_c - 25.6).abs() < 1e-12);
//! ```

use crate::sample::ImuSample;
use crate::time::TimestampNs;
use nalgebra::Vector3;

/// Frame length in bytes.
pub const FRAME_LEN: usize = 11;
/// First byte of every frame.
pub const HEADER: u8 = 0x55;
/// Standard gravity (CGPM 1901), m/s², used to convert counts of g to m/s².
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// Frame type bytes (byte 1).
pub mod kind {
    /// Time: YY MM DD hh mm ss ms(u16).
    pub const TIME: u8 = 0x50;
    /// Acceleration and temperature.
    pub const ACCEL: u8 = 0x51;
    /// Angular rate.
    pub const RATE: u8 = 0x52;
    /// Euler angles.
    pub const ANGLE: u8 = 0x53;
    /// Magnetic field.
    pub const MAG: u8 = 0x54;
    /// Port status.
    pub const PORT: u8 = 0x55;
    /// Barometric pressure and height.
    pub const PRESSURE: u8 = 0x56;
    /// GPS longitude and latitude.
    pub const GPS_POSITION: u8 = 0x57;
    /// GPS height, yaw and ground speed.
    pub const GPS_GROUND: u8 = 0x58;
    /// Quaternion.
    pub const QUATERNION: u8 = 0x59;
    /// Satellite count and DOP.
    pub const GPS_ACCURACY: u8 = 0x5A;
    /// Lowest type byte accepted as a frame start.
    pub const FIRST: u8 = 0x50;
    /// Highest type byte accepted as a frame start (`0x5B..=0x5F` are framed but not decoded).
    pub const LAST: u8 = 0x5F;
}

/// Checksum of a frame: low byte of the sum of bytes 0–9.
#[inline]
pub fn checksum(frame_head: &[u8]) -> u8 {
    frame_head
        .iter()
        .take(FRAME_LEN - 1)
        .fold(0u8, |s, &b| s.wrapping_add(b))
}

/// A checksum-valid 11-byte frame exactly as received.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawFrame {
    /// The 11 bytes, header to checksum.
    pub bytes: [u8; FRAME_LEN],
}

impl RawFrame {
    /// Build a frame from type and data, computing the checksum (used by emulators and tests).
    pub fn new(kind: u8, data: [u8; 8]) -> Self {
        let mut bytes = [0u8; FRAME_LEN];
        bytes[0] = HEADER;
        bytes[1] = kind;
        bytes[2..10].copy_from_slice(&data);
        bytes[10] = checksum(&bytes);
        Self { bytes }
    }

    /// Build a frame from type and four little-endian `i16` words.
    pub fn from_words(kind: u8, words: [i16; 4]) -> Self {
        let mut data = [0u8; 8];
        for (i, w) in words.iter().enumerate() {
            data[2 * i..2 * i + 2].copy_from_slice(&w.to_le_bytes());
        }
        Self::new(kind, data)
    }

    /// The type byte.
    pub fn kind(&self) -> u8 {
        self.bytes[1]
    }

    /// The eight data bytes.
    pub fn data(&self) -> [u8; 8] {
        let mut d = [0u8; 8];
        d.copy_from_slice(&self.bytes[2..10]);
        d
    }

    /// The four little-endian `i16` words of the data.
    pub fn words(&self) -> [i16; 4] {
        let b = &self.bytes;
        [
            i16::from_le_bytes([b[2], b[3]]),
            i16::from_le_bytes([b[4], b[5]]),
            i16::from_le_bytes([b[6], b[7]]),
            i16::from_le_bytes([b[8], b[9]]),
        ]
    }

    /// Decode the content with the given full-scale settings.
    pub fn decode(&self, scale: &WitmotionScale) -> WitFrame {
        let w = self.words();
        let v3 = |k: f64| [w[0] as f64 * k, w[1] as f64 * k, w[2] as f64 * k];
        match self.kind() {
            kind::TIME => {
                let d = self.data();
                WitFrame::Time(WitTime {
                    year: 2000 + d[0] as u16,
                    month: d[1],
                    day: d[2],
                    hour: d[3],
                    minute: d[4],
                    second: d[5],
                    millisecond: u16::from_le_bytes([d[6], d[7]]),
                })
            }
            kind::ACCEL => WitFrame::Accel {
                accel_m_s2: v3(scale.accel_full_scale_g * STANDARD_GRAVITY_M_S2 / 32768.0),
                temperature_c: w[3] as f64 / 100.0,
            },
            kind::RATE => WitFrame::Rate {
                rate_rad_s: v3(scale.gyro_full_scale_deg_s.to_radians() / 32768.0),
            },
            kind::ANGLE => WitFrame::Angle {
                angle_rad: v3(std::f64::consts::PI / 32768.0),
                version: w[3] as u16,
            },
            kind::MAG => WitFrame::Magnetic {
                raw: [w[0], w[1], w[2]],
            },
            kind::QUATERNION => WitFrame::Quaternion {
                wxyz: [
                    w[0] as f64 / 32768.0,
                    w[1] as f64 / 32768.0,
                    w[2] as f64 / 32768.0,
                    w[3] as f64 / 32768.0,
                ],
            },
            k => WitFrame::Other {
                kind: k,
                data: self.data(),
            },
        }
    }
}

/// Full-scale settings of the device (the WT901 family's defaults are ±16 g and ±2000 °/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WitmotionScale {
    /// Accelerometer full scale in g (count 32768 ≙ this many g).
    pub accel_full_scale_g: f64,
    /// Gyroscope full scale in °/s (count 32768 ≙ this many °/s).
    pub gyro_full_scale_deg_s: f64,
}

impl Default for WitmotionScale {
    fn default() -> Self {
        Self {
            accel_full_scale_g: 16.0,
            gyro_full_scale_deg_s: 2000.0,
        }
    }
}

/// Device time from a `0x50` frame (the device's RTC; not necessarily set).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct WitTime {
    /// Year (2000 + YY).
    pub year: u16,
    /// Month 1–12 (as sent; not validated).
    pub month: u8,
    /// Day 1–31 (as sent).
    pub day: u8,
    /// Hour 0–23 (as sent).
    pub hour: u8,
    /// Minute 0–59 (as sent).
    pub minute: u8,
    /// Second 0–59 (as sent).
    pub second: u8,
    /// Millisecond 0–999 (as sent).
    pub millisecond: u16,
}

impl WitTime {
    /// Milliseconds since the device's midnight (wraps daily).
    pub fn ms_of_day(&self) -> u32 {
        ((self.hour as u32 * 60 + self.minute as u32) * 60 + self.second as u32) * 1000
            + self.millisecond as u32
    }

    /// Milliseconds since the UNIX epoch, treating the device time as UTC; `None` when a field
    /// is out of range (e.g. an unset clock sending zeros for month and day).
    pub fn unix_ms(&self) -> Option<i64> {
        if !(1..=12).contains(&self.month)
            || !(1..=31).contains(&self.day)
            || self.hour > 23
            || self.minute > 59
            || self.second > 60
            || self.millisecond > 999
        {
            return None;
        }
        // Days from civil (H. Hinnant's algorithm).
        let (y, m, d) = (self.year as i64, self.month as i64, self.day as i64);
        let y = if m <= 2 { y - 1 } else { y };
        let era = y.div_euclid(400);
        let yoe = y - era * 400;
        let mp = (m + 9) % 12;
        let doy = (153 * mp + 2) / 5 + d - 1;
        let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
        let days = era * 146_097 + doe - 719_468;
        Some(days * 86_400_000 + self.ms_of_day() as i64)
    }
}

/// Decoded content of a frame, in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WitFrame {
    /// `0x50`.
    Time(WitTime),
    /// `0x51`: specific force, sensor axes, m/s², and chip temperature, °C.
    Accel {
        /// x, y, z in m/s².
        accel_m_s2: [f64; 3],
        /// Temperature in °C (`T/100`).
        temperature_c: f64,
    },
    /// `0x52`: angular rate, sensor axes, rad/s.
    Rate {
        /// x, y, z in rad/s.
        rate_rad_s: [f64; 3],
    },
    /// `0x53`: roll, pitch, yaw in rad, and the firmware version word.
    Angle {
        /// Roll, pitch, yaw in rad.
        angle_rad: [f64; 3],
        /// Version word.
        version: u16,
    },
    /// `0x54`: magnetic field, raw counts.
    Magnetic {
        /// x, y, z counts.
        raw: [i16; 3],
    },
    /// `0x59`: attitude quaternion (w, x, y, z).
    Quaternion {
        /// q0..q3.
        wxyz: [f64; 4],
    },
    /// Any other type in `0x50..=0x5F` (port, pressure, GPS, …): raw data bytes.
    Other {
        /// Type byte.
        kind: u8,
        /// Data bytes D0..D7.
        data: [u8; 8],
    },
}

/// Counters of a [`WitmotionFramer`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WitmotionStats {
    /// Bytes fed.
    pub bytes: u64,
    /// Checksum-valid frames emitted.
    pub frames: u64,
    /// Candidate frames (`0x55`, type `0x50..=0x5F`) with a wrong checksum.
    pub checksum_errors: u64,
    /// `0x55` bytes followed by a type outside `0x50..=0x5F` (not a frame of this protocol).
    pub unknown_types: u64,
    /// Bytes discarded while hunting for a frame start.
    pub skipped_bytes: u64,
    /// Times the framer found a valid frame again after discarding bytes.
    pub resyncs: u64,
}

/// Streaming framer: bytes in, checksum-valid [`RawFrame`]s out. Fixed 11-byte buffer; never
/// allocates, never panics.
#[derive(Clone, Debug, Default)]
pub struct WitmotionFramer {
    buf: [u8; FRAME_LEN],
    len: usize,
    hunting: bool,
    stats: WitmotionStats,
}

impl WitmotionFramer {
    /// A framer waiting for the first frame.
    pub fn new() -> Self {
        Self::default()
    }

    /// Counters so far.
    pub fn stats(&self) -> WitmotionStats {
        self.stats
    }

    /// Bytes of an unfinished frame currently held.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Forget an unfinished frame (e.g. after reopening the port); counters are kept.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    fn slide(&mut self) {
        self.buf.copy_within(1..self.len, 0);
        self.len -= 1;
        self.stats.skipped_bytes += 1;
        self.hunting = true;
    }

    /// Feed one byte; returns a frame when `b` completes a checksum-valid one.
    pub fn push(&mut self, b: u8) -> Option<RawFrame> {
        self.stats.bytes += 1;
        self.buf[self.len] = b;
        self.len += 1;
        loop {
            if self.len == 0 {
                return None;
            }
            if self.buf[0] != HEADER {
                self.slide();
                continue;
            }
            if self.len >= 2 && !(kind::FIRST..=kind::LAST).contains(&self.buf[1]) {
                self.stats.unknown_types += 1;
                self.slide();
                continue;
            }
            if self.len < FRAME_LEN {
                return None;
            }
            if checksum(&self.buf) == self.buf[FRAME_LEN - 1] {
                self.len = 0;
                self.stats.frames += 1;
                if self.hunting {
                    self.hunting = false;
                    self.stats.resyncs += 1;
                }
                return Some(RawFrame { bytes: self.buf });
            }
            self.stats.checksum_errors += 1;
            self.slide();
        }
    }

    /// Feed a chunk of bytes, calling `on_frame` for each complete frame.
    pub fn feed(&mut self, bytes: &[u8], mut on_frame: impl FnMut(RawFrame)) {
        for &b in bytes {
            if let Some(f) = self.push(b) {
                on_frame(f);
            }
        }
    }
}

/// One IMU sample assembled from an acceleration and an angular-rate frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WitImuSample {
    /// Specific force, body (sensor) axes, m/s².
    pub accel_body_m_s2: [f64; 3],
    /// Angular rate, body (sensor) axes, rad/s.
    pub gyro_body_rad_s: [f64; 3],
    /// Chip temperature from the acceleration frame, °C.
    pub temperature_c: f64,
    /// Device time, when a `0x50` frame immediately preceded the acceleration frame.
    pub device_time: Option<WitTime>,
}

impl WitImuSample {
    /// The sample as the pipeline's [`ImuSample`], stamped `t`.
    pub fn to_imu_sample(&self, t: TimestampNs) -> ImuSample {
        ImuSample {
            t,
            gyro_body_rad_s: Vector3::from(self.gyro_body_rad_s),
            accel_body_m_s2: Vector3::from(self.accel_body_m_s2),
        }
    }
}

/// Counters of a [`WitmotionDecoder`] (on top of its framer's [`WitmotionStats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WitmotionDecoderStats {
    /// Framer counters.
    pub framer: WitmotionStats,
    /// IMU samples emitted.
    pub samples: u64,
    /// Acceleration frames not immediately followed by a rate frame (dropped).
    pub unpaired_accel: u64,
    /// Rate frames without an immediately preceding acceleration frame (dropped).
    pub unpaired_rate: u64,
}

/// Framer plus pairing: bytes in, [`WitImuSample`]s out. Fixed memory; never panics.
#[derive(Clone, Debug, Default)]
pub struct WitmotionDecoder {
    framer: WitmotionFramer,
    scale: WitmotionScale,
    /// Previous frame was a time frame (and nothing was skipped since).
    last_time: Option<WitTime>,
    pending_accel: Option<([f64; 3], f64, Option<WitTime>)>,
    skipped_at_last_frame: u64,
    samples: u64,
    unpaired_accel: u64,
    unpaired_rate: u64,
}

impl WitmotionDecoder {
    /// A decoder for a device with the given full-scale settings.
    pub fn new(scale: WitmotionScale) -> Self {
        Self {
            scale,
            ..Self::default()
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> WitmotionDecoderStats {
        WitmotionDecoderStats {
            framer: self.framer.stats(),
            samples: self.samples,
            unpaired_accel: self.unpaired_accel,
            unpaired_rate: self.unpaired_rate,
        }
    }

    /// Forget unfinished frames and pairings (e.g. after reopening the port).
    pub fn clear(&mut self) {
        self.framer.clear();
        if self.pending_accel.take().is_some() {
            self.unpaired_accel += 1;
        }
        self.last_time = None;
    }

    /// Feed one byte; returns a sample when `b` completes the rate frame of a pair.
    pub fn push(&mut self, b: u8) -> Option<WitImuSample> {
        let frame = self.framer.push(b)?;
        self.on_frame(&frame)
    }

    /// Feed a chunk of bytes, calling `on_sample` for each sample.
    pub fn feed(&mut self, bytes: &[u8], mut on_sample: impl FnMut(WitImuSample)) {
        for &b in bytes {
            if let Some(s) = self.push(b) {
                on_sample(s);
            }
        }
    }

    /// Feed one already-framed frame (for callers that run their own [`WitmotionFramer`]).
    /// Adjacency is judged by frame order only.
    pub fn push_frame(&mut self, frame: &RawFrame) -> Option<WitImuSample> {
        self.pair(frame)
    }

    fn on_frame(&mut self, frame: &RawFrame) -> Option<WitImuSample> {
        // Bytes lost between two frames break adjacency.
        let skipped = self.framer.stats().skipped_bytes;
        if skipped != self.skipped_at_last_frame {
            self.skipped_at_last_frame = skipped;
            if self.pending_accel.take().is_some() {
                self.unpaired_accel += 1;
            }
            self.last_time = None;
        }
        self.pair(frame)
    }

    fn pair(&mut self, frame: &RawFrame) -> Option<WitImuSample> {
        let time_before = self.last_time.take();
        match frame.decode(&self.scale) {
            WitFrame::Accel {
                accel_m_s2,
                temperature_c,
            } => {
                if self.pending_accel.is_some() {
                    self.unpaired_accel += 1;
                }
                self.pending_accel = Some((accel_m_s2, temperature_c, time_before));
                None
            }
            WitFrame::Rate { rate_rad_s } => match self.pending_accel.take() {
                Some((accel, temperature_c, device_time)) => {
                    self.samples += 1;
                    Some(WitImuSample {
                        accel_body_m_s2: accel,
                        gyro_body_rad_s: rate_rad_s,
                        temperature_c,
                        device_time,
                    })
                }
                None => {
                    self.unpaired_rate += 1;
                    None
                }
            },
            other => {
                if self.pending_accel.take().is_some() {
                    self.unpaired_accel += 1;
                }
                if let WitFrame::Time(t) = other {
                    self.last_time = Some(t);
                }
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_and_scaling() {
        let f = RawFrame::from_words(kind::ACCEL, [0, 0, 2048, 2560]);
        assert_eq!(
            f.bytes,
            [0x55, 0x51, 0, 0, 0, 0, 0x00, 0x08, 0x00, 0x0A, 0xB8]
        );
        match f.decode(&WitmotionScale::default()) {
            WitFrame::Accel {
                accel_m_s2,
                temperature_c,
            } => {
                assert_eq!(accel_m_s2, [0.0, 0.0, STANDARD_GRAVITY_M_S2]);
                assert_eq!(temperature_c, 25.6);
            }
            other => panic!("{other:?}"),
        }
        let r = RawFrame::from_words(kind::RATE, [16384, -16384, 0, 0]);
        match r.decode(&WitmotionScale::default()) {
            WitFrame::Rate { rate_rad_s } => {
                assert!((rate_rad_s[0] - 1000f64.to_radians()).abs() < 1e-12);
                assert!((rate_rad_s[1] + 1000f64.to_radians()).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn time_frame_to_unix() {
        let t = WitTime {
            year: 2016,
            month: 1,
            day: 1,
            hour: 2,
            minute: 15,
            second: 25,
            millisecond: 120,
        };
        assert_eq!(t.unix_ms(), Some(1_451_614_525_120));
        let unset = WitTime { month: 0, ..t };
        assert_eq!(unset.unix_ms(), None);
    }

    #[test]
    fn resync_after_bad_checksum_and_pairing() {
        let a = RawFrame::from_words(kind::ACCEL, [1, 2, 2048, 2500]);
        let g = RawFrame::from_words(kind::RATE, [3, 4, 5, 0]);
        let mut bad = a;
        bad.bytes[10] ^= 0xFF;
        let mut stream = vec![0x55, 0x55, 0x12];
        stream.extend_from_slice(&bad.bytes);
        stream.extend_from_slice(&a.bytes);
        stream.extend_from_slice(&g.bytes);
        stream.extend_from_slice(&g.bytes); // unpaired rate
        let mut dec = WitmotionDecoder::default();
        let mut out = Vec::new();
        dec.feed(&stream, |s| out.push(s));
        assert_eq!(out.len(), 1);
        let st = dec.stats();
        assert_eq!(st.framer.frames, 3);
        // `55 55 …` is a candidate (type 0x55 = port status) with a bad sum, `55 12` is no frame
        // start, then the corrupted frame.
        assert_eq!(st.framer.checksum_errors, 2);
        assert_eq!(st.framer.unknown_types, 1);
        assert_eq!(st.unpaired_rate, 1);
        assert_eq!(st.framer.skipped_bytes, 3 + 11);
        assert_eq!(st.framer.resyncs, 1);
    }
}
