//! WitMotion framer + decoder on arbitrary bytes: no panic, only checksum-valid frames, byte
//! conservation, finite samples.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rims_core::protocol::witmotion::{checksum, WitmotionDecoder, WitmotionFramer, WitmotionScale};

fuzz_target!(|data: &[u8]| {
    let mut framer = WitmotionFramer::new();
    let mut frames = 0u64;
    for &b in data {
        if let Some(f) = framer.push(b) {
            assert_eq!(f.bytes[0], 0x55);
            assert_eq!(checksum(&f.bytes), f.bytes[10]);
            let _ = f.decode(&WitmotionScale::default());
            frames += 1;
        }
    }
    let st = framer.stats();
    assert_eq!(st.frames, frames);
    assert_eq!(
        st.frames * 11 + st.skipped_bytes + framer.pending() as u64,
        data.len() as u64
    );
    let mut dec = WitmotionDecoder::default();
    dec.feed(data, |s| {
        assert!(s
            .accel_body_m_s2
            .iter()
            .chain(s.gyro_body_rad_s.iter())
            .all(|v| v.is_finite()));
        if let Some(t) = s.device_time {
            let _ = t.unix_ms();
        }
    });
});
