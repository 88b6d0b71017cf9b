//! Stage 3 — platform angle and the rotation of body-frame measurements into the trolley frame.
//!
//! The angle comes from the step counts, `θ_i = 2π · steps_i / steps_per_revolution`
//! ([`crate::frames::platform_angle_from_steps`], here with fractional interpolated steps),
//! and `trolley_from_body = Rz(θ_i)` ([`crate::frames::trolley_from_body`]). When no step
//! counts arrive, the angle is integrated from the measured rotation rate instead:
//! `θ̇_1 = +ω_rot`, `θ̇_2 = −ω_rot` (counter-rotation, see [`crate::frames`]).

use crate::frames::{rotate_xy, TAU};
use nalgebra::Vector2;

/// Platform angle from fractional (interpolated) cumulative steps, reduced to `[0, 2π)`.
#[inline]
pub fn angle_from_fractional_steps(steps: f64, steps_per_revolution: u32) -> f64 {
    StepScale::new(steps_per_revolution).angle(steps)
}

/// `steps_per_revolution` with its reciprocal and the radians per step, so that the
/// per-sample conversions multiply instead of divide.
#[derive(Clone, Copy, Debug, PartialEq)]
struct StepScale {
    per_rev: f64,
    inv_per_rev: f64,
    rad_per_step: f64,
    /// `2⁵² / per_rev`: quotients from here on take the library `rem_euclid`.
    q_max: f64,
    /// A quarter turn in steps and its reciprocal, when it is a whole number of steps
    /// (`steps_per_revolution` divisible by 4): then sines and cosines come straight from
    /// the steps ([`StepScale::sin_cos2`]).
    quarter: Option<(f64, f64)>,
}

impl StepScale {
    fn new(steps_per_revolution: u32) -> Self {
        let per_rev = steps_per_revolution.max(1) as f64;
        Self {
            per_rev,
            inv_per_rev: 1.0 / per_rev,
            rad_per_step: TAU / per_rev,
            q_max: 2f64.powi(52) / per_rev,
            quarter: (steps_per_revolution.is_multiple_of(4) && steps_per_revolution > 0)
                .then(|| (per_rev / 4.0, 4.0 / per_rev)),
        }
    }

    /// `(sin θ, cos θ)` of both platform angles at these (fractional) steps, `θ` as
    /// [`StepScale::angle`] gives it.
    ///
    /// With a whole number of steps per quarter turn, the reduction is done in steps:
    /// `steps = k·quarter + r` with `k` the nearest integer, exactly (`k·quarter` is an
    /// integer below 2⁵³ and the difference of two close doubles is exact), then
    /// `θ = k·π/2 + r·2π/per_rev` with `|r·2π/per_rev| ≤ π/4`, and
    /// [`crate::dsp::trig`]'s kernels take it from there. This is more exact than reducing
    /// the angle in radians (a rounded multiple of π/2), and cheaper than
    /// [`StepScale::angle`] followed by [`crate::dsp::trig::sin_cos2`], which is the fallback
    /// (other step counts, non-finite or huge steps).
    #[inline(always)]
    fn sin_cos2(&self, steps: [f64; 2]) -> ([f64; 2], [f64; 2]) {
        use crate::dsp::lanes::F2;
        use crate::dsp::trig::{sin_cos2_reduced_lanes, ROUND};
        if let Some((quarter, inv_quarter)) = self.quarter {
            let q = [steps[0] * inv_quarter, steps[1] * inv_quarter];
            // |q| < 2⁵⁰: the rounding trick gives the nearest integer (NaN fails the test)
            if q[0].abs() < 1.0e15 && q[1].abs() < 1.0e15 {
                // k + ROUND (its low bits are k's) and r, lane by lane
                let k_round = F2::new(q[0], q[1]) + F2::splat(ROUND);
                let kf = k_round - F2::splat(ROUND);
                let r = (F2::new(steps[0], steps[1]) - kf * F2::splat(quarter))
                    * F2::splat(self.rad_per_step);
                let (s, c) = sin_cos2_reduced_lanes(r, k_round);
                return ([s.lo(), s.hi()], [c.lo(), c.hi()]);
            }
        }
        crate::dsp::trig::sin_cos2([self.angle(steps[0]), self.angle(steps[1])])
    }

    /// The angle in `[0, 2π)` of fractional cumulative `steps`.
    #[inline]
    fn angle(&self, steps: f64) -> f64 {
        let r = rem_euclid_by_integer_bounded(steps, self.per_rev, self.inv_per_rev, self.q_max);
        // r < per_rev, so the product stays below 2π (or rounds to it: wrap)
        let a = r * self.rad_per_step;
        if a >= TAU {
            a - TAU
        } else {
            a
        }
    }
}

/// `x.rem_euclid(y)` for a positive integer-valued `y` (`inv_y = 1/y`), bit for bit,
/// without the (slow, software) `fmod` or a division: `x − n·y` with `n = trunc(x · inv_y)`
/// is exact (an integer product, and a difference on `x`'s grid below `2y`), and a quotient
/// rounded across an integer is fixed by one more exact step.
#[cfg(test)]
fn rem_euclid_by_integer(x: f64, y: f64, inv_y: f64) -> f64 {
    rem_euclid_by_integer_bounded(x, y, inv_y, 2f64.powi(52) / y)
}

/// [`rem_euclid_by_integer`] with its quotient bound `q_max = 2⁵² / y` precomputed.
#[inline]
fn rem_euclid_by_integer_bounded(x: f64, y: f64, inv_y: f64, q_max: f64) -> f64 {
    if !x.is_finite() {
        return x.rem_euclid(y);
    }
    let q = x * inv_y;
    if q.abs() >= q_max {
        return x.rem_euclid(y);
    }
    // trunc(q) without the libm call (|q| < 2⁵² converts exactly)
    let n = q as i64 as f64;
    // fmod(x, y): sign of x, magnitude below y
    let mut r = x - n * y;
    if x >= 0.0 {
        if r < 0.0 {
            r += y;
        } else if r >= y {
            r -= y;
        }
    } else if r > 0.0 {
        r -= y;
    } else if r <= -y {
        r += y;
    }
    if r == 0.0 {
        r = 0.0f64.copysign(x);
    }
    // rem_euclid
    if r < 0.0 {
        r + y
    } else {
        r
    }
}

/// Rotate the horizontal part of a body-frame vector into the trolley frame:
/// `(trolley_from_body · v_body).xy` for `trolley_from_body = Rz(θ)` (exact, since `Rz`
/// leaves z alone).
#[inline]
pub fn body_xy_to_trolley(
    v_body_x: f64,
    v_body_y: f64,
    cos_theta: f64,
    sin_theta: f64,
) -> [f64; 2] {
    let v = rotate_xy(Vector2::new(v_body_x, v_body_y), cos_theta, sin_theta);
    [v.x, v.y]
}

/// Where the platform angles come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AngleSource {
    /// From step counts.
    Steps,
    /// Integrated from the measured rotation rate (no step counts).
    IntegratedRate,
}

/// Tracks both platform angles and the step-derived angle increments.
#[derive(Clone, Copy, Debug)]
pub struct PlatformTracker {
    scale: StepScale,
    last_steps: Option<[f64; 2]>,
    /// The last measured step increments and their interval, s (the last step-derived rate,
    /// kept without a per-sample division, for extrapolating over a gap).
    last_delta_steps: [f64; 2],
    last_dt_s: f64,
    integrated_rad: [f64; 2],
}

/// Platform angles for one epoch, as what the rotation into the trolley frame needs: their
/// sines and cosines (the angles themselves are [`PlatformTracker::angles_rad`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlatformAngles {
    /// `sin θ_1`, `sin θ_2`.
    pub sin_theta: [f64; 2],
    /// `cos θ_1`, `cos θ_2`.
    pub cos_theta: [f64; 2],
    /// Step-derived angle increments since the previous epoch (unwrapped), rad; `None`
    /// without step counts.
    pub dtheta_steps_rad: Option<[f64; 2]>,
    /// Where the angles came from.
    pub source: AngleSource,
}

impl PlatformTracker {
    /// A tracker for platforms with `steps_per_revolution` microsteps per turn.
    pub fn new(steps_per_revolution: u32) -> Self {
        Self {
            scale: StepScale::new(steps_per_revolution),
            last_steps: None,
            last_delta_steps: [0.0; 2],
            last_dt_s: 0.0,
            integrated_rad: [0.0; 2],
        }
    }

    /// Angles at an epoch whose step counts are held (a gap or a late `/platforms`
    /// stream): the steps are extrapolated from the previous epoch's over `dt_s` at the
    /// commanded rates (rad/s, when given and non-zero) or else at the last step-derived
    /// rates, instead of freezing the angles (a frozen angle makes the single IMU's heading
    /// rate `ω_z,1 − 0`). Without earlier steps it is [`Self::update`] with `held_steps`.
    #[inline(always)]
    pub fn extrapolate(
        &mut self,
        held_steps: Option<[f64; 2]>,
        commanded_rate_rad_s: Option<[f64; 2]>,
        omega_rot_rad_s: f64,
        dt_s: f64,
    ) -> PlatformAngles {
        let Some(l) = self.last_steps else {
            return self.update(held_steps, omega_rot_rad_s, dt_s);
        };
        let inv_k = self.scale.per_rev / TAU;
        let mut rate = if self.last_dt_s > 0.0 {
            let inv = 1.0 / self.last_dt_s;
            [
                self.last_delta_steps[0] * inv,
                self.last_delta_steps[1] * inv,
            ]
        } else {
            [0.0; 2]
        };
        if let Some(c) = commanded_rate_rad_s {
            for i in 0..2 {
                if c[i].is_finite() && c[i] != 0.0 {
                    rate[i] = c[i] * inv_k;
                }
            }
        }
        let est = [l[0] + rate[0] * dt_s, l[1] + rate[1] * dt_s];
        let measured = (self.last_delta_steps, self.last_dt_s);
        let angles = self.update(Some(est), omega_rot_rad_s, dt_s);
        // keep the measured rate for the next extrapolation
        (self.last_delta_steps, self.last_dt_s) = measured;
        angles
    }

    /// The platform angles `θ_1`, `θ_2` of the last epoch in `[0, 2π)`, rad: from its steps,
    /// or integrated.
    pub fn angles_rad(&self) -> [f64; 2] {
        match self.last_steps {
            Some(s) => [self.scale.angle(s[0]), self.scale.angle(s[1])],
            None => self.integrated_rad,
        }
    }

    /// Angles at this epoch from its step counts, or (without steps) by integrating
    /// `omega_rot_rad_s` over `dt_s`.
    #[inline(always)]
    pub fn update(
        &mut self,
        steps: Option<[f64; 2]>,
        omega_rot_rad_s: f64,
        dt_s: f64,
    ) -> PlatformAngles {
        match steps {
            Some(s) => {
                let k = self.scale.rad_per_step;
                let d = self
                    .last_steps
                    .map(|l| [(s[0] - l[0]) * k, (s[1] - l[1]) * k]);
                if let Some(l) = self.last_steps {
                    self.last_delta_steps = [s[0] - l[0], s[1] - l[1]];
                    self.last_dt_s = dt_s;
                }
                self.last_steps = Some(s);
                let (sin_theta, cos_theta) = self.scale.sin_cos2(s);
                PlatformAngles {
                    sin_theta,
                    cos_theta,
                    dtheta_steps_rad: Some(d.unwrap_or([0.0; 2])),
                    source: AngleSource::Steps,
                }
            }
            None => {
                // the integration continues from the last step-derived angles
                self.integrated_rad = self.angles_rad();
                self.last_steps = None;
                let d = omega_rot_rad_s * dt_s;
                self.integrated_rad[0] = (self.integrated_rad[0] + d).rem_euclid(TAU);
                self.integrated_rad[1] = (self.integrated_rad[1] - d).rem_euclid(TAU);
                let (sin_theta, cos_theta) = crate::dsp::trig::sin_cos2(self.integrated_rad);
                PlatformAngles {
                    sin_theta,
                    cos_theta,
                    dtheta_steps_rad: None,
                    source: AngleSource::IntegratedRate,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Over held steps (a `/platforms` gap) the angles advance at the commanded rate, or at
    /// the last step-derived rate without a command, instead of freezing.
    #[test]
    fn held_steps_are_extrapolated() {
        let spr = 6400;
        let dt = 0.01;
        let w = TAU; // 1 rev/s: 64 steps per epoch
        for cmd in [Some([w, -w]), None] {
            let mut p = PlatformTracker::new(spr);
            let mut last = [0.0; 2];
            for k in 0..10 {
                let s = k as f64 * 64.0;
                last = [s, -s];
                p.update(Some(last), 0.0, dt);
            }
            for j in 1..=20 {
                let a = p.extrapolate(Some(last), cmd, 0.0, dt);
                let d = a.dtheta_steps_rad.unwrap();
                assert!((d[0] - w * dt).abs() < 1e-12 && (d[1] + w * dt).abs() < 1e-12);
                let want = angle_from_fractional_steps(last[0] + 64.0 * j as f64, spr);
                assert!((p.angles_rad()[0] - want).abs() < 1e-9, "{cmd:?} {j}");
                assert!((a.sin_theta[0] - want.sin()).abs() < 1e-9, "{cmd:?} {j}");
            }
        }
    }
    use crate::frames::{platform_angle_from_steps, trolley_from_body};
    use nalgebra::Vector3;

    #[test]
    fn rem_euclid_by_integer_is_bit_identical() {
        let mut x = 0.123_456_789_f64;
        let mut vals = vec![
            0.0,
            -0.0,
            3200.0,
            -3200.0,
            6400.0,
            -1e-20,
            1e-20,
            3_199.999_999_999_999_5,
        ];
        for k in 0..20_000 {
            x = (x * 7919.0 + 0.618_033_988_7).fract();
            let v = (x - 0.5) * 10f64.powi(k % 12) * 3.1;
            vals.push(v);
            vals.push(v.round());
            vals.push((v / 3200.0).round() * 3200.0 + (x - 0.5) * 1e-9);
        }
        for v in vals {
            for y in [3200.0, 200.0, 51200.0, 1.0, 7.0] {
                assert_eq!(
                    rem_euclid_by_integer(v, y, 1.0 / y).to_bits(),
                    v.rem_euclid(y).to_bits(),
                    "{v} mod {y}"
                );
            }
        }
    }

    #[test]
    fn fractional_steps_match_integer_conversion() {
        for s in [-4000i64, -1, 0, 1, 800, 3199, 3200, 123_456_789] {
            let a = angle_from_fractional_steps(s as f64, 3200);
            assert!(
                (a - platform_angle_from_steps(s, 3200)).abs() < 1e-12,
                "{s}"
            );
        }
    }

    #[test]
    fn rotation_matches_nalgebra() {
        let th = 1.234_f64;
        let v = Vector3::new(0.3, -0.7, 9.8);
        let full = trolley_from_body(th) * v;
        let xy = body_xy_to_trolley(v.x, v.y, th.cos(), th.sin());
        assert!((xy[0] - full.x).abs() < 1e-15 && (xy[1] - full.y).abs() < 1e-15);
    }

    /// A constant body-frame vector on a platform turning at ω becomes a sinusoid at ω/2π in
    /// the trolley frame: x = |v| cos(ωt + φ), y = |v| sin(ωt + φ).
    #[test]
    fn constant_body_vector_becomes_sinusoid_at_rotation_frequency() {
        let (omega, fs) = (2.0 * std::f64::consts::PI * 1.3, 200.0);
        let spr = 3200u32;
        let (bx, by): (f64, f64) = (0.05, -0.02);
        let mut tr = PlatformTracker::new(spr);
        let phi = by.atan2(bx);
        let amp = (bx * bx + by * by).sqrt();
        for k in 0..2000 {
            let t = k as f64 / fs;
            let steps = omega * t / TAU * spr as f64;
            let a = tr.update(Some([steps, -steps]), 0.0, 1.0 / fs);
            let (s, c) = (a.sin_theta[0], a.cos_theta[0]);
            let v = body_xy_to_trolley(bx, by, c, s);
            assert!((v[0] - amp * (omega * t + phi).cos()).abs() < 1e-12);
            assert!((v[1] - amp * (omega * t + phi).sin()).abs() < 1e-12);
            // IMU2 turns the other way: its trolley-frame vector turns clockwise.
            let (s2, c2) = (a.sin_theta[1], a.cos_theta[1]);
            let w = body_xy_to_trolley(bx, by, c2, s2);
            assert!((w[1] - amp * (-omega * t + phi).sin()).abs() < 1e-12);
        }
    }

    /// Sines and cosines reduced in steps agree with those of the reduced angle to about an
    /// ulp, for any step count (negative, fractional, large, quarter-turn boundaries) and
    /// for step counts that are not whole quarter turns (the fallback).
    #[test]
    fn sin_cos_from_steps_matches_the_angle() {
        let mut x = 0.314_159_f64;
        for spr in [3200u32, 6400, 200, 51_200, 4, 3, 1000 + 2, 7] {
            let sc = StepScale::new(spr);
            let q = spr as f64 / 4.0;
            let mut vals = vec![0.0, -0.0, q, -q, 0.5 * q, -0.5 * q, 1e9 + 0.25, -7.5e8];
            for k in 0..5000 {
                x = (x * 7919.0 + 0.618_033_988_7).fract();
                vals.push((x - 0.5) * 10f64.powi(k % 10));
                vals.push(((x * 40.0).round() - 20.0) * q + (x - 0.5) * 1e-7);
            }
            for w in vals.windows(2) {
                let (s, c) = sc.sin_cos2([w[0], w[1]]);
                for l in 0..2 {
                    let (s0, c0) = sc.angle(w[l]).sin_cos();
                    // the reference goes through the rounded angle in [0, 2π): its own error
                    // is up to an ulp of 2π
                    let tol = 4.0 * TAU * f64::EPSILON;
                    assert!((s[l] - s0).abs() <= tol, "{spr} {}: {} vs {s0}", w[l], s[l]);
                    assert!((c[l] - c0).abs() <= tol, "{spr} {}: {} vs {c0}", w[l], c[l]);
                }
            }
        }
    }

    #[test]
    fn integrates_rate_without_steps() {
        let mut tr = PlatformTracker::new(3200);
        let mut a = tr.update(None, 1.0, 0.0);
        for _ in 0..100 {
            a = tr.update(None, 1.0, 0.01);
        }
        let th = tr.angles_rad();
        assert!((th[0] - 1.0).abs() < 1e-12);
        assert!((th[1] - (TAU - 1.0)).abs() < 1e-12);
        assert!((a.sin_theta[0] - 1f64.sin()).abs() < 1e-12);
        assert!((a.cos_theta[1] - 1f64.cos()).abs() < 1e-12);
        assert_eq!(a.source, AngleSource::IntegratedRate);
    }
}
