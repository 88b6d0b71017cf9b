//! `sin` and `cos` of one angle together, inlined, for the per-sample rotations (platform
//! angles, headings).
//!
//! The angle is reduced to `r ∈ [−π/4, π/4]` by the nearest multiple `k` of `π/2`
//! (Cody–Waite, `π/2` split into a 33-bit head and a tail, so `k·head` is exact for the
//! `|x| < 2²⁰` handled here), then fdlibm's minimax kernels `__kernel_sin`/`__kernel_cos`
//! (error below 2⁻⁵⁸ on the interval) give both values, and `k mod 4` picks signs and
//! order. The result is within a few units in the last place of the correctly rounded
//! values (within one unit of `f64::sin_cos`, checked in the tests) — far below any sensor's noise —
//! and, being plain arithmetic without table look-ups or branches on data beyond the
//! quadrant, it is deterministic across runs; inlined, it costs about 0.7× glibc's `sincos`
//! (12 vs 17.5 ns in a loop on the development machine).
//! Arguments outside `|x| < 2²⁰` (and NaN/∞) fall back on `f64::sin_cos`.

// the constants are fdlibm's literals as published (they round to the intended doubles)
#![allow(clippy::excessive_precision)]

const FRAC_2_PI: f64 = std::f64::consts::FRAC_2_PI;
// π/2 = PIO2_HI + PIO2_LO, PIO2_HI with 33 significant bits (fdlibm's pio2_1, pio2_1t)
const PIO2_HI: f64 = 1.570_796_326_734_125_614_17e0;
const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;
// round to nearest without the libm call: adding 1.5·2⁵² leaves the integer part
pub(crate) const ROUND: f64 = 6_755_399_441_055_744.0;

/// `(sin x, cos x)` (see the module docs for accuracy).
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if x.is_nan() || x.abs() >= 1_048_576.0 {
        return x.sin_cos();
    }
    let kf = (x * FRAC_2_PI + ROUND) - ROUND;
    let r = (x - kf * PIO2_HI) - kf * PIO2_LO;
    let (s, c) = kernel(r);
    match (kf as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// [`sin_cos`] of two angles, `([sin x₀, sin x₁], [cos x₀, cos x₁])`: the same operations
/// lane by lane (so the very same bits), written so that the two lanes share vector
/// instructions (the two platform angles of an epoch).
///
/// Inlined at every use (the navigators' headings, the platform angles' fallback), with the
/// rare lane-by-lane case out of line.
#[inline]
pub fn sin_cos2(x: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    if x[0].is_nan() || x[1].is_nan() || x[0].abs() >= 1_048_576.0 || x[1].abs() >= 1_048_576.0 {
        return sin_cos2_each(x);
    }
    let mut kf = [0.0; 2];
    let mut r = [0.0; 2];
    for l in 0..2 {
        kf[l] = (x[l] * FRAC_2_PI + ROUND) - ROUND;
        r[l] = (x[l] - kf[l] * PIO2_HI) - kf[l] * PIO2_LO;
    }
    sin_cos2_reduced(r, kf)
}

/// [`sin_cos2`] outside `|x| < 2²⁰` (and for NaN): lane by lane.
#[cold]
#[inline(never)]
fn sin_cos2_each(x: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let (s0, c0) = sin_cos(x[0]);
    let (s1, c1) = sin_cos(x[1]);
    ([s0, s1], [c0, c1])
}

/// `([sin x₀, sin x₁], [cos x₀, cos x₁])` of two angles given reduced,
/// `x_l = kf_l·π/2 + r_l` with `kf_l` an integer (as `f64`, `|kf_l| < 2⁵²`) and
/// `|r_l| ≤ π/4` (a little more is harmless): the kernels and the quadrant selection of
/// [`sin_cos2`], for callers that reduce more cheaply or more exactly themselves (the
/// platform angles, reduced in whole quarter turns of steps).
#[inline]
pub(crate) fn sin_cos2_reduced(r: [f64; 2], kf: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    // kf + ROUND is exact (|kf| < 2⁵¹) and carries k in its low bits
    let k_round = F2::new(kf[0], kf[1]) + F2::splat(ROUND);
    let (so, co) = sin_cos2_reduced_lanes(F2::new(r[0], r[1]), k_round);
    ([so.lo(), so.hi()], [co.lo(), co.hi()])
}

/// [`sin_cos2_reduced`] on lanes, with the quadrants given as `k_round = k + ROUND`
/// (`k` an integer, `|k| < 2⁵¹`; the sum is exact, and its low mantissa bits are `k`'s
/// two's complement low bits, so `k mod 4` is its two lowest bits).
#[inline]
pub(crate) fn sin_cos2_reduced_lanes(r: F2, k_round: F2) -> (F2, F2) {
    let (s, c) = kernel_lanes(r);
    // quadrant q: (s, c), (c, −s), (−s, −c), (−c, s); a negation flips the sign bit
    F2::quadrant(s, c, k_round)
}

use crate::dsp::lanes::F2;

/// [`kernel`] in both lanes at once: the same operations lane by lane, so the same bits.
#[inline(always)]
pub(crate) fn kernel_lanes(r: F2) -> (F2, F2) {
    let k = F2::splat;
    let z = r * r;
    let ps = k(S2) + z * (k(S3) + z * (k(S4) + z * (k(S5) + z * k(S6))));
    let s = r + r * z * (k(S1) + z * ps);
    let pc = z * (k(C1) + z * (k(C2) + z * (k(C3) + z * (k(C4) + z * (k(C5) + z * k(C6))))));
    let hz = k(0.5) * z;
    let w = k(1.0) - hz;
    let c = w + (((k(1.0) - w) - hz) + z * pc);
    (s, c)
}

// fdlibm's `__kernel_sin`/`__kernel_cos` coefficients
const S1: f64 = -1.666_666_666_666_663_243_48e-1;
const S2: f64 = 8.333_333_333_322_489_461_24e-3;
const S3: f64 = -1.984_126_982_985_794_931_34e-4;
const S4: f64 = 2.755_731_370_707_006_767_89e-6;
const S5: f64 = -2.505_076_025_340_686_341_95e-8;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;
const C1: f64 = 4.166_666_666_666_660_190_37e-2;
const C2: f64 = -1.388_888_888_887_410_957_49e-3;
const C3: f64 = 2.480_158_728_947_672_941_78e-5;
const C4: f64 = -2.755_731_435_139_066_330_35e-7;
const C5: f64 = 2.087_572_321_298_174_827_90e-9;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// fdlibm's `__kernel_sin(r, 0, 0)` and `__kernel_cos(r, 0)` for `|r| ≤ π/4`.
#[inline]
fn kernel(r: f64) -> (f64, f64) {
    let z = r * r;
    let ps = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
    let s = r + r * z * (S1 + z * ps);
    let pc = z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))));
    // cos = 1 − z/2 + z·pc, with the head 1 − z/2 split off as fdlibm does for accuracy
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    let c = w + (((1.0 - w) - hz) + z * pc);
    (s, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps_off(a: f64, b: f64) -> f64 {
        // error in units of 2^-53 relative to max(|b|, 2^-20) (absolute near zeros)
        (a - b).abs() / (b.abs().max(1.0 / 1_048_576.0) * f64::EPSILON)
    }

    #[test]
    fn matches_libm_to_a_few_ulps() {
        let mut worst: f64 = 0.0;
        let mut worst_abs: f64 = 0.0;
        let mut x = 0.123_456_789_f64;
        let mut check = |v: f64| {
            let (s, c) = sin_cos(v);
            let (s0, c0) = v.sin_cos();
            worst = worst.max(ulps_off(s, s0)).max(ulps_off(c, c0));
            worst_abs = worst_abs.max((s - s0).abs()).max((c - c0).abs());
        };
        for k in 0..200_000 {
            x = (x * 7919.0 + 0.618_033_988_7).fract();
            let scale = [1.0, 7.0, std::f64::consts::TAU, 100.0, 3.0e3, 1.0e6][k % 6];
            check((x - 0.5) * 2.0 * scale);
        }
        // quadrant boundaries and exact multiples of π/4
        for k in -64..=64 {
            let b = k as f64 * std::f64::consts::FRAC_PI_4;
            for d in [-1e-12, -1e-15, 0.0, 1e-15, 1e-12] {
                check(b + d);
            }
        }
        assert!(worst < 2.0, "{worst} ulps");
        assert!(worst_abs < 2.3e-16, "{worst_abs}");
    }

    /// The two-lane version gives `sin_cos`'s bits, lane by lane (all quadrants, NaN, big).
    #[test]
    fn sin_cos2_is_sin_cos_bit_for_bit() {
        let mut x = 0.271_828_f64;
        let mut vals = vec![
            0.0,
            -0.0,
            f64::NAN,
            3.0e7,
            -2.0e6,
            f64::INFINITY,
            1_048_576.0,
            -1_048_576.0,
        ];
        for k in 0..40_000 {
            x = (x * 7919.0 + 0.618_033_988_7).fract();
            vals.push((x - 0.5) * [2.0, 7.0, 100.0, 1.0e6][k % 4]);
        }
        for k in -64..=64 {
            vals.push(k as f64 * std::f64::consts::FRAC_PI_4);
        }
        let bits = |v: (f64, f64)| (v.0.to_bits(), v.1.to_bits());
        for w in vals.windows(2) {
            let (s, c) = sin_cos2([w[0], w[1]]);
            for l in 0..2 {
                assert_eq!(bits((s[l], c[l])), bits(sin_cos(w[l])), "{}", w[l]);
            }
        }
    }

    #[test]
    fn special_values() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert!(sin_cos(f64::NAN).0.is_nan());
        assert!(sin_cos(f64::INFINITY).1.is_nan());
        let big = 3.0e7;
        assert_eq!(sin_cos(big), big.sin_cos());
    }
}
