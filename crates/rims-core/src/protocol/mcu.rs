//! The MCU protocol: telemetry from the platform/encoder microcontroller and commands to it,
//! in the project's framing ([`super::framing`]). Byte-by-byte tables: `docs/protocol.md`.
//!
//! * MCU → host: [`Telemetry`] (kind `0x2`, header `0x12`), sent at a fixed rate (e.g. 1 kHz).
//! * Host → MCU: [`Command`] (kinds `0x8`–`0xC`): set both platform rates, enable, disable,
//!   home, heartbeat.
//!
//! Rates and positions are in **stepper steps** (the unit the firmware knows): positions are
//! cumulative signed steps since homing (`i32`, wrapping; extend with
//! [`super::framing::CounterUnwrapper`]), rates are milli-steps per second (`i32`). Convert with
//! [`rate_rad_s_to_milli_steps`] / [`milli_steps_to_rate_rad_s`] and
//! [`crate::frames::platform_angle_from_steps`]. Signs follow [`crate::frames`]: positive =
//! counter-clockwise about the platform's +z.
//!
//! # Heartbeat rule
//! While its motors are enabled, the MCU must receive a valid command frame (any kind; the host
//! sends [`Action::Heartbeat`] every [`HEARTBEAT_INTERVAL_MS`] ms) at least every
//! [`HEARTBEAT_TIMEOUT_MS`] = 500 ms. Otherwise it stops both platforms **by itself** (ramp
//! down at its maximum deceleration, then disable the drivers), clears
//! [`Status::MOTORS_ENABLED`] and sets [`Status::HEARTBEAT_TIMEOUT`]. That flag stays set
//! until the next [`Action::Enable`]; rates received while disabled are stored but not run.
//! [`HeartbeatWatchdog`] implements the rule for firmware and emulators.
//!
//! ```
//! use rims_core::protocol::mcu::{Action, Command};
//! use rims_core::protocol::framing::{Message, RimsFramer};
//! let cmd = Command { seq: 1, action: Action::SetRates { milli_steps_per_s: [3_200_000, -3_200_000] } };
//! let mut mcu_rx = RimsFramer::new();
//! let mut got = None;
//! mcu_rx.feed(cmd.encode().as_bytes(), |m| got = Some(m));
//! assert_eq!(got, Some(Message::Command(cmd)));
//! ```

use super::framing::{kind, BodyReader, FrameError, PacketWriter, WireFrame};
use crate::time::TimestampNs;

/// The MCU stops the motors when no command arrived for this long.
pub const HEARTBEAT_TIMEOUT_MS: u64 = 500;
/// Recommended heartbeat interval of the host.
pub const HEARTBEAT_INTERVAL_MS: u64 = 100;
/// Body length of [`Telemetry`].
pub const TELEMETRY_BODY_LEN: usize = 36;

/// Status bits of [`Telemetry::status`] (bits not listed are reserved and sent as 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Status(pub u16);

impl Status {
    /// Bit 0: motor drivers enabled.
    pub const MOTORS_ENABLED: u16 = 1 << 0;
    /// Bit 1: both platforms homed since power-up (step counters are absolute).
    pub const HOMED: u16 = 1 << 1;
    /// Bit 2: homing in progress.
    pub const HOMING: u16 = 1 << 2;
    /// Bit 3: a driver or homing fault; motors are disabled until the next Enable.
    pub const FAULT: u16 = 1 << 3;
    /// Bit 4: motors were stopped because heartbeats stopped (see the module docs).
    pub const HEARTBEAT_TIMEOUT: u16 = 1 << 4;
    /// Bit 5: both platforms run at their commanded rates (ramp finished).
    pub const AT_RATE: u16 = 1 << 5;

    /// Whether all bits of `mask` are set.
    pub fn has(self, mask: u16) -> bool {
        self.0 & mask == mask
    }

    /// [`Status::MOTORS_ENABLED`].
    pub fn motors_enabled(self) -> bool {
        self.has(Self::MOTORS_ENABLED)
    }

    /// [`Status::HOMED`].
    pub fn homed(self) -> bool {
        self.has(Self::HOMED)
    }

    /// [`Status::HOMING`].
    pub fn homing(self) -> bool {
        self.has(Self::HOMING)
    }

    /// [`Status::FAULT`].
    pub fn fault(self) -> bool {
        self.has(Self::FAULT)
    }

    /// [`Status::HEARTBEAT_TIMEOUT`].
    pub fn heartbeat_timeout(self) -> bool {
        self.has(Self::HEARTBEAT_TIMEOUT)
    }

    /// [`Status::AT_RATE`].
    pub fn at_rate(self) -> bool {
        self.has(Self::AT_RATE)
    }

    /// This status with `mask` set or cleared.
    pub fn with(self, mask: u16, on: bool) -> Self {
        if on {
            Self(self.0 | mask)
        } else {
            Self(self.0 & !mask)
        }
    }
}

/// Telemetry from the MCU (kind `0x2`). 39-byte packet, 41 bytes on the wire.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Telemetry {
    /// Sequence counter (+1 per telemetry frame, wrapping).
    pub seq: u32,
    /// Device clock when the counters were latched, µs (wrapping).
    pub t_device_us: u32,
    /// Cumulative wheel-encoder ticks, positive forward (wrapping).
    pub encoder_count: i32,
    /// Cumulative signed steps of platform 1 and 2 since homing (wrapping).
    pub steps: [i32; 2],
    /// Step rates the MCU is executing now (during ramps they differ from the command),
    /// milli-steps per second.
    pub milli_steps_per_s: [i32; 2],
    /// Status bits.
    pub status: Status,
    /// Button-press marker counter (+1 per press, wrapping): the operator marks a control
    /// point; a change since the previous telemetry frame means a press at `t_device_us`.
    pub marker_count: u16,
    /// Sequence number of the last valid command received (0 before any).
    pub last_command_seq: u32,
}

impl Telemetry {
    /// Encode for the wire.
    pub fn encode(&self) -> WireFrame {
        let mut w = PacketWriter::new(kind::TELEMETRY);
        w.u32(self.seq)
            .u32(self.t_device_us)
            .i32(self.encoder_count)
            .i32(self.steps[0])
            .i32(self.steps[1])
            .i32(self.milli_steps_per_s[0])
            .i32(self.milli_steps_per_s[1])
            .u16(self.status.0)
            .u16(self.marker_count)
            .u32(self.last_command_seq);
        w.finish()
    }

    /// Decode a body (after the header, CRC removed).
    pub fn decode_body(body: &[u8]) -> Result<Self, FrameError> {
        let mut r = BodyReader::new(kind::TELEMETRY, body, TELEMETRY_BODY_LEN)?;
        Ok(Self {
            seq: r.u32(),
            t_device_us: r.u32(),
            encoder_count: r.i32(),
            steps: [r.i32(), r.i32()],
            milli_steps_per_s: [r.i32(), r.i32()],
            status: Status(r.u16()),
            marker_count: r.u16(),
            last_command_seq: r.u32(),
        })
    }

    /// Button presses between `previous` and this frame (wrapping difference).
    pub fn markers_since(&self, previous: &Telemetry) -> u16 {
        self.marker_count.wrapping_sub(previous.marker_count)
    }
}

/// What a command asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Kind `0x8`: run platform 1 and 2 at these rates (milli-steps per second, signed). The
    /// MCU ramps to them at its configured maximum acceleration; runs only while enabled.
    SetRates {
        /// Target rates of platform 1 and 2.
        milli_steps_per_s: [i32; 2],
    },
    /// Kind `0x9`: enable the motor drivers (clears FAULT and HEARTBEAT_TIMEOUT).
    Enable,
    /// Kind `0xA`: ramp both platforms down, then disable the drivers.
    Disable,
    /// Kind `0xB`: home both platforms (requires enabled drivers); sets HOMED when done and
    /// zeroes the step counters at the home position.
    Home,
    /// Kind `0xC`: heartbeat (no other effect).
    Heartbeat,
}

impl Action {
    /// The message kind of this action.
    pub fn kind(&self) -> u8 {
        match self {
            Action::SetRates { .. } => kind::SET_RATES,
            Action::Enable => kind::ENABLE,
            Action::Disable => kind::DISABLE,
            Action::Home => kind::HOME,
            Action::Heartbeat => kind::HEARTBEAT,
        }
    }
}

/// A host → MCU command. Every kind resets the MCU's heartbeat timer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Command {
    /// Sequence counter of the host's command stream (+1 per command, wrapping); echoed in
    /// [`Telemetry::last_command_seq`].
    pub seq: u32,
    /// What to do.
    pub action: Action,
}

impl Command {
    /// Encode for the wire.
    pub fn encode(&self) -> WireFrame {
        let mut w = PacketWriter::new(self.action.kind());
        w.u32(self.seq);
        if let Action::SetRates { milli_steps_per_s } = self.action {
            w.i32(milli_steps_per_s[0]).i32(milli_steps_per_s[1]);
        }
        w.finish()
    }

    /// Decode the body of a command of kind `kind`.
    pub fn decode_body(kind: u8, body: &[u8]) -> Result<Self, FrameError> {
        let (len, make): (usize, fn(&mut BodyReader) -> Action) = match kind {
            kind::SET_RATES => (12, |r| Action::SetRates {
                milli_steps_per_s: [r.i32(), r.i32()],
            }),
            kind::ENABLE => (4, |_| Action::Enable),
            kind::DISABLE => (4, |_| Action::Disable),
            kind::HOME => (4, |_| Action::Home),
            kind::HEARTBEAT => (4, |_| Action::Heartbeat),
            _ => return Err(FrameError::UnknownKind { kind }),
        };
        let mut r = BodyReader::new(kind, body, len)?;
        let seq = r.u32();
        let action = make(&mut r);
        Ok(Self { seq, action })
    }
}

/// Platform rate in rad/s → milli-steps per second (rounded, saturating).
pub fn rate_rad_s_to_milli_steps(rate_rad_s: f64, steps_per_revolution: u32) -> i32 {
    let v = rate_rad_s / std::f64::consts::TAU * steps_per_revolution as f64 * 1000.0;
    if v.is_nan() {
        0
    } else {
        v.round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }
}

/// Milli-steps per second → platform rate in rad/s.
pub fn milli_steps_to_rate_rad_s(milli_steps_per_s: i32, steps_per_revolution: u32) -> f64 {
    milli_steps_per_s as f64 / 1000.0 / steps_per_revolution.max(1) as f64 * std::f64::consts::TAU
}

/// The MCU side of the heartbeat rule, sans-IO: time comes in with every call.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HeartbeatWatchdog {
    last_command: Option<TimestampNs>,
}

impl HeartbeatWatchdog {
    /// A watchdog that has seen no command (it counts as expired until one arrives).
    pub fn new() -> Self {
        Self::default()
    }

    /// A valid command frame arrived at `now`.
    pub fn feed(&mut self, now: TimestampNs) {
        self.last_command = Some(now);
    }

    /// Whether the motors must be stopped at `now` (no command for ≥ 500 ms, or none yet).
    pub fn expired(&self, now: TimestampNs) -> bool {
        match self.last_command {
            None => true,
            // A clock that went backwards counts as no time elapsed.
            Some(t) => now.0.saturating_sub(t.0) >= HEARTBEAT_TIMEOUT_MS * 1_000_000,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::framing::{Message, RimsFramer};

    #[test]
    fn all_commands_round_trip() {
        let actions = [
            Action::SetRates {
                milli_steps_per_s: [i32::MIN, i32::MAX],
            },
            Action::Enable,
            Action::Disable,
            Action::Home,
            Action::Heartbeat,
        ];
        let mut rx = RimsFramer::new();
        for (i, a) in actions.iter().enumerate() {
            let c = Command {
                seq: u32::MAX - i as u32,
                action: *a,
            };
            let mut got = Vec::new();
            rx.feed(c.encode().as_bytes(), |m| got.push(m));
            assert_eq!(got, vec![Message::Command(c)]);
        }
    }

    #[test]
    fn telemetry_round_trip_and_markers() {
        let t = Telemetry {
            seq: 9,
            t_device_us: u32::MAX,
            encoder_count: -12345,
            steps: [100, -100],
            milli_steps_per_s: [1_600_000, -1_600_000],
            status: Status::default()
                .with(Status::MOTORS_ENABLED, true)
                .with(Status::HOMED, true),
            marker_count: 0,
            last_command_seq: 77,
        };
        let wire = t.encode();
        assert_eq!(wire.as_bytes().len(), 41);
        let mut rx = RimsFramer::new();
        let mut got = Vec::new();
        rx.feed(wire.as_bytes(), |m| got.push(m));
        assert_eq!(got, vec![Message::Telemetry(t)]);
        let later = Telemetry {
            marker_count: 2,
            ..t
        };
        let prev = Telemetry {
            marker_count: u16::MAX,
            ..t
        };
        assert_eq!(later.markers_since(&prev), 3);
        assert!(t.status.motors_enabled() && t.status.homed() && !t.status.fault());
    }

    #[test]
    fn rate_conversions_and_watchdog() {
        assert_eq!(
            rate_rad_s_to_milli_steps(std::f64::consts::TAU, 3200),
            3_200_000
        );
        assert_eq!(rate_rad_s_to_milli_steps(f64::NAN, 3200), 0);
        assert_eq!(rate_rad_s_to_milli_steps(1e30, 3200), i32::MAX);
        let r = milli_steps_to_rate_rad_s(-3_200_000, 3200);
        assert!((r + std::f64::consts::TAU).abs() < 1e-12);
        let mut w = HeartbeatWatchdog::new();
        assert!(w.expired(TimestampNs(0)));
        w.feed(TimestampNs(1_000_000_000));
        assert!(!w.expired(TimestampNs(1_499_999_999)));
        assert!(w.expired(TimestampNs(1_500_000_000)));
    }
}
