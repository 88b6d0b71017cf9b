//! Clock mapper and receive-time smoother on arbitrary (device, host) time pairs: no panic, and
//! no stamp later than its receive time.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rims_core::clock::{ClockMapper, ReceiveTimeSmoother};
use rims_core::time::TimestampNs;

fuzz_target!(|data: &[u8]| {
    let mut m = ClockMapper::default();
    let rate = data.first().map_or(100.0, |b| *b as f64 * 10.0);
    let mut s = ReceiveTimeSmoother::new(rate);
    for c in data.chunks_exact(12) {
        let d = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        let h = u64::from_le_bytes([c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11]]) >> 1;
        assert!(m.push_us32(d, TimestampNs(h)).0 <= h);
        assert!(s.push(TimestampNs(h)).0 <= h);
        let _ = m.map_us32(d.wrapping_add(1));
    }
});
