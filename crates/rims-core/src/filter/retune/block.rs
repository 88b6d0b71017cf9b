//! Block kernels of the rotation filter bank: many frames per call, fixed or retuned before
//! every frame.
//!
//! # Why blocks are faster than frame after frame
//!
//! Filtering one frame is a chain of dependent sections, each a short recurrence on its two
//! integrator states. The block kernels keep that state in registers across frames instead of
//! loading and storing it per frame, and work through a *chunk* of [`CHUNK`] frames at a time:
//!
//! 1. the chunk's frames of one channel group are copied into a stack buffer of fixed-width
//!    rows (`[f64; W]`, `W` = 4 or 8 lanes), or used in place when the interleaved frame
//!    already is such a row;
//! 2. the cascade runs in *passes* of up to [`PASS`] sections: the pass's states sit in
//!    locals, and for each frame the row goes through those sections. Section `i` at frame
//!    `n` needs only section `i − 1` at frame `n` and its own state from frame `n − 1`, so the
//!    out-of-order core overlaps the passes' sections across consecutive frames and the
//!    throughput is set by the arithmetic, not by one section's latency;
//! 3. when retuning, the coefficients of every frame of the chunk are computed first, in
//!    loops across frames that the compiler vectorises (the `tan` of eight rates per
//!    AVX-512 vector, then `g`, `a1 = 1/(1 + g·(g + k))`, `a2`, `d`, `c` per section), into
//!    stack arrays; the pass then reads each frame's coefficients as broadcast scalars.
//!
//! Every value is computed with the same IEEE operations in the same order as the per-frame
//! path ([`RotationFilter::retune`] followed by [`RotationFilter::process`]), so the results
//! are bit-identical to it (tested), whatever the vector width. No allocation: the buffers
//! live on the stack.

use super::{tan_pade_core, BankState, Base, RotationFilter, LANES, TAN_EXACT_ABOVE};
use crate::dsp::lanes::MulAdd;

/// Frames per chunk.
pub(super) const CHUNK: usize = 128;

/// Most sections held in registers by one pass.
pub(super) const PASS: usize = 4;

/// Blocks shorter than this many frames go frame by frame (the chunk buffers would cost more
/// than they save).
pub(super) const MIN_BLOCK_FRAMES: usize = 8;

/// One step of a TPT state-variable section on `W` lanes: input/output `x`, integrator
/// states `t1` (band) and `t2` (low). Shared by every path so that all give the same bits.
///
/// Seven operations, five of them multiply-adds rounded as `M` says ([`MulAdd`]: fused, one
/// rounding each and the same bits on every machine that fuses, in the wide copies and on
/// aarch64; unfused in the portable copy of x86-64 baseline builds). With `v3 = x − t2` and `v1 = a1·t1 + a2·v3`: output
/// `t2 + m0·v3 + c·v1`, states `2·v1 − t1` and `t2 + d·v1`. `a1·t1` is formed first (off
/// the recurrence), so the state recurrence is three dependent operations: subtract, then
/// two multiply-adds. A constant input with the states at rest `(0, x)` gives
/// `v3 = v1 = 0`, so the output is `x` exactly and the states stay put.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn section_step<M: MulAdd, const W: usize>(
    x: &mut [f64; W],
    t1: &mut [f64; W],
    t2: &mut [f64; W],
    a1: f64,
    a2: f64,
    d: f64,
    m0: f64,
    c: f64,
) {
    for l in 0..W {
        let v3 = x[l] - t2[l];
        let v1 = M::mul_add(a2, v3, a1 * t1[l]);
        x[l] = M::mul_add(c, v1, M::mul_add(m0, v3, t2[l]));
        t1[l] = M::mul_add(2.0, v1, -t1[l]);
        t2[l] = M::mul_add(d, v1, t2[l]);
    }
}

/// One step of a TPT one-pole lowpass with gain `gg = g/(1+g)` on `W` lanes.
#[inline(always)]
pub(super) fn one_pole_step<const W: usize>(x: &mut [f64; W], t: &mut [f64; W], gg: f64) {
    for l in 0..W {
        let v = (x[l] - t[l]) * gg;
        let y = v + t[l];
        t[l] = y + v;
        x[l] = y;
    }
}

/// `(g + k, 1 + g·(g + k))` of a section with prewarped gain `g` (`g = α·W`) and damping
/// `k`: the second value is the denominator whose reciprocal is `a1`.
#[inline(always)]
pub(super) fn section_denominator(g: f64, k: f64) -> (f64, f64) {
    let gk = g + k;
    (gk, 1.0 + g * gk)
}

/// The other section coefficients `(a2, d, c)` from `g`, `g + k`, the highpass mix `m0` and
/// `a1 = 1/(1 + g·(g + k))`.
#[inline(always)]
pub(super) fn section_finish(g: f64, gk: f64, m0: f64, a1: f64) -> (f64, f64, f64) {
    (g * a1, 2.0 * g, g - m0 * gk)
}

/// Reciprocals of the `S` values in `d` with a single division (prefix products; a few ulp).
/// Only for values whose product stays finite: [`RotationFilter::new`] checks that over the
/// whole tuning range before choosing it ([`Recip::Batched`]).
#[inline(always)]
pub(super) fn recip_batch<const S: usize>(d: &[f64; S]) -> [f64; S] {
    let mut prefix = [0.0; S];
    let mut p = 1.0;
    for i in 0..S {
        prefix[i] = p;
        p = if i == 0 { d[0] } else { p * d[i] };
    }
    let mut r = 1.0 / p;
    let mut out = [0.0; S];
    for i in (0..S).rev() {
        if i == 0 {
            out[0] = r;
        } else {
            out[i] = r * prefix[i];
            r *= d[i];
        }
    }
    out
}

/// How the `a1 = 1/(1 + g·(g + k))` of a pass of sections are computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Recip {
    /// One division per section.
    Each,
    /// One division per pass of up to [`PASS`] sections ([`recip_batch`]).
    Batched,
}

/// `a1` of `S` sections from their denominators.
#[inline(always)]
pub(super) fn recip<const S: usize>(d: &[f64; S], how: Recip) -> [f64; S] {
    match how {
        Recip::Batched => recip_batch(d),
        Recip::Each => d.map(|x| 1.0 / x),
    }
}

/// `W` of the prewarped second-harmonic base from `W` of the fundamental (`tan 2x`).
#[inline(always)]
pub(super) fn double_angle(w: f64) -> f64 {
    2.0 * w / (1.0 - w * w)
}

/// One-pole gain `g/(1+g)`.
#[inline(always)]
pub(super) fn one_pole_gain(g: f64) -> f64 {
    g / (1.0 + g)
}

/// Where a pass takes each frame's coefficients from.
trait Coefs<const S: usize> {
    /// `(a1, a2, d, c)` of section `s` of the pass at frame `n` of the chunk.
    fn get(&self, s: usize, n: usize) -> (f64, f64, f64, f64);
}

/// Fixed coefficients: the same for every frame.
struct FixedCoefs<const S: usize> {
    a1: [f64; S],
    a2: [f64; S],
    d: [f64; S],
    c: [f64; S],
}

impl<const S: usize> Coefs<S> for FixedCoefs<S> {
    #[inline(always)]
    fn get(&self, s: usize, _n: usize) -> (f64, f64, f64, f64) {
        (self.a1[s], self.a2[s], self.d[s], self.c[s])
    }
}

/// Per-frame coefficients of up to [`PASS`] sections over one chunk.
struct ChunkCoefs {
    a1: [[f64; CHUNK]; PASS],
    a2: [[f64; CHUNK]; PASS],
    d: [[f64; CHUNK]; PASS],
    c: [[f64; CHUNK]; PASS],
}

impl<const S: usize> Coefs<S> for ChunkCoefs {
    #[inline(always)]
    fn get(&self, s: usize, n: usize) -> (f64, f64, f64, f64) {
        (self.a1[s][n], self.a2[s][n], self.d[s][n], self.c[s][n])
    }
}

/// Run `S` consecutive sections over the rows of `rows` (`W` values each, at most [`CHUNK`]
/// rows), states at `s1`/`s2` (`S` blocks of [`LANES`]).
#[inline(always)]
fn pass<M: MulAdd, const S: usize, const W: usize, C: Coefs<S>>(
    rows: &mut [f64],
    coefs: &C,
    m0: &[f64],
    s1: &mut [f64],
    s2: &mut [f64],
) {
    let mut t1 = [[0.0; W]; S];
    let mut t2 = [[0.0; W]; S];
    let mut m = [0.0; S];
    m.copy_from_slice(&m0[..S]);
    for s in 0..S {
        t1[s].copy_from_slice(&s1[s * LANES..s * LANES + W]);
        t2[s].copy_from_slice(&s2[s * LANES..s * LANES + W]);
    }
    for (row, n) in rows.chunks_exact_mut(W).zip(0..CHUNK) {
        let row: &mut [f64; W] = row.try_into().expect("rows of W");
        let mut x = *row;
        for s in 0..S {
            let (a1, a2, d, c) = coefs.get(s, n);
            section_step::<M, W>(&mut x, &mut t1[s], &mut t2[s], a1, a2, d, m[s], c);
        }
        *row = x;
    }
    for s in 0..S {
        s1[s * LANES..s * LANES + W].copy_from_slice(&t1[s]);
        s2[s * LANES..s * LANES + W].copy_from_slice(&t2[s]);
    }
}

/// A one-pole over the rows, gain per frame from `gain` (or `fixed` when given).
#[inline(always)]
fn one_pole_pass<const W: usize>(rows: &mut [f64], gain: &[f64; CHUNK], p: &mut [f64]) {
    let mut t = [0.0; W];
    t.copy_from_slice(&p[..W]);
    for (row, &gg) in rows.chunks_exact_mut(W).zip(gain.iter()) {
        let row: &mut [f64; W] = row.try_into().expect("rows of W");
        let mut x = *row;
        one_pole_step(&mut x, &mut t, gg);
        *row = x;
    }
    p[..W].copy_from_slice(&t);
}

/// A one-pole over the rows with a fixed gain.
#[inline(always)]
fn one_pole_pass_fixed<const W: usize>(rows: &mut [f64], gg: f64, p: &mut [f64]) {
    let mut t = [0.0; W];
    t.copy_from_slice(&p[..W]);
    for row in rows.chunks_exact_mut(W) {
        let row: &mut [f64; W] = row.try_into().expect("rows of W");
        let mut x = *row;
        one_pole_step(&mut x, &mut t, gg);
        *row = x;
    }
    p[..W].copy_from_slice(&t);
}

/// Copy channels `start..start + L` of each frame of `chunk` into rows of `W` values in
/// `buf`; returns the rows.
#[inline(always)]
fn gather<'a, const L: usize, const W: usize>(
    buf: &'a mut [f64; CHUNK * LANES],
    chunk: &[f64],
    nch: usize,
    start: usize,
) -> &'a mut [f64] {
    let nf = chunk.len() / nch;
    for (row, frame) in buf.chunks_exact_mut(W).zip(chunk.chunks_exact(nch)) {
        let src: &[f64; L] = frame[start..start + L].try_into().expect("L channels");
        row[..L].copy_from_slice(src);
        // Padding lanes stay zero (so do their states), whatever the last group left here.
        row[L..].fill(0.0);
    }
    &mut buf[..nf * W]
}

/// Copy rows of `W` values back to channels `start..start + L` of each frame.
#[inline(always)]
fn scatter<const L: usize, const W: usize>(
    rows: &[f64],
    chunk: &mut [f64],
    nch: usize,
    start: usize,
) {
    for (row, frame) in rows.chunks_exact(W).zip(chunk.chunks_exact_mut(nch)) {
        let dst: &mut [f64; L] = (&mut frame[start..start + L])
            .try_into()
            .expect("L channels");
        dst.copy_from_slice(&row[..L]);
    }
}

/// Tuning of one chunk: per-frame prewarped bases of the fundamental and second harmonic.
struct ChunkTuning {
    w: [f64; CHUNK],
    w2: [f64; CHUNK],
}

impl RotationFilter {
    /// Per-frame rotation frequencies (clamped; a non-finite rate keeps the previous one,
    /// starting from `*cur`) and their prewarped bases, as [`RotationFilter::retune`] computes
    /// them. Updates `*cur` to the last frame's frequency.
    #[inline(always)]
    fn chunk_tuning(&self, rates: &[f64], cur: &mut f64, out: &mut ChunkTuning) {
        let (lo, hi) = (self.spec.min_f_rot_hz, self.max_f_rot_hz);
        let mut f = [*cur; CHUNK];
        let mut bad = false;
        for (o, &r) in f.iter_mut().zip(rates) {
            *o = r.clamp(lo, hi);
            bad |= !r.is_finite();
        }
        if bad {
            let mut c = *cur;
            for (o, &r) in f.iter_mut().zip(rates) {
                if r.is_finite() {
                    c = *o;
                } else {
                    *o = c;
                }
            }
        }
        *cur = f[rates.len() - 1];
        let pi_over_fs = self.pi_over_fs;
        let mut x = [0.0; CHUNK];
        let mut exact = false;
        for ((xo, wo), &fi) in x.iter_mut().zip(out.w.iter_mut()).zip(f.iter()) {
            let xi = fi * pi_over_fs;
            *xo = xi;
            *wo = tan_pade_core(xi);
            exact |= xi.abs() > TAN_EXACT_ABOVE;
        }
        if exact {
            for (wo, &xi) in out.w.iter_mut().zip(x.iter()) {
                if xi.abs() > TAN_EXACT_ABOVE {
                    *wo = xi.tan();
                }
            }
        }
        if self.spec.second_harmonic.is_some() {
            for (w2, &w) in out.w2.iter_mut().zip(out.w.iter()) {
                *w2 = double_angle(w);
            }
        }
    }

    /// Coefficients of sections `s0..s0 + S` for every frame of the chunk, as
    /// [`RotationFilter::retune`] computes them (see `retune_pass`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // one index across frames: the loop vectorises
    fn chunk_coefs<const S: usize>(&self, s0: usize, tuning: &ChunkTuning, out: &mut ChunkCoefs) {
        let mut bases = [&tuning.w; S];
        let (mut alpha, mut k, mut m0) = ([0.0; S], [0.0; S], [0.0; S]);
        for s in 0..S {
            let p = &self.protos[s0 + s];
            bases[s] = match p.base {
                Base::Rot => &tuning.w,
                Base::Harmonic => &tuning.w2,
            };
            (alpha[s], k[s], m0[s]) = (p.alpha, p.k, p.m0);
        }
        let how = self.recip;
        for n in 0..CHUNK {
            let (mut g, mut gk, mut den) = ([0.0; S], [0.0; S], [0.0; S]);
            for s in 0..S {
                g[s] = alpha[s] * bases[s][n];
                (gk[s], den[s]) = section_denominator(g[s], k[s]);
            }
            let a1 = recip(&den, how);
            for s in 0..S {
                let (a2, d, c) = section_finish(g[s], gk[s], m0[s], a1[s]);
                out.a1[s][n] = a1[s];
                out.a2[s][n] = a2;
                out.d[s][n] = d;
                out.c[s][n] = c;
            }
        }
    }

    /// All sections of one channel group over `rows`, fixed coefficients.
    #[inline(always)]
    fn group_fixed<M: MulAdd, const W: usize>(
        &self,
        state: &mut BankState,
        g: usize,
        rows: &mut [f64],
    ) {
        let ns = self.n_sec;
        let np = self.one_poles.len();
        let base = g * ns * LANES;
        let mut s0 = 0;
        while s0 < ns {
            let o = base + s0 * LANES;
            let (s1, s2) = (&mut state.s1[o..], &mut state.s2[o..]);
            match ns - s0 {
                1 => self.pass_fixed::<M, 1, W>(s0, rows, s1, s2),
                2 => self.pass_fixed::<M, 2, W>(s0, rows, s1, s2),
                3 => self.pass_fixed::<M, 3, W>(s0, rows, s1, s2),
                _ => self.pass_fixed::<M, PASS, W>(s0, rows, s1, s2),
            }
            s0 += PASS;
        }
        for i in 0..np {
            let o = (g * np + i) * LANES;
            one_pole_pass_fixed::<W>(rows, self.op_g[i], &mut state.p[o..o + LANES]);
        }
    }

    #[inline(always)]
    fn pass_fixed<M: MulAdd, const S: usize, const W: usize>(
        &self,
        s0: usize,
        rows: &mut [f64],
        s1: &mut [f64],
        s2: &mut [f64],
    ) {
        let mut c = FixedCoefs {
            a1: [0.0; S],
            a2: [0.0; S],
            d: [0.0; S],
            c: [0.0; S],
        };
        c.a1.copy_from_slice(&self.a1[s0..s0 + S]);
        c.a2.copy_from_slice(&self.a2[s0..s0 + S]);
        c.d.copy_from_slice(&self.d[s0..s0 + S]);
        c.c.copy_from_slice(&self.c[s0..s0 + S]);
        pass::<M, S, W, _>(rows, &c, &self.m0[s0..], s1, s2);
    }

    /// All sections of one channel group over `rows`, coefficients per frame.
    #[inline(always)]
    fn group_retuned<M: MulAdd, const W: usize>(
        &self,
        state: &mut BankState,
        g: usize,
        rows: &mut [f64],
        tuning: &ChunkTuning,
        coefs: &mut ChunkCoefs,
    ) {
        let ns = self.n_sec;
        let np = self.one_poles.len();
        let base = g * ns * LANES;
        let mut s0 = 0;
        while s0 < ns {
            let o = base + s0 * LANES;
            let (s1, s2) = (&mut state.s1[o..], &mut state.s2[o..]);
            let m0 = &self.m0[s0..];
            match ns - s0 {
                1 => {
                    self.chunk_coefs::<1>(s0, tuning, coefs);
                    pass::<M, 1, W, _>(rows, coefs, m0, s1, s2);
                }
                2 => {
                    self.chunk_coefs::<2>(s0, tuning, coefs);
                    pass::<M, 2, W, _>(rows, coefs, m0, s1, s2);
                }
                3 => {
                    self.chunk_coefs::<3>(s0, tuning, coefs);
                    pass::<M, 3, W, _>(rows, coefs, m0, s1, s2);
                }
                _ => {
                    self.chunk_coefs::<PASS>(s0, tuning, coefs);
                    pass::<M, PASS, W, _>(rows, coefs, m0, s1, s2);
                }
            }
            s0 += PASS;
        }
        for i in 0..np {
            let alpha = self.one_poles[i].alpha;
            let gain = &mut coefs.a1[0];
            for (gg, &w) in gain.iter_mut().zip(tuning.w.iter()) {
                *gg = one_pole_gain(alpha * w);
            }
            let o = (g * np + i) * LANES;
            one_pole_pass::<W>(rows, &coefs.a1[0], &mut state.p[o..o + LANES]);
        }
    }

    /// One chunk of one channel group (channels `start..start + L`, rows of `W ≥ L` lanes):
    /// in place when a frame is exactly one row, else through `buf`.
    #[inline(always)]
    fn chunk_group<M: MulAdd, const L: usize, const W: usize>(
        &self,
        state: &mut BankState,
        g: usize,
        chunk: &mut [f64],
        buf: &mut [f64; CHUNK * LANES],
        tuned: Option<(&ChunkTuning, &mut ChunkCoefs)>,
    ) {
        let nch = state.n_channels;
        if L == W && nch == W {
            self.group_any::<M, W>(state, g, chunk, tuned);
        } else {
            let start = g * LANES;
            let rows = gather::<L, W>(buf, chunk, nch, start);
            self.group_any::<M, W>(state, g, rows, tuned);
            scatter::<L, W>(rows, chunk, nch, start);
        }
    }

    /// All sections of one channel group over `rows`, fixed or retuned. (A method, not a
    /// closure: a closure is not `#[inline(always)]`, and one left out of line is compiled
    /// without the caller's target features, its fused multiply-adds calls of `fma`.)
    #[inline(always)]
    fn group_any<M: MulAdd, const W: usize>(
        &self,
        state: &mut BankState,
        g: usize,
        rows: &mut [f64],
        tuned: Option<(&ChunkTuning, &mut ChunkCoefs)>,
    ) {
        match tuned {
            Some((tuning, coefs)) => self.group_retuned::<M, W>(state, g, rows, tuning, coefs),
            None => self.group_fixed::<M, W>(state, g, rows),
        }
    }

    /// Every channel group of one chunk.
    #[inline(always)]
    fn chunk_all_groups<M: MulAdd>(
        &self,
        state: &mut BankState,
        chunk: &mut [f64],
        buf: &mut [f64; CHUNK * LANES],
        mut tuned: Option<(&ChunkTuning, &mut ChunkCoefs)>,
    ) {
        let nch = state.n_channels;
        for g in 0..nch.div_ceil(LANES) {
            let t = tuned.as_mut().map(|(t, c)| (*t, &mut **c));
            match nch - g * LANES {
                1 => self.chunk_group::<M, 1, 4>(state, g, chunk, buf, t),
                2 => self.chunk_group::<M, 2, 4>(state, g, chunk, buf, t),
                3 => self.chunk_group::<M, 3, 4>(state, g, chunk, buf, t),
                4 => self.chunk_group::<M, 4, 4>(state, g, chunk, buf, t),
                5 => self.chunk_group::<M, 5, 8>(state, g, chunk, buf, t),
                6 => self.chunk_group::<M, 6, 8>(state, g, chunk, buf, t),
                7 => self.chunk_group::<M, 7, 8>(state, g, chunk, buf, t),
                _ => self.chunk_group::<M, 8, 8>(state, g, chunk, buf, t),
            }
        }
    }

    /// A block of whole frames with fixed coefficients (chunked kernel).
    #[inline(always)]
    pub(super) fn block_fixed<M: MulAdd>(&self, state: &mut BankState, data: &mut [f64]) {
        let nch = state.n_channels;
        let mut buf = [0.0; CHUNK * LANES];
        for chunk in data.chunks_mut(CHUNK * nch) {
            self.chunk_all_groups::<M>(state, chunk, &mut buf, None);
        }
    }

    /// A block of whole frames retuned before each frame (chunked kernel). `rates` has one
    /// entry per frame.
    #[inline(always)]
    pub(super) fn block_retuned<M: MulAdd>(
        &mut self,
        state: &mut BankState,
        data: &mut [f64],
        rates: &[f64],
    ) {
        let nch = state.n_channels;
        let mut cur = self.f_rot_hz;
        let mut tuning = ChunkTuning {
            w: [0.0; CHUNK],
            w2: [0.0; CHUNK],
        };
        let mut coefs = ChunkCoefs {
            a1: [[0.0; CHUNK]; PASS],
            a2: [[0.0; CHUNK]; PASS],
            d: [[0.0; CHUNK]; PASS],
            c: [[0.0; CHUNK]; PASS],
        };
        let mut buf = [0.0; CHUNK * LANES];
        for (chunk, r) in data.chunks_mut(CHUNK * nch).zip(rates.chunks(CHUNK)) {
            self.chunk_tuning(r, &mut cur, &mut tuning);
            self.chunk_all_groups::<M>(state, chunk, &mut buf, Some((&tuning, &mut coefs)));
        }
        // Leave the coefficients where frame-by-frame retuning would have left them.
        self.retune(cur);
    }
}
