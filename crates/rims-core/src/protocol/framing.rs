//! The project's own framing, shared by the `rims` IMU protocol ([`super::rims_imu`]) and the
//! MCU protocol ([`super::mcu`]). Byte-by-byte specification: `docs/protocol.md`.
//!
//! ```text
//! wire:    COBS( packet ) 0x00
//! packet:  header(1) | body(n) | crc16(2, little-endian)
//! header:  version << 4 | kind      (version = 1)
//! crc16:   CRC-16/CCITT-FALSE over header and body (see [`super::crc`])
//! ```
//!
//! All multi-byte fields are little-endian; floats are IEEE-754 binary32. Every body starts
//! with a `u32` sequence counter (per sender and stream, +1 per packet, wrapping).
//!
//! * [`RimsFramer`] — bytes in, [`Message`]s (or a typed [`FrameError`]) out; one fixed buffer;
//!   never allocates or panics. Every `0x00` restarts, so corruption costs only the frames it
//!   touches (a damaged delimiter: the two frames it separated).
//! * [`WireFrame`] — an encoded frame (COBS + delimiter) in a fixed array, from the `encode()`
//!   methods of every message type; write `as_bytes()` to the port.
//! * [`SeqTracker`] — sequence-gap detection; [`CounterUnwrapper`] — extends wrapping `i32`
//!   counters (encoder, steps) to `i64`.

use super::cobs::{self, CobsEvent, CobsReceiver};
use super::crc;
use super::mcu::{Command, Telemetry};
use super::rims_imu::ImuFrame;

/// Protocol version carried in the high nibble of the header byte.
pub const VERSION: u8 = 1;
/// Largest packet (header + body + CRC) of the protocol, in bytes.
pub const MAX_PACKET_LEN: usize = 48;
/// Largest encoded frame including the delimiter.
pub const MAX_WIRE_LEN: usize = cobs::max_encoded_len(MAX_PACKET_LEN) + 1;

/// Message kinds (low nibble of the header byte).
pub mod kind {
    /// IMU sample (device → host), [`super::ImuFrame`].
    pub const IMU_SAMPLE: u8 = 0x1;
    /// MCU telemetry (MCU → host), [`super::Telemetry`].
    pub const TELEMETRY: u8 = 0x2;
    /// Command: set both platform rates (host → MCU).
    pub const SET_RATES: u8 = 0x8;
    /// Command: enable the motor drivers.
    pub const ENABLE: u8 = 0x9;
    /// Command: ramp down and disable the motor drivers.
    pub const DISABLE: u8 = 0xA;
    /// Command: home both platforms.
    pub const HOME: u8 = 0xB;
    /// Command: heartbeat.
    pub const HEARTBEAT: u8 = 0xC;
}

/// The header byte for a message kind.
pub const fn header(kind: u8) -> u8 {
    (VERSION << 4) | (kind & 0x0F)
}

/// One encoded frame ready for the wire: COBS-encoded packet plus the `0x00` delimiter.
#[derive(Clone, Copy)]
pub struct WireFrame {
    buf: [u8; MAX_WIRE_LEN],
    len: u8,
}

impl WireFrame {
    /// Encode `packet_without_crc` (header + body): append the CRC, COBS-encode, add the
    /// delimiter. Bodies are at most `MAX_PACKET_LEN - 3` bytes (all message types are).
    pub(crate) fn from_packet(packet_without_crc: &[u8]) -> Self {
        let mut packet = [0u8; MAX_PACKET_LEN];
        let n = packet_without_crc.len().min(MAX_PACKET_LEN - 2);
        packet[..n].copy_from_slice(&packet_without_crc[..n]);
        let c = crc::crc16(&packet[..n]);
        packet[n..n + 2].copy_from_slice(&c.to_le_bytes());
        let mut buf = [0u8; MAX_WIRE_LEN];
        // Cannot fail: buf holds max_encoded_len(MAX_PACKET_LEN) + 1.
        let m = cobs::encode(&packet[..n + 2], &mut buf).unwrap_or(0);
        buf[m] = 0;
        Self {
            buf,
            len: (m + 1) as u8,
        }
    }

    /// The bytes to write, delimiter included.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len as usize]
    }
}

impl std::fmt::Debug for WireFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "WireFrame({:02X?})", self.as_bytes())
    }
}

impl PartialEq for WireFrame {
    fn eq(&self, other: &Self) -> bool {
        self.as_bytes() == other.as_bytes()
    }
}

/// Any message of the protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// IMU sample.
    Imu(ImuFrame),
    /// MCU telemetry.
    Telemetry(Telemetry),
    /// Host → MCU command.
    Command(Command),
}

impl Message {
    /// The message's sequence counter.
    pub fn seq(&self) -> u32 {
        match self {
            Message::Imu(m) => m.seq,
            Message::Telemetry(m) => m.seq,
            Message::Command(m) => m.seq,
        }
    }

    /// Encode for the wire.
    pub fn encode(&self) -> WireFrame {
        match self {
            Message::Imu(m) => m.encode(),
            Message::Telemetry(m) => m.encode(),
            Message::Command(m) => m.encode(),
        }
    }

    /// Decode one packet (COBS already removed, CRC included and checked here).
    pub fn decode_packet(packet: &[u8]) -> Result<Message, FrameError> {
        if packet.len() < 3 {
            return Err(FrameError::TooShort { len: packet.len() });
        }
        let (payload, crc_bytes) = packet.split_at(packet.len() - 2);
        let received = u16::from_le_bytes([crc_bytes[0], crc_bytes[1]]);
        let computed = crc::crc16(payload);
        if received != computed {
            return Err(FrameError::Crc { received, computed });
        }
        let version = payload[0] >> 4;
        if version != VERSION {
            return Err(FrameError::Version { version });
        }
        let kind = payload[0] & 0x0F;
        let body = &payload[1..];
        match kind {
            kind::IMU_SAMPLE => ImuFrame::decode_body(body).map(Message::Imu),
            kind::TELEMETRY => Telemetry::decode_body(body).map(Message::Telemetry),
            _ => Command::decode_body(kind, body).map(Message::Command),
        }
    }
}

/// Why a frame was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Not valid COBS.
    #[error("invalid COBS encoding: {0}")]
    Cobs(#[from] cobs::CobsError),
    /// Longer than any message of the protocol.
    #[error("frame too long ({wire_len} wire bytes)")]
    Oversize {
        /// Encoded bytes dropped.
        wire_len: usize,
    },
    /// Shorter than header + CRC.
    #[error("frame too short ({len} bytes)")]
    TooShort {
        /// Decoded length.
        len: usize,
    },
    /// CRC mismatch.
    #[error("CRC mismatch: received {received:#06x}, computed {computed:#06x}")]
    Crc {
        /// CRC in the frame.
        received: u16,
        /// CRC of the frame's content.
        computed: u16,
    },
    /// Unsupported protocol version.
    #[error("unsupported protocol version {version}")]
    Version {
        /// The version nibble received.
        version: u8,
    },
    /// Unknown message kind.
    #[error("unknown message kind {kind:#x}")]
    UnknownKind {
        /// The kind nibble received.
        kind: u8,
    },
    /// Body length does not match the kind.
    #[error("message kind {kind:#x}: body is {got} bytes, expected {expected}")]
    Length {
        /// Kind nibble.
        kind: u8,
        /// Expected body length.
        expected: usize,
        /// Received body length.
        got: usize,
    },
    /// A float field is NaN or infinite.
    #[error("message kind {kind:#x}: non-finite value")]
    NonFinite {
        /// Kind nibble.
        kind: u8,
    },
}

/// Counters of a [`RimsFramer`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FramerStats {
    /// Bytes fed.
    pub bytes: u64,
    /// Valid messages decoded.
    pub messages: u64,
    /// Frames with a CRC mismatch.
    pub crc_errors: u64,
    /// Frames that were not valid COBS.
    pub cobs_errors: u64,
    /// Frames longer than [`MAX_WIRE_LEN`] (delimiter included).
    pub oversize: u64,
    /// Frames with a bad version, kind, length or value (CRC was right).
    pub invalid: u64,
    /// Bytes belonging to rejected frames.
    pub bytes_dropped: u64,
}

impl FramerStats {
    /// All rejected frames.
    pub fn errors(&self) -> u64 {
        self.crc_errors + self.cobs_errors + self.oversize + self.invalid
    }
}

/// Streaming receiver for the project's protocol: bytes in, messages out.
#[derive(Clone, Debug, Default)]
pub struct RimsFramer {
    rx: CobsReceiver<{ cobs::max_encoded_len(MAX_PACKET_LEN) }>,
    stats: FramerStats,
}

impl RimsFramer {
    /// A framer waiting for the first delimiter-terminated frame.
    pub fn new() -> Self {
        Self::default()
    }

    /// Counters so far.
    pub fn stats(&self) -> FramerStats {
        self.stats
    }

    /// Forget the unfinished frame (e.g. after reopening the port).
    pub fn clear(&mut self) {
        self.rx.clear();
    }

    /// Feed one byte. At each delimiter ending a non-empty frame, returns the decoded message or
    /// the reason the frame was rejected (already counted in [`RimsFramer::stats`]).
    pub fn push(&mut self, b: u8) -> Option<Result<Message, FrameError>> {
        self.stats.bytes += 1;
        let pending = self.rx.pending() as u64;
        let result = match self.rx.push(b)? {
            CobsEvent::Packet(p) => Message::decode_packet(p),
            CobsEvent::Oversize { dropped } => Err(FrameError::Oversize { wire_len: dropped }),
            CobsEvent::Invalid(e) => Err(FrameError::Cobs(e)),
        };
        match &result {
            Ok(_) => self.stats.messages += 1,
            Err(e) => {
                self.stats.bytes_dropped += pending + 1;
                match e {
                    FrameError::Cobs(_) => self.stats.cobs_errors += 1,
                    FrameError::Oversize { .. } => self.stats.oversize += 1,
                    FrameError::Crc { .. } | FrameError::TooShort { .. } => {
                        self.stats.crc_errors += 1
                    }
                    _ => self.stats.invalid += 1,
                }
            }
        }
        Some(result)
    }

    /// Feed a chunk, calling `on_message` for each valid message (errors are only counted).
    pub fn feed(&mut self, bytes: &[u8], mut on_message: impl FnMut(Message)) {
        for &b in bytes {
            if let Some(Ok(m)) = self.push(b) {
                on_message(m);
            }
        }
    }
}

/// What [`SeqTracker::observe`] concluded about a sequence number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeqEvent {
    /// The first packet seen.
    First,
    /// Exactly the next number.
    InOrder,
    /// `missing` packets were lost before this one.
    Gap {
        /// Number of packets missing.
        missing: u32,
    },
    /// The same number as the previous packet (duplicate; usually drop it).
    Duplicate,
    /// A number behind the previous one (by less than 2³¹): the sender restarted or packets
    /// were reordered. Tracking restarts from this number.
    Restart,
}

/// Sequence-gap detection for wrapping `u32` counters. Fixed memory.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SeqTracker {
    last: Option<u32>,
    /// Packets seen.
    pub received: u64,
    /// Packets known to be missing (sum of all gaps).
    pub lost: u64,
    /// Number of gaps.
    pub gaps: u64,
    /// Duplicates seen.
    pub duplicates: u64,
    /// Restarts seen.
    pub restarts: u64,
}

impl SeqTracker {
    /// A tracker that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Record sequence number `seq`.
    pub fn observe(&mut self, seq: u32) -> SeqEvent {
        self.received += 1;
        let ev = match self.last {
            None => SeqEvent::First,
            Some(last) => {
                let d = seq.wrapping_sub(last);
                if d == 1 {
                    SeqEvent::InOrder
                } else if d == 0 {
                    SeqEvent::Duplicate
                } else if d < 1 << 31 {
                    SeqEvent::Gap { missing: d - 1 }
                } else {
                    SeqEvent::Restart
                }
            }
        };
        match ev {
            SeqEvent::Gap { missing } => {
                self.gaps += 1;
                self.lost += missing as u64;
            }
            SeqEvent::Duplicate => self.duplicates += 1,
            SeqEvent::Restart => self.restarts += 1,
            _ => {}
        }
        if ev != SeqEvent::Duplicate {
            self.last = Some(seq);
        }
        ev
    }

    /// The last sequence number accepted.
    pub fn last(&self) -> Option<u32> {
        self.last
    }

    /// Forget the last number (next packet is `First`); counters are kept.
    pub fn reset(&mut self) {
        self.last = None;
    }
}

/// Extends a wrapping `i32` counter (encoder ticks, platform steps) to `i64`, assuming it moves
/// by less than 2³¹ between two readings.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CounterUnwrapper {
    last: Option<i32>,
    value: i64,
}

impl CounterUnwrapper {
    /// A fresh unwrapper; the first reading is taken as is.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feed the raw reading, get the extended value.
    pub fn unwrap(&mut self, raw: i32) -> i64 {
        self.value = match self.last {
            None => raw as i64,
            Some(last) => self.value.wrapping_add(raw.wrapping_sub(last) as i64),
        };
        self.last = Some(raw);
        self.value
    }
}

/// Little-endian packet builder over a fixed array (crate-internal).
pub(crate) struct PacketWriter {
    buf: [u8; MAX_PACKET_LEN],
    len: usize,
}

impl PacketWriter {
    pub(crate) fn new(kind: u8) -> Self {
        let mut buf = [0u8; MAX_PACKET_LEN];
        buf[0] = header(kind);
        Self { buf, len: 1 }
    }

    fn put(&mut self, bytes: &[u8]) -> &mut Self {
        // All message bodies are far below MAX_PACKET_LEN - 2; excess is ignored, never panics.
        let end = (self.len + bytes.len()).min(MAX_PACKET_LEN - 2);
        let n = end - self.len;
        self.buf[self.len..end].copy_from_slice(&bytes[..n]);
        self.len = end;
        self
    }

    pub(crate) fn u16(&mut self, v: u16) -> &mut Self {
        self.put(&v.to_le_bytes())
    }

    pub(crate) fn u32(&mut self, v: u32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }

    pub(crate) fn i32(&mut self, v: i32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }

    pub(crate) fn f32(&mut self, v: f32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }

    pub(crate) fn finish(&self) -> WireFrame {
        WireFrame::from_packet(&self.buf[..self.len])
    }
}

/// Little-endian reader over a body whose length was already checked (crate-internal).
pub(crate) struct BodyReader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> BodyReader<'a> {
    /// Check the body length for `kind`, then read from its start.
    pub(crate) fn new(kind: u8, body: &'a [u8], expected: usize) -> Result<Self, FrameError> {
        if body.len() != expected {
            return Err(FrameError::Length {
                kind,
                expected,
                got: body.len(),
            });
        }
        Ok(Self { body, pos: 0 })
    }

    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(s) = self.body.get(self.pos..self.pos + N) {
            out.copy_from_slice(s);
        }
        self.pos += N;
        out
    }

    pub(crate) fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }

    pub(crate) fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }

    pub(crate) fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }

    pub(crate) fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_tracker_wraps_and_counts() {
        let mut t = SeqTracker::new();
        assert_eq!(t.observe(u32::MAX - 1), SeqEvent::First);
        assert_eq!(t.observe(u32::MAX), SeqEvent::InOrder);
        assert_eq!(t.observe(0), SeqEvent::InOrder);
        assert_eq!(t.observe(3), SeqEvent::Gap { missing: 2 });
        assert_eq!(t.observe(3), SeqEvent::Duplicate);
        assert_eq!(t.observe(1), SeqEvent::Restart);
        assert_eq!(t.observe(2), SeqEvent::InOrder);
        assert_eq!(
            (t.lost, t.gaps, t.duplicates, t.restarts, t.received),
            (2, 1, 1, 1, 7)
        );
    }

    #[test]
    fn counter_unwrapper_crosses_i32_limits() {
        let mut u = CounterUnwrapper::new();
        assert_eq!(u.unwrap(i32::MAX - 1), i32::MAX as i64 - 1);
        assert_eq!(u.unwrap(i32::MIN + 1), i32::MAX as i64 + 2);
        assert_eq!(u.unwrap(i32::MAX), i32::MAX as i64);
        let mut u = CounterUnwrapper::new();
        assert_eq!(u.unwrap(-5), -5);
        assert_eq!(u.unwrap(7), 7);
    }

    #[test]
    fn header_layout() {
        assert_eq!(header(kind::IMU_SAMPLE), 0x11);
        assert_eq!(header(kind::HEARTBEAT), 0x1C);
        assert_eq!(MAX_WIRE_LEN, 50);
    }
}
