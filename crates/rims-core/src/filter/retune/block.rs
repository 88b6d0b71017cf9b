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
//!    loops across frames that the compiler vectorises (the `tan` factors of eight rates per
//!    AVX-512 vector, then per section the divisor and the numerators of `a1`, `a2`, `d`,
//!    `c`, one division per pass: [`pass_coefs`]), into stack arrays; the pass then reads each frame's coefficients as broadcast scalars.
//!
//! Every value is computed with the same IEEE operations in the same order as the per-frame
//! path ([`RotationFilter::retune`] followed by [`RotationFilter::process`]), so the results
//! are bit-identical to it (tested), whatever the vector width. No allocation: the buffers
//! live on the stack.

use super::{tan_pade_ratio, tan_ratio, BankState, Base, RotationFilter, LANES, TAN_EXACT_ABOVE};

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
/// Seven operations, five of them fused multiply-adds ([`f64::mul_add`], one rounding each,
/// identical on every machine). With `v3 = x − t2` and `v1 = a1·t1 + a2·v3`: output
/// `t2 + m0·v3 + c·v1`, states `2·v1 − t1` and `t2 + d·v1`. `a1·t1` is formed first (off
/// the recurrence), so the state recurrence is three dependent operations: subtract, then
/// two fused multiply-adds. A constant input with the states at rest `(0, x)` gives
/// `v3 = v1 = 0`, so the output is `x` exactly and the states stay put.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn section_step<const W: usize>(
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
        let v1 = a2.mul_add(v3, a1 * t1[l]);
        x[l] = c.mul_add(v1, m0.mul_add(v3, t2[l]));
        t1[l] = 2.0f64.mul_add(v1, -t1[l]);
        t2[l] = d.mul_add(v1, t2[l]);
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

/// A prewarped base `W = tan θ` held as three factors, `W = s·n/q`, so that the sections'
/// coefficients can be formed with a single division ([`pass_coefs`]): from the rational
/// [`super::tan_pade`] `s = θ` and `n`, `q` its numerator and denominator polynomials; above
/// its range `s = q = 1`, `n = tan θ`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Ratio {
    pub(super) s: f64,
    pub(super) n: f64,
    pub(super) q: f64,
}

/// `F` and the numerators `[a1, a2, d, c]·F` of one section with base `b`, cutoff `alpha`
/// (relative to the base), damping `k` and highpass mix `m0`.
///
/// With `P = α·s·n` the section gain is `g = α·W = P/q`, and with `T = P + k·q`,
/// `E = q² + P·T` (so that `1 + g·(g + k) = E/q²`) and `F = q·E`:
/// `a1 = 1/(1 + g·(g + k)) = q³/F`, `a2 = g·a1 = P·q²/F`, `d = 2g = 2P·E/F` and
/// `c = g − m0·(g + k) = (P − m0·T)·E/F`. The two quotients of the plain form (`W` itself,
/// then `a1`) become one reciprocal, `1/F`, and nothing waits for a division until then.
#[inline(always)]
pub(super) fn section_parts(b: Ratio, alpha: f64, k: f64, m0: f64) -> (f64, [f64; 4]) {
    let Ratio { s, n, q } = b;
    let p = (alpha * s) * n;
    let t = k.mul_add(q, p);
    let q2 = q * q;
    let q3 = q2 * q;
    let pq = p * q;
    let e = p.mul_add(t, q2);
    let f = pq.mul_add(t, q3);
    (f, [q3, pq * q, (2.0 * p) * e, (-m0).mul_add(t, p) * e])
}

/// Coefficients `[a1, a2, d, c]` of a pass of `S` sections, section `i` on base `b[i]` with
/// constants `alpha[i]`, `k[i]`, `m0[i]` ([`section_parts`]): one division for the whole pass
/// ([`Recip::Batched`]) or one per section ([`Recip::Each`]).
#[inline(always)]
pub(super) fn pass_coefs<const S: usize>(
    b: &[Ratio; S],
    alpha: &[f64; S],
    k: &[f64; S],
    m0: &[f64; S],
    how: Recip,
) -> [[f64; S]; 4] {
    let mut f = [0.0; S];
    let mut num = [[0.0; S]; 4];
    for i in 0..S {
        let (fi, ni) = section_parts(b[i], alpha[i], k[i], m0[i]);
        f[i] = fi;
        for j in 0..4 {
            num[j][i] = ni[j];
        }
    }
    let (r, cof) = recip_parts(&f, how);
    num.map(|row| std::array::from_fn(|i| r[i] * (row[i] * cof[i])))
}

/// Reciprocals of the `S` values `v` as `1/v[i] = r[i]·cof[i]`, so that a numerator can be
/// multiplied by `cof[i]` while the division runs. [`Recip::Batched`]: one division,
/// `r[i] = 1/Π v` and `cof[i] = Π_{j≠i} v[j]` (prefix and suffix products; a few ulp). Only
/// for values whose products stay far from overflow and underflow: [`RotationFilter::new`]
/// checks that over the whole tuning range before choosing it. [`Recip::Each`]: `r[i] = 1/v[i]`
/// and `cof[i] = 1`.
#[inline(always)]
pub(super) fn recip_parts<const S: usize>(v: &[f64; S], how: Recip) -> ([f64; S], [f64; S]) {
    match how {
        Recip::Batched => {
            let mut prefix = [1.0; S];
            let mut suffix = [1.0; S];
            for i in 1..S {
                prefix[i] = if i == 1 {
                    v[0]
                } else {
                    prefix[i - 1] * v[i - 1]
                };
            }
            for i in (0..S.saturating_sub(1)).rev() {
                suffix[i] = if i == S - 2 {
                    v[S - 1]
                } else {
                    suffix[i + 1] * v[i + 1]
                };
            }
            let cof = std::array::from_fn(|i| {
                if i == 0 {
                    suffix[0]
                } else if i == S - 1 {
                    prefix[i]
                } else {
                    prefix[i] * suffix[i]
                }
            });
            // the product as a balanced tree of the two halves: fewer dependent steps
            let total = if S == 1 {
                v[0]
            } else {
                prefix[S / 2] * suffix[S / 2 - 1]
            };
            ([1.0 / total; S], cof)
        }
        Recip::Each => (v.map(|x| 1.0 / x), [1.0; S]),
    }
}

/// How the reciprocals of a pass of sections are computed ([`recip_parts`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Recip {
    /// One division per section.
    Each,
    /// One division per pass of up to [`PASS`] sections.
    Batched,
}

/// The prewarped second-harmonic base from the fundamental's (`tan 2θ = 2W/(1 − W²)`):
/// `s` kept, `n' = 2·n·q`, `q' = (q − s·n)·(q + s·n)`.
#[inline(always)]
pub(super) fn double_angle(b: Ratio) -> Ratio {
    let p = b.s * b.n;
    Ratio {
        s: b.s,
        n: 2.0 * b.n * b.q,
        q: (b.q - p) * (b.q + p),
    }
}

/// One-pole gain `g/(1+g)` for `g = α·W`: `P/(q + P)` with `P = α·s·n`.
#[inline(always)]
pub(super) fn one_pole_gain(alpha: f64, b: Ratio) -> f64 {
    let p = (alpha * b.s) * b.n;
    p / (b.q + p)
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
fn pass<const S: usize, const W: usize, C: Coefs<S>>(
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
            section_step(&mut x, &mut t1[s], &mut t2[s], a1, a2, d, m[s], c);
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

/// Prewarped bases of the frames of one chunk, the factors of [`Ratio`] as arrays.
struct ChunkBases {
    s: [f64; CHUNK],
    n: [f64; CHUNK],
    q: [f64; CHUNK],
}

impl ChunkBases {
    const ZERO: Self = Self {
        s: [0.0; CHUNK],
        n: [0.0; CHUNK],
        q: [0.0; CHUNK],
    };

    #[inline(always)]
    fn get(&self, i: usize) -> Ratio {
        Ratio {
            s: self.s[i],
            n: self.n[i],
            q: self.q[i],
        }
    }

    #[inline(always)]
    fn set(&mut self, i: usize, b: Ratio) {
        (self.s[i], self.n[i], self.q[i]) = (b.s, b.n, b.q);
    }
}

/// Tuning of one chunk: per-frame prewarped bases of the fundamental and second harmonic.
struct ChunkTuning {
    w: ChunkBases,
    w2: ChunkBases,
}

impl RotationFilter {
    /// Per-frame rotation frequencies (clamped; a non-finite rate keeps the previous one,
    /// starting from `*cur`) and their prewarped bases, as [`RotationFilter::retune`] computes
    /// them. Updates `*cur` to the last frame's frequency.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // one index across frames: the loops vectorise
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
        let mut exact = false;
        for i in 0..CHUNK {
            let x = f[i] * pi_over_fs;
            out.w.set(i, tan_pade_ratio(x));
            exact |= x.abs() > TAN_EXACT_ABOVE;
        }
        if exact {
            for i in 0..CHUNK {
                let x = f[i] * pi_over_fs;
                if x.abs() > TAN_EXACT_ABOVE {
                    out.w.set(i, tan_ratio(x));
                }
            }
        }
        if self.spec.second_harmonic.is_some() {
            for i in 0..CHUNK {
                out.w2.set(i, double_angle(out.w.get(i)));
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
            let b: [Ratio; S] = std::array::from_fn(|s| bases[s].get(n));
            let [a1, a2, d, c] = pass_coefs(&b, &alpha, &k, &m0, how);
            for s in 0..S {
                out.a1[s][n] = a1[s];
                out.a2[s][n] = a2[s];
                out.d[s][n] = d[s];
                out.c[s][n] = c[s];
            }
        }
    }

    /// All sections of one channel group over `rows`, fixed coefficients.
    #[inline(always)]
    fn group_fixed<const W: usize>(&self, state: &mut BankState, g: usize, rows: &mut [f64]) {
        let ns = self.n_sec;
        let np = self.one_poles.len();
        let base = g * ns * LANES;
        let mut s0 = 0;
        while s0 < ns {
            let o = base + s0 * LANES;
            let (s1, s2) = (&mut state.s1[o..], &mut state.s2[o..]);
            match ns - s0 {
                1 => self.pass_fixed::<1, W>(s0, rows, s1, s2),
                2 => self.pass_fixed::<2, W>(s0, rows, s1, s2),
                3 => self.pass_fixed::<3, W>(s0, rows, s1, s2),
                _ => self.pass_fixed::<PASS, W>(s0, rows, s1, s2),
            }
            s0 += PASS;
        }
        for i in 0..np {
            let o = (g * np + i) * LANES;
            one_pole_pass_fixed::<W>(rows, self.op_g[i], &mut state.p[o..o + LANES]);
        }
    }

    #[inline(always)]
    fn pass_fixed<const S: usize, const W: usize>(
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
        pass::<S, W, _>(rows, &c, &self.m0[s0..], s1, s2);
    }

    /// All sections of one channel group over `rows`, coefficients per frame.
    #[inline(always)]
    fn group_retuned<const W: usize>(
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
                    pass::<1, W, _>(rows, coefs, m0, s1, s2);
                }
                2 => {
                    self.chunk_coefs::<2>(s0, tuning, coefs);
                    pass::<2, W, _>(rows, coefs, m0, s1, s2);
                }
                3 => {
                    self.chunk_coefs::<3>(s0, tuning, coefs);
                    pass::<3, W, _>(rows, coefs, m0, s1, s2);
                }
                _ => {
                    self.chunk_coefs::<PASS>(s0, tuning, coefs);
                    pass::<PASS, W, _>(rows, coefs, m0, s1, s2);
                }
            }
            s0 += PASS;
        }
        for i in 0..np {
            let alpha = self.one_poles[i].alpha;
            let gain = &mut coefs.a1[0];
            for (n, gg) in gain.iter_mut().enumerate() {
                *gg = one_pole_gain(alpha, tuning.w.get(n));
            }
            let o = (g * np + i) * LANES;
            one_pole_pass::<W>(rows, &coefs.a1[0], &mut state.p[o..o + LANES]);
        }
    }

    /// One chunk of one channel group (channels `start..start + L`, rows of `W ≥ L` lanes):
    /// in place when a frame is exactly one row, else through `buf`.
    #[inline(always)]
    fn chunk_group<const L: usize, const W: usize>(
        &self,
        state: &mut BankState,
        g: usize,
        chunk: &mut [f64],
        buf: &mut [f64; CHUNK * LANES],
        tuned: Option<(&ChunkTuning, &mut ChunkCoefs)>,
    ) {
        let nch = state.n_channels;
        let run = |state: &mut BankState, rows: &mut [f64]| match tuned {
            Some((tuning, coefs)) => self.group_retuned::<W>(state, g, rows, tuning, coefs),
            None => self.group_fixed::<W>(state, g, rows),
        };
        if L == W && nch == W {
            run(state, chunk);
        } else {
            let start = g * LANES;
            let rows = gather::<L, W>(buf, chunk, nch, start);
            run(state, rows);
            scatter::<L, W>(rows, chunk, nch, start);
        }
    }

    /// Every channel group of one chunk.
    #[inline(always)]
    fn chunk_all_groups(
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
                1 => self.chunk_group::<1, 4>(state, g, chunk, buf, t),
                2 => self.chunk_group::<2, 4>(state, g, chunk, buf, t),
                3 => self.chunk_group::<3, 4>(state, g, chunk, buf, t),
                4 => self.chunk_group::<4, 4>(state, g, chunk, buf, t),
                5 => self.chunk_group::<5, 8>(state, g, chunk, buf, t),
                6 => self.chunk_group::<6, 8>(state, g, chunk, buf, t),
                7 => self.chunk_group::<7, 8>(state, g, chunk, buf, t),
                _ => self.chunk_group::<8, 8>(state, g, chunk, buf, t),
            }
        }
    }

    /// A block of whole frames with fixed coefficients (chunked kernel).
    #[inline(always)]
    pub(super) fn block_fixed(&self, state: &mut BankState, data: &mut [f64]) {
        let nch = state.n_channels;
        let mut buf = [0.0; CHUNK * LANES];
        for chunk in data.chunks_mut(CHUNK * nch) {
            self.chunk_all_groups(state, chunk, &mut buf, None);
        }
    }

    /// A block of whole frames retuned before each frame (chunked kernel). `rates` has one
    /// entry per frame.
    #[inline(always)]
    pub(super) fn block_retuned(&mut self, state: &mut BankState, data: &mut [f64], rates: &[f64]) {
        let nch = state.n_channels;
        let mut cur = self.f_rot_hz;
        let mut tuning = ChunkTuning {
            w: ChunkBases::ZERO,
            w2: ChunkBases::ZERO,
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
            self.chunk_all_groups(state, chunk, &mut buf, Some((&tuning, &mut coefs)));
        }
        // Leave the coefficients where frame-by-frame retuning would have left them.
        self.retune(cur);
    }
}
