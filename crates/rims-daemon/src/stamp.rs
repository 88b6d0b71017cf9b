//! Host timestamps for device samples: a per-port adapter over [`rims_core::clock`].
//!
//! Devices with a clock (`rims` IMUs, the MCU) go through a
//! [`ClockMapper`] (minimum-latency envelope with skew);
//! devices without one (WitMotion) through a
//! [`ReceiveTimeSmoother`] locked to the nominal rate.
//! Times in and out are the daemon's monotonic nanoseconds ([`crate::hostclock`]).
//! Fixed memory, no allocation per sample.

use rims_core::clock::{ClockConfig, ClockMapper, ClockQuality, ReceiveTimeSmoother};
use rims_core::time::TimestampNs;

/// Where a port's stamps come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClockSource {
    /// The device's own clock, mapped by a [`ClockMapper`].
    Device,
    /// Receive times smoothed with the nominal rate ([`ReceiveTimeSmoother`]).
    ReceiveTime,
}

impl ClockSource {
    /// Name in `status` and `/status`.
    pub fn name(self) -> &'static str {
        match self {
            ClockSource::Device => "device",
            ClockSource::ReceiveTime => "receive_time",
        }
    }
}

/// The current device-clock→host mapping of one port, as `status` shows it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClockSnapshot {
    /// Which clock; `None` before the first frame (or since a reconnect).
    pub source: Option<ClockSource>,
    /// Skew, ppm, in the sense of [`rims_core::clock::ClockEstimate::skew_ppm`] (positive:
    /// the device clock is slow, host time advances more than device time). For
    /// [`ClockSource::ReceiveTime`] the device's sample clock against its nominal rate.
    pub skew_ppm: f64,
    /// Complete bins in the fit (≥ 2: skew estimated; otherwise it is 0 and only the offset
    /// is known).
    pub bins: usize,
    /// The last frame's device clock reading, µs (wrapping `u32`; device clocks only).
    pub device_time_us: Option<u32>,
    /// The last frame's host stamp, daemon monotonic ns ([`crate::hostclock`]).
    pub stamp_mono_ns: u64,
    /// Envelope and link-latency figures.
    pub quality: ClockQuality,
    /// Restarts of the estimate after a device clock jump.
    pub resets: u64,
    /// Stamps clamped to their receive time.
    pub clamped: u64,
}

/// Stamps the frames of one port.
#[derive(Clone, Debug)]
pub struct Stamper {
    device: ClockMapper,
    nominal: ReceiveTimeSmoother,
    last: Option<(Option<u32>, u64)>,
}

impl Stamper {
    /// A stamper for a device with nominal sample rate `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            device: ClockMapper::new(ClockConfig::default()),
            nominal: ReceiveTimeSmoother::new(rate_hz),
            last: None,
        }
    }

    /// The current mapping (cheap: a copy of a few numbers).
    pub fn snapshot(&self) -> ClockSnapshot {
        let Some((device_us, stamp)) = self.last else {
            return ClockSnapshot::default();
        };
        let (source, mapper) = match device_us {
            Some(_) => (ClockSource::Device, &self.device),
            None => (ClockSource::ReceiveTime, self.nominal.mapper()),
        };
        let est = mapper.estimate();
        let stats = mapper.stats();
        ClockSnapshot {
            source: Some(source),
            skew_ppm: est.map_or(0.0, |e| e.skew_ppm),
            bins: est.map_or(0, |e| e.bins),
            device_time_us: device_us,
            stamp_mono_ns: stamp,
            quality: mapper.quality(),
            resets: stats.resets,
            clamped: stats.clamped,
        }
    }

    /// Forget the clock relation (after a reconnect: the device may have restarted).
    pub fn reset(&mut self) {
        self.device.reset();
        self.nominal.reset();
        self.last = None;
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
        let t = match device_us {
            Some(us) => self.device.push_us32(us, rx).0,
            None => self.nominal.push(rx).0,
        };
        self.last = Some((device_us, t));
        t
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

    /// The snapshot carries the estimated skew (device 50 ppm fast → −50 ppm) and the link's
    /// mean latency (0–5 ms uniform → ≈ 2.5 ms).
    #[test]
    fn snapshot_reports_the_mapping() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut s = Stamper::new(1000.0);
        assert_eq!(s.snapshot().source, None);
        for k in 0..5_000i64 {
            let device_us = (k * 1000 * 1_000_050 / 1_000_000) as u32;
            let latency = rng.random_range(0..5_000_000i64);
            s.stamp(
                (1_000_000_000 + k * 1_000_000 + latency) as u64,
                Some(device_us),
            );
        }
        let c = s.snapshot();
        assert_eq!(c.source, Some(ClockSource::Device));
        assert!(c.bins >= 3, "{c:?}");
        assert!((c.skew_ppm + 50.0).abs() < 3.0, "{c:?}");
        assert_eq!(
            c.device_time_us,
            Some((4999i64 * 1000 * 1_000_050 / 1_000_000) as u32)
        );
        let mean = c.quality.latency_mean_ns.unwrap();
        assert!((mean - 2.5e6).abs() < 0.3e6, "{c:?}");
        let mut w = Stamper::new(1000.0);
        w.stamp(1_000_000, None);
        assert_eq!(w.snapshot().source, Some(ClockSource::ReceiveTime));
        assert_eq!(w.snapshot().device_time_us, None);
        s.reset();
        assert_eq!(s.snapshot(), ClockSnapshot::default());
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
