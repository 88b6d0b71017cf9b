//! Smoothers of the platform rate: a first-order low-pass and a steadiness detector built
//! on two of them.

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

    /// A plain reference smoother (a `smoothing` flag tested per sample): the bits
    /// `OnePole` must reproduce.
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
