//! Platform kinematics: the angle θ(t), rate θ̇(t) and angular acceleration θ̈(t) of one
//! stepper platform, in closed form, as a list of raised-cosine rate ramps.
//!
//! Signs follow [`rims_core::frames`]: θ counter-clockwise about the platform's +z from the
//! trolley x axis to the body x axis; IMU1 turns at `+ω_r`, IMU2 at `−ω_r`. Reusable by the
//! calibration scenarios (rotating-platform runs).

use std::f64::consts::PI;

/// Angle, rate and angular acceleration of a platform at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlatformState {
    /// θ, rad, continuous (not wrapped).
    pub angle_rad: f64,
    /// θ̇, rad/s.
    pub rate_rad_s: f64,
    /// θ̈, rad/s².
    pub accel_rad_s2: f64,
}

/// From `t0_s` on, the rate moves from `rate0` to `rate1` along a raised cosine over `ramp_s`
/// seconds and then stays at `rate1` (until the next segment starts).
#[derive(Clone, Copy, Debug, PartialEq)]
struct RateSegment {
    t0_s: f64,
    angle0_rad: f64,
    rate0_rad_s: f64,
    rate1_rad_s: f64,
    ramp_s: f64,
}

impl RateSegment {
    fn at(&self, t_s: f64) -> PlatformState {
        let tau = t_s - self.t0_s;
        let (r0, r1, ramp) = (self.rate0_rad_s, self.rate1_rad_s, self.ramp_s);
        if tau <= 0.0 {
            return PlatformState {
                angle_rad: self.angle0_rad + r0 * tau,
                rate_rad_s: r0,
                accel_rad_s2: 0.0,
            };
        }
        if tau >= ramp {
            return PlatformState {
                angle_rad: self.angle0_rad + 0.5 * (r0 + r1) * ramp + r1 * (tau - ramp),
                rate_rad_s: r1,
                accel_rad_s2: 0.0,
            };
        }
        let w = PI / ramp;
        let (sin, cos) = (w * tau).sin_cos();
        let dr = r1 - r0;
        PlatformState {
            angle_rad: self.angle0_rad + r0 * tau + dr * (0.5 * tau - sin / (2.0 * w)),
            rate_rad_s: r0 + 0.5 * dr * (1.0 - cos),
            accel_rad_s2: 0.5 * dr * w * sin,
        }
    }
}

/// The motion of one platform over a run. Evaluation is `&self` and stateless (a binary
/// search over the ramps), so any instant can be asked for, in any order.
#[derive(Clone, Debug, PartialEq)]
pub struct PlatformKinematics {
    segments: Vec<RateSegment>,
}

impl PlatformKinematics {
    /// A platform at rest at angle 0 (until ramps are pushed).
    pub fn at_rest() -> Self {
        Self {
            segments: vec![RateSegment {
                t0_s: 0.0,
                angle0_rad: 0.0,
                rate0_rad_s: 0.0,
                rate1_rad_s: 0.0,
                ramp_s: 0.0,
            }],
        }
    }

    /// A platform turning at a constant `rate_rad_s` from angle 0 at t = 0.
    pub fn constant(rate_rad_s: f64) -> Self {
        Self {
            segments: vec![RateSegment {
                t0_s: 0.0,
                angle0_rad: 0.0,
                rate0_rad_s: rate_rad_s,
                rate1_rad_s: rate_rad_s,
                ramp_s: 0.0,
            }],
        }
    }

    /// The scheduled motion: at rest, spin-up from `spinup_start_s` over `spinup_s` to
    /// `sign · 2π · f_rot_hz`, then each `(t_s, f_rot_hz, ramp_s)` change in time order.
    /// `sign` is +1 for IMU1 and −1 for IMU2.
    pub fn scheduled(
        sign: f64,
        spinup_start_s: f64,
        spinup_s: f64,
        f_rot_hz: f64,
        changes: impl IntoIterator<Item = (f64, f64, f64)>,
    ) -> Self {
        let mut k = Self::at_rest();
        k.push_ramp(spinup_start_s, sign * 2.0 * PI * f_rot_hz, spinup_s);
        for (t_s, f, ramp_s) in changes {
            k.push_ramp(t_s, sign * 2.0 * PI * f, ramp_s);
        }
        k
    }

    /// From `t0_s` on, ramp (raised cosine over `ramp_s`) from whatever rate the platform has
    /// at `t0_s` to `rate_rad_s`. Ramps must be pushed in time order; a ramp that starts
    /// before an earlier one finished takes over smoothly in angle and rate. A `t0_s` earlier
    /// than the last ramp's start is moved to it.
    pub fn push_ramp(&mut self, t0_s: f64, rate_rad_s: f64, ramp_s: f64) {
        let last_t0 = self.segments.last().map_or(f64::NEG_INFINITY, |s| s.t0_s);
        let t0_s = t0_s.max(last_t0);
        let now = self.state_at(t0_s);
        let seg = RateSegment {
            t0_s,
            angle0_rad: now.angle_rad,
            rate0_rad_s: now.rate_rad_s,
            rate1_rad_s: rate_rad_s,
            ramp_s: ramp_s.max(0.0),
        };
        if self.segments.last().is_some_and(|s| s.t0_s == t0_s) {
            *self.segments.last_mut().expect("non-empty") = seg;
        } else {
            self.segments.push(seg);
        }
    }

    /// The rate this platform is heading for (the last ramp's target), rad/s.
    pub fn target_rate_rad_s(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.rate1_rad_s)
    }

    /// The commanded rate at `t_s`: the target of the ramp in force then, rad/s.
    #[inline]
    pub fn commanded_rate_at(&self, t_s: f64) -> f64 {
        let i = self.segments.partition_point(|s| s.t0_s <= t_s).max(1) - 1;
        self.segments[i].rate1_rad_s
    }

    /// Angle, rate and angular acceleration at `t_s`.
    #[inline]
    pub fn state_at(&self, t_s: f64) -> PlatformState {
        let i = self.segments.partition_point(|s| s.t0_s <= t_s).max(1) - 1;
        self.segments[i].at(t_s)
    }
}

/// Cumulative signed step count of a platform at angle `angle_rad`: the nearest whole
/// microstep, `round(θ · steps_per_revolution / 2π)` (inverse of
/// [`rims_core::frames::platform_angle_from_steps`] up to half a step).
#[inline]
pub fn steps_from_angle(angle_rad: f64, steps_per_revolution: u32) -> i64 {
    (angle_rad * steps_per_revolution as f64 / (2.0 * PI)).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spin_up_reaches_the_rate_and_angle_is_the_integral() {
        let k = PlatformKinematics::scheduled(-1.0, 5.0, 5.0, 1.0, [(60.0, 1.35, 2.0)]);
        assert_eq!(k.state_at(3.0), PlatformState::default());
        let s = k.state_at(20.0);
        assert!((s.rate_rad_s + 2.0 * PI).abs() < 1e-12);
        // angle: average rate over the ramp × ramp + constant part
        assert!((s.angle_rad + 2.0 * PI * (2.5 + 10.0)).abs() < 1e-9);
        assert!((k.state_at(70.0).rate_rad_s + 2.0 * PI * 1.35).abs() < 1e-12);
        // numerical integration of the rate and differentiation agree with the closed form
        let (mut t, dt) = (0.0, 1e-3);
        let mut angle = 0.0;
        while t < 80.0 {
            let a = k.state_at(t);
            let b = k.state_at(t + dt);
            angle += 0.5 * (a.rate_rad_s + b.rate_rad_s) * dt;
            assert!(((b.rate_rad_s - a.rate_rad_s) / dt - a.accel_rad_s2).abs() < 1e-2);
            t += dt;
        }
        assert!((angle - k.state_at(t).angle_rad).abs() < 1e-6);
    }

    #[test]
    fn overlapping_ramps_stay_continuous() {
        let mut k = PlatformKinematics::at_rest();
        k.push_ramp(1.0, 6.0, 2.0);
        k.push_ramp(2.0, -3.0, 1.0);
        let (a, b) = (k.state_at(2.0 - 1e-9), k.state_at(2.0 + 1e-9));
        assert!((a.angle_rad - b.angle_rad).abs() < 1e-7);
        assert!((a.rate_rad_s - b.rate_rad_s).abs() < 1e-6);
        assert_eq!(k.target_rate_rad_s(), -3.0);
    }

    #[test]
    fn steps_round_trip_with_core() {
        let n = 3200;
        for steps in [0_i64, 1, 799, 800, -1, -3199, 123_456] {
            let angle = steps as f64 * 2.0 * PI / n as f64;
            assert_eq!(steps_from_angle(angle, n), steps);
            let core = rims_core::frames::platform_angle_from_steps(steps, n);
            assert!(rims_core::frames::wrap_pi(core - angle).abs() < 1e-9);
        }
    }
}
