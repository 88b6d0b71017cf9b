//! The RIMS acquisition daemon (library part, shared by the `rims-daemon` and
//! `rims-emulator` binaries and the process-level tests).
//!
//! ```text
//!  imu1 port ─▶ reader thread ─┐  bounded queue   ┌─▶ MCAP file (rims-YYYYMMDD-HHMMSS.mcap)
//!  imu2 port ─▶ reader thread ─┼────────────────▶ writer thread ─▶ /status, fsync, watchdog
//!  mcu  port ─▶ reader thread ─┘                  └─▶ measured ω_rot ─▶ platform controller
//!        ▲                                                               │
//!        └────────────── commands (rates, enable, home, heartbeat) ◀─────┘
//! ```
//!
//! * [`config`] — `/etc/rims/rims.toml`, errors naming key and line;
//! * [`acquisition`] — serial readers, reconnects, counters; [`framing`] adapts the
//!   `rims-core` framers; [`stamp`] maps device clocks to the host clock;
//! * [`writer`] / [`recorder`] — the recording; [`status`] — health counters and `/status`;
//! * [`platform`] — home, ramp, hold, heartbeat, stall detection, ramp down;
//! * [`systemd`] — `Type=notify` and the watchdog; [`logging`] — the journal under systemd,
//!   stderr elsewhere; [`hostclock`] — the recording's clock and whether the date is trusted;
//!   [`run`] ties it together;
//! * [`control`] — the control socket (`rims-cli status`, `rims-cli mark`); [`live`] — live
//!   navigation recorded on `/nav/pose`; [`guided`] and [`calibration`] — the guided
//!   calibration (`rims-cli guided-calibration`) and its result;
//! * [`emulator`] — the rig on pseudo-terminals for tests and benchmarks.

pub mod acquisition;
pub mod calibration;
pub mod config;
pub mod control;
pub mod emulator;
pub mod framing;
#[cfg(feature = "gen-docs")]
pub mod gen_docs;
pub mod guided;
pub mod hostclock;
pub mod live;
pub mod logging;
pub mod platform;
pub mod push;
pub mod recorder;
pub mod run;
pub mod stamp;
pub mod status;
pub mod systemd;
pub mod writer;
