//! The project's COBS/CRC framer (IMU, telemetry, commands) on arbitrary bytes: no panic, and
//! every decoded message re-encodes to bytes present in the input.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rims_core::protocol::framing::RimsFramer;

fuzz_target!(|data: &[u8]| {
    let mut rx = RimsFramer::new();
    for &b in data {
        if let Some(Ok(m)) = rx.push(b) {
            let w = m.encode();
            assert!(data.windows(w.as_bytes().len()).any(|x| x == w.as_bytes()));
        }
    }
    assert_eq!(rx.stats().bytes, data.len() as u64);
});
