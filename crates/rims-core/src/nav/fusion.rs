//! Stage 5 — counter-rotation fusion of the z gyros and the combination of the two IMUs.
//!
//! With `ω_z,i = ψ̇ + θ̇_i` ([`crate::frames`]), the pair gives the platform rate
//! `ω_rot = (ω_z,1 − ω_z,2)/2` (paper eq. 4) and the trolley's turn rate
//! `ω_motion = ω_z,1 − ω_rot = (ω_z,1 + ω_z,2)/2` (eq. 5), via
//! [`crate::frames::split_counter_rotation`]. Any gyro error proportional to the platform
//! rate with opposite sign on the two platforms cancels exactly in `ω_motion`. The
//! single-IMU heading rate is `ω_z,1 − θ̇_1` with `θ̇_1` from the step counts.
//!
//! An accelerometer at trolley-frame position `P` on a trolley turning at `ψ̇` sees, besides
//! the acceleration of the trolley origin, the turning terms `ψ̈ ẑ×P − ψ̇² P`
//! ([`turning_accel_trolley`]). For the pair at `±baseline/2` they cancel in the mean, which
//! is the acceleration of the baseline's midpoint `M`; [`origin_accel_from_point`] moves any
//! point's acceleration to the trolley origin.

pub use crate::frames::split_counter_rotation;

/// Turning acceleration `ψ̈ ẑ×P − ψ̇² P` of a point at trolley-frame position `p_m`, m/s².
#[inline]
pub fn turning_accel_trolley(p_m: [f64; 2], psi_dot_rad_s: f64, psi_ddot_rad_s2: f64) -> [f64; 2] {
    let w2 = psi_dot_rad_s * psi_dot_rad_s;
    [
        -psi_ddot_rad_s2 * p_m[1] - w2 * p_m[0],
        psi_ddot_rad_s2 * p_m[0] - w2 * p_m[1],
    ]
}

/// Acceleration of the trolley origin from that of a point at `p_m` (trolley frame).
#[inline]
pub fn origin_accel_from_point(
    accel_point_trolley_m_s2: [f64; 2],
    p_m: [f64; 2],
    psi_dot_rad_s: f64,
    psi_ddot_rad_s2: f64,
) -> [f64; 2] {
    let t = turning_accel_trolley(p_m, psi_dot_rad_s, psi_ddot_rad_s2);
    [
        accel_point_trolley_m_s2[0] - t[0],
        accel_point_trolley_m_s2[1] - t[1],
    ]
}

/// Mean of the two IMUs' trolley-frame horizontal accelerations: the acceleration of the
/// baseline's midpoint, with the turning terms at `±baseline/2` cancelled.
#[inline]
pub fn pair_mean(a1: [f64; 2], a2: [f64; 2]) -> [f64; 2] {
    [0.5 * (a1[0] + a2[0]), 0.5 * (a1[1] + a2[1])]
}

/// A first-order low-pass `y += (x − y)·(1 − e^{−dt/τ})`, used to smooth `ω_rot`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnePole {
    tau_s: f64,
    y: f64,
    /// Whether `y` holds a sample.
    started: bool,
    // coefficient cache: `exp` only when the sample interval changes. `last_dt` is the
    // interval `last_a` belongs to, NaN (equal to nothing) while the next sample is not
    // smoothed with a cached coefficient (before the first sample, or τ = 0), so that a
    // sample at the cached interval costs one comparison
    last_dt: f64,
    last_a: f64,
}

impl OnePole {
    /// A smoother with time constant `tau_s` (0 = pass through).
    pub fn new(tau_s: f64) -> Self {
        Self {
            tau_s: tau_s.max(0.0),
            y: 0.0,
            started: false,
            last_dt: f64::NAN,
            last_a: 1.0,
        }
    }

    /// Feed one sample taken `dt_s` after the previous one.
    #[inline]
    pub fn update(&mut self, x: f64, dt_s: f64) -> f64 {
        if dt_s == self.last_dt {
            // started, τ > 0, and the interval of the cached coefficient
            let y = self.y + (x - self.y) * self.last_a;
            self.y = y;
            return y;
        }
        self.update_slow(x, dt_s)
    }

    /// [`OnePole::update`] when the cached coefficient does not apply.
    #[cold]
    #[inline(never)]
    fn update_slow(&mut self, x: f64, dt_s: f64) -> f64 {
        let y = if self.started && self.tau_s > 0.0 {
            self.last_dt = dt_s;
            self.last_a = 1.0 - (-dt_s / self.tau_s).exp();
            self.y + (x - self.y) * self.last_a
        } else {
            // the first sample, or no smoothing (τ = 0): pass through
            self.started = true;
            x
        };
        self.y = y;
        y
    }

    /// The current output.
    pub fn value(&self) -> Option<f64> {
        self.started.then_some(self.y)
    }
}

/// Whether the platform rate is steady: a fast and a slow smoother of `ω_rot` agree. The
/// fast one is the caller's (the pipeline's smoothed `ω_rot`, which drives the filter), the
/// slow one is the detector's own.
#[derive(Clone, Copy, Debug)]
pub struct RateSteadiness {
    slow: OnePole,
    steady_for_s: f64,
}

impl RateSteadiness {
    /// A detector whose slow smoother has the time constant `slow_tau_s`.
    pub fn new(slow_tau_s: f64) -> Self {
        Self {
            slow: OnePole::new(slow_tau_s),
            steady_for_s: 0.0,
        }
    }

    /// Feed `ω_rot` and the fast smoother's output `fast_rad_s` for the same sample;
    /// returns how long (s) the rate has been steady.
    #[inline]
    pub fn update(&mut self, fast_rad_s: f64, omega_rot_rad_s: f64, dt_s: f64) -> f64 {
        let f = fast_rad_s;
        let s = self.slow.update(omega_rot_rad_s, dt_s);
        if (f - s).abs() < 0.01 * s.abs() + 0.005 {
            self.steady_for_s += dt_s;
        } else {
            self.steady_for_s = 0.0;
        }
        self.steady_for_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Opposite-sign rotation-correlated gyro errors (`±k·ω_r`, plus a common turn rate)
    /// cancel exactly in the pair, while IMU1 alone keeps `k·ω_r`.
    #[test]
    fn opposite_sign_rotation_errors_cancel_in_the_pair() {
        for &(psi_dot, wr, k) in &[
            (0.1, std::f64::consts::TAU, 6e-5),
            (-0.3, 3.0, -2e-4),
            (0.0, 25.1, 1e-3),
        ] {
            let w1 = psi_dot + wr + k * wr;
            let w2 = psi_dot - wr - k * wr;
            let (rot, motion) = split_counter_rotation(w1, w2);
            assert_eq!(motion, 0.5 * (w1 + w2));
            assert!((motion - psi_dot).abs() < 1e-15, "{motion} vs {psi_dot}");
            assert!((rot - wr * (1.0 + k)).abs() < 1e-12);
            let single = w1 - wr;
            assert!((single - psi_dot - k * wr).abs() < 1e-12);
        }
    }

    #[test]
    fn turning_terms_cancel_at_symmetric_baseline() {
        let (w, wd) = (0.4, -0.3);
        let p1 = [0.0, 0.25];
        let p2 = [0.0, -0.25];
        let a_origin = [0.1, w * 0.35];
        let t1 = turning_accel_trolley(p1, w, wd);
        let t2 = turning_accel_trolley(p2, w, wd);
        let a1 = [a_origin[0] + t1[0], a_origin[1] + t1[1]];
        let a2 = [a_origin[0] + t2[0], a_origin[1] + t2[1]];
        let m = pair_mean(a1, a2);
        assert!((m[0] - a_origin[0]).abs() < 1e-15 && (m[1] - a_origin[1]).abs() < 1e-15);
        // centripetal points inwards: at the left point (+y) while turning, −ψ̇²·P
        assert!((t1[1] + w * w * 0.25).abs() < 1e-15);
        let back = origin_accel_from_point(a1, p1, w, wd);
        assert!((back[0] - a_origin[0]).abs() < 1e-15);
    }

    /// The smoother as it was before session 5 (a `smoothing` flag tested per sample),
    /// kept as the reference for the bits.
    struct OldOnePole {
        tau_s: f64,
        y: f64,
        smoothing: bool,
        last_dt: f64,
        last_a: f64,
    }

    impl OldOnePole {
        fn update(&mut self, x: f64, dt_s: f64) -> f64 {
            let y = if self.smoothing {
                if dt_s != self.last_dt {
                    self.last_dt = dt_s;
                    self.last_a = 1.0 - (-dt_s / self.tau_s).exp();
                }
                self.y + (x - self.y) * self.last_a
            } else {
                self.smoothing = self.tau_s > 0.0;
                x
            };
            self.y = y;
            y
        }
    }

    /// Same outputs, bit for bit, as the reference: constant, changing, zero and NaN
    /// intervals, with and without smoothing.
    #[test]
    fn one_pole_matches_the_reference() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for tau in [0.0, 0.05, 0.1, 1.0] {
            let mut new = OnePole::new(tau);
            let mut old = OldOnePole {
                tau_s: tau,
                y: 0.0,
                smoothing: false,
                last_dt: f64::NAN,
                last_a: 1.0,
            };
            assert_eq!(new.value(), None);
            for k in 0..5000 {
                let dt = match (k / 100) % 5 {
                    0 => 0.01,
                    1 => 0.005 + 0.01 * rnd(),
                    2 if k % 7 == 0 => 0.0,
                    3 if k % 50 == 0 => f64::NAN,
                    _ => 0.01,
                };
                let x = rnd() - 0.5;
                let (a, b) = (new.update(x, dt), old.update(x, dt));
                assert!(
                    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                    "{k}"
                );
                assert_eq!(new.value().map(f64::to_bits), Some(a.to_bits()));
                if a.is_nan() {
                    // restart both after a NaN interval poisoned the state
                    new = OnePole::new(tau);
                    old.y = 0.0;
                    old.smoothing = false;
                    old.last_dt = f64::NAN;
                }
            }
        }
    }

    #[test]
    fn one_pole_converges() {
        let mut f = OnePole::new(0.1);
        let mut y = f.update(0.0, 0.01);
        for _ in 0..1000 {
            y = f.update(1.0, 0.01);
        }
        assert!((y - 1.0).abs() < 1e-12);
    }
}
