//! A narrow adapter over the sans-IO framers of [`rims_core::protocol`]: one [`Framer`] per
//! port whatever it speaks, returning [`DeviceFrame`]s with unwrapped counters, plus the
//! command encoding for the MCU. Nothing here allocates.

use crate::config::Protocol;
use rims_core::protocol::framing::{CounterUnwrapper, Message, RimsFramer};
use rims_core::protocol::mcu::{rate_rad_s_to_milli_steps, Action, Command};
use rims_core::protocol::witmotion::WitmotionDecoder;

/// One IMU sample from any IMU protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuFrame {
    /// Device sequence counter (`rims` only).
    pub seq: Option<u32>,
    /// Device clock, µs, wrapping at 2³² (`rims` only).
    pub device_time_us: Option<u32>,
    /// Angular rate, body frame, rad/s.
    pub gyro_body_rad_s: [f64; 3],
    /// Specific force, body frame, m/s².
    pub accel_body_m_s2: [f64; 3],
}

/// One MCU telemetry frame with its wrapping counters extended to `i64`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct McuTelemetry {
    /// Sequence counter.
    pub seq: Option<u32>,
    /// Device clock, µs, wrapping at 2³².
    pub device_time_us: u32,
    /// Cumulative encoder ticks.
    pub encoder_count: i64,
    /// Cumulative steps of platform 1 and 2 since homing.
    pub steps: [i64; 2],
    /// Step rates being executed, milli-steps/s.
    pub milli_steps_per_s: [i32; 2],
    /// Both platforms homed.
    pub homed: bool,
    /// Motor drivers enabled.
    pub enabled: bool,
    /// The MCU stopped the motors because heartbeats stopped.
    pub heartbeat_timeout: bool,
    /// Cumulative button presses (wrapping at 2¹⁶, unwrapped here).
    pub button_presses: u32,
    /// Sequence number of the last command the MCU accepted.
    pub last_command_seq: u32,
}

/// A decoded frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DeviceFrame {
    /// From an IMU port.
    Imu(ImuFrame),
    /// From the MCU port.
    Mcu(McuTelemetry),
}

/// Framer counters in the daemon's terms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Frames rejected (bad checksum/CRC, bad COBS, oversize, invalid content).
    pub checksum_errors: u64,
    /// Times the framer had to hunt for the next frame.
    pub resyncs: u64,
}

enum Inner {
    Wit(Box<WitmotionDecoder>),
    Rims {
        rx: Box<RimsFramer>,
        encoder: CounterUnwrapper,
        steps: [CounterUnwrapper; 2],
        buttons: Option<(u16, u32)>,
        expect_imu: bool,
    },
}

/// The framer of one port.
pub struct Framer {
    inner: Inner,
}

impl Framer {
    /// A framer for `protocol`.
    pub fn new(protocol: Protocol) -> Self {
        let inner = match protocol {
            Protocol::Witmotion => Inner::Wit(Box::default()),
            Protocol::Rims | Protocol::Mcu => Inner::Rims {
                rx: Box::default(),
                encoder: CounterUnwrapper::new(),
                steps: [CounterUnwrapper::new(); 2],
                buttons: None,
                expect_imu: protocol == Protocol::Rims,
            },
        };
        Self { inner }
    }

    /// Forget an unfinished frame (after re-opening the port). Counters stay.
    pub fn clear(&mut self) {
        match &mut self.inner {
            Inner::Wit(d) => d.clear(),
            Inner::Rims { rx, .. } => rx.clear(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> Counters {
        match &self.inner {
            Inner::Wit(d) => {
                let s = d.stats();
                Counters {
                    checksum_errors: s.framer.checksum_errors,
                    resyncs: s.framer.resyncs,
                }
            }
            Inner::Rims { rx, .. } => {
                let s = rx.stats();
                Counters {
                    checksum_errors: s.errors(),
                    // A COBS stream resynchronises at the next delimiter after each bad frame.
                    resyncs: s.errors(),
                }
            }
        }
    }

    /// Feed a chunk of bytes; `on_frame` gets every valid frame.
    #[inline]
    pub fn feed(&mut self, bytes: &[u8], mut on_frame: impl FnMut(DeviceFrame)) {
        match &mut self.inner {
            Inner::Wit(d) => d.feed(bytes, |s| {
                on_frame(DeviceFrame::Imu(ImuFrame {
                    seq: None,
                    device_time_us: None,
                    gyro_body_rad_s: s.gyro_body_rad_s,
                    accel_body_m_s2: s.accel_body_m_s2,
                }))
            }),
            Inner::Rims {
                rx,
                encoder,
                steps,
                buttons,
                expect_imu,
            } => rx.feed(bytes, |m| match m {
                Message::Imu(f) if *expect_imu => on_frame(DeviceFrame::Imu(ImuFrame {
                    seq: Some(f.seq),
                    device_time_us: Some(f.t_device_us),
                    gyro_body_rad_s: f.gyro_body_rad_s.map(f64::from),
                    accel_body_m_s2: f.accel_body_m_s2.map(f64::from),
                })),
                Message::Telemetry(t) if !*expect_imu => {
                    let presses = match buttons {
                        Some((raw, total)) => {
                            *total =
                                total.wrapping_add(u32::from(t.marker_count.wrapping_sub(*raw)));
                            *raw = t.marker_count;
                            *total
                        }
                        None => {
                            *buttons = Some((t.marker_count, 0));
                            0
                        }
                    };
                    on_frame(DeviceFrame::Mcu(McuTelemetry {
                        seq: Some(t.seq),
                        device_time_us: t.t_device_us,
                        encoder_count: encoder.unwrap(t.encoder_count),
                        steps: [steps[0].unwrap(t.steps[0]), steps[1].unwrap(t.steps[1])],
                        milli_steps_per_s: t.milli_steps_per_s,
                        homed: t.status.homed(),
                        enabled: t.status.motors_enabled(),
                        heartbeat_timeout: t.status.heartbeat_timeout(),
                        button_presses: presses,
                        last_command_seq: t.last_command_seq,
                    }))
                }
                _ => {}
            }),
        }
    }
}

/// A command to the MCU, in the daemon's terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum McuCommand {
    /// Run platform 1 and 2 at these rates, rad/s.
    SetRates([f64; 2]),
    /// Enable (`true`) or ramp down and disable (`false`) the motor drivers.
    Enable(bool),
    /// Home both platforms.
    Home,
    /// Keep-alive.
    Heartbeat,
}

/// Longest encoded command.
pub const MAX_COMMAND_LEN: usize = rims_core::protocol::framing::MAX_WIRE_LEN;

/// Encode `cmd` with sequence number `seq` into `out`; returns the byte count.
pub fn encode_command(
    cmd: &McuCommand,
    seq: u32,
    steps_per_revolution: u32,
    out: &mut [u8],
) -> usize {
    let action = match *cmd {
        McuCommand::SetRates(r) => Action::SetRates {
            milli_steps_per_s: [
                rate_rad_s_to_milli_steps(r[0], steps_per_revolution),
                rate_rad_s_to_milli_steps(r[1], steps_per_revolution),
            ],
        },
        McuCommand::Enable(true) => Action::Enable,
        McuCommand::Enable(false) => Action::Disable,
        McuCommand::Home => Action::Home,
        McuCommand::Heartbeat => Action::Heartbeat,
    };
    let wire = Command { seq, action }.encode();
    let bytes = wire.as_bytes();
    let n = bytes.len().min(out.len());
    out[..n].copy_from_slice(&bytes[..n]);
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use rims_core::protocol::mcu::{Status, Telemetry};
    use rims_core::protocol::rims_imu;

    #[test]
    fn rims_imu_and_telemetry_decode_with_unwrapping() {
        let mut f = Framer::new(Protocol::Rims);
        let frame = rims_imu::ImuFrame {
            seq: 7,
            t_device_us: 1000,
            accel_body_m_s2: [0.0, 0.0, 9.81],
            gyro_body_rad_s: [0.0, 0.0, 3.0],
        };
        let mut got = Vec::new();
        f.feed(frame.encode().as_bytes(), |d| got.push(d));
        assert!(matches!(
            got[0],
            DeviceFrame::Imu(ImuFrame { seq: Some(7), .. })
        ));

        let mut m = Framer::new(Protocol::Mcu);
        let mut tel = Telemetry {
            seq: 1,
            steps: [i32::MAX, 0],
            status: Status(0).with(Status::HOMED, true),
            marker_count: u16::MAX,
            ..Default::default()
        };
        let mut out = Vec::new();
        m.feed(tel.encode().as_bytes(), |d| out.push(d));
        tel.seq = 2;
        tel.steps[0] = i32::MIN;
        tel.marker_count = 1;
        m.feed(tel.encode().as_bytes(), |d| out.push(d));
        let DeviceFrame::Mcu(last) = out[1] else {
            panic!("{out:?}")
        };
        assert_eq!(last.steps[0], i32::MAX as i64 + 1);
        assert_eq!(last.button_presses, 2);
        assert!(last.homed);
    }

    #[test]
    fn garbage_is_counted_not_decoded() {
        let mut f = Framer::new(Protocol::Witmotion);
        let mut n = 0;
        f.feed(&[0x55, 0x51, 1, 2, 3, 4, 5, 6, 7, 8, 0xEE, 0x55], |_| {
            n += 1
        });
        assert_eq!(n, 0);
        assert_eq!(f.stats().checksum_errors, 1);
    }

    #[test]
    fn commands_encode() {
        let mut buf = [0u8; MAX_COMMAND_LEN];
        let n = encode_command(&McuCommand::SetRates([1.0, -1.0]), 5, 3200, &mut buf);
        let mut rx = RimsFramer::new();
        let mut got = None;
        rx.feed(&buf[..n], |m| got = Some(m));
        let Some(Message::Command(c)) = got else {
            panic!()
        };
        assert_eq!(c.seq, 5);
        assert!(
            matches!(c.action, Action::SetRates { milli_steps_per_s: [a, b] } if a == -b && a > 0)
        );
    }
}
