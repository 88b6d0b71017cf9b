//! Clock alignment: put device timestamps (or bare receive times) on the host's clock.
//!
//! # Model
//! A frame stamped `d` by the device (its own counter) is received by the host at
//! `h = offset + (1 + skew) · d + latency`, where the latency (UART, USB polling, scheduler) is
//! jittery but **never negative**. The lower envelope of the points `(d, h − d)` is therefore
//! the line `offset + skew · d` itself, up to the smallest latencies seen, while the average
//! is biased by the mean latency and spoilt by stalls.
//!
//! [`ClockMapper`] keeps, in a fixed ring of [`BINS`] bins of `bin_ns` device time each
//! (default 64 × 1 s), the single point of smallest `h − d` per bin, and fits the line that lies
//! **below all of them and closest to them on average** (the linear-programming estimator of
//! Moon, Skelly & Towsley, "Estimation and removal of clock skew from network delay
//! measurements", INFOCOM 1999): it is the lower-convex-hull edge that spans the mean of the
//! bins' device times. Large latencies and stalls never pull it; only the rare fast
//! deliveries matter. Fixed memory, O([`BINS`]) work once per bin, O(1) per sample.
//!
//! Until two bins are complete the mapper uses the smallest `h − d` seen so far with zero skew.
//! A mapped stamp is never later than its receive time (that would mean a negative latency),
//! so it is clamped to it. A device clock that jumps (reset, reflash) — seen as a latency more
//! negative than `reset_threshold_ns` or larger than `max_latency_ns` — restarts the estimate
//! ([`ClockStats::resets`]).
//!
//! Device clocks in the project's protocols are wrapping `u32` microsecond counters
//! ([`ClockMapper::push_us32`] unwraps them); any monotonic nanosecond count works with
//! [`ClockMapper::push_ns`].
//!
//! [`ClockMapper::quality`] says how well the line is pinned down (mean height of the bin
//! minima above it) and how jittery the link is (mean and largest latency above the line over
//! the last bin); `rims-cli status` shows it per stream.
//!
//! [`ReceiveTimeSmoother`] serves devices without a clock (WitMotion): the device time of the
//! `k`-th sample is taken as `k` nominal periods, so the same estimator recovers the true rate
//! and the receive latency floor. Samples known to be lost are declared with
//! [`ReceiveTimeSmoother::skip`]; undeclared losses are detected when, for about one second,
//! no sample arrives less than half a period late (then the index jumps ahead).
//!
//! # Accuracy (tests in `crates/rims-core/tests/integration/protocol_clock.rs`)
//! With 0–5 ms uniform random latency and a ±50 ppm skew:
//! * 1 kHz device clock: within 0.5 ms of the truth after at most 0.1 s (once one frame came
//!   through with < 0.5 ms latency; measured 1–7 ms), and from 2 s on (two complete bins)
//!   measured max 28 µs over 120 s across a counter wrap (test bound 0.1 ms);
//! * 100 Hz device clock: within 0.5 ms after 1 s (measured max 0.28 ms); after 10 s measured
//!   max 17 µs (test bound 0.2 ms);
//! * 300 ms USB stalls every 10 s: measured max error 50 µs (test bound 0.5 ms);
//! * 100 Hz without a device clock ([`ReceiveTimeSmoother`]): within 0.5 ms after 1 s, except
//!   during the ≈ 1 s it takes to detect an undeclared loss.
//!
//! ```
//! use rims_core::clock::{ClockConfig, ClockMapper};
//! use rims_core::time::TimestampNs;
//! let mut m = ClockMapper::new(ClockConfig::default());
//! let host0 = 1_765_000_000_000_000_000u64;
//! for k in 0..3000u64 {
//!     let device_us = (k * 1000) as u32;
//!     let latency_ns = (k * 7919 % 5000) * 1000; // 0–5 ms, deterministic for the example
//!     let t = m.push_us32(device_us, TimestampNs(host0 + k * 1_000_000 + latency_ns));
//!     if k > 100 {
//!         assert!((t.ns_since(TimestampNs(host0 + k * 1_000_000))).abs() < 500_000);
//!     }
//! }
//! ```

use crate::time::TimestampNs;

/// Number of bins kept by [`ClockMapper`].
pub const BINS: usize = 64;

/// Settings of a [`ClockMapper`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockConfig {
    /// Device time per bin, ns (default 1 s). The fit window is [`BINS`] bins.
    pub bin_ns: u64,
    /// A sample apparently arriving this much *before* it was sent means the device clock
    /// jumped: restart (default 50 ms).
    pub reset_threshold_ns: i64,
    /// A sample apparently arriving this much later than the envelope predicts means the
    /// device clock jumped back: restart (default 10 s; must exceed any real stall).
    pub max_latency_ns: i64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self {
            bin_ns: 1_000_000_000,
            reset_threshold_ns: 50_000_000,
            max_latency_ns: 10_000_000_000,
        }
    }
}

/// The current estimate of a [`ClockMapper`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockEstimate {
    /// Skew of the device clock against the host clock, ppm (positive: device slow, i.e. host
    /// time advances more than device time).
    pub skew_ppm: f64,
    /// Host time of device time zero of the current reference, as the line predicts it.
    pub host_at_reference: TimestampNs,
    /// Complete bins in the fit (≥ 2 means skew is estimated, otherwise it is 0).
    pub bins: usize,
}

/// How well a [`ClockMapper`]'s line is determined, and how jittery the link is.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClockQuality {
    /// Mean height of the bins' minimum-latency points above the fitted line, ns: how
    /// tightly the envelope constrains the line (0 for a perfect envelope; `None` until two
    /// bins are complete).
    pub envelope_ns: Option<f64>,
    /// Mean latency of the samples above the line (receive time minus mapped device time)
    /// over the last complete bin, ns: the link's jitter (USB polling, scheduler). `None`
    /// until a bin is complete.
    pub latency_mean_ns: Option<f64>,
    /// Largest such latency over the last complete bin, ns.
    pub latency_max_ns: Option<f64>,
}

/// Counters of a [`ClockMapper`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClockStats {
    /// Samples pushed.
    pub samples: u64,
    /// Restarts after a device clock jump.
    pub resets: u64,
    /// Stamps clamped to their receive time.
    pub clamped: u64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Point {
    x: f64,
    r: f64,
}

/// Device clock → host clock, robust offset-and-skew estimate on the minimum-latency envelope.
/// Streaming, fixed memory, no allocation.
#[derive(Clone, Debug)]
pub struct ClockMapper {
    cfg: ClockConfig,
    // u32 µs unwrapping
    last_raw_us: Option<u32>,
    ext_us: u64,
    // reference: first sample after (re)start
    reference: Option<(u64, u64)>, // (device ns, host ns)
    ring: [Point; BINS],
    head: usize,
    len: usize,
    cur_bin: u64,
    cur_min: Option<Point>,
    // fitted line r = a + b·x (ns, relative to the reference)
    a: f64,
    b: f64,
    stats: ClockStats,
    // quality: latency above the line in the current bin (sum, max, count), the last
    // complete bin's (mean, max), and the envelope's mean height above the line
    bin_latency: (f64, f64, u64),
    last_latency: Option<(f64, f64)>,
    envelope: Option<f64>,
}

impl Default for ClockMapper {
    fn default() -> Self {
        Self::new(ClockConfig::default())
    }
}

impl ClockMapper {
    /// A mapper that has seen nothing.
    pub fn new(cfg: ClockConfig) -> Self {
        Self {
            cfg: ClockConfig {
                bin_ns: cfg.bin_ns.max(1),
                ..cfg
            },
            last_raw_us: None,
            ext_us: 0,
            reference: None,
            ring: [Point::default(); BINS],
            head: 0,
            len: 0,
            cur_bin: 0,
            cur_min: None,
            a: 0.0,
            b: 0.0,
            stats: ClockStats::default(),
            bin_latency: (0.0, 0.0, 0),
            last_latency: None,
            envelope: None,
        }
    }

    /// Quality of the current estimate (see [`ClockQuality`]); all `None` before the first
    /// complete bin.
    pub fn quality(&self) -> ClockQuality {
        ClockQuality {
            envelope_ns: self.envelope,
            latency_mean_ns: self.last_latency.map(|l| l.0),
            latency_max_ns: self.last_latency.map(|l| l.1),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> ClockStats {
        self.stats
    }

    /// Forget the estimate (e.g. after the device was power-cycled); counters are kept.
    pub fn reset(&mut self) {
        self.last_raw_us = None;
        self.restart();
    }

    fn restart(&mut self) {
        self.reference = None;
        self.len = 0;
        self.head = 0;
        self.cur_min = None;
        self.a = 0.0;
        self.b = 0.0;
        self.bin_latency = (0.0, 0.0, 0);
        self.last_latency = None;
        self.envelope = None;
    }

    fn unwrap_us32(&self, raw: u32) -> u64 {
        match self.last_raw_us {
            None => raw as u64,
            // Signed difference: slightly earlier stamps map before the last one.
            Some(last) => self
                .ext_us
                .wrapping_add(raw.wrapping_sub(last) as i32 as i64 as u64),
        }
    }

    /// Push a wrapping `u32` microsecond device stamp received at `host_rx`; returns the
    /// device stamp on the host clock.
    pub fn push_us32(&mut self, device_us: u32, host_rx: TimestampNs) -> TimestampNs {
        let ext = self.unwrap_us32(device_us);
        self.last_raw_us = Some(device_us);
        self.ext_us = ext;
        self.push_ns(ext.wrapping_mul(1000), host_rx)
    }

    /// Map a wrapping `u32` µs device stamp near the last pushed one, without updating.
    pub fn map_us32(&self, device_us: u32) -> Option<TimestampNs> {
        self.map_ns(self.unwrap_us32(device_us).wrapping_mul(1000))
    }

    fn line(&self, x: f64) -> f64 {
        self.a + self.b * x
    }

    fn to_host(&self, device_ns: u64) -> Option<i64> {
        let (d0, h0) = self.reference?;
        let dx = device_ns.wrapping_sub(d0) as i64;
        let x = dx as f64;
        Some(
            (h0 as i64)
                .saturating_add(dx)
                .saturating_add(self.line(x).round() as i64),
        )
    }

    /// Map a device stamp (ns) with the current estimate, without updating; `None` before the
    /// first sample.
    pub fn map_ns(&self, device_ns: u64) -> Option<TimestampNs> {
        self.to_host(device_ns)
            .map(|t| TimestampNs(t.max(0) as u64))
    }

    /// The current estimate; `None` before the first sample.
    pub fn estimate(&self) -> Option<ClockEstimate> {
        let (_, h0) = self.reference?;
        Some(ClockEstimate {
            skew_ppm: self.b * 1e6,
            host_at_reference: TimestampNs(
                (h0 as i64).saturating_add(self.a.round() as i64).max(0) as u64,
            ),
            bins: self.len,
        })
    }

    /// Push a device stamp in nanoseconds (monotonic) received at `host_rx`; returns the device
    /// stamp on the host clock.
    pub fn push_ns(&mut self, device_ns: u64, host_rx: TimestampNs) -> TimestampNs {
        self.stats.samples += 1;
        if let Some((d0, h0)) = self.reference {
            let dx = device_ns.wrapping_sub(d0) as i64;
            let r = host_rx.0 as i128 - h0 as i128 - dx as i128;
            let latency = r as f64 - self.line(dx as f64);
            if dx < 0
                || latency < -(self.cfg.reset_threshold_ns as f64)
                || latency > self.cfg.max_latency_ns as f64
            {
                self.stats.resets += 1;
                self.restart();
            }
        }
        let (d0, h0) = *self.reference.get_or_insert((device_ns, host_rx.0));
        let dx = device_ns.wrapping_sub(d0) as i64;
        let p = Point {
            x: dx as f64,
            r: (host_rx.0 as i128 - h0 as i128 - dx as i128) as f64,
        };
        let bin = dx as u64 / self.cfg.bin_ns;
        match self.cur_min {
            None => {
                self.cur_bin = bin;
                self.cur_min = Some(p);
            }
            Some(m) if bin > self.cur_bin => {
                self.close_bin(m);
                self.cur_bin = bin;
                self.cur_min = Some(p);
                let (sum, max, n) = std::mem::take(&mut self.bin_latency);
                if n > 0 {
                    self.last_latency = Some((sum / n as f64, max));
                }
            }
            Some(m) if bin == self.cur_bin && p.r < m.r => self.cur_min = Some(p),
            Some(_) => {}
        }
        if self.len < 2 {
            // Offset only: the smallest h − d seen so far.
            let mut a = self.cur_min.map_or(p.r, |m| m.r);
            for i in 0..self.len {
                a = a.min(self.ring[(self.head + i) % BINS].r);
            }
            self.a = a;
            self.b = 0.0;
        }
        let latency = p.r - self.line(p.x);
        let (sum, max, n) = &mut self.bin_latency;
        *sum += latency;
        *max = max.max(latency);
        *n += 1;
        let mapped = self.to_host(device_ns).unwrap_or(host_rx.0 as i64);
        if mapped > host_rx.0 as i64 {
            self.stats.clamped += 1;
            host_rx
        } else {
            TimestampNs(mapped.max(0) as u64)
        }
    }

    fn close_bin(&mut self, p: Point) {
        if self.len == BINS {
            self.head = (self.head + 1) % BINS;
            self.len -= 1;
        }
        self.ring[(self.head + self.len) % BINS] = p;
        self.len += 1;
        if self.len >= 2 {
            self.fit();
        }
    }

    /// Lower convex hull of the bin minima (already in x order), then the hull edge spanning
    /// the mean x (Moon et al. 1999).
    fn fit(&mut self) {
        let mut hull = [0usize; BINS];
        let mut h = 0usize;
        let pt = |i: usize| self.ring[(self.head + i) % BINS];
        let mut mean_x = 0.0;
        for i in 0..self.len {
            let c = pt(i);
            mean_x += c.x;
            // Pop while the last two hull points and c do not make a left (counter-clockwise) turn.
            while h >= 2 {
                let a = pt(hull[h - 2]);
                let b = pt(hull[h - 1]);
                let cross = (b.x - a.x) * (c.r - a.r) - (b.r - a.r) * (c.x - a.x);
                if cross <= 0.0 {
                    h -= 1;
                } else {
                    break;
                }
            }
            hull[h] = i;
            h += 1;
        }
        mean_x /= self.len as f64;
        if h < 2 {
            return;
        }
        let mut edge = h - 2;
        for k in 0..h - 1 {
            if pt(hull[k + 1]).x >= mean_x {
                edge = k;
                break;
            }
        }
        let p = pt(hull[edge]);
        let q = pt(hull[edge + 1]);
        if q.x > p.x {
            self.b = (q.r - p.r) / (q.x - p.x);
            self.a = p.r - self.b * p.x;
            let (a, b) = (self.a, self.b);
            let above: f64 = (0..self.len)
                .map(|i| {
                    let c = self.ring[(self.head + i) % BINS];
                    c.r - (a + b * c.x)
                })
                .sum();
            self.envelope = Some((above / self.len as f64).max(0.0));
        }
    }
}

/// Stamps for devices without a clock: receive times smoothed with the nominal sample rate
/// (see the module docs). Fixed memory.
#[derive(Clone, Debug)]
pub struct ReceiveTimeSmoother {
    mapper: ClockMapper,
    period_ns: f64,
    index: u64,
    started: bool,
    window: u64,
    window_count: u64,
    window_min_late_ns: f64,
    detected_losses: u64,
}

impl ReceiveTimeSmoother {
    /// A smoother for a device sending `nominal_rate_hz` samples per second (clamped to
    /// 0.001 Hz – 1 MHz).
    pub fn new(nominal_rate_hz: f64) -> Self {
        let rate = if nominal_rate_hz.is_finite() {
            nominal_rate_hz.clamp(1e-3, 1e6)
        } else {
            1.0
        };
        Self {
            mapper: ClockMapper::default(),
            period_ns: 1e9 / rate,
            index: 0,
            started: false,
            window: (rate.ceil() as u64).max(16),
            window_count: 0,
            window_min_late_ns: f64::INFINITY,
            detected_losses: 0,
        }
    }

    fn device_ns(&self, index: u64) -> u64 {
        (index as f64 * self.period_ns).round() as u64
    }

    /// Declare `n` samples lost before the next one (e.g. a corrupted frame).
    pub fn skip(&mut self, n: u64) {
        if self.started {
            self.index = self.index.saturating_add(n);
        }
    }

    /// Samples found missing by the lateness detector (not declared with `skip`).
    pub fn detected_losses(&self) -> u64 {
        self.detected_losses
    }

    /// The underlying mapper (estimate and counters).
    pub fn mapper(&self) -> &ClockMapper {
        &self.mapper
    }

    /// Forget everything (e.g. after reopening the port).
    pub fn reset(&mut self) {
        self.mapper.reset();
        self.index = 0;
        self.started = false;
        self.window_count = 0;
        self.window_min_late_ns = f64::INFINITY;
    }

    /// A sample received at `host_rx`; returns its smoothed stamp.
    pub fn push(&mut self, host_rx: TimestampNs) -> TimestampNs {
        if self.started {
            self.index = self.index.saturating_add(1);
            if let Some(pred) = self.mapper.to_host(self.device_ns(self.index)) {
                let late = (host_rx.0 as i128 - pred as i128) as f64;
                self.window_min_late_ns = self.window_min_late_ns.min(late);
                self.window_count += 1;
                if self.window_count >= self.window {
                    if self.window_min_late_ns > 0.5 * self.period_ns {
                        let lost = (self.window_min_late_ns / self.period_ns).round() as u64;
                        self.index = self.index.saturating_add(lost);
                        self.detected_losses = self.detected_losses.saturating_add(lost);
                    }
                    self.window_count = 0;
                    self.window_min_late_ns = f64::INFINITY;
                }
            }
        }
        self.started = true;
        let d = self.device_ns(self.index);
        self.mapper.push_ns(d, host_rx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quality figures: with 0–5 ms uniform latency the mean latency above the line is
    /// ≈ 2.5 ms and the largest ≈ 5 ms, the envelope lies within a few µs of the line, and
    /// the skew is recovered.
    #[test]
    fn quality_reports_envelope_and_latency() {
        let mut m = ClockMapper::default();
        assert_eq!(m.quality(), ClockQuality::default());
        let mut x = 12345u64;
        for k in 0..20_000u64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let latency_ns = (x >> 33) % 5_000_000;
            // Device 40 ppm fast: host advances less than device time.
            let device_us = (k * 1000 * 1_000_040 / 1_000_000) as u32;
            m.push_us32(
                device_us,
                TimestampNs(10_000_000_000 + k * 1_000_000 + latency_ns),
            );
        }
        let q = m.quality();
        let mean = q.latency_mean_ns.unwrap();
        assert!((mean - 2.5e6).abs() < 0.2e6, "{q:?}");
        assert!((4.5e6..5.1e6).contains(&q.latency_max_ns.unwrap()), "{q:?}");
        assert!(q.envelope_ns.unwrap() < 20_000.0, "{q:?}");
        let e = m.estimate().unwrap();
        assert!((e.skew_ppm + 40.0).abs() < 2.0, "{e:?}");
        m.reset();
        assert_eq!(m.quality(), ClockQuality::default());
    }

    /// Regression for a fuzzer find (i64 overflow in the residual with far-apart host times).
    #[test]
    fn extreme_inputs_do_not_panic() {
        let pts = [
            (0x3f5du32, 0u64),
            (0, 0xFFFF_FFFF_FF00_0000 >> 1),
            (0x0a00_0000, 0),
            (u32::MAX, u64::MAX),
            (0, u64::MAX),
            (1, 0),
            (u32::MAX / 2, 1 << 63),
        ];
        let mut m = ClockMapper::default();
        let mut s = ReceiveTimeSmoother::new(1e6);
        for _ in 0..3 {
            for &(d, h) in &pts {
                assert!(m.push_us32(d, TimestampNs(h)).0 <= h);
                assert!(s.push(TimestampNs(h)).0 <= h);
                s.skip(u64::MAX);
                let _ = m.estimate();
                let _ = m.map_us32(d);
            }
        }
    }
}
