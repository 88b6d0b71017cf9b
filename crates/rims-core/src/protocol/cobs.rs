//! Consistent Overhead Byte Stuffing (COBS, Cheshire & Baker 1999) with `0x00` as the frame
//! delimiter.
//!
//! COBS rewrites a packet so that it contains no `0x00`; a `0x00` on the wire therefore always
//! ends a frame and a receiver that lost sync recovers at the next delimiter. Overhead is one
//! byte per started block of 254 bytes ([`max_encoded_len`]).
//!
//! Everything here works on caller-provided buffers: no allocation, no panics.

/// Upper bound of the COBS-encoded size of `len` packet bytes (without the delimiter).
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Why COBS encoding or decoding failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CobsError {
    /// The output buffer is too small.
    #[error("COBS output buffer too small")]
    BufferTooSmall,
    /// The input contains a `0x00` (not allowed inside an encoded frame).
    #[error("COBS-encoded data contains a zero byte")]
    ZeroInFrame,
    /// A code byte points past the end of the frame.
    #[error("COBS code byte points past the end of the frame")]
    Truncated,
}

/// COBS-encode `src` into `dst` (no trailing delimiter); returns the encoded length.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    if dst.len() < max_encoded_len(src.len()) {
        return Err(CobsError::BufferTooSmall);
    }
    let mut code_idx = 0; // where the current block's code byte goes
    let mut out = 1;
    let mut code: u8 = 1;
    for &b in src {
        if b == 0 {
            dst[code_idx] = code;
            code_idx = out;
            out += 1;
            code = 1;
        } else {
            dst[out] = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                dst[code_idx] = code;
                code_idx = out;
                out += 1;
                code = 1;
            }
        }
    }
    dst[code_idx] = code;
    Ok(out)
}

/// Decode a COBS frame (without its delimiter) in place; returns the decoded length.
///
/// The decoded packet occupies `buf[..len]`.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, CobsError> {
    let n = buf.len();
    let mut read = 0;
    let mut write = 0;
    while read < n {
        let code = buf[read] as usize;
        if code == 0 {
            return Err(CobsError::ZeroInFrame);
        }
        read += 1;
        let end = read + code - 1;
        if end > n {
            return Err(CobsError::Truncated);
        }
        while read < end {
            let b = buf[read];
            if b == 0 {
                return Err(CobsError::ZeroInFrame);
            }
            buf[write] = b;
            write += 1;
            read += 1;
        }
        // A block shorter than 254 data bytes stands for a zero, except at the very end.
        if code != 0xFF && read < n {
            buf[write] = 0;
            write += 1;
        }
    }
    Ok(write)
}

/// Streaming receiver: collects wire bytes up to each `0x00` delimiter and COBS-decodes the
/// frame in place, in a fixed buffer of `N` bytes (the largest accepted *encoded* frame).
///
/// Frames longer than `N` are dropped whole (reported once, when their delimiter arrives).
#[derive(Clone, Debug)]
pub struct CobsReceiver<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflow: bool,
}

/// What [`CobsReceiver::push`] found at a delimiter.
#[derive(Debug, PartialEq, Eq)]
pub enum CobsEvent<'a> {
    /// A decoded packet.
    Packet(&'a [u8]),
    /// The frame was longer than the receiver's buffer; it was dropped.
    Oversize {
        /// Wire bytes dropped (encoded, without delimiter).
        dropped: usize,
    },
    /// The frame was not valid COBS.
    Invalid(CobsError),
}

impl<const N: usize> Default for CobsReceiver<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> CobsReceiver<N> {
    /// An empty receiver.
    pub const fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
            overflow: false,
        }
    }

    /// Bytes of the current, unfinished frame held (or dropped, if oversize).
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Forget the unfinished frame (e.g. after the port was reopened).
    pub fn clear(&mut self) {
        self.len = 0;
        self.overflow = false;
    }

    /// Feed one wire byte. Returns an event when `b` is a delimiter that ends a non-empty
    /// frame; empty frames (consecutive delimiters) are ignored silently.
    pub fn push(&mut self, b: u8) -> Option<CobsEvent<'_>> {
        if b != 0 {
            if self.len < N {
                self.buf[self.len] = b;
            } else {
                self.overflow = true;
            }
            self.len = self.len.saturating_add(1);
            return None;
        }
        let len = self.len;
        let overflow = self.overflow;
        self.len = 0;
        self.overflow = false;
        if len == 0 {
            return None;
        }
        if overflow {
            return Some(CobsEvent::Oversize { dropped: len });
        }
        match decode_in_place(&mut self.buf[..len]) {
            Ok(n) => Some(CobsEvent::Packet(&self.buf[..n])),
            Err(e) => Some(CobsEvent::Invalid(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(src: &[u8]) {
        let mut enc = vec![0u8; max_encoded_len(src.len())];
        let n = encode(src, &mut enc).unwrap();
        assert!(
            !enc[..n].contains(&0),
            "encoded contains zero: {:02x?}",
            &enc[..n]
        );
        let mut dec = enc[..n].to_vec();
        let m = decode_in_place(&mut dec).unwrap();
        assert_eq!(&dec[..m], src);
    }

    #[test]
    fn wikipedia_examples() {
        // Examples from the COBS paper / Wikipedia table.
        let cases: &[(&[u8], &[u8])] = &[
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x00, 0x11, 0x00], &[0x01, 0x02, 0x11, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (raw, wire) in cases {
            let mut enc = [0u8; 16];
            let n = encode(raw, &mut enc).unwrap();
            assert_eq!(&enc[..n], *wire);
            round_trip(raw);
        }
    }

    #[test]
    fn long_blocks() {
        let ones: Vec<u8> = (1..=254u8).collect();
        let mut enc = [0u8; 300];
        let n = encode(&ones, &mut enc).unwrap();
        assert_eq!(n, 256);
        assert_eq!(enc[0], 0xFF);
        assert_eq!(enc[255], 0x01);
        for len in [0usize, 1, 253, 254, 255, 508, 509, 600] {
            let src: Vec<u8> = (0..len).map(|i| (i % 7) as u8).collect();
            round_trip(&src);
            let src: Vec<u8> = (0..len).map(|i| (i % 255) as u8 + 1).collect();
            round_trip(&src);
        }
    }

    #[test]
    fn receiver_recovers_after_garbage_and_oversize() {
        let mut rx = CobsReceiver::<8>::new();
        for &b in &[0x05u8, 0x11, 0x22] {
            assert!(rx.push(b).is_none());
        }
        // Truncated block: code 5 but only 2 data bytes before the delimiter.
        assert_eq!(rx.push(0), Some(CobsEvent::Invalid(CobsError::Truncated)));
        for _ in 0..20 {
            assert!(rx.push(0x42).is_none());
        }
        assert_eq!(rx.push(0), Some(CobsEvent::Oversize { dropped: 20 }));
        assert!(rx.push(0).is_none());
        for &b in &[0x03u8, 0x11, 0x22, 0x02, 0x33] {
            assert!(rx.push(b).is_none());
        }
        assert_eq!(
            rx.push(0),
            Some(CobsEvent::Packet(&[0x11, 0x22, 0x00, 0x33]))
        );
    }

    #[test]
    fn encode_rejects_small_buffer() {
        let mut dst = [0u8; 3];
        assert_eq!(encode(&[1, 2, 3], &mut dst), Err(CobsError::BufferTooSmall));
    }
}
