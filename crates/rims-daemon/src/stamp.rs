//! Host timestamps for device samples, from the minimum-latency envelope.
//!
//! USB serial adds a latency that is random but never negative, so for every frame
//! `rx − device_time ≥ offset`, with equality for the luckiest frames. The stamper tracks
//! that lower envelope: it follows a new minimum at once and otherwise lets the estimate
//! rise by at most `max_skew` (so that a device clock slower than the host is followed),
//! and stamps `device_time + offset`. Devices without a clock (WitMotion) use the sample
//! count times the nominal period as their clock, which turns the same envelope into a
//! receive-time smoother locked to the nominal rate.
//!
//! Per-sample cost is a handful of integer operations; no allocation.

/// Largest clock-rate difference followed between two envelope points (parts per million),
/// for devices with their own clock.
const DEVICE_MAX_SKEW_PPM: i64 = 200;
/// Same for devices stamped from their nominal rate (crystal tolerance of cheap IMUs).
const NOMINAL_MAX_SKEW_PPM: i64 = 2_000;
/// A frame later than this behind the envelope means a gap or a restart: re-anchor.
const REANCHOR_NS: i64 = 50_000_000;

/// Stamps the frames of one port.
#[derive(Clone, Debug)]
pub struct Stamper {
    nominal_period_ns: i64,
    /// Unwrapped device time of the previous frame, ns.
    last_device_ns: Option<i64>,
    last_raw_us: u32,
    /// Offset `host − device`, ns.
    offset_ns: Option<i64>,
    /// Frames stamped since the last reset (devices without a clock).
    count: i64,
}

impl Stamper {
    /// A stamper for a device with nominal sample rate `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            nominal_period_ns: (1e9 / rate_hz.max(1e-3)).round() as i64,
            last_device_ns: None,
            last_raw_us: 0,
            offset_ns: None,
            count: 0,
        }
    }

    /// Forget the clock relation (after a reconnect: the device may have restarted).
    pub fn reset(&mut self) {
        self.last_device_ns = None;
        self.offset_ns = None;
        self.count = 0;
    }

    /// Host stamp (monotonic ns) for a frame received at `rx_mono_ns` carrying the device's
    /// wrapping microsecond clock `device_us` (or `None` for devices without a clock).
    #[inline]
    pub fn stamp(&mut self, rx_mono_ns: u64, device_us: Option<u32>) -> u64 {
        let rx = rx_mono_ns as i64;
        let (device_ns, skew_ppm) = match device_us {
            Some(us) => {
                let d = match self.last_device_ns {
                    None => i64::from(us) * 1000,
                    Some(prev) => prev + i64::from(us.wrapping_sub(self.last_raw_us) as i32) * 1000,
                };
                self.last_raw_us = us;
                (d, DEVICE_MAX_SKEW_PPM)
            }
            None => {
                self.count += 1;
                (self.count * self.nominal_period_ns, NOMINAL_MAX_SKEW_PPM)
            }
        };
        let step = self.last_device_ns.map_or(0, |p| (device_ns - p).max(0));
        self.last_device_ns = Some(device_ns);
        let measured = rx - device_ns;
        let offset = match self.offset_ns {
            Some(o) => {
                let allowed = o + step * skew_ppm / 1_000_000 + 1;
                if measured - allowed > REANCHOR_NS || measured < o - REANCHOR_NS * 20 {
                    measured
                } else {
                    measured.min(allowed)
                }
            }
            None => measured,
        };
        self.offset_ns = Some(offset);
        (device_ns + offset).max(0) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A device clock with 50 ppm skew and 0–5 ms random latency: stamps stay within 0.5 ms
    /// of the true sample times (the target).
    #[test]
    fn device_clock_with_skew_and_jitter() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut s = Stamper::new(1000.0);
        let mut worst = 0i64;
        for k in 0..60_000i64 {
            let true_host_ns = 5_000_000_000 + k * 1_000_000;
            // Device runs 50 ppm fast and starts at an arbitrary value (wraps in 71 min).
            let device_us = ((k * 1000 * 1_000_050 / 1_000_000) + 4_294_000_000) as u32;
            let latency = rng.random_range(0..5_000_000i64);
            let t = s.stamp((true_host_ns + latency) as u64, Some(device_us)) as i64;
            if k > 1000 {
                worst = worst.max((t - true_host_ns).abs());
            }
        }
        assert!(worst < 500_000, "worst error {worst} ns");
    }

    #[test]
    fn nominal_rate_smoothing() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut s = Stamper::new(1000.0);
        let mut worst = 0i64;
        for k in 0..20_000i64 {
            // Real rate is 100 ppm slow.
            let true_host_ns = k * 1_000_100;
            let latency = rng.random_range(0..3_000_000i64);
            let t = s.stamp((true_host_ns + latency + 1) as u64, None) as i64;
            if k > 1000 {
                worst = worst.max((t - true_host_ns).abs());
            }
        }
        assert!(worst < 500_000, "worst error {worst} ns");
    }

    #[test]
    fn gap_reanchors() {
        let mut s = Stamper::new(1000.0);
        s.stamp(1_000_000, Some(0));
        s.stamp(2_000_000, Some(1000));
        // Device restarted: its clock went back to 0 while the host went on by 3 s.
        let t = s.stamp(3_002_000_000, Some(0));
        assert!((t as i64 - 3_002_000_000).abs() < 1_000, "{t}");
    }
}
