//! Stage 1 — time alignment onto IMU1's sample instants, with fixed-capacity buffers.
//!
//! IMU1, IMU2, the encoder and the platform state arrive at their own instants. Every IMU1
//! sample becomes one [`AlignedEpoch`]: IMU2 is linearly interpolated onto IMU1's time, and so
//! are the platform step counts and the encoder count (as `f64`, so sub-tick positions are
//! kept). An IMU1 sample is released as soon as every stream that has ever delivered data has
//! a sample at or after it, or when IMU1 has run `max_wait_ns` ahead of it (then the missing
//! stream is held at its last value). Decisions depend on sample timestamps only, never on a
//! clock, so the same input always gives the same epochs.
//!
//! IMU2 turns with its platform (about 2π·f_rot·h rad between two samples `h` apart), so its
//! horizontal components are interpolated rotation-aware: both neighbouring samples are
//! rotated to the body orientation at `t` by the angle the body turns meanwhile (IMU2's own
//! z gyro, the mean of the two samples, [`crate::frames`] conventions), then interpolated. A
//! vector fixed outside the body (the trolley's acceleration, gravity leakage) is then
//! interpolated exactly; a plain linear interpolation of the body components shrinks it by
//! `α(1−α)(ωh)²/2` (0.37 % at 4 Hz, 100 Hz sampling, IMU2 3.7 ms late).
//!
//! All buffers are allocated in [`TimeAligner::new`]; pushing and popping never allocate.

use crate::nav::pipeline::Recip;
use crate::sample::{EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::time::TimestampNs;

/// A ring buffer of fixed capacity, allocated once.
///
/// The storage is reserved in [`Ring::with_capacity`] and filled on the first pass, so no
/// slot needs an `Option` (no tag to write and test per item) and no push allocates;
/// indices wrap by one compare-and-subtract instead of an integer division.
#[derive(Clone, Debug)]
pub struct Ring<T: Copy> {
    buf: Vec<T>,
    cap: usize,
    head: usize,
    len: usize,
}

impl<T: Copy> Ring<T> {
    /// A ring holding at most `capacity` items (at least 2).
    pub fn with_capacity(capacity: usize) -> Self {
        let cap = capacity.max(2);
        Self {
            buf: Vec::with_capacity(cap),
            cap,
            head: 0,
            len: 0,
        }
    }

    #[inline]
    fn slot(&self, i: usize) -> usize {
        let idx = self.head + i;
        if idx >= self.cap {
            idx - self.cap
        } else {
            idx
        }
    }

    /// Number of items held.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the ring is empty.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Whether the ring is full.
    #[inline]
    pub fn is_full(&self) -> bool {
        self.len == self.cap
    }

    /// Append; when full, the oldest item is dropped and returned.
    #[inline]
    pub fn push(&mut self, v: T) -> Option<T> {
        let dropped = if self.len == self.cap {
            self.pop()
        } else {
            None
        };
        // slots are written in order 0, 1, …, cap − 1, 0, …: the first pass appends into
        // the reserved storage (never reallocating), later passes overwrite
        let idx = self.slot(self.len);
        if idx == self.buf.len() {
            self.buf.push(v);
        } else {
            self.buf[idx] = v;
        }
        self.len += 1;
        dropped
    }

    /// Remove and return the oldest item.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.buf[self.head];
        self.head = self.slot(1);
        self.len -= 1;
        Some(v)
    }

    /// Drop the oldest item (nothing when empty).
    #[inline]
    pub fn discard(&mut self) {
        if self.len > 0 {
            self.head = self.slot(1);
            self.len -= 1;
        }
    }

    /// The `i`-th oldest item.
    #[inline]
    pub fn get(&self, i: usize) -> Option<T> {
        self.get_ref(i).copied()
    }

    /// The `i`-th oldest item, by reference.
    #[inline]
    pub fn get_ref(&self, i: usize) -> Option<&T> {
        if i >= self.len {
            return None;
        }
        Some(&self.buf[self.slot(i)])
    }

    /// The newest item.
    #[inline]
    pub fn last(&self) -> Option<T> {
        if self.len == 0 {
            None
        } else {
            self.get(self.len - 1)
        }
    }

    /// The newest item, by reference.
    #[inline]
    pub fn last_ref(&self) -> Option<&T> {
        if self.len == 0 {
            None
        } else {
            self.get_ref(self.len - 1)
        }
    }

    /// Remove everything.
    pub fn clear(&mut self) {
        while self.pop().is_some() {}
    }
}

/// One IMU1 instant with every other stream brought onto it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignedEpoch {
    /// IMU1's sample time.
    pub t: TimestampNs,
    /// Raw (uncalibrated) samples of IMU1 and IMU2 at `t` (IMU2 interpolated).
    pub imu: [ImuSample; 2],
    /// Whether IMU2 was bracketed (interpolated) rather than held or absent.
    pub imu2_interpolated: bool,
    /// Whether IMU2 data exist at all (else `imu[1]` is a copy of IMU1 and must not be used).
    pub imu2_present: bool,
    /// Platform step counts at `t` (interpolated, fractional), when platform data exist.
    pub steps: Option<[f64; 2]>,
    /// Whether `steps` are held at the last platform sample before `t` (the stream is late
    /// or has a gap) rather than interpolated: the platforms kept turning meanwhile.
    pub steps_held: bool,
    /// Commanded platform rates (rad/s) of the latest platform sample at or before `t`.
    pub commanded_rate_rad_s: Option<[f64; 2]>,
    /// Encoder count at `t` (interpolated, fractional), when encoder data exist.
    pub encoder_count: Option<f64>,
    /// Whether `encoder_count` is held at the last sample before `t` (the stream is late
    /// or has a gap) rather than interpolated: a held count says nothing about motion.
    pub encoder_held: bool,
}

/// Counters of what the aligner had to discard or patch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AlignStats {
    /// Samples dropped because their time went backwards within their stream.
    pub out_of_order: u64,
    /// Epochs released before every stream had caught up (value held).
    pub held: u64,
    /// Samples dropped because a buffer overflowed.
    pub overflow: u64,
    /// Gaps in `/platforms`: intervals over three times the shortest one seen (the angles
    /// are extrapolated across them, see [`AlignedEpoch::steps_held`]).
    pub platform_gaps: u64,
    /// The longest of those gaps, ns.
    pub platform_gap_longest_ns: i64,
    /// Their total length, ns.
    pub platform_gap_total_ns: i64,
}

#[derive(Clone, Copy, Debug)]
struct Scalar2 {
    t: TimestampNs,
    v: [f64; 2],
    cmd: [f64; 2],
}

/// The stage-1 aligner (see the module docs).
#[derive(Clone, Debug)]
pub struct TimeAligner {
    imu1: Ring<ImuSample>,
    imu2: Ring<ImuSample>,
    platforms: Ring<Scalar2>,
    encoder: Ring<Scalar2>,
    max_wait_ns: i64,
    stats: AlignStats,
    last_t: [Option<TimestampNs>; 4],
    first_imu1: Option<TimestampNs>,
    /// The shortest `/platforms` interval seen, ns (gap detection).
    platform_min_interval_ns: i64,
    /// `1/interval` per interpolated stream (IMU2, platforms, encoder): intervals repeat.
    inv_interval: [Recip; 3],
}

fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

impl TimeAligner {
    /// An aligner whose buffers hold `capacity` samples per stream, waiting at most
    /// `max_wait_ns` of IMU1 time for a late stream.
    pub fn new(capacity: usize, max_wait_ns: i64) -> Self {
        Self {
            imu1: Ring::with_capacity(capacity),
            imu2: Ring::with_capacity(capacity),
            platforms: Ring::with_capacity(capacity),
            encoder: Ring::with_capacity(capacity),
            max_wait_ns,
            stats: AlignStats::default(),
            last_t: [None; 4],
            first_imu1: None,
            platform_min_interval_ns: i64::MAX,
            inv_interval: [Recip::new(); 3],
        }
    }

    /// What had to be dropped or held so far.
    pub fn stats(&self) -> AlignStats {
        self.stats
    }

    fn accept(&mut self, stream: usize, t: TimestampNs) -> bool {
        if let Some(last) = self.last_t[stream] {
            if t <= last {
                self.stats.out_of_order += 1;
                return false;
            }
        }
        self.last_t[stream] = Some(t);
        true
    }

    /// Push an IMU sample.
    pub fn push_imu(&mut self, imu: ImuId, s: ImuSample) {
        if !self.accept(imu.index(), s.t) {
            return;
        }
        if imu == ImuId::Imu1 && self.first_imu1.is_none() {
            self.first_imu1 = Some(s.t);
        }
        let ring = match imu {
            ImuId::Imu1 => &mut self.imu1,
            ImuId::Imu2 => &mut self.imu2,
        };
        if ring.push(s).is_some() {
            self.stats.overflow += 1;
        }
    }

    /// Push a platform sample.
    pub fn push_platforms(&mut self, s: PlatformSample) {
        let last = self.last_t[2];
        if !self.accept(2, s.t) {
            return;
        }
        if let Some(l) = last {
            let d = s.t.ns_since(l);
            if self.platform_min_interval_ns < i64::MAX / 3 && d > 3 * self.platform_min_interval_ns
            {
                let st = &mut self.stats;
                st.platform_gaps += 1;
                st.platform_gap_longest_ns = st.platform_gap_longest_ns.max(d);
                st.platform_gap_total_ns += d;
            }
            self.platform_min_interval_ns = self.platform_min_interval_ns.min(d);
        }
        let v = Scalar2 {
            t: s.t,
            v: [s.steps[0] as f64, s.steps[1] as f64],
            cmd: s.commanded_rate_rad_s,
        };
        if self.platforms.push(v).is_some() {
            self.stats.overflow += 1;
        }
    }

    /// Push an encoder sample.
    pub fn push_encoder(&mut self, s: EncoderSample) {
        if !self.accept(3, s.t) {
            return;
        }
        let v = Scalar2 {
            t: s.t,
            v: [s.count as f64, 0.0],
            cmd: [0.0; 2],
        };
        if self.encoder.push(v).is_some() {
            self.stats.overflow += 1;
        }
    }

    fn stream_ready(&self, stream: usize, t: TimestampNs, newest_imu1: TimestampNs) -> bool {
        match self.last_t[stream] {
            // A stream not seen yet is waited for during the first `max_wait_ns` of IMU1
            // data only; after that it is taken to be absent (until it shows up).
            None => self
                .first_imu1
                .is_some_and(|f| newest_imu1.ns_since(f) > self.max_wait_ns),
            Some(last) => last >= t || newest_imu1.ns_since(t) > self.max_wait_ns,
        }
    }

    /// The next aligned epoch, if IMU1's oldest pending sample can be released.
    /// With `flush`, release it even if other streams have not caught up (end of input).
    pub fn pop(&mut self, flush: bool) -> Option<AlignedEpoch> {
        let t = self.imu1.get_ref(0)?.t;
        let newest = self.imu1.last_ref().map_or(t, |s| s.t);
        let ready = flush
            || self.imu1.is_full()
            || (self.stream_ready(1, t, newest)
                && self.stream_ready(2, t, newest)
                && self.stream_ready(3, t, newest));
        if !ready {
            return None;
        }
        let s1 = self.imu1.pop()?;
        let mut held = false;
        let [r_imu2, r_plat, r_enc] = &mut self.inv_interval;
        let (imu2, imu2_interpolated) = match Self::bracket_imu(&mut self.imu2, t, r_imu2) {
            Some((s, interp)) => {
                held |= !interp;
                (s, interp)
            }
            None => (s1, false),
        };
        let imu2_present = self.last_t[1].is_some();
        let mut steps_held = false;
        let steps = Self::bracket_scalar(&mut self.platforms, t, r_plat).map(|(v, cmd, interp)| {
            held |= !interp;
            steps_held = !interp;
            (v, cmd)
        });
        let mut encoder_held = false;
        let encoder = Self::bracket_scalar(&mut self.encoder, t, r_enc).map(|(v, _, interp)| {
            held |= !interp;
            encoder_held = !interp;
            v[0]
        });
        if held {
            self.stats.held += 1;
        }
        Some(AlignedEpoch {
            t,
            imu: [s1, imu2],
            imu2_interpolated,
            imu2_present,
            steps: steps.map(|s| s.0),
            steps_held,
            commanded_rate_rad_s: steps.map(|s| s.1),
            encoder_count: encoder,
            encoder_held,
        })
    }

    /// Drop samples no longer needed for `t`, then interpolate (or hold) at `t`.
    fn bracket_imu(
        ring: &mut Ring<ImuSample>,
        t: TimestampNs,
        inv: &mut Recip,
    ) -> Option<(ImuSample, bool)> {
        while ring.get_ref(1).is_some_and(|s| s.t <= t) {
            ring.discard();
        }
        let a = ring.get_ref(0)?;
        match ring.get_ref(1) {
            Some(b) if a.t <= t && b.t > t => {
                let h_ns = b.t.ns_since(a.t) as f64;
                let w = t.ns_since(a.t) as f64 * inv.of(h_ns);
                // the body turns by φ = ω_z·h between the samples (mean z rate): seen from
                // the body at t, an outside vector sampled at a is rotated by −w·φ, one
                // sampled at b by +(1 − w)·φ
                let phi = 0.5 * (a.gyro_body_rad_s.z + b.gyro_body_rad_s.z) * (h_ns * 1e-9);
                let (sa, ca) = crate::nav::trig::sin_cos(-w * phi);
                let (sb, cb) = crate::nav::trig::sin_cos((1.0 - w) * phi);
                let lerp_rot = |va: &nalgebra::Vector3<f64>, vb: &nalgebra::Vector3<f64>| {
                    let ax = ca * va.x - sa * va.y;
                    let ay = sa * va.x + ca * va.y;
                    let bx = cb * vb.x - sb * vb.y;
                    let by = sb * vb.x + cb * vb.y;
                    nalgebra::Vector3::new(
                        ax + (bx - ax) * w,
                        ay + (by - ay) * w,
                        va.z + (vb.z - va.z) * w,
                    )
                };
                let s = ImuSample {
                    t,
                    gyro_body_rad_s: lerp_rot(&a.gyro_body_rad_s, &b.gyro_body_rad_s),
                    accel_body_m_s2: lerp_rot(&a.accel_body_m_s2, &b.accel_body_m_s2),
                };
                Some((s, true))
            }
            _ => Some((ImuSample { t, ..*a }, a.t == t)),
        }
    }

    fn bracket_scalar(
        ring: &mut Ring<Scalar2>,
        t: TimestampNs,
        inv: &mut Recip,
    ) -> Option<([f64; 2], [f64; 2], bool)> {
        while ring.get_ref(1).is_some_and(|s| s.t <= t) {
            ring.discard();
        }
        let a = ring.get_ref(0)?;
        match ring.get_ref(1) {
            Some(b) if a.t <= t && b.t > t => {
                let w = t.ns_since(a.t) as f64 * inv.of(b.t.ns_since(a.t) as f64);
                Some((
                    [lerp(a.v[0], b.v[0], w), lerp(a.v[1], b.v[1], w)],
                    a.cmd,
                    true,
                ))
            }
            _ => Some((a.v, a.cmd, a.t == t)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn imu(t: u64, v: f64) -> ImuSample {
        ImuSample {
            t: TimestampNs(t),
            gyro_body_rad_s: Vector3::new(v, 0.0, 0.0),
            accel_body_m_s2: Vector3::new(0.0, 0.0, v),
        }
    }

    #[test]
    fn interpolates_offset_imu2_and_steps() {
        // no encoder: it is waited for during the first 25 ms of IMU1 data only
        let mut a = TimeAligner::new(16, 25_000_000);
        // IMU1 at 0, 10, 20 ms; IMU2 offset by 3 ms with value = time in ms.
        for k in 0..4u64 {
            a.push_imu(ImuId::Imu1, imu(k * 10_000_000, 0.0));
            a.push_imu(
                ImuId::Imu2,
                imu(k * 10_000_000 + 3_000_000, (k * 10 + 3) as f64),
            );
            a.push_platforms(PlatformSample {
                t: TimestampNs(k * 10_000_000 + 5_000_000),
                commanded_rate_rad_s: [1.0, -1.0],
                steps: [(k * 100) as i64, -((k * 100) as i64)],
            });
        }
        let e0 = a.pop(false).unwrap();
        // before the first IMU2 sample: held
        assert!(!e0.imu2_interpolated);
        let e1 = a.pop(false).unwrap();
        assert!(e1.imu2_interpolated);
        assert!((e1.imu[1].gyro_body_rad_s.x - 10.0).abs() < 1e-12);
        // steps: 0 at 5 ms, 100 at 15 ms → 50 at 10 ms
        let s = e1.steps.unwrap();
        assert!((s[0] - 50.0).abs() < 1e-12 && (s[1] + 50.0).abs() < 1e-12);
        let e2 = a.pop(false).unwrap();
        assert!((e2.imu[1].gyro_body_rad_s.x - 20.0).abs() < 1e-12);
        // IMU1 at 30 ms: IMU2's newest is 33 ms, platforms' 35 ms → releasable
        let e3 = a.pop(false).unwrap();
        assert_eq!(e3.t, TimestampNs(30_000_000));
        assert!(a.pop(false).is_none());
    }

    #[test]
    fn waits_for_late_stream_then_holds() {
        let mut a = TimeAligner::new(16, 20_000_000);
        a.push_encoder(EncoderSample {
            t: TimestampNs(0),
            count: 7,
        });
        a.push_imu(ImuId::Imu1, imu(10_000_000, 0.0));
        assert!(a.pop(false).is_none(), "encoder has not caught up");
        a.push_imu(ImuId::Imu1, imu(40_000_000, 0.0));
        let e = a.pop(false).unwrap();
        assert_eq!(e.encoder_count, Some(7.0));
        assert!(e.encoder_held, "a held count is flagged as such");
        assert_eq!(a.stats().held, 1);
        // bracketed again: interpolated, not held
        a.push_encoder(EncoderSample {
            t: TimestampNs(50_000_000),
            count: 12,
        });
        let e = a.pop(false).unwrap();
        assert_eq!(e.t, TimestampNs(40_000_000));
        assert!((e.encoder_count.unwrap() - 11.0).abs() < 1e-12);
        assert!(!e.encoder_held);
    }

    /// IMU2 turning at 4 Hz, sampled at 100 Hz 3.7 ms after IMU1, sees a trolley-fixed
    /// horizontal vector rotating in its body frame: the rotation-aware interpolation gives
    /// it exactly (a linear one is 0.37 % short: `α(1−α)(ωh)²/2`).
    #[test]
    fn imu2_is_interpolated_rotation_aware() {
        let w = -std::f64::consts::TAU * 4.0; // platform 2 turns clockwise
        let body = |t_ns: u64| {
            let th = w * t_ns as f64 * 1e-9;
            ImuSample {
                t: TimestampNs(t_ns),
                gyro_body_rad_s: Vector3::new(0.0, 0.0, w),
                // Rz(−θ)·(0.3, −0.1): a trolley-frame vector seen from the body
                accel_body_m_s2: Vector3::new(
                    th.cos() * 0.3 + th.sin() * -0.1,
                    -th.sin() * 0.3 + th.cos() * -0.1,
                    9.8,
                ),
            }
        };
        let mut a = TimeAligner::new(16, 25_000_000);
        for k in 0..6u64 {
            a.push_imu(ImuId::Imu1, imu(10_000_000 * k + 3_700_000, 0.0));
            a.push_imu(ImuId::Imu2, body(10_000_000 * k));
        }
        let mut n = 0;
        while let Some(e) = a.pop(false) {
            let want = body(e.t.0).accel_body_m_s2;
            let got = e.imu[1].accel_body_m_s2;
            assert!(e.imu2_interpolated);
            assert!((got - want).norm() < 1e-12, "{got:?} vs {want:?}");
            assert!((e.imu[1].gyro_body_rad_s.z - w).abs() < 1e-12);
            n += 1;
        }
        assert!(n >= 4);
    }

    /// The ring behaves like a bounded `VecDeque` through many wrap-arounds, drops the
    /// oldest item when full, and never grows its storage.
    #[test]
    fn ring_matches_a_bounded_deque() {
        let mut r = Ring::with_capacity(5);
        let mut d = std::collections::VecDeque::new();
        let mut x = 7u64;
        for k in 0..2000u64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            if !(x >> 33).is_multiple_of(3) {
                let dropped = r.push(k);
                if d.len() == 5 {
                    assert_eq!(dropped, d.pop_front());
                } else {
                    assert_eq!(dropped, None);
                }
                d.push_back(k);
            } else if (x >> 40).is_multiple_of(2) {
                assert_eq!(r.pop(), d.pop_front());
            } else {
                r.discard();
                d.pop_front();
            }
            assert_eq!(r.len(), d.len());
            assert_eq!(r.is_full(), d.len() == 5);
            assert_eq!(r.last(), d.back().copied());
            for i in 0..6 {
                assert_eq!(r.get(i), d.get(i).copied());
            }
            assert!(r.buf.capacity() == 5 && r.buf.len() <= 5);
        }
        r.clear();
        assert!(r.is_empty() && r.pop().is_none());
    }

    #[test]
    fn out_of_order_is_dropped() {
        let mut a = TimeAligner::new(4, 0);
        a.push_imu(ImuId::Imu1, imu(10, 0.0));
        a.push_imu(ImuId::Imu1, imu(5, 0.0));
        assert_eq!(a.stats().out_of_order, 1);
    }
}
