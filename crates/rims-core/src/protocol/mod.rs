//! Serial protocol framers, sans-IO: bytes in, frames out. Nothing here opens a port, reads a
//! clock or allocates per frame; no input makes any of it panic.
//!
//! | protocol | module | framing | integrity | what it carries |
//! |---|---|---|---|---|
//! | `witmotion` | [`witmotion`] | 11-byte frames starting `0x55` | 8-bit sum | WT901-family IMUs |
//! | `rims` | [`rims_imu`] | COBS, `0x00` delimiter ([`framing`]) | CRC-16/CCITT-FALSE ([`crc`]) | own IMU firmware |
//! | MCU | [`mcu`] | same as `rims` | same | telemetry, commands, heartbeat |
//!
//! Byte-level specification with hex examples: `docs/protocol.md`. Time stamping of what the
//! framers return: [`crate::clock`].
//!
//! # How the daemon uses it
//! ```
//! use rims_core::protocol::{framing::{Message, RimsFramer, SeqTracker}, witmotion::WitmotionDecoder};
//! use rims_core::protocol::mcu::{Action, Command};
//!
//! // An IMU port speaking `witmotion`: feed whatever `read()` returned.
//! let mut wit = WitmotionDecoder::default();
//! let chunk: &[u8] = &[0x55, 0x51, 0, 0, 0, 0, 0x00, 0x08, 0x00, 0x0A, 0xB8];
//! wit.feed(chunk, |sample| { /* stamp, convert with sample.to_imu_sample(t), queue */ });
//! let counters = wit.stats(); // checksum errors, resyncs, … for the recording
//!
//! // An MCU (or `rims` IMU) port: messages, errors counted, sequence gaps detected.
//! let mut rx = RimsFramer::new();
//! let mut seq = SeqTracker::new();
//! rx.feed(&[], |m| { if let Message::Telemetry(t) = m { seq.observe(t.seq); } });
//!
//! // Commands to the MCU: encode into a fixed buffer, write the bytes.
//! let hb = Command { seq: 1, action: Action::Heartbeat }.encode();
//! let _bytes: &[u8] = hb.as_bytes(); // port.write_all(_bytes)
//! ```
//!
//! The emulator does the reverse: [`rims_imu::ImuFrame::encode`],
//! [`mcu::Telemetry::encode`], [`witmotion::RawFrame::from_words`], and decodes commands with
//! [`framing::RimsFramer`].

pub mod cobs;
pub mod crc;
pub mod framing;
pub mod mcu;
pub mod rims_imu;
pub mod witmotion;

pub use framing::{FrameError, FramerStats, Message, RimsFramer, SeqEvent, SeqTracker, WireFrame};
pub use mcu::{Action, Command, Status, Telemetry};
pub use rims_imu::ImuFrame;
pub use witmotion::{WitImuSample, WitmotionDecoder, WitmotionFramer};
