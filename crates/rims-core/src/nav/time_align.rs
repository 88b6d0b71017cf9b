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
//!
//! **Cost.** Whether an epoch can be released is asked after every pushed sample and
//! usually is not: the test is inlined and compares IMU1's oldest time (cached) with the
//! precomputed gates, one per stream (no per-stream `Option`s, see `TimeAligner::gate`).
//! The live pipeline, which drains the aligner after every push, asks the push itself
//! (`push_*_ready`): with nothing ready before it, only what the push changed is tested.
//! The two rotation angles of the IMU2 interpolation are below
//! `π/4` at any rate that occurs (`|ω·h| < 0.78`, i.e. 12 rev/s at 100 Hz), so their
//! sines and cosines come from the polynomial kernel of [`crate::dsp::trig`] without its
//! argument reduction — the same operations, so the same bits, as
//! [`crate::dsp::trig::sin_cos`] there — with `sin_cos` itself as the fallback. Both
//! angles go through the kernel at once in two SIMD lanes, and the gyro and accelerometer
//! vectors are rotated and interpolated in two lanes too (SSE2 on x86_64; lane by lane the
//! scalar operations, so the same bits). The release of an epoch is inlined into the
//! caller's [`TimeAligner::pop`], which then builds the epoch in place. The aligner's
//! buffers are [`crate::dsp::ring::Ring`]s: filled at construction and indexed by masked
//! free-running counters, so a push writes its slot without a first-pass branch or a
//! bounds check.

use crate::dsp::ring::Ring;
use crate::dsp::Recip;
use crate::sample::{EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::time::TimestampNs;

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
struct PlatformState {
    t: TimestampNs,
    steps: [f64; 2],
    cmd: [f64; 2],
}

#[derive(Clone, Copy, Debug)]
struct EncoderState {
    t: TimestampNs,
    count: f64,
}

/// Stream indices (IMU1, IMU2, platforms, encoder).
const IMU2: usize = 1;
const PLATFORMS: usize = 2;
const ENCODER: usize = 3;

/// The stage-1 aligner (see the module docs).
#[derive(Clone, Debug)]
pub struct TimeAligner {
    imu1: Ring<ImuSample>,
    imu2: Ring<ImuSample>,
    platforms: Ring<PlatformState>,
    encoder: Ring<EncoderState>,
    /// The time of IMU1's oldest held sample (`u64::MAX` when none is held): what
    /// [`Self::ready`] compares, without a load through the ring.
    front_t: u64,
    max_wait_ns: i64,
    stats: AlignStats,
    /// Per stream, one past the last accepted time (0: nothing accepted yet): a sample
    /// earlier than this is out of order.
    next_t: [u64; 4],
    /// Per other stream (IMU2, platforms, encoder): IMU1 times below the gate are ready for
    /// that stream. One past its last time once it has data; before that 0 (waited for)
    /// while IMU1 is less than `max_wait_ns` past its first sample, then `u64::MAX`
    /// (taken to be absent until it shows up).
    gate: [u64; 3],
    /// Whether the first `max_wait_ns` of IMU1 data are not over yet.
    waiting: bool,
    first_imu1: Option<TimestampNs>,
    /// The newest IMU1 time accepted.
    newest_imu1: TimestampNs,
    /// The shortest `/platforms` interval seen, ns (gap detection).
    platform_min_interval_ns: i64,
    /// `Self::gap_threshold` of it.
    platform_gap_ns: i64,
    /// `1/interval` per interpolated stream (IMU2, platforms, encoder): intervals repeat.
    inv_interval: [Recip; 3],
}

#[inline]
fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

use crate::dsp::lanes::F2;
use crate::dsp::trig::kernel_lanes;

/// Sines and cosines of two angles (one per lane) below `π/4` in magnitude:
/// [`crate::dsp::trig`]'s kernel (fdlibm's `__kernel_sin`/`__kernel_cos`) in both lanes at
/// once. With `|x| < π/4` `trig::sin_cos` reduces by `k = 0` (exactly `r = x`), so this
/// gives its very bits (checked in the tests).
#[inline]
fn sin_cos_small_lanes(r: F2) -> (F2, F2) {
    kernel_lanes(r)
}

/// [`sin_cos_small_lanes`] on an array (the tests' entry point).
#[cfg(test)]
fn sin_cos_small2(x: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let (s, c) = sin_cos_small_lanes(F2::new(x[0], x[1]));
    ([s.lo(), s.hi()], [c.lo(), c.hi()])
}

/// Below this `|ω·h|` (a little under `π/4`, so that `trig::sin_cos` takes `k = 0`) the
/// rotation angles use [`sin_cos_small_lanes`].
const SMALL_ANGLE: f64 = 0.78;

impl TimeAligner {
    /// An aligner whose buffers hold `capacity` samples per stream, waiting at most
    /// `max_wait_ns` of IMU1 time for a late stream.
    pub fn new(capacity: usize, max_wait_ns: i64) -> Self {
        let imu = ImuSample {
            t: TimestampNs(0),
            gyro_body_rad_s: nalgebra::Vector3::zeros(),
            accel_body_m_s2: nalgebra::Vector3::zeros(),
        };
        let platforms = PlatformState {
            t: TimestampNs(0),
            steps: [0.0; 2],
            cmd: [0.0; 2],
        };
        let encoder = EncoderState {
            t: TimestampNs(0),
            count: 0.0,
        };
        Self {
            imu1: Ring::new(capacity, imu),
            imu2: Ring::new(capacity, imu),
            platforms: Ring::new(capacity, platforms),
            encoder: Ring::new(capacity, encoder),
            front_t: u64::MAX,
            max_wait_ns,
            stats: AlignStats::default(),
            next_t: [0; 4],
            gate: [0; 3],
            waiting: true,
            first_imu1: None,
            newest_imu1: TimestampNs(0),
            platform_min_interval_ns: i64::MAX,
            platform_gap_ns: i64::MAX,
            inv_interval: [Recip::new(); 3],
        }
    }

    /// What had to be dropped or held so far.
    pub fn stats(&self) -> AlignStats {
        self.stats
    }

    /// Whether a sample at `t` on `stream` is in order; if so, it is recorded as the
    /// stream's newest.
    #[inline]
    fn accept(&mut self, stream: usize, t: TimestampNs) -> bool {
        if t.0 < self.next_t[stream] {
            self.stats.out_of_order += 1;
            return false;
        }
        // (a sample at u64::MAX ns, year 2554, would let a second one at the same time in)
        let next = t.0.saturating_add(1);
        self.next_t[stream] = next;
        if stream > 0 {
            self.gate[stream - 1] = next;
        }
        true
    }

    /// Push an IMU sample.
    #[inline]
    pub fn push_imu(&mut self, imu: ImuId, s: ImuSample) {
        self.push_imu_ready(imu, &s);
    }

    /// [`Self::push_imu`], then whether [`Self::ready`]`(false)` holds — provided that it
    /// did not before the push (as after a drain): the test then needs only what the push
    /// changed. For IMU2 (and the other streams) that is the stream's gate: IMU1's oldest
    /// sample, its newest and whether its ring is full are what they were.
    #[inline(always)]
    pub(crate) fn push_imu_ready(&mut self, imu: ImuId, s: &ImuSample) -> bool {
        match imu {
            ImuId::Imu1 => {
                if !self.accept(0, s.t) {
                    return false;
                }
                self.newest_imu1 = s.t;
                if self.waiting {
                    self.start_wait(s.t);
                }
                // held samples are older than `s` (in order): `s` is the oldest only when
                // the ring was empty (`front_t` is `u64::MAX` then)
                self.front_t = self.front_t.min(s.t.0);
                if self.imu1.push(*s).is_some() {
                    self.imu1_overflow();
                }
                // not empty now
                self.below_gates(self.front_t)
                    || self.imu1.is_full()
                    || self.newest_imu1.ns_since(TimestampNs(self.front_t)) > self.max_wait_ns
            }
            ImuId::Imu2 => {
                if !self.accept(IMU2, s.t) {
                    return false;
                }
                if self.imu2.push(*s).is_some() {
                    self.stats.overflow += 1;
                }
                self.below_gates(self.front_t)
            }
        }
    }

    /// IMU1's oldest sample was dropped (its ring was full): count it, and its new oldest
    /// sample (there is one: the ring holds at least 2) is the front.
    #[cold]
    #[inline(never)]
    fn imu1_overflow(&mut self) {
        self.stats.overflow += 1;
        self.front_t = self.imu1.front().map_or(u64::MAX, |s| s.t.0);
    }

    /// The first `max_wait_ns` of IMU1 data: streams without data are waited for; after
    /// that they are taken to be absent (until they show up). Inlined (no call, which
    /// would make the callers keep their values in saved registers).
    #[inline]
    fn start_wait(&mut self, t: TimestampNs) {
        let first = *self.first_imu1.get_or_insert(t);
        if t.ns_since(first) > self.max_wait_ns {
            self.waiting = false;
            for s in 1..4 {
                if self.next_t[s] == 0 {
                    self.gate[s - 1] = u64::MAX;
                }
            }
        }
    }

    /// Whether an IMU1 time `t` is below every gate (ready for every stream). Three
    /// compares that mostly stop at the first (IMU2's gate, the latest stream), rather than
    /// a smallest gate kept up to date at every push.
    #[inline]
    fn below_gates(&self, t: u64) -> bool {
        let [g2, gp, ge] = self.gate;
        t < g2 && t < gp && t < ge
    }

    /// Push a platform sample.
    #[inline]
    pub fn push_platforms(&mut self, s: PlatformSample) {
        self.push_platforms_ready(&s);
    }

    /// [`Self::push_platforms`], then whether [`Self::ready`]`(false)` holds, provided
    /// that it did not before (see [`Self::push_imu_ready`]).
    #[inline(always)]
    pub(crate) fn push_platforms_ready(&mut self, s: &PlatformSample) -> bool {
        let next = self.next_t[PLATFORMS];
        if !self.accept(PLATFORMS, s.t) {
            return false;
        }
        if next != 0 {
            let d = s.t.ns_since(TimestampNs(next - 1));
            // a gap: over three times the shortest interval before this one
            if d > self.platform_gap_ns {
                self.platform_gap(d);
            }
            if d < self.platform_min_interval_ns {
                self.platform_min_interval_ns = d;
                self.platform_gap_ns = Self::gap_threshold(d);
            }
        }
        let v = PlatformState {
            t: s.t,
            steps: [s.steps[0] as f64, s.steps[1] as f64],
            cmd: s.commanded_rate_rad_s,
        };
        if self.platforms.push(v).is_some() {
            self.stats.overflow += 1;
        }
        self.below_gates(self.front_t)
    }

    /// `/platforms` intervals longer than this are gaps, given the shortest one seen: three
    /// times it (none while that is too long to triple: `i64::MAX`).
    fn gap_threshold(min_interval_ns: i64) -> i64 {
        if min_interval_ns < i64::MAX / 3 {
            3 * min_interval_ns
        } else {
            i64::MAX
        }
    }

    /// Count a `/platforms` gap of `d` ns.
    #[cold]
    #[inline(never)]
    fn platform_gap(&mut self, d: i64) {
        let st = &mut self.stats;
        st.platform_gaps += 1;
        st.platform_gap_longest_ns = st.platform_gap_longest_ns.max(d);
        st.platform_gap_total_ns += d;
    }

    /// Push an encoder sample.
    #[inline]
    pub fn push_encoder(&mut self, s: EncoderSample) {
        self.push_encoder_ready(&s);
    }

    /// [`Self::push_encoder`], then whether [`Self::ready`]`(false)` holds, provided that
    /// it did not before (see [`Self::push_imu_ready`]).
    #[inline(always)]
    pub(crate) fn push_encoder_ready(&mut self, s: &EncoderSample) -> bool {
        if !self.accept(ENCODER, s.t) {
            return false;
        }
        let v = EncoderState {
            t: s.t,
            count: s.count as f64,
        };
        if self.encoder.push(v).is_some() {
            self.stats.overflow += 1;
        }
        self.below_gates(self.front_t)
    }

    /// The next aligned epoch, if IMU1's oldest pending sample can be released.
    /// With `flush`, release it even if other streams have not caught up (end of input).
    #[inline]
    pub fn pop(&mut self, flush: bool) -> Option<AlignedEpoch> {
        if !self.ready(flush) {
            return None;
        }
        self.pop_ready()
    }

    /// [`Self::pop`] when the caller has found [`Self::ready`] (for its `flush`): the epoch
    /// of IMU1's oldest sample (`None` only if IMU1 holds none, which `ready` rules out).
    #[inline(always)]
    pub(crate) fn pop_ready(&mut self) -> Option<AlignedEpoch> {
        let s1 = self.imu1.pop()?;
        self.front_t = self.imu1.front().map_or(u64::MAX, |s| s.t.0);
        Some(self.release(s1))
    }

    /// Whether [`Self::pop`] would release an epoch now: a few inlined instructions, so a
    /// caller can skip its draining loop after the (most) pushes that release nothing.
    #[inline]
    pub fn ready(&self, flush: bool) -> bool {
        if self.imu1.is_empty() {
            return false;
        }
        let t = self.front_t;
        self.below_gates(t)
            || flush
            || self.imu1.is_full()
            || self.newest_imu1.ns_since(TimestampNs(t)) > self.max_wait_ns
    }

    /// The epoch of IMU1's sample `s1`, just taken off its ring. Inlined into the caller
    /// (the drain loop), which writes it in place.
    #[inline(always)]
    fn release(&mut self, s1: ImuSample) -> AlignedEpoch {
        let mut e = AlignedEpoch {
            t: s1.t,
            imu: [s1; 2],
            imu2_interpolated: false,
            imu2_present: self.next_t[IMU2] != 0,
            steps: None,
            steps_held: false,
            commanded_rate_rad_s: None,
            encoder_count: None,
            encoder_held: false,
        };
        let t = s1.t;
        let [r_imu2, r_plat, r_enc] = &mut self.inv_interval;
        let mut held = false;
        if let Some(interp) = Self::bracket_imu(&mut self.imu2, t, r_imu2, &mut e.imu[1]) {
            e.imu2_interpolated = interp;
            held |= !interp;
        }
        if let Some((a, b)) = self.platforms.seek(|s| s.t <= t) {
            let interp = match b {
                Some(b) if a.t <= t => {
                    let w = t.ns_since(a.t) as f64 * r_plat.of(b.t.ns_since(a.t) as f64);
                    e.steps = Some([
                        lerp(a.steps[0], b.steps[0], w),
                        lerp(a.steps[1], b.steps[1], w),
                    ]);
                    true
                }
                _ => {
                    e.steps = Some(a.steps);
                    a.t == t
                }
            };
            e.commanded_rate_rad_s = Some(a.cmd);
            e.steps_held = !interp;
            held |= !interp;
        }
        if let Some((a, b)) = self.encoder.seek(|s| s.t <= t) {
            let interp = match b {
                Some(b) if a.t <= t => {
                    let w = t.ns_since(a.t) as f64 * r_enc.of(b.t.ns_since(a.t) as f64);
                    e.encoder_count = Some(lerp(a.count, b.count, w));
                    true
                }
                _ => {
                    e.encoder_count = Some(a.count);
                    a.t == t
                }
            };
            e.encoder_held = !interp;
            held |= !interp;
        }
        self.stats.held += u64::from(held);
        e
    }

    /// Drop samples no longer needed for `t`, then interpolate (or hold) at `t` into `out`
    /// (untouched when there are no samples): whether interpolated.
    #[inline(always)]
    fn bracket_imu(
        ring: &mut Ring<ImuSample>,
        t: TimestampNs,
        inv: &mut Recip,
        out: &mut ImuSample,
    ) -> Option<bool> {
        let (a, b) = ring.seek(|s| s.t <= t)?;
        let b = match b {
            Some(b) if a.t <= t => b,
            _ => {
                *out = ImuSample { t, ..*a };
                return Some(a.t == t);
            }
        };
        let h_ns = b.t.ns_since(a.t) as f64;
        let w = t.ns_since(a.t) as f64 * inv.of(h_ns);
        // the body turns by φ = ω_z·h between the samples (mean z rate): seen from the body
        // at t, an outside vector sampled at a is rotated by −w·φ, one sampled at b by
        // +(1 − w)·φ
        let phi = 0.5 * (a.gyro_body_rad_s.z + b.gyro_body_rad_s.z) * (h_ns * 1e-9);
        *out = interp_rotated(a, b, t, w, phi);
        Some(true)
    }
}

/// [`crate::dsp::trig::sin_cos`] of two angles (fast turns, NaN).
#[cold]
fn sin_cos_large(x: F2) -> (F2, F2) {
    let (s0, c0) = crate::dsp::trig::sin_cos(x.lo());
    let (s1, c1) = crate::dsp::trig::sin_cos(x.hi());
    (F2::new(s0, s1), F2::new(c0, c1))
}

/// IMU2 at `t`, a fraction `w` (in `[0, 1)`) of the way from `a` to `b`, with `a`'s
/// horizontal components first rotated by `−w·φ` and `b`'s by `(1 − w)·φ` (about z,
/// [`crate::frames`] conventions). Two lanes: the gyro and the accelerometer (the very
/// operations of the scalar `interp_rotated_scalar` of the tests, lane by lane).
#[inline(always)]
fn interp_rotated(a: &ImuSample, b: &ImuSample, t: TimestampNs, w: f64, phi: f64) -> ImuSample {
    // lanes: the angles −w·φ and (1 − w)·φ
    let angles = F2::new(-w, 1.0 - w) * F2::splat(phi);
    // both angles are at most |φ| in magnitude (0 ≤ w < 1, rounding is monotonic)
    let small = phi.abs() < SMALL_ANGLE;
    let (s, c) = if small {
        sin_cos_small_lanes(angles)
    } else {
        sin_cos_large(angles)
    };
    let (sa, sb) = (F2::splat(s.lo()), F2::splat(s.hi()));
    let (ca, cb) = (F2::splat(c.lo()), F2::splat(c.hi()));
    // lanes: gyro, accelerometer
    let (ga, fa) = (&a.gyro_body_rad_s, &a.accel_body_m_s2);
    let (gb, fb) = (&b.gyro_body_rad_s, &b.accel_body_m_s2);
    let (ax_, ay_, az_) = (
        F2::new(ga.x, fa.x),
        F2::new(ga.y, fa.y),
        F2::new(ga.z, fa.z),
    );
    let (bx_, by_, bz_) = (
        F2::new(gb.x, fb.x),
        F2::new(gb.y, fb.y),
        F2::new(gb.z, fb.z),
    );
    let ax = ca * ax_ - sa * ay_;
    let ay = sa * ax_ + ca * ay_;
    let bx = cb * bx_ - sb * by_;
    let by = sb * bx_ + cb * by_;
    let w = F2::splat(w);
    let x = ax + (bx - ax) * w;
    let y = ay + (by - ay) * w;
    let z = az_ + (bz_ - az_) * w;
    ImuSample {
        t,
        gyro_body_rad_s: nalgebra::Vector3::new(x.lo(), y.lo(), z.lo()),
        accel_body_m_s2: nalgebra::Vector3::new(x.hi(), y.hi(), z.hi()),
    }
}

/// [`interp_rotated`] given the sines and cosines of the two angles, one vector at a time
/// (the tests' reference).
#[cfg(test)]
fn interp_rotated_scalar(
    a: &ImuSample,
    b: &ImuSample,
    t: TimestampNs,
    w: f64,
    [sa, sb]: [f64; 2],
    [ca, cb]: [f64; 2],
) -> ImuSample {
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
    ImuSample {
        t,
        gyro_body_rad_s: lerp_rot(&a.gyro_body_rad_s, &b.gyro_body_rad_s),
        accel_body_m_s2: lerp_rot(&a.accel_body_m_s2, &b.accel_body_m_s2),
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

    #[test]
    fn out_of_order_is_dropped() {
        let mut a = TimeAligner::new(4, 0);
        a.push_imu(ImuId::Imu1, imu(10, 0.0));
        a.push_imu(ImuId::Imu1, imu(5, 0.0));
        assert_eq!(a.stats().out_of_order, 1);
    }

    /// The small-angle kernel gives `trig::sin_cos`'s very bits below the bound, and so the
    /// interpolation is the one with `trig::sin_cos`.
    #[test]
    fn small_angle_kernel_matches_trig_bitwise() {
        let mut x = 0.271_828_183_f64;
        let mut next = move || {
            x = (x * 7919.0 + 0.618_033_988_7).fract();
            x
        };
        for k in 0..100_000 {
            let u = next();
            let scale = [SMALL_ANGLE, 0.3, 1e-3, 1e-9][k % 4];
            let a = [(u - 0.5) * 2.0 * scale, (0.5 - u) * 1.3 * scale];
            let (s, c) = sin_cos_small2(a);
            for i in 0..2 {
                let (s0, c0) = crate::dsp::trig::sin_cos(a[i]);
                let want = (s0.to_bits(), c0.to_bits());
                assert_eq!((s[i].to_bits(), c[i].to_bits()), want);
            }
        }
        for a in [0.0, -0.0, SMALL_ANGLE, -SMALL_ANGLE, f64::MIN_POSITIVE] {
            let (s, c) = sin_cos_small2([a, a]);
            let (s0, c0) = crate::dsp::trig::sin_cos(a);
            assert_eq!(
                (s[0].to_bits(), c[1].to_bits()),
                (s0.to_bits(), c0.to_bits())
            );
        }
        for k in 0..20_000 {
            let mut v = || Vector3::new(next() - 0.5, 20.0 * (next() - 0.5), 9.8 * next());
            let (a, b) = (
                ImuSample {
                    t: TimestampNs(0),
                    gyro_body_rad_s: v(),
                    accel_body_m_s2: v(),
                },
                ImuSample {
                    t: TimestampNs(10),
                    gyro_body_rad_s: v(),
                    accel_body_m_s2: v(),
                },
            );
            let w = [next(), 0.0, 0.5][k % 3];
            let phi = (next() - 0.5) * 2.0 * SMALL_ANGLE;
            let angles = [-w * phi, (1.0 - w) * phi];
            let s2 = interp_rotated(&a, &b, TimestampNs(3), w, phi);
            let s = angles.map(|x| crate::dsp::trig::sin_cos(x).0);
            let c = angles.map(|x| crate::dsp::trig::sin_cos(x).1);
            let s1 = interp_rotated_scalar(&a, &b, TimestampNs(3), w, s, c);
            let bits =
                |i: &ImuSample| [i.gyro_body_rad_s, i.accel_body_m_s2].map(|v| v.map(f64::to_bits));
            assert_eq!(bits(&s1), bits(&s2));
            assert_eq!(s2.t, TimestampNs(3));
        }
    }

    /// A plain reference aligner (no gates, scalar rotation): the epochs the aligner must
    /// reproduce bit for bit.
    mod reference {
        use super::super::{AlignStats, AlignedEpoch};
        use crate::dsp::ring::Ring;
        use crate::dsp::Recip;
        use crate::sample::{EncoderSample, ImuId, ImuSample, PlatformSample};
        use crate::time::TimestampNs;

        #[derive(Clone, Copy, Debug)]
        struct Scalar2 {
            t: TimestampNs,
            v: [f64; 2],
            cmd: [f64; 2],
        }

        pub struct OldAligner {
            imu1: Ring<ImuSample>,
            imu2: Ring<ImuSample>,
            platforms: Ring<Scalar2>,
            encoder: Ring<Scalar2>,
            max_wait_ns: i64,
            pub stats: AlignStats,
            last_t: [Option<TimestampNs>; 4],
            first_imu1: Option<TimestampNs>,
            platform_min_interval_ns: i64,
            inv_interval: [Recip; 3],
        }

        fn lerp(a: f64, b: f64, w: f64) -> f64 {
            a + (b - a) * w
        }

        impl OldAligner {
            pub fn new(capacity: usize, max_wait_ns: i64) -> Self {
                let imu = ImuSample {
                    t: TimestampNs(0),
                    gyro_body_rad_s: nalgebra::Vector3::zeros(),
                    accel_body_m_s2: nalgebra::Vector3::zeros(),
                };
                let scalar = Scalar2 {
                    t: TimestampNs(0),
                    v: [0.0; 2],
                    cmd: [0.0; 2],
                };
                Self {
                    imu1: Ring::new(capacity, imu),
                    imu2: Ring::new(capacity, imu),
                    platforms: Ring::new(capacity, scalar),
                    encoder: Ring::new(capacity, scalar),
                    max_wait_ns,
                    stats: AlignStats::default(),
                    last_t: [None; 4],
                    first_imu1: None,
                    platform_min_interval_ns: i64::MAX,
                    inv_interval: [Recip::new(); 3],
                }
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

            pub fn push_platforms(&mut self, s: PlatformSample) {
                let last = self.last_t[2];
                if !self.accept(2, s.t) {
                    return;
                }
                if let Some(l) = last {
                    let d = s.t.ns_since(l);
                    if self.platform_min_interval_ns < i64::MAX / 3
                        && d > 3 * self.platform_min_interval_ns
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

            fn stream_ready(&self, stream: usize, t: TimestampNs, newest: TimestampNs) -> bool {
                match self.last_t[stream] {
                    None => self
                        .first_imu1
                        .is_some_and(|f| newest.ns_since(f) > self.max_wait_ns),
                    Some(last) => last >= t || newest.ns_since(t) > self.max_wait_ns,
                }
            }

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
                let steps =
                    Self::bracket_scalar(&mut self.platforms, t, r_plat).map(|(v, cmd, interp)| {
                        held |= !interp;
                        steps_held = !interp;
                        (v, cmd)
                    });
                let mut encoder_held = false;
                let encoder =
                    Self::bracket_scalar(&mut self.encoder, t, r_enc).map(|(v, _, interp)| {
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
                        let phi = 0.5 * (a.gyro_body_rad_s.z + b.gyro_body_rad_s.z) * (h_ns * 1e-9);
                        let (sa, ca) = crate::dsp::trig::sin_cos(-w * phi);
                        let (sb, cb) = crate::dsp::trig::sin_cos((1.0 - w) * phi);
                        let lerp_rot =
                            |va: &nalgebra::Vector3<f64>, vb: &nalgebra::Vector3<f64>| {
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
    }

    /// Randomised streams (jittered rates, late and missing streams, gaps, repeated and
    /// backwards timestamps, overflows, fast turns beyond the small-angle bound, flushes):
    /// every epoch and every counter equals the reference aligner's, bit for bit. And
    /// after every drain, what a push reports (`push_*_ready`, as the live pipeline uses
    /// them) is whether the aligner is then ready.
    #[test]
    fn matches_the_reference_aligner_bitwise() {
        let mut x = 0x9e37_79b9_7f4a_7c15_u64;
        let mut rnd = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut epochs = 0;
        for case in 0..60 {
            let cap = [4, 6, 16, 64][case % 4];
            let wait = [0, 5_000_000, 25_000_000, 200_000_000][(case / 4) % 4];
            let mut new = TimeAligner::new(cap, wait);
            let mut old = reference::OldAligner::new(cap, wait);
            // per stream: period (ns), start offset, presence
            let present = [true, case % 5 != 1, case % 7 != 2, case % 3 != 0];
            let period: Vec<u64> = (0..4)
                .map(|s| {
                    if s == 0 {
                        10_000_000
                    } else {
                        [10_000_000, 7_000_000, 20_000_000][(case + s) % 3]
                    }
                })
                .collect();
            let mut next = [0u64; 4];
            // some cases put the other streams exactly 1 ns before, at and after IMU1
            let lockstep = case % 6 == 5;
            for (s, n) in next.iter_mut().enumerate() {
                *n = 1_000_000_000 + (rnd() * 30_000_000.0) as u64;
                if lockstep {
                    // IMU1 at +1; IMU2 at +1, platforms at +2, the encoder at +0
                    *n = 1_000_000_000 + if s == 0 { 1 } else { s as u64 % 3 };
                }
            }
            let rate = if case % 2 == 0 { 25.0 } else { 120.0 }; // |ω·h| beyond 0.78 when 120
            let mut step = 0i64;
            for _ in 0..400 {
                // the stream with the earliest next sample, delivered with some disorder
                let s = (0..4)
                    .filter(|&s| present[s])
                    .min_by_key(|&s| next[s])
                    .unwrap_or(0);
                let mut t = next[s];
                let jitter = rnd();
                next[s] += if lockstep {
                    10_000_000
                } else {
                    period[s] + (jitter * 2e5) as u64
                };
                if rnd() < 0.03 {
                    next[s] += 80_000_000; // a gap
                }
                if rnd() < 0.03 {
                    t -= period[s] + 1; // backwards (repeated IMU samples below)
                }
                let ts = TimestampNs(t);
                // drained: nothing ready before the push
                assert!(!new.ready(false));
                let pushed_ready = match s {
                    0 | 1 => {
                        let th = t as f64 * 1e-9;
                        let w = if s == 1 {
                            rate * (1.0 + 0.1 * (th * 3.0).sin())
                        } else {
                            0.1
                        };
                        let smp = ImuSample {
                            t: ts,
                            gyro_body_rad_s: Vector3::new(rnd() - 0.5, rnd() - 0.5, w),
                            accel_body_m_s2: Vector3::new(
                                (w * th).cos() * 0.3 + rnd() * 1e-3,
                                -(w * th).sin() * 0.3,
                                9.8 + rnd() * 1e-2,
                            ),
                        };
                        let id = if s == 0 { ImuId::Imu1 } else { ImuId::Imu2 };
                        let r = new.push_imu_ready(id, &smp);
                        old.push_imu(id, smp);
                        assert_eq!(r, new.ready(false), "case {case}");
                        if rnd() < 0.02 {
                            new.push_imu(id, smp);
                            old.push_imu(id, smp);
                        }
                        r
                    }
                    2 => {
                        step += 37;
                        let p = PlatformSample {
                            t: ts,
                            commanded_rate_rad_s: [rnd(), -rnd()],
                            steps: [step, -2 * step],
                        };
                        old.push_platforms(p);
                        new.push_platforms_ready(&p)
                    }
                    _ => {
                        let e = EncoderSample {
                            t: ts,
                            count: (t / 1_000_000) as i64 % 1000,
                        };
                        old.push_encoder(e);
                        new.push_encoder_ready(&e)
                    }
                };
                assert_eq!(pushed_ready, new.ready(false), "case {case}");
                let flush = rnd() < 0.01;
                loop {
                    let ready = new.ready(flush);
                    let (a, b) = (new.pop(flush), old.pop(flush));
                    assert_eq!(ready, a.is_some());
                    assert_eq!(a, b, "case {case}");
                    if let (Some(a), Some(b)) = (a, b) {
                        let bits = |e: &AlignedEpoch| {
                            let i = &e.imu[1];
                            [i.gyro_body_rad_s, i.accel_body_m_s2].map(|v| v.map(f64::to_bits))
                        };
                        assert_eq!(bits(&a), bits(&b));
                        epochs += 1;
                    } else {
                        break;
                    }
                }
                assert_eq!(new.stats(), old.stats, "case {case}");
            }
            while let Some(a) = new.pop(true) {
                assert_eq!(Some(a), old.pop(true));
            }
            assert_eq!(old.pop(true), None);
            assert_eq!(new.stats(), old.stats);
        }
        assert!(epochs > 5_000, "{epochs}");
    }
}
