//! Host timestamps for device samples: a per-port adapter over [`rims_core::clock`].
//!
//! Devices with a clock (`rims` IMUs, the MCU) go through a
//! [`ClockMapper`] (minimum-latency envelope with skew);
//! devices without one (WitMotion) through a
//! [`ReceiveTimeSmoother`] locked to the nominal rate.
//! Times in and out are the daemon's monotonic nanoseconds ([`crate::hostclock`]).
//! Fixed memory, no allocation per sample.

use rims_core::clock::{ClockConfig, ClockMapper, ReceiveTimeSmoother};
use rims_core::time::TimestampNs;

/// Stamps the frames of one port.
#[derive(Clone, Debug)]
pub struct Stamper {
    device: ClockMapper,
    nominal: ReceiveTimeSmoother,
}

impl Stamper {
    /// A stamper for a device with nominal sample rate `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            device: ClockMapper::new(ClockConfig::default()),
            nominal: ReceiveTimeSmoother::new(rate_hz),
        }
    }

    /// Forget the clock relation (after a reconnect: the device may have restarted).
    pub fn reset(&mut self) {
        self.device.reset();
        self.nominal.reset();
    }

    /// `n` samples are known to be lost (sequence gap) on a device without a clock.
    pub fn skip(&mut self, n: u64) {
        self.nominal.skip(n);
    }

    /// Host stamp (monotonic ns) for a frame received at `rx_mono_ns` carrying the device's
    /// wrapping microsecond clock `device_us` (or `None` for devices without a clock).
    #[inline]
    pub fn stamp(&mut self, rx_mono_ns: u64, device_us: Option<u32>) -> u64 {
        let rx = TimestampNs(rx_mono_ns);
        match device_us {
            Some(us) => self.device.push_us32(us, rx).0,
            None => self.nominal.push(rx).0,
        }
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
    fn reset_reanchors() {
        let mut s = Stamper::new(1000.0);
        s.stamp(1_000_000, Some(0));
        s.stamp(2_000_000, Some(1000));
        // Reconnected after 3 s; the device restarted its clock from 0.
        s.reset();
        let t = s.stamp(3_002_000_000, Some(0));
        assert!((t as i64 - 3_002_000_000).abs() < 1_000, "{t}");
    }
}
