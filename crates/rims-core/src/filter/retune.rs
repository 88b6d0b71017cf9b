//! The retunable rotation filter bank: Butterworth band stops that follow the rotation
//! frequency `f_rot = |ω_rot| / 2π` (paper eq. 3, conventions in [`crate::frames`]), retuned
//! as often as every sample without transients.
//!
//! # Topology
//!
//! Every second-order section is a TPT state-variable filter (Zavalishin, *The Art of VA
//! Filter Design*; Simper, *SvfLinearTrapOptimised2*): two trapezoidal integrators whose gain
//! `g = tan(π f/fs)` is the only thing retuning changes. Each section is scaled to unity DC
//! gain (the band stop's zeros sit exactly on the centre, its poles at `α_i·f`; the gains of
//! all sections multiply to one), and its output is formed so that a constant input leaves
//! the integrator states exactly at `(0, x)`. Consequences:
//!
//! * a constant input passes **bit-exactly** whatever the coefficients do, retuned or not;
//! * the integrator states are physical quantities (band and low outputs), so when `g` moves
//!   nothing is mis-stated; in continuous time the section is `dx/dt = ω(t)·(A x + B u)`, a
//!   filter that is time-invariant in the **rotation phase** `φ = ∫ω dt`. A disturbance locked
//!   to the platform angle (a body-frame bias rotated into the trolley frame) therefore stays
//!   in the notch while the rate changes, instead of ringing as it would through a DF2T whose
//!   coefficients jump.
//!
//! # Band placement
//!
//! Edges are given relative to `f_rot` and are applied in the prewarped domain, symmetric
//! about the centre: with `W = tan(π f_rot/fs)` and relative edges `[r_lo, r_hi]`,
//! `tan(π f_edge/fs) = W · r / √(r_lo·r_hi)`. The notch centre (the geometric centre in the
//! prewarped domain, where scipy puts it) is then exactly `f_rot`, and the filter equals
//! `scipy.signal.butter(order, [f_lo, f_hi], 'bandstop', fs=fs)` for those prewarped edges
//! ([`RotationFilter::equivalent_designs`]). The optional second band does the same about
//! `2·f_rot` (`tan` of the double angle, no second `tan`), the optional lowpass puts its
//! cutoff at `ratio·W` in the same domain.
//!
//! # Cost
//!
//! A retune evaluates one `tan` (a rational approximation accurate to about one ulp on the
//! range in use, [`tan_pade`]) and one division per four sections (their `1/(1 + g·(g + k))`
//! from one reciprocal and prefix products); then each sample of each channel costs seven
//! floating-point operations per section, five of them multiply-adds. State is laid out in
//! groups of [`LANES`] channels, `[section][lane]`, so the inner loop runs across channels on
//! fixed-width arrays, compiled for AVX-512 or AVX2 (with FMA) when the CPU has them and
//! [`crate::dsp::SimdMode`] allows them (chosen once, when the filter is built); one retune
//! is shared by every channel.
//!
//! # Rounding: what is bit-identical with what
//!
//! The multiply-adds are fused (one rounding, [`f64::mul_add`]) wherever the code is
//! compiled for hardware FMA: the AVX2 and AVX-512 copies, and the portable copy on aarch64
//! (or an x86-64 build with `target-feature=+fma`). The portable copy of an x86-64 baseline
//! build, which runs on CPUs without AVX2 and FMA and under `RIMS_SIMD=portable`, multiplies
//! and adds separately (two roundings): a fused multiply-add there would be a call to the C
//! library's software `fma`, many times slower. So:
//!
//! * every path of one process gives the same bits: frame by frame, blocks, retuned blocks,
//!   the live four-channel calls (one choice per filter, made at construction);
//! * the AVX2, AVX-512 and aarch64 kernels give the same bits as each other;
//! * the unfused portable kernels differ from them in the last bits (about 1e-15 relative
//!   per section).
//!
//! Blocks of frames go through chunked kernels that keep the state in registers and compute
//! the retuned coefficients of many frames at once, vectorised across frames ([`RotationFilter::process_block_retuned`]). Numbers:
//! `benches/filter_loop.rs`.

mod block;

use self::block::{
    double_angle, one_pole_gain, one_pole_step, recip, section_denominator, section_finish,
    section_step, Recip, MIN_BLOCK_FRAMES, PASS,
};
use super::design::{buttap, butter_sos, FilterKind, Sos, MAX_ORDER};
use super::FilterError;
use crate::dsp::lanes::{MulAdd, Portable, PORTABLE_FUSED};
use nalgebra::Complex;
use std::f64::consts::PI;

/// A band stop relative to a base frequency: prototype order and relative edges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeBand {
    /// Prototype order 1..=8 (total order `2·order`, `order` sections).
    pub order: usize,
    /// Relative edges `[low, high]`, `0 < low < 1 < high` not required but `low < high`; the
    /// centre is placed on the base frequency (see the module docs).
    pub edges: [f64; 2],
}

/// A Butterworth lowpass whose cutoff is `ratio · f_rot` (prewarped domain).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeLowpass {
    /// Order 1..=8.
    pub order: usize,
    /// Cutoff relative to `f_rot` (for "below f_rot", e.g. 0.5).
    pub ratio: f64,
}

/// What the rotation filter removes, all relative to `f_rot`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotationFilterSpec {
    /// Band stop about `f_rot` (e.g. order 4, edges `[0.8, 1.25]`).
    pub band: RelativeBand,
    /// Optional band stop about `2·f_rot` (edges relative to `2·f_rot`).
    pub second_harmonic: Option<RelativeBand>,
    /// Optional lowpass below `f_rot`.
    pub lowpass: Option<RelativeLowpass>,
    /// Rates below this are clamped up to it (a stopped platform gives `f_rot = 0`, where a
    /// band stop degenerates). Default 0.05 Hz.
    pub min_f_rot_hz: f64,
}

impl RotationFilterSpec {
    /// A single band stop of prototype `order` with relative `edges` about `f_rot`.
    pub fn bandstop(order: usize, edges: [f64; 2]) -> Self {
        Self {
            band: RelativeBand { order, edges },
            second_harmonic: None,
            lowpass: None,
            min_f_rot_hz: 0.05,
        }
    }

    /// Add a band stop about `2·f_rot`.
    pub fn with_second_harmonic(mut self, order: usize, edges: [f64; 2]) -> Self {
        self.second_harmonic = Some(RelativeBand { order, edges });
        self
    }

    /// Add a lowpass with cutoff `ratio·f_rot`.
    pub fn with_lowpass(mut self, order: usize, ratio: f64) -> Self {
        self.lowpass = Some(RelativeLowpass { order, ratio });
        self
    }

    fn validate(&self) -> Result<(), FilterError> {
        let check_band = |b: &RelativeBand| -> Result<(), FilterError> {
            if b.order == 0 || b.order > MAX_ORDER {
                return Err(FilterError::Order { order: b.order });
            }
            let [lo, hi] = b.edges;
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0) {
                return Err(FilterError::RelativeEdge { value: lo.min(hi) });
            }
            if lo >= hi {
                return Err(FilterError::BandOrder {
                    low_hz: lo,
                    high_hz: hi,
                });
            }
            Ok(())
        };
        check_band(&self.band)?;
        if let Some(b) = &self.second_harmonic {
            check_band(b)?;
        }
        if let Some(l) = &self.lowpass {
            if l.order == 0 || l.order > MAX_ORDER {
                return Err(FilterError::Order { order: l.order });
            }
            if !(l.ratio.is_finite() && l.ratio > 0.0) {
                return Err(FilterError::RelativeEdge { value: l.ratio });
            }
        }
        if !(self.min_f_rot_hz.is_finite() && self.min_f_rot_hz > 0.0) {
            return Err(FilterError::Rate {
                f_rot_hz: self.min_f_rot_hz,
            });
        }
        Ok(())
    }
}

/// Which prewarped base frequency a section scales.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Base {
    Rot,
    Harmonic,
}

/// Constants of one state-variable section, normalised to its base frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Proto {
    base: Base,
    /// Section cutoff relative to the base, prewarped domain.
    alpha: f64,
    /// Damping `1/Q`.
    k: f64,
    /// Gain of the highpass output in the mix (`α²` for a unity-DC band-stop section, 0 for a
    /// lowpass section).
    m0: f64,
}

/// A one-pole TPT lowpass (odd lowpass orders).
#[derive(Clone, Copy, Debug, PartialEq)]
struct OnePole {
    alpha: f64,
}

/// Coefficients of a retunable rotation filter, shared by all channels ([`BankState`]).
///
/// Retuning ([`RotationFilter::retune`]) rewrites them in place and never allocates.
#[derive(Clone, Debug)]
pub struct RotationFilter {
    spec: RotationFilterSpec,
    fs_hz: f64,
    /// `π / fs`: the prewarping angle per Hz.
    pi_over_fs: f64,
    f_rot_hz: f64,
    max_f_rot_hz: f64,
    /// How retuning computes the sections' `a1` (decided once, for every path).
    recip: Recip,
    /// What [`RotationFilter::retune_process4`] runs: `S` for the kernel specialised to
    /// `S ≤ PASS` sections and no one-pole, 0 for the general code (decided once).
    live4_sections: usize,
    /// The rate given to [`RotationFilter::retune_live4`] when the general code runs (it
    /// retunes in [`RotationFilter::process_live4`]).
    live4_f_rot_hz: f64,
    /// The AVX2 + FMA kernels run (CPU and [`crate::dsp::SimdMode`] checked once, at
    /// construction).
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
    /// The AVX-512F + FMA kernels run (checked once, at construction).
    #[cfg(target_arch = "x86_64")]
    avx512: bool,
    /// Number of second-order sections: the first `n_sec` entries of the arrays below.
    n_sec: usize,
    // Section constants and per-section coefficients, struct of fixed-size arrays: no
    // indirection, and no bounds check where the index is known at compile time.
    protos: [Proto; MAX_SECTIONS],
    a1: [f64; MAX_SECTIONS],
    a2: [f64; MAX_SECTIONS],
    d: [f64; MAX_SECTIONS],
    c: [f64; MAX_SECTIONS],
    m0: [f64; MAX_SECTIONS],
    one_poles: Vec<OnePole>,
    // One-pole coefficients G = g/(1+g).
    op_g: Vec<f64>,
}

/// Most second-order sections of one filter: two band stops and a lowpass, each of
/// [`MAX_ORDER`].
const MAX_SECTIONS: usize = 2 * MAX_ORDER + MAX_ORDER / 2;

/// Placeholder for the unused entries of [`RotationFilter`]'s section arrays.
const NO_PROTO: Proto = Proto {
    base: Base::Rot,
    alpha: 0.0,
    k: 0.0,
    m0: 0.0,
};

/// Channels are processed in groups of up to [`LANES`]; each group's state is padded to
/// `LANES` values so the arithmetic runs on fixed-width arrays the compiler turns into SIMD.
pub const LANES: usize = 8;

/// Per-channel state of a [`RotationFilter`] bank: for each group of up to [`LANES`]
/// channels, `[section][lane]` (padded lanes stay zero).
#[derive(Clone, Debug, PartialEq)]
pub struct BankState {
    n_channels: usize,
    n_sections: usize,
    n_one_poles: usize,
    s1: Vec<f64>,
    s2: Vec<f64>,
    p: Vec<f64>,
}

impl BankState {
    /// Number of channels.
    pub fn n_channels(&self) -> usize {
        self.n_channels
    }

    /// Reset every channel to rest at the constant values in `frame` (one per channel): the
    /// state a filter reaches after a long constant input, like `sosfilt_zi(sos) * x0`. The
    /// first output then equals the first input. Independent of the current tuning.
    ///
    /// # Panics
    /// If `frame.len()` differs from [`BankState::n_channels`].
    pub fn init_steady(&mut self, frame: &[f64]) {
        assert_eq!(frame.len(), self.n_channels, "one value per channel");
        self.reset();
        for (g, chunk) in frame.chunks(LANES).enumerate() {
            for i in 0..self.n_sections {
                let o = (g * self.n_sections + i) * LANES;
                self.s2[o..o + chunk.len()].copy_from_slice(chunk);
            }
            for i in 0..self.n_one_poles {
                let o = (g * self.n_one_poles + i) * LANES;
                self.p[o..o + chunk.len()].copy_from_slice(chunk);
            }
        }
    }

    /// The integrator states of the first `S` sections of the first channel group.
    ///
    /// # Panics
    /// If the state has fewer than `S` sections.
    #[inline(always)]
    fn sections_mut<const S: usize>(&mut self) -> (&mut [[f64; LANES]; S], &mut [[f64; LANES]; S]) {
        let s1 = self.s1.as_chunks_mut::<LANES>().0.first_chunk_mut::<S>();
        let s2 = self.s2.as_chunks_mut::<LANES>().0.first_chunk_mut::<S>();
        (s1.expect("S sections"), s2.expect("S sections"))
    }

    /// Reset every channel to zero.
    pub fn reset(&mut self) {
        self.s1.iter_mut().for_each(|s| *s = 0.0);
        self.s2.iter_mut().for_each(|s| *s = 0.0);
        self.p.iter_mut().for_each(|s| *s = 0.0);
    }
}

/// Poles of the analog Butterworth band stop with centre 1 and bandwidth `bw`, grouped into
/// quadratic factors `s² + k·α·s + α²`, returned as `(α, k)`.
fn bandstop_quadratics(order: usize, bw: f64) -> Vec<(f64, f64)> {
    let proto = buttap(order);
    let half = Complex::new(bw / 2.0, 0.0);
    let one = Complex::new(1.0, 0.0);
    let mut out = Vec::with_capacity(order);
    let mut reals = Vec::new();
    for p in &proto.poles {
        let hp = half / *p;
        let r = (hp * hp - one).sqrt();
        for q in [hp + r, hp - r] {
            if q.im.abs() <= 1e-12 * q.norm() {
                reals.push(q.re);
            } else if q.im > 0.0 {
                // With its conjugate: s² − 2Re(q)s + |q|².
                let a = q.norm();
                out.push((a, -2.0 * q.re / a));
            }
        }
    }
    reals.sort_by(f64::total_cmp);
    for pair in reals.chunks(2) {
        // Two real poles (odd order, very wide band): (s − q1)(s − q2).
        let (q1, q2) = (pair[0], pair[pair.len() - 1]);
        let a = (q1 * q2).sqrt();
        out.push((a, -(q1 + q2) / a));
    }
    out
}

/// Butterworth lowpass prototype: quadratic factors `(α=1, k)` and the number of real poles.
fn lowpass_quadratics(order: usize) -> (Vec<f64>, bool) {
    let ks = (0..order / 2)
        .map(|i| {
            let theta = PI * (2 * i + 1) as f64 / (2.0 * order as f64);
            2.0 * theta.sin()
        })
        .collect();
    (ks, order % 2 == 1)
}

impl RotationFilter {
    /// Build the filter for sample rate `fs_hz`, tuned to `f_rot_hz` (allocates; do it once).
    pub fn new(spec: &RotationFilterSpec, fs_hz: f64, f_rot_hz: f64) -> Result<Self, FilterError> {
        spec.validate()?;
        if !(fs_hz.is_finite() && fs_hz > 0.0) {
            return Err(FilterError::SampleRate { fs_hz });
        }
        let max_f_rot_hz = if spec.second_harmonic.is_some() {
            0.24 * fs_hz
        } else {
            0.45 * fs_hz
        };
        if spec.min_f_rot_hz >= max_f_rot_hz {
            return Err(FilterError::Rate {
                f_rot_hz: spec.min_f_rot_hz,
            });
        }
        let mut protos = Vec::new();
        let mut add_band = |b: &RelativeBand, base: Base| {
            let c = 1.0 / (b.edges[0] * b.edges[1]).sqrt();
            let bw = (b.edges[1] - b.edges[0]) * c;
            for (alpha, k) in bandstop_quadratics(b.order, bw) {
                protos.push(Proto {
                    base,
                    alpha,
                    k,
                    m0: alpha * alpha,
                });
            }
        };
        add_band(&spec.band, Base::Rot);
        if let Some(b) = &spec.second_harmonic {
            add_band(b, Base::Harmonic);
        }
        let mut one_poles = Vec::new();
        if let Some(l) = &spec.lowpass {
            let (ks, odd) = lowpass_quadratics(l.order);
            for k in ks {
                protos.push(Proto {
                    base: Base::Rot,
                    alpha: l.ratio,
                    k,
                    m0: 0.0,
                });
            }
            if odd {
                one_poles.push(OnePole { alpha: l.ratio });
            }
        }
        let n_sec = protos.len();
        debug_assert!(n_sec <= MAX_SECTIONS);
        let mut f = Self {
            spec: *spec,
            fs_hz,
            pi_over_fs: PI / fs_hz,
            f_rot_hz: f64::NAN,
            max_f_rot_hz,
            recip: Recip::Each,
            live4_sections: if one_poles.is_empty() && n_sec <= PASS {
                n_sec
            } else {
                0
            },
            live4_f_rot_hz: f64::NAN,
            #[cfg(target_arch = "x86_64")]
            avx2: crate::dsp::lanes::has_avx2_fma(),
            #[cfg(target_arch = "x86_64")]
            avx512: crate::dsp::lanes::has_avx512f_fma(),
            n_sec,
            protos: [NO_PROTO; MAX_SECTIONS],
            a1: [0.0; MAX_SECTIONS],
            a2: [0.0; MAX_SECTIONS],
            d: [0.0; MAX_SECTIONS],
            c: [0.0; MAX_SECTIONS],
            m0: [0.0; MAX_SECTIONS],
            op_g: vec![0.0; one_poles.len()],
            one_poles,
        };
        f.protos[..n_sec].copy_from_slice(&protos);
        for (m0, p) in f.m0.iter_mut().zip(&protos) {
            *m0 = p.m0;
        }
        f.recip = f.choose_recip();
        if !f_rot_hz.is_finite() {
            return Err(FilterError::Rate { f_rot_hz });
        }
        f.retune(f_rot_hz);
        Ok(f)
    }

    /// The specification.
    pub fn spec(&self) -> &RotationFilterSpec {
        &self.spec
    }

    /// Sample rate in Hz.
    pub fn fs_hz(&self) -> f64 {
        self.fs_hz
    }

    /// The rotation frequency the coefficients are tuned to (after clamping).
    pub fn f_rot_hz(&self) -> f64 {
        self.f_rot_hz
    }

    /// Number of second-order sections per channel.
    pub fn n_sections(&self) -> usize {
        self.n_sec + self.one_poles.len()
    }

    /// The constants of the filter's sections.
    #[inline(always)]
    fn protos(&self) -> &[Proto] {
        &self.protos[..self.n_sec]
    }

    /// A zeroed state for `n_channels` channels (allocates; do it once).
    pub fn new_state(&self, n_channels: usize) -> BankState {
        let groups = n_channels.div_ceil(LANES);
        BankState {
            n_channels,
            n_sections: self.n_sec,
            n_one_poles: self.one_poles.len(),
            s1: vec![0.0; groups * self.n_sec * LANES],
            s2: vec![0.0; groups * self.n_sec * LANES],
            p: vec![0.0; groups * self.one_poles.len() * LANES],
        }
    }

    /// Retune to the rotation frequency `f_rot_hz`. Values below the spec's `min_f_rot_hz`
    /// are raised to it, values above `0.45·fs` (`0.24·fs` with a second-harmonic band) are
    /// lowered to that; a non-finite value keeps the current tuning. Never allocates.
    #[inline(always)]
    pub fn retune(&mut self, f_rot_hz: f64) {
        if !f_rot_hz.is_finite() {
            return;
        }
        let f = self.clamp_rate(f_rot_hz);
        self.f_rot_hz = f;
        let w = tan_pade(f * self.pi_over_fs);
        let w2 = double_angle(w);
        let ns = self.n_sec;
        let mut s0 = 0;
        while s0 < ns {
            match ns - s0 {
                1 => self.retune_pass::<1>(s0, w, w2),
                2 => self.retune_pass::<2>(s0, w, w2),
                3 => self.retune_pass::<3>(s0, w, w2),
                _ => self.retune_pass::<PASS>(s0, w, w2),
            }
            s0 += PASS;
        }
        for (op, gg) in self.one_poles.iter().zip(self.op_g.iter_mut()) {
            *gg = one_pole_gain(op.alpha * w);
        }
    }

    /// `f_rot_hz` clamped to the tuning range, as `f64::clamp` does but without its check
    /// that the range is not empty ([`RotationFilter::new`] made sure of that).
    #[inline(always)]
    fn clamp_rate(&self, f_rot_hz: f64) -> f64 {
        let f = if f_rot_hz < self.spec.min_f_rot_hz {
            self.spec.min_f_rot_hz
        } else {
            f_rot_hz
        };
        if f > self.max_f_rot_hz {
            self.max_f_rot_hz
        } else {
            f
        }
    }

    /// Coefficients of sections `s0..s0 + S` (one pass of the block kernels) from the
    /// prewarped bases `w` (fundamental) and `w2` (second harmonic).
    #[inline(always)]
    fn retune_pass<const S: usize>(&mut self, s0: usize, w: f64, w2: f64) {
        let (mut g, mut gk, mut den) = ([0.0; S], [0.0; S], [0.0; S]);
        for s in 0..S {
            let p = &self.protos[s0 + s];
            let base = match p.base {
                Base::Rot => w,
                Base::Harmonic => w2,
            };
            g[s] = p.alpha * base;
            (gk[s], den[s]) = section_denominator(g[s], p.k);
        }
        let a1 = recip(&den, self.recip);
        for s in 0..S {
            let i = s0 + s;
            let (a2, d, c) = section_finish(g[s], gk[s], self.protos[i].m0, a1[s]);
            self.a1[i] = a1[s];
            self.a2[i] = a2;
            self.d[i] = d;
            self.c[i] = c;
        }
    }

    /// One division per pass for the sections' `a1` when the product of a pass's
    /// denominators `1 + g·(g + k)` stays far from overflow over the whole tuning range
    /// (always, for sensible specs); one per section otherwise.
    fn choose_recip(&self) -> Recip {
        let w_max = (self.max_f_rot_hz * self.pi_over_fs).tan();
        let w2_max = double_angle(w_max);
        let safe = self.protos().chunks(PASS).all(|pass| {
            let bound: f64 = pass
                .iter()
                .map(|p| {
                    let base = match p.base {
                        Base::Rot => w_max,
                        Base::Harmonic => w2_max,
                    };
                    section_denominator(p.alpha * base, p.k).1
                })
                .product();
            bound.is_finite() && bound < 1e200
        });
        if safe {
            Recip::Batched
        } else {
            Recip::Each
        }
    }

    /// Retune from the measured platform rate `ω_rot` in rad/s: `f_rot = |ω_rot| / 2π`.
    #[inline]
    pub fn retune_from_rate(&mut self, omega_rot_rad_s: f64) {
        self.retune(omega_rot_rad_s.abs() / (2.0 * PI));
    }

    /// Filter one frame in place: one sample of every channel of `state`.
    ///
    /// # Panics
    /// If `frame.len()` differs from the state's channel count, or the state was made by a
    /// filter of another spec.
    #[inline]
    pub fn process(&self, state: &mut BankState, frame: &mut [f64]) {
        self.check(state, frame.len());
        self.frames_fixed(state, frame)
    }

    /// Filter a block of interleaved frames in place (`data.len()` a multiple of the channel
    /// count) with the current coefficients.
    ///
    /// # Panics
    /// If `data.len()` is not a multiple of the state's channel count.
    pub fn process_block(&self, state: &mut BankState, data: &mut [f64]) {
        let nch = state.n_channels;
        assert!(
            nch > 0 && data.chunks_exact(nch).remainder().is_empty(),
            "whole frames only"
        );
        self.check(state, nch);
        self.frames_fixed(state, data)
    }

    /// Filter a block of interleaved frames in place, retuning before each frame to the
    /// matching entry of `f_rot_hz` (one rate per frame).
    ///
    /// The result (data, state and final tuning) is bit-identical to calling
    /// [`RotationFilter::retune`] and [`RotationFilter::process`] frame by frame, but blocks of
    /// eight frames or more are several times faster: the coefficients of 128 frames at a time
    /// are computed together, vectorised across frames, and the state stays in registers.
    ///
    /// # Panics
    /// If `data.len() != f_rot_hz.len() · n_channels`.
    pub fn process_block_retuned(
        &mut self,
        state: &mut BankState,
        data: &mut [f64],
        f_rot_hz: &[f64],
    ) {
        let nch = state.n_channels;
        assert_eq!(data.len(), f_rot_hz.len() * nch, "one rate per frame");
        self.check(state, nch);
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx512 {
                // SAFETY: the CPU supports AVX-512F and FMA (`self.avx512` is set only then).
                #[allow(unsafe_code)]
                unsafe {
                    return simd::frames_retuned_avx512(self, state, data, f_rot_hz);
                }
            }
            if self.avx2 {
                // SAFETY: the CPU supports AVX2 and FMA (`self.avx2` is set only then).
                #[allow(unsafe_code)]
                unsafe {
                    return simd::frames_retuned_avx2(self, state, data, f_rot_hz);
                }
            }
        }
        self.frames_retuned_portable::<Portable>(state, data, f_rot_hz)
    }

    /// Retune to `f_rot_hz` (as [`RotationFilter::retune`]) and filter one frame of exactly
    /// four channels in place (as [`RotationFilter::process`]): the live pipeline's per-sample
    /// call (x and y of both IMUs). Bit-identical to `retune` then `process`, with the whole
    /// step in one call on the CPU's widest kernels and the four lanes held in registers.
    ///
    /// # Panics
    /// If the state does not have four channels, or was made by a filter of another spec.
    #[inline(always)]
    pub fn retune_process4(&mut self, f_rot_hz: f64, state: &mut BankState, frame: &mut [f64; 4]) {
        self.check(state, 4);
        // the usual specs: up to one pass of sections, no one-pole, unrolled with their count
        // known at compile time
        match self.live4_sections {
            1 => self.retune_process4_fixed::<1>(f_rot_hz, state, frame),
            2 => self.retune_process4_fixed::<2>(f_rot_hz, state, frame),
            3 => self.retune_process4_fixed::<3>(f_rot_hz, state, frame),
            4 => self.retune_process4_fixed::<4>(f_rot_hz, state, frame),
            _ => self.retune_process4_any(f_rot_hz, state, frame),
        }
    }

    /// [`RotationFilter::retune_process4`] in two calls, for a caller that knows the rate
    /// before the frame: retune now, so that the coefficients' divisions run while the caller
    /// computes the frame, then [`RotationFilter::process_live4`] filters it. Bit-identical to
    /// `retune_process4`. These are inlined into the caller and compiled for its target
    /// features (the live pipeline's AVX2 copy of its per-epoch work). Where the wide kernels
    /// run (an x86-64 CPU with AVX2 and FMA), call them from code compiled for FMA only:
    /// elsewhere each fused multiply-add is a call to the C library's `fma`.
    #[inline(always)]
    pub fn retune_live4(&mut self, f_rot_hz: f64) {
        match self.live4_sections {
            1 => self.retune_sections::<1>(f_rot_hz),
            2 => self.retune_sections::<2>(f_rot_hz),
            3 => self.retune_sections::<3>(f_rot_hz),
            4 => self.retune_sections::<4>(f_rot_hz),
            _ => self.live4_f_rot_hz = f_rot_hz,
        }
    }

    /// The second half of [`RotationFilter::retune_live4`]: filter one frame of exactly four
    /// channels in place.
    ///
    /// # Panics
    /// If the state does not have four channels, or was made by a filter of another spec.
    #[inline(always)]
    pub fn process_live4(&mut self, state: &mut BankState, frame: &mut [f64; 4]) {
        self.check(state, 4);
        match self.live4_sections {
            1 => self.process_live4_sections::<1>(state, frame),
            2 => self.process_live4_sections::<2>(state, frame),
            3 => self.process_live4_sections::<3>(state, frame),
            4 => self.process_live4_sections::<4>(state, frame),
            _ => self.retune_process4_any(self.live4_f_rot_hz, state, frame),
        }
    }

    /// Whether this filter's kernels fuse their multiply-adds (module docs: the wide kernels
    /// always do, the portable ones where the build's target has FMA).
    #[inline(always)]
    fn fused(&self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            PORTABLE_FUSED || self.avx2 || self.avx512
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            PORTABLE_FUSED
        }
    }

    /// [`RotationFilter::process_live4`] for `S ≤ PASS` sections: fused where the wide
    /// kernels run (the caller is then their copy of the live drain, compiled for FMA), as
    /// the portable kernels round elsewhere, so that it gives the bits of
    /// [`RotationFilter::process`].
    #[inline(always)]
    fn process_live4_sections<const S: usize>(
        &mut self,
        state: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        if self.fused() {
            self.process4_sections::<crate::dsp::lanes::Fused, S>(state, frame)
        } else {
            self.process4_sections::<Portable, S>(state, frame)
        }
    }

    /// [`RotationFilter::retune_process4`] for `S ≤ PASS` sections and no one-pole, on AVX2
    /// when the CPU has it.
    #[inline(always)]
    fn retune_process4_fixed<const S: usize>(
        &mut self,
        f_rot_hz: f64,
        state: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx2 {
                // SAFETY: the CPU supports AVX2 and FMA (`self.avx2` was set from that check).
                #[allow(unsafe_code)]
                unsafe {
                    return simd::retune_process4_sections_avx2::<S>(self, f_rot_hz, state, frame);
                }
            }
        }
        self.retune_process4_sections::<Portable, S>(f_rot_hz, state, frame)
    }

    /// [`RotationFilter::retune_process4`] for any spec.
    #[inline(never)]
    fn retune_process4_any(&mut self, f_rot_hz: f64, state: &mut BankState, frame: &mut [f64; 4]) {
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx2 {
                // SAFETY: the CPU supports AVX2 and FMA (`self.avx2` was set from that check).
                #[allow(unsafe_code)]
                unsafe {
                    return simd::retune_process4_avx2(self, f_rot_hz, state, frame);
                }
            }
        }
        self.retune_process4_portable::<Portable>(f_rot_hz, state, frame)
    }

    /// [`RotationFilter::retune_process4`] for any spec, portable code: `retune`, then the
    /// sections and one-poles on four lanes.
    #[inline(always)]
    fn retune_process4_portable<M: MulAdd>(
        &mut self,
        f_rot_hz: f64,
        state: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        self.retune(f_rot_hz);
        let mut x = *frame;
        let ns = self.n_sec;
        let coeffs = self.a1[..ns]
            .iter()
            .zip(&self.a2[..ns])
            .zip(&self.d[..ns])
            .zip(&self.m0[..ns])
            .zip(&self.c[..ns]);
        let states = state.s1[..ns * LANES]
            .chunks_exact_mut(LANES)
            .zip(state.s2[..ns * LANES].chunks_exact_mut(LANES));
        for (((((&a1, &a2), &d), &m0), &c), (s1, s2)) in coeffs.zip(states) {
            let t1: &mut [f64; 4] = (&mut s1[..4]).try_into().expect("four lanes");
            let t2: &mut [f64; 4] = (&mut s2[..4]).try_into().expect("four lanes");
            section_step::<M, 4>(&mut x, t1, t2, a1, a2, d, m0, c);
        }
        let np = self.one_poles.len();
        for (&gg, p) in self
            .op_g
            .iter()
            .zip(state.p[..np * LANES].chunks_exact_mut(LANES))
        {
            let t: &mut [f64; 4] = (&mut p[..4]).try_into().expect("four lanes");
            one_pole_step(&mut x, t, gg);
        }
        *frame = x;
    }

    /// [`RotationFilter::retune_process4`] for `S ≤ PASS` sections and no one-pole: the same
    /// operations as [`RotationFilter::retune`] (one pass of `S` sections) and
    /// [`RotationFilter::process`], with the section count known at compile time (fixed-size
    /// arrays throughout: no per-element bounds checks).
    #[inline(always)]
    fn retune_process4_sections<M: MulAdd, const S: usize>(
        &mut self,
        f_rot_hz: f64,
        state: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        self.retune_sections::<S>(f_rot_hz);
        self.process4_sections::<M, S>(state, frame);
    }

    /// The retune half of [`RotationFilter::retune_process4_sections`]: `retune` for one pass
    /// of `S` sections, the same operations in the same order (a non-finite rate keeps the
    /// tuning).
    #[inline(always)]
    fn retune_sections<const S: usize>(&mut self, f_rot_hz: f64) {
        if f_rot_hz.is_finite() {
            let f = self.clamp_rate(f_rot_hz);
            self.f_rot_hz = f;
            let w = tan_pade(f * self.pi_over_fs);
            let w2 = if self.spec.second_harmonic.is_some() {
                double_angle(w)
            } else {
                w
            };
            self.retune_pass::<S>(0, w, w2);
        }
    }

    /// The filtering half of [`RotationFilter::retune_process4_sections`]: one frame of four
    /// channels through `S` sections with the current coefficients.
    #[inline(always)]
    fn process4_sections<M: MulAdd, const S: usize>(
        &mut self,
        state: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        let m0: [f64; S] = *self.m0.first_chunk().expect("S ≤ MAX_SECTIONS");
        let a1: [f64; S] = *self.a1.first_chunk().expect("S ≤ MAX_SECTIONS");
        let a2: [f64; S] = *self.a2.first_chunk().expect("S ≤ MAX_SECTIONS");
        let d: [f64; S] = *self.d.first_chunk().expect("S ≤ MAX_SECTIONS");
        let c: [f64; S] = *self.c.first_chunk().expect("S ≤ MAX_SECTIONS");
        let (s1, s2) = state.sections_mut::<S>();
        let mut x = *frame;
        for s in 0..S {
            let t1 = s1[s].first_chunk_mut::<4>().expect("four lanes");
            let t2 = s2[s].first_chunk_mut::<4>().expect("four lanes");
            section_step::<M, 4>(&mut x, t1, t2, a1[s], a2[s], d[s], m0[s], c[s]);
        }
        *frame = x;
    }

    #[inline(always)]
    fn check(&self, state: &BankState, n: usize) {
        assert_eq!(n, state.n_channels, "one value per channel");
        assert!(
            state.n_sections == self.n_sec && state.n_one_poles == self.one_poles.len(),
            "state made for another filter"
        );
    }

    /// Frames with fixed coefficients, on the widest SIMD the CPU has (and
    /// [`crate::dsp::SimdMode`] allows). The wide paths perform the same IEEE operations
    /// (fused multiply-adds included) in the same order, so they are bit-identical to each
    /// other; the portable path rounds as [`Portable`] says (module docs).
    #[inline]
    fn frames_fixed(&self, state: &mut BankState, data: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx512 {
                // SAFETY: the CPU supports AVX-512F and FMA (`self.avx512` is set only then).
                #[allow(unsafe_code)]
                unsafe {
                    return simd::frames_fixed_avx512(self, state, data);
                }
            }
            if self.avx2 {
                // SAFETY: the CPU supports AVX2 and FMA (`self.avx2` is set only then).
                #[allow(unsafe_code)]
                unsafe {
                    return simd::frames_fixed_avx2(self, state, data);
                }
            }
        }
        self.frames_fixed_portable::<Portable>(state, data)
    }

    /// Frames with fixed coefficients, portable code: short blocks frame by frame, longer
    /// ones through the chunked kernel ([`block`]).
    #[inline(always)]
    fn frames_fixed_portable<M: MulAdd>(&self, state: &mut BankState, data: &mut [f64]) {
        let nch = state.n_channels.max(1);
        if data.len() >= MIN_BLOCK_FRAMES * nch {
            self.block_fixed::<M>(state, data);
        } else {
            self.frames_fixed_reference::<M>(state, data);
        }
    }

    /// Frames with fixed coefficients, one frame at a time (the reference for the block
    /// kernels).
    #[inline(always)]
    fn frames_fixed_reference<M: MulAdd>(&self, state: &mut BankState, data: &mut [f64]) {
        let nch = state.n_channels.max(1);
        for frame in data.chunks_exact_mut(nch) {
            self.frame_kernel::<M>(state, frame);
        }
    }

    /// Frames, retuning before each one, portable code: short blocks frame by frame, longer
    /// ones through the chunked kernel ([`block`]).
    #[inline(always)]
    fn frames_retuned_portable<M: MulAdd>(
        &mut self,
        state: &mut BankState,
        data: &mut [f64],
        rates: &[f64],
    ) {
        let nch = state.n_channels.max(1);
        if rates.len() >= MIN_BLOCK_FRAMES {
            self.block_retuned::<M>(state, data, rates);
        } else {
            for (frame, &f) in data.chunks_exact_mut(nch).zip(rates) {
                self.retune(f);
                self.frame_kernel::<M>(state, frame);
            }
        }
    }

    /// One frame through every section, channel groups of [`LANES`] as fixed-width arrays.
    #[inline(always)]
    fn frame_kernel<M: MulAdd>(&self, state: &mut BankState, frame: &mut [f64]) {
        let ns = self.n_sec;
        let np = self.one_poles.len();
        let nch = frame.len();
        let mut start = 0;
        let mut g = 0;
        while start < nch {
            let len = (nch - start).min(LANES);
            if len <= LANES / 2 {
                self.group_kernel::<M, { LANES / 2 }>(state, frame, start, len, g, ns, np);
            } else {
                self.group_kernel::<M, LANES>(state, frame, start, len, g, ns, np);
            }
            start += LANES;
            g += 1;
        }
    }

    /// One group of up to `W ≤ LANES` channels (state stride stays `LANES`).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn group_kernel<M: MulAdd, const W: usize>(
        &self,
        state: &mut BankState,
        frame: &mut [f64],
        start: usize,
        len: usize,
        g: usize,
        ns: usize,
        np: usize,
    ) {
        let mut x = [0.0; W];
        x[..len].copy_from_slice(&frame[start..start + len]);
        let base = g * ns * LANES;
        for i in 0..ns {
            let (a1, a2, d, m0, c) = (self.a1[i], self.a2[i], self.d[i], self.m0[i], self.c[i]);
            let o = base + i * LANES;
            let mut t1 = [0.0; W];
            let mut t2 = [0.0; W];
            t1.copy_from_slice(&state.s1[o..o + W]);
            t2.copy_from_slice(&state.s2[o..o + W]);
            section_step::<M, W>(&mut x, &mut t1, &mut t2, a1, a2, d, m0, c);
            state.s1[o..o + W].copy_from_slice(&t1);
            state.s2[o..o + W].copy_from_slice(&t2);
        }
        let pbase = g * np * LANES;
        for (i, &gg) in self.op_g.iter().enumerate() {
            let o = pbase + i * LANES;
            let mut t = [0.0; W];
            t.copy_from_slice(&state.p[o..o + W]);
            one_pole_step(&mut x, &mut t, gg);
            state.p[o..o + W].copy_from_slice(&t);
        }
        frame[start..start + len].copy_from_slice(&x[..len]);
    }

    /// The fixed Butterworth designs (scipy's `butter` arguments) whose cascade equals this
    /// filter at its current tuning: `(kind, order, edges_hz)`.
    pub fn equivalent_designs(&self) -> Vec<(FilterKind, usize, Vec<f64>)> {
        let w = (PI * self.f_rot_hz / self.fs_hz).tan();
        let w2 = 2.0 * w / (1.0 - w * w);
        let to_hz = |wp: f64| self.fs_hz / PI * wp.atan();
        let band = |b: &RelativeBand, base: f64| {
            let c = 1.0 / (b.edges[0] * b.edges[1]).sqrt();
            (
                FilterKind::Bandstop,
                b.order,
                vec![to_hz(base * b.edges[0] * c), to_hz(base * b.edges[1] * c)],
            )
        };
        let mut out = vec![band(&self.spec.band, w)];
        if let Some(b) = &self.spec.second_harmonic {
            out.push(band(b, w2));
        }
        if let Some(l) = &self.spec.lowpass {
            out.push((FilterKind::Lowpass, l.order, vec![to_hz(w * l.ratio)]));
        }
        out
    }

    /// The equivalent fixed cascade (scipy layout) at the current tuning, e.g. for its
    /// frequency response or as the DF2T reference. Allocates.
    pub fn equivalent_sos(&self) -> Result<Sos, FilterError> {
        let mut sections = Vec::new();
        for (kind, order, edges) in self.equivalent_designs() {
            sections.extend(butter_sos(order, kind, &edges, self.fs_hz)?.sections);
        }
        Ok(Sos { sections })
    }
}

/// The same kernels compiled for wider vector units, with fused multiply-adds, chosen at run
/// time. `#[target_feature]` functions are `unsafe` to call: the callers check the CPU first.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub(super) mod simd {
    use super::{BankState, RotationFilter};
    use crate::dsp::lanes::Fused;

    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn frames_fixed_avx512(f: &RotationFilter, s: &mut BankState, d: &mut [f64]) {
        f.frames_fixed_portable::<Fused>(s, d)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn frames_fixed_avx2(f: &RotationFilter, s: &mut BankState, d: &mut [f64]) {
        f.frames_fixed_portable::<Fused>(s, d)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn retune_process4_sections_avx2<const S: usize>(
        f: &mut RotationFilter,
        f_rot_hz: f64,
        s: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        f.retune_process4_sections::<Fused, S>(f_rot_hz, s, frame)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn retune_process4_avx2(
        f: &mut RotationFilter,
        f_rot_hz: f64,
        s: &mut BankState,
        frame: &mut [f64; 4],
    ) {
        f.retune_process4_portable::<Fused>(f_rot_hz, s, frame)
    }

    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn frames_retuned_avx512(
        f: &mut RotationFilter,
        s: &mut BankState,
        d: &mut [f64],
        r: &[f64],
    ) {
        f.frames_retuned_portable::<Fused>(s, d, r)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn frames_retuned_avx2(
        f: &mut RotationFilter,
        s: &mut BankState,
        d: &mut [f64],
        r: &[f64],
    ) {
        f.frames_retuned_portable::<Fused>(s, d, r)
    }
}

const TAN_LEVELS: usize = 10;

/// Coefficients (in `z = x²`, ascending) of the numerator and denominator of the
/// `TAN_LEVELS`-level truncation of Lambert's continued fraction
/// `tan x = x / (1 − z/(3 − z/(5 − …)))`: integers, exact in `f64`.
const fn tan_pade_coeffs() -> ([f64; 6], [f64; 6]) {
    // T_k = N_k / D_k, T_n = 2n−1, T_k = (2k−1) − z/T_{k+1}:
    // N_k = (2k−1)·N_{k+1} − z·D_{k+1}, D_k = N_{k+1}. tan x = x·D_1/N_1.
    let mut n = [0i64; 6];
    let mut d = [0i64; 6];
    n[0] = 2 * TAN_LEVELS as i64 - 1;
    d[0] = 1;
    let mut k = TAN_LEVELS - 1;
    while k >= 1 {
        let mut nn = [0i64; 6];
        let mut j = 0;
        while j < 6 {
            nn[j] = (2 * k as i64 - 1) * n[j];
            if j > 0 {
                nn[j] -= d[j - 1];
            }
            j += 1;
        }
        d = n;
        n = nn;
        k -= 1;
    }
    let mut nf = [0.0; 6];
    let mut df = [0.0; 6];
    let mut j = 0;
    while j < 6 {
        nf[j] = n[j] as f64;
        df[j] = d[j] as f64;
        j += 1;
    }
    (df, nf)
}

const TAN_PQ: ([f64; 6], [f64; 6]) = tan_pade_coeffs();

/// `tan(x)` for `0 ≤ x < π/2`: a rational approximation (continued fraction, error below
/// 1e-20 from truncation, a few ulp from rounding) for `x ≤ π/4`, the library `tan` above.
/// About three times cheaper than the library call, which matters when retuning every
/// sample.
#[inline]
pub fn tan_pade(x: f64) -> f64 {
    if x.abs() > TAN_EXACT_ABOVE {
        return x.tan();
    }
    tan_pade_core(x)
}

/// Above this `|x|` [`tan_pade`] calls the library `tan`.
const TAN_EXACT_ABOVE: f64 = PI / 4.0;

/// The rational part of [`tan_pade`], branch-free so that loops over it vectorise.
#[inline(always)]
fn tan_pade_core(x: f64) -> f64 {
    let (p, q) = TAN_PQ;
    let z = x * x;
    let num = p[0] + z * (p[1] + z * (p[2] + z * (p[3] + z * (p[4] + z * p[5]))));
    let den = q[0] + z * (q[1] + z * (q[2] + z * (q[3] + z * (q[4] + z * q[5]))));
    x * num / den
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tan_pade_matches_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..=100_000 {
            let x = PI / 2.0 * 0.999 * i as f64 / 100_000.0;
            let (a, b) = (tan_pade(x), x.tan());
            if b != 0.0 {
                worst = worst.max(((a - b) / b).abs());
            }
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
    }

    #[test]
    fn retune_process4_equals_retune_then_process() {
        let specs = [
            RotationFilterSpec::bandstop(2, [0.95, 1.0526]),
            RotationFilterSpec::bandstop(4, [0.8, 1.25]).with_second_harmonic(2, [0.9, 1.1]),
            RotationFilterSpec::bandstop(3, [0.8, 1.25]).with_lowpass(3, 0.5),
        ];
        for spec in specs {
            let mut a = RotationFilter::new(&spec, 100.0, 1.0).unwrap();
            let mut b = a.clone();
            let (mut sa, mut sb) = (a.new_state(4), b.new_state(4));
            for n in 0..3000 {
                let t = n as f64 * 0.01;
                let rate = match n {
                    500 => f64::NAN,
                    900 => 1e9,
                    _ => 0.3 + 3.0 * (0.37 * t).sin().abs(),
                };
                let x = [(7.0 * t).sin(), (3.1 * t).cos() + 9.81, -t, 0.5];
                let mut fa = x;
                a.retune(rate);
                a.process(&mut sa, &mut fa);
                let mut fb = x;
                b.retune_process4(rate, &mut sb, &mut fb);
                assert_eq!(fa.map(f64::to_bits), fb.map(f64::to_bits), "frame {n}");
                assert_eq!(a.f_rot_hz().to_bits(), b.f_rot_hz().to_bits());
            }
        }
    }

    #[test]
    fn constant_passes_bit_exactly_while_retuned() {
        let spec = RotationFilterSpec::bandstop(4, [0.8, 1.25])
            .with_second_harmonic(2, [0.9, 1.1])
            .with_lowpass(3, 0.5);
        let mut f = RotationFilter::new(&spec, 100.0, 1.0).unwrap();
        let mut st = f.new_state(2);
        st.init_steady(&[9.81, -1.5]);
        for n in 0..5000 {
            f.retune(0.2 + 4.8 * (n as f64 / 5000.0));
            let mut fr = [9.81, -1.5];
            f.process(&mut st, &mut fr);
            assert_eq!(fr, [9.81, -1.5]);
        }
    }

    /// The portable retuned kernel with rounding `M`, out of line: each instantiation is
    /// compiled once (inlined four times into one test function, the kernels made that
    /// function take most of the crate's test build).
    #[inline(never)]
    fn retuned_portable<M: MulAdd>(
        f: &mut RotationFilter,
        state: &mut BankState,
        data: &mut [f64],
        rates: &[f64],
    ) {
        f.frames_retuned_portable::<M>(state, data, rates)
    }

    /// The portable fixed-coefficient kernel with rounding `M`, out of line (as
    /// [`retuned_portable`]).
    #[inline(never)]
    fn fixed_portable<M: MulAdd>(f: &RotationFilter, state: &mut BankState, data: &mut [f64]) {
        f.frames_fixed_portable::<M>(state, data)
    }

    /// The dispatched kernels equal the portable code compiled with their rounding, bit for
    /// bit; the unfused portable code stays within 1e-12 relative of the fused one.
    #[test]
    fn simd_paths_are_bit_identical_to_portable_code() {
        use crate::dsp::lanes::{Fused, Unfused};
        let spec = RotationFilterSpec::bandstop(4, [0.8, 1.25])
            .with_second_harmonic(2, [0.9, 1.1])
            .with_lowpass(3, 0.5);
        for nch in [1, 4, 6, 9, 17] {
            let frames = 500;
            let data: Vec<f64> = (0..frames * nch)
                .map(|i| (i as f64 * 0.731).sin() + (i % 7) as f64)
                .collect();
            let rates: Vec<f64> = (0..frames)
                .map(|i| 0.3 + (i as f64 * 0.01).sin().abs())
                .collect();
            let mut fa = RotationFilter::new(&spec, 200.0, 1.0).unwrap();
            let mut fb = fa.clone();
            let (mut sa, mut sb) = (fa.new_state(nch), fb.new_state(nch));
            sa.init_steady(&data[..nch]);
            sb.init_steady(&data[..nch]);
            let (mut a, mut b) = (data.clone(), data.clone());
            let (mut fc, mut sc, mut c) = (fa.clone(), sa.clone(), data.clone());
            fa.process_block_retuned(&mut sa, &mut a, &rates);
            if fb.fused() {
                retuned_portable::<Fused>(&mut fb, &mut sb, &mut b, &rates);
            } else {
                retuned_portable::<Unfused>(&mut fb, &mut sb, &mut b, &rates);
            }
            assert_eq!(a, b, "retuned, {nch} channels");
            fa.process_block(&mut sa, &mut a);
            if fb.fused() {
                fixed_portable::<Fused>(&fb, &mut sb, &mut b);
            } else {
                fixed_portable::<Unfused>(&fb, &mut sb, &mut b);
            }
            assert_eq!(a, b, "fixed, {nch} channels");
            assert_eq!(sa, sb);
            // the other rounding: close, not equal
            if fb.fused() {
                retuned_portable::<Unfused>(&mut fc, &mut sc, &mut c, &rates);
                fixed_portable::<Unfused>(&fc, &mut sc, &mut c);
            } else {
                retuned_portable::<Fused>(&mut fc, &mut sc, &mut c, &rates);
                fixed_portable::<Fused>(&fc, &mut sc, &mut c);
            }
            let worst = a
                .iter()
                .zip(&c)
                .map(|(x, y)| (x - y).abs() / x.abs().max(1.0))
                .fold(0.0, f64::max);
            assert!(worst > 0.0 && worst < 1e-12, "fused vs unfused: {worst:e}");
        }
    }

    #[test]
    fn block_equals_frame_by_frame_retuning() {
        let spec = RotationFilterSpec::bandstop(3, [0.8, 1.25])
            .with_second_harmonic(2, [0.9, 1.1])
            .with_lowpass(3, 0.5);
        for nch in [1, 4, 6, 9] {
            for frames in [1, 31, 32, 33, 100] {
                let data: Vec<f64> = (0..frames * nch)
                    .map(|i| (i as f64 * 0.731).sin() + (i % 5) as f64)
                    .collect();
                let mut rates: Vec<f64> = (0..frames)
                    .map(|i| 0.01 + 30.0 * (i as f64 * 0.1).sin().abs())
                    .collect();
                if frames > 3 {
                    rates[2] = f64::NAN;
                }
                let mut fa = RotationFilter::new(&spec, 200.0, 1.0).unwrap();
                let mut fb = fa.clone();
                let (mut sa, mut sb) = (fa.new_state(nch), fb.new_state(nch));
                sa.init_steady(&data[..nch]);
                sb.init_steady(&data[..nch]);
                let (mut a, mut b) = (data.clone(), data.clone());
                fa.process_block_retuned(&mut sa, &mut a, &rates);
                for (frame, &r) in b.chunks_exact_mut(nch).zip(&rates) {
                    fb.retune(r);
                    fb.process(&mut sb, frame);
                }
                assert_eq!(a, b, "{nch} channels, {frames} frames");
                assert_eq!(sa, sb);
                assert_eq!(fa.f_rot_hz(), fb.f_rot_hz());
            }
        }
    }

    #[test]
    fn sections_cover_the_order() {
        for order in 1..=8 {
            for edges in [[0.8, 1.25], [0.2, 5.0], [0.05, 20.0]] {
                let spec = RotationFilterSpec::bandstop(order, edges);
                let f = RotationFilter::new(&spec, 100.0, 1.0).unwrap();
                assert_eq!(f.n_sections(), order, "order {order} edges {edges:?}");
            }
        }
    }

    #[test]
    fn bad_specs_are_errors() {
        assert!(
            RotationFilter::new(&RotationFilterSpec::bandstop(0, [0.8, 1.25]), 100.0, 1.0).is_err()
        );
        assert!(
            RotationFilter::new(&RotationFilterSpec::bandstop(2, [1.25, 0.8]), 100.0, 1.0).is_err()
        );
        assert!(
            RotationFilter::new(&RotationFilterSpec::bandstop(2, [0.8, 1.25]), 0.0, 1.0).is_err()
        );
        assert!(RotationFilter::new(
            &RotationFilterSpec::bandstop(2, [0.8, 1.25]),
            100.0,
            f64::NAN
        )
        .is_err());
    }
}
