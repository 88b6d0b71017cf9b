//! Hand-rolled CDR (XCDR1, little-endian) encoding and decoding, as ROS 2 uses it.
//!
//! A serialised message starts with the 4-byte encapsulation header `00 01 00 00`
//! (representation `CDR_LE`, options 0). Every primitive is aligned to its own size (8 for
//! `float64`/`int64`, 4 for `int32`/`uint32`, …), counted from the first byte **after** that
//! header. Strings are a `uint32` length that includes the terminating NUL, the bytes, then the
//! NUL. Fixed-size arrays (`float64[9]`) have no length prefix.
//!
//! [`Encoder`] appends into a caller-owned `Vec<u8>` that is cleared and reused, so once its
//! capacity has grown to one message, encoding allocates nothing. [`Decoder`] reads from a
//! borrowed slice and never allocates (strings come back as `&str`).

use std::fmt;

/// The encapsulation header of a little-endian plain CDR message.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR message could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CdrError {
    /// The message ended before a field could be read.
    UnexpectedEnd {
        /// Byte offset (from the start of the message, header included) where the field began.
        offset: usize,
        /// Bytes the field needed.
        needed: usize,
    },
    /// The encapsulation header is not little-endian plain CDR.
    Encapsulation([u8; 2]),
    /// A string is not NUL-terminated UTF-8.
    BadString {
        /// Byte offset of the string's length prefix.
        offset: usize,
    },
}

impl fmt::Display for CdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CdrError::UnexpectedEnd { offset, needed } => write!(
                f,
                "CDR message ends early: {needed} bytes needed at offset {offset}"
            ),
            CdrError::Encapsulation(kind) => write!(
                f,
                "unsupported CDR encapsulation {:02x} {:02x} (expected 00 01, little-endian CDR)",
                kind[0], kind[1]
            ),
            CdrError::BadString { offset } => {
                write!(
                    f,
                    "bad CDR string at offset {offset} (not NUL-terminated UTF-8)"
                )
            }
        }
    }
}

impl std::error::Error for CdrError {}

/// Appends CDR-encoded fields to a reused buffer.
///
/// ```
/// use rims_record::cdr::{Decoder, Encoder};
/// let mut buf = Vec::new();
/// let mut e = Encoder::new(&mut buf);
/// e.u32(7);
/// e.f64(1.5); // aligned to 8 after the 4-byte header
/// assert_eq!(buf.len(), 4 + 8 + 8);
/// let mut d = Decoder::new(&buf).unwrap();
/// assert_eq!(d.u32().unwrap(), 7);
/// assert_eq!(d.f64().unwrap(), 1.5);
/// ```
pub struct Encoder<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> Encoder<'a> {
    /// Clear `buf` and write the encapsulation header.
    #[inline]
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&ENCAPSULATION_CDR_LE);
        Self { buf }
    }

    /// Pad with zeros to a multiple of `n` bytes counted from after the header.
    #[inline]
    pub fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        for _ in 0..pad {
            self.buf.push(0);
        }
    }

    /// `uint8` / `byte`.
    #[inline]
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// `bool`.
    #[inline]
    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    /// `int32`.
    #[inline]
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `uint32`.
    #[inline]
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `int64`.
    #[inline]
    pub fn i64(&mut self, v: i64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `uint64`.
    #[inline]
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float32`.
    #[inline]
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float64`.
    #[inline]
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A fixed-size `float64[N]` array (no length prefix).
    #[inline]
    pub fn f64_array(&mut self, v: &[f64]) {
        self.align(8);
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    /// `string`: `uint32` length including the NUL, the bytes, the NUL.
    #[inline]
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// `builtin_interfaces/Time` from integer nanoseconds.
    #[inline]
    pub fn time(&mut self, t: rims_core::time::TimestampNs) {
        let (sec, nanosec) = t.to_ros();
        self.i32(sec);
        self.u32(nanosec);
    }

    /// `std_msgs/Header`: stamp and frame id.
    #[inline]
    pub fn header(&mut self, stamp: rims_core::time::TimestampNs, frame_id: &str) {
        self.time(stamp);
        self.string(frame_id);
    }

    /// Bytes written so far, header included.
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    /// Whether nothing but the header has been written.
    pub fn is_empty(&self) -> bool {
        self.buf.len() <= 4
    }
}

/// Reads CDR fields from a borrowed message, in order.
pub struct Decoder<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Decoder<'a> {
    /// Check the encapsulation header (little-endian plain CDR) and start after it.
    #[inline]
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        if data.len() < 4 {
            return Err(CdrError::UnexpectedEnd {
                offset: 0,
                needed: 4,
            });
        }
        // Representation identifier: 0x0001 = CDR_LE (XCDR1). Options are ignored.
        if data[0] != 0x00 || data[1] != 0x01 {
            return Err(CdrError::Encapsulation([data[0], data[1]]));
        }
        Ok(Self { data, pos: 4 })
    }

    /// Byte offset of the next read, header included.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Skip padding to a multiple of `n` bytes counted from after the header.
    #[inline]
    pub fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }

    #[inline]
    fn take<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        match self.data.get(self.pos..self.pos + N) {
            Some(b) => {
                self.pos += N;
                // The slice has length N by construction.
                let mut out = [0u8; N];
                out.copy_from_slice(b);
                Ok(out)
            }
            None => Err(CdrError::UnexpectedEnd {
                offset: self.pos,
                needed: N,
            }),
        }
    }

    /// `uint8` / `byte`.
    #[inline]
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take::<1>()?[0])
    }

    /// `bool` (any non-zero byte is true).
    #[inline]
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        Ok(self.u8()? != 0)
    }

    /// `int32`.
    #[inline]
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        self.align(4);
        Ok(i32::from_le_bytes(self.take()?))
    }

    /// `uint32`.
    #[inline]
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        self.align(4);
        Ok(u32::from_le_bytes(self.take()?))
    }

    /// `int64`.
    #[inline]
    pub fn i64(&mut self) -> Result<i64, CdrError> {
        self.align(8);
        Ok(i64::from_le_bytes(self.take()?))
    }

    /// `uint64`.
    #[inline]
    pub fn u64(&mut self) -> Result<u64, CdrError> {
        self.align(8);
        Ok(u64::from_le_bytes(self.take()?))
    }

    /// `float32`.
    #[inline]
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        self.align(4);
        Ok(f32::from_le_bytes(self.take()?))
    }

    /// `float64`.
    #[inline]
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        self.align(8);
        Ok(f64::from_le_bytes(self.take()?))
    }

    /// A fixed-size `float64[N]` array.
    #[inline]
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }

    /// Skip `n` aligned `float64` values (e.g. a covariance the caller does not need).
    #[inline]
    pub fn skip_f64s(&mut self, n: usize) -> Result<(), CdrError> {
        self.align(8);
        let end = self.pos + 8 * n;
        if end > self.data.len() {
            return Err(CdrError::UnexpectedEnd {
                offset: self.pos,
                needed: 8 * n,
            });
        }
        self.pos = end;
        Ok(())
    }

    /// `string`, borrowed (without the NUL).
    #[inline]
    pub fn string(&mut self) -> Result<&'a str, CdrError> {
        let start = self.pos;
        let len = self.u32()? as usize;
        let bytes = self
            .data
            .get(self.pos..self.pos + len)
            .ok_or(CdrError::UnexpectedEnd {
                offset: self.pos,
                needed: len,
            })?;
        self.pos += len;
        // A length of 0 is tolerated (some writers emit it for empty strings).
        let text = match bytes.split_last() {
            Some((0, text)) => text,
            Some(_) => return Err(CdrError::BadString { offset: start }),
            None => &[],
        };
        std::str::from_utf8(text).map_err(|_| CdrError::BadString { offset: start })
    }

    /// `builtin_interfaces/Time` as integer nanoseconds.
    #[inline]
    pub fn time(&mut self) -> Result<rims_core::time::TimestampNs, CdrError> {
        let sec = self.i32()?;
        let nanosec = self.u32()?;
        Ok(rims_core::time::TimestampNs::from_ros(sec, nanosec))
    }

    /// `std_msgs/Header`: stamp and frame id.
    #[inline]
    pub fn header(&mut self) -> Result<(rims_core::time::TimestampNs, &'a str), CdrError> {
        let t = self.time()?;
        let frame_id = self.string()?;
        Ok((t, frame_id))
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rims_core::time::TimestampNs;

    #[test]
    fn alignment_is_counted_after_the_header() {
        let mut buf = Vec::new();
        let mut e = Encoder::new(&mut buf);
        e.u8(1);
        e.u32(2); // pads 3
        e.u8(3);
        e.f64(4.0); // pads 7 (offset 9 -> 16)
        e.string("ab");
        e.i64(-5); // offset 16+8=24, string 4+3=7 -> 31, pad to 32
        assert_eq!(buf.len(), 4 + 32 + 8);
        assert_eq!(&buf[..4], &ENCAPSULATION_CDR_LE);
        assert_eq!(&buf[4..12], &[1, 0, 0, 0, 2, 0, 0, 0]);
        let mut d = Decoder::new(&buf).unwrap();
        assert_eq!(d.u8().unwrap(), 1);
        assert_eq!(d.u32().unwrap(), 2);
        assert_eq!(d.u8().unwrap(), 3);
        assert_eq!(d.f64().unwrap(), 4.0);
        assert_eq!(d.string().unwrap(), "ab");
        assert_eq!(d.i64().unwrap(), -5);
        assert_eq!(d.remaining(), 0);
    }

    #[test]
    fn header_round_trip_and_errors() {
        let mut buf = Vec::new();
        let t = TimestampNs(1_765_000_000_123_456_789);
        Encoder::new(&mut buf).header(t, "imu1");
        let mut d = Decoder::new(&buf).unwrap();
        assert_eq!(d.header().unwrap(), (t, "imu1"));
        // Cut short.
        let mut d = Decoder::new(&buf[..buf.len() - 2]).unwrap();
        assert!(matches!(d.header(), Err(CdrError::UnexpectedEnd { .. })));
        // Big-endian encapsulation is refused.
        assert_eq!(
            Decoder::new(&[0, 0, 0, 0]).err(),
            Some(CdrError::Encapsulation([0, 0]))
        );
        assert!(Decoder::new(&[0, 1]).is_err());
    }
}
