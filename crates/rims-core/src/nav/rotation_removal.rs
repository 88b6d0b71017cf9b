//! Stage 4 — removal of the rotation component from the trolley-frame horizontal
//! accelerations of both IMUs.
//!
//! In the trolley frame every constant body-frame error (accelerometer bias, centripetal
//! `−θ̇² r` from the lever arm, Coriolis and tangential terms) turns into a tone at
//! `f_rot = |ω_rot|/2π` ([`crate::frames`]). One [`crate::filter::RotationFilter`] design
//! (Butterworth band stop about `f_rot`, TPT sections that tolerate per-sample retuning)
//! drives four channel states: x and y of IMU1 and IMU2. Live, it is retuned every sample
//! from the smoothed measured rate; offline, [`zero_phase_accels`] runs the same filter
//! forward and backward along the recorded rate track. [`FilterTracking::Fixed`] keeps the
//! filter at one frequency, to show what a filter that does not follow the rate costs.

use crate::filter::{zero_phase, FilterError, RotationFilter, RotationFilterSpec};
use serde::{Deserialize, Serialize};

/// How the filter follows the rotation rate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterTracking {
    /// Retuned every sample from the measured, smoothed `ω_rot`.
    Retuned,
    /// Fixed at this rotation frequency, Hz.
    Fixed(f64),
}

/// The rotation filter's configuration (relative to `f_rot`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RotationFilterConfig {
    /// Prototype order of the band stop about `f_rot`.
    pub order: usize,
    /// Band edges relative to `f_rot`.
    pub band: [f64; 2],
    /// Prototype order of an optional band stop about `2·f_rot` (0 = none).
    pub second_harmonic_order: usize,
    /// How the filter follows the rate.
    pub tracking: FilterTracking,
    /// Rates below this are clamped (a stopped platform), Hz.
    pub min_f_rot_hz: f64,
}

impl Default for RotationFilterConfig {
    fn default() -> Self {
        Self {
            order: 2,
            band: [0.95, 1.0526],
            second_harmonic_order: 0,
            tracking: FilterTracking::Retuned,
            min_f_rot_hz: 0.05,
        }
    }
}

impl RotationFilterConfig {
    /// The filter team's spec for this configuration.
    pub fn spec(&self) -> RotationFilterSpec {
        let mut s = RotationFilterSpec::bandstop(self.order, self.band);
        if self.second_harmonic_order > 0 {
            s = s.with_second_harmonic(self.second_harmonic_order, self.band);
        }
        s.min_f_rot_hz = self.min_f_rot_hz;
        s
    }

    /// The frequency the filter is tuned to for a measured smoothed rate.
    #[inline]
    pub fn f_rot_for(&self, omega_rot_smoothed_rad_s: f64) -> f64 {
        match self.tracking {
            FilterTracking::Retuned => omega_rot_smoothed_rad_s.abs() / crate::frames::TAU,
            FilterTracking::Fixed(f) => f,
        }
    }
}

/// The causal four-channel remover (x, y of IMU1, then x, y of IMU2).
#[derive(Clone, Debug)]
pub struct RotationRemover {
    cfg: RotationFilterConfig,
    filter: RotationFilter,
    state: crate::filter::BankState,
    started: bool,
}

impl RotationRemover {
    /// Build for IMU sample rate `fs_hz` (allocates once).
    pub fn new(cfg: &RotationFilterConfig, fs_hz: f64) -> Result<Self, FilterError> {
        let spec = cfg.spec();
        let filter = RotationFilter::new(&spec, fs_hz, cfg.f_rot_for(crate::frames::TAU))?;
        let state = filter.new_state(4);
        Ok(Self {
            cfg: *cfg,
            filter,
            state,
            started: false,
        })
    }

    /// Filter one frame `[a1x, a1y, a2x, a2y]` (m/s², trolley frame) in place, retuned to
    /// the smoothed measured rate. The first frame initialises the state at rest on itself.
    #[inline]
    pub fn process(&mut self, omega_rot_smoothed_rad_s: f64, frame: &mut [f64; 4]) {
        self.retune(omega_rot_smoothed_rad_s);
        self.filter(frame);
    }

    /// The first half of [`RotationRemover::process`]: retune to the smoothed measured rate
    /// as soon as it is known, so that the coefficients' divisions overlap the work that
    /// produces the frame; then [`RotationRemover::filter`]. Always inlined, like
    /// [`RotationRemover::filter`].
    #[inline(always)]
    pub fn retune(&mut self, omega_rot_smoothed_rad_s: f64) {
        self.filter
            .retune_live4(self.cfg.f_rot_for(omega_rot_smoothed_rad_s));
    }

    /// The second half of [`RotationRemover::process`]: filter one frame in place with the
    /// tuning of the last [`RotationRemover::retune`]. Always inlined: the kernels'
    /// multiply-adds are fused, and so compiled for hardware FMA only in the caller's copy
    /// built for it (the live drain's AVX2 + FMA copy); out of line, in a baseline build,
    /// each would be a call to the C library's `fma`.
    #[inline(always)]
    pub fn filter(&mut self, frame: &mut [f64; 4]) {
        if !self.started {
            self.state.init_steady(frame);
            self.started = true;
        }
        self.filter.process_live4(&mut self.state, frame);
    }

    /// The frequency the filter is currently tuned to, Hz.
    pub fn f_rot_hz(&self) -> f64 {
        self.filter.f_rot_hz()
    }
}

/// Offline: zero-phase (forward–backward) filtering of interleaved frames
/// `[a1x, a1y, a2x, a2y]` along the per-sample smoothed rate track.
pub fn zero_phase_accels(
    cfg: &RotationFilterConfig,
    fs_hz: f64,
    omega_rot_smoothed_rad_s: &[f64],
    frames: &mut [f64],
) -> Result<(), FilterError> {
    let f: Vec<f64> = omega_rot_smoothed_rad_s
        .iter()
        .map(|&w| cfg.f_rot_for(w))
        .collect();
    zero_phase(&cfg.spec(), fs_hz, &f, 4, frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::TAU;

    /// A body-frame bias on a platform whose rate changes is removed while the trolley's
    /// own slow acceleration passes, both causally and zero-phase.
    #[test]
    fn removes_rotating_bias_and_keeps_slow_motion() {
        let fs = 100.0;
        let n = 6000;
        let mut theta = 0.0f64;
        let mut rates = Vec::new();
        let mut frames = Vec::new();
        let mut slow = Vec::new();
        for k in 0..n {
            let t = k as f64 / fs;
            let w = TAU * (1.0 + 0.35 * (TAU * t / 40.0).sin());
            theta += w / fs;
            let s = 0.2 * (TAU * 0.05 * t).sin();
            let b = [0.05 * theta.cos(), 0.05 * theta.sin()];
            rates.push(w);
            slow.push(s);
            frames.extend_from_slice(&[s + b[0], b[1], s + b[0], -b[1]]);
        }
        let cfg = RotationFilterConfig::default();
        let mut causal = frames.clone();
        let mut rm = RotationRemover::new(&cfg, fs).unwrap();
        for (k, fr) in causal.chunks_exact_mut(4).enumerate() {
            let mut f = [fr[0], fr[1], fr[2], fr[3]];
            rm.process(rates[k], &mut f);
            fr.copy_from_slice(&f);
        }
        zero_phase_accels(&cfg, fs, &rates, &mut frames).unwrap();
        let mut worst_zp: f64 = 0.0;
        let mut worst_c: f64 = 0.0;
        for k in 1000..n - 1000 {
            worst_zp = worst_zp.max((frames[4 * k] - slow[k]).abs());
            worst_zp = worst_zp.max(frames[4 * k + 1].abs());
            worst_c = worst_c.max(causal[4 * k + 1].abs());
        }
        assert!(worst_zp < 2e-3, "zero-phase residue {worst_zp}");
        assert!(worst_c < 5e-3, "causal residue {worst_c}");
    }
}
