//! Stage 8 — stop detection and the zero-velocity update (ZUPT).
//!
//! **Detection.** A sample is *quiet* when, over a window centred on it, the mean
//! trolley-frame acceleration (minus the level correction) and the mean turn rate (minus the
//! gyro error) are below thresholds and the encoder (when present) did not move. A sample is
//! *stationary* when every sample within `±margin` of it is quiet and the mechanised speed is
//! low (a trolley cruising at constant speed is as quiet as one standing). The detector is
//! streaming with a fixed look-ahead of `half_window + margin` samples, so the live pipeline
//! runs it with that latency and reprocessing uses the very same code.
//!
//! **Correction (paper, section 1).** Between the end of one stop (`t₀`) and the start of the
//! next (`t₁`) the velocity error is modelled as linear, `δv(t) = e·(t − t₀)/(t₁ − t₀)`,
//! where `e` is the velocity computed at `t₁` (which must be zero). Subtracting it and
//! re-integrating position removes any constant accelerometer error exactly.
//! [`linear_velocity_correction`] does the offline re-integration; [`SegmentAccumulator`] the
//! causal closed form (the position correction `e·Σ τ̄_k dt_k / T`).

use crate::dsp::ring::Ring;
use crate::time::TimestampNs;
use serde::Serialize;

/// Stop-detector thresholds.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct StopConfig {
    /// Half the centred averaging window, s.
    pub half_window_s: f64,
    /// Erosion margin: a stationary sample needs quiet neighbours this far on both sides, s.
    pub margin_s: f64,
    /// Threshold on the window-mean horizontal acceleration, m/s².
    pub accel_threshold_m_s2: f64,
    /// Threshold on the window-mean turn rate, rad/s.
    pub gyro_threshold_rad_s: f64,
    /// Threshold on the window's acceleration standard deviation before the level is
    /// known (first stop), m/s².
    pub accel_std_threshold_m_s2: f64,
    /// Threshold on the mechanised speed when entering a stop, m/s (not applied before the
    /// first stop — recordings start at rest — nor when an encoder decides).
    pub speed_threshold_m_s: f64,
    /// Encoder movement over the window that still counts as standing, ticks.
    pub encoder_threshold_ticks: f64,
}

impl Default for StopConfig {
    fn default() -> Self {
        Self {
            half_window_s: 0.25,
            margin_s: 0.1,
            accel_threshold_m_s2: 0.03,
            accel_std_threshold_m_s2: 0.05,
            gyro_threshold_rad_s: 0.01,
            speed_threshold_m_s: 0.1,
            encoder_threshold_ticks: 0.5,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct WinSample {
    a: [f64; 2],
    w: f64,
    /// The encoder count when `has_enc` (else 0).
    enc: f64,
    has_enc: bool,
    check_accel: bool,
}

impl WinSample {
    /// What the window's storage is filled with before it holds samples.
    const BLANK: Self = Self {
        a: [0.0; 2],
        w: 0.0,
        enc: 0.0,
        has_enc: false,
        check_accel: false,
    };
}

/// The window's running sums are recomputed from the window every this many samples, so
/// that the rounding of the add-newest/subtract-oldest updates cannot accumulate (a drift
/// of at most a few thousand ulp of the sums, far below any threshold); deterministic, as
/// it depends on the sample count only.
const REBASE_EVERY: u32 = 4096;

/// Streaming quietness detector with a centred window (see the module docs).
///
/// Per sample it costs O(1): running sums over the window (newest added, oldest
/// subtracted, periodically recomputed, see `REBASE_EVERY`), counts of the samples
/// without an accelerometer test or without an encoder count, and the encoder test on the
/// window's first and last count.
#[derive(Clone, Debug)]
pub struct QuietDetector {
    cfg: StopConfig,
    half: usize,
    margin: usize,
    win: Ring<WinSample>,
    /// `1 / (2·half + 1)`, the full window's length.
    inv_len: f64,
    sum_a: [f64; 2],
    sum_aa: [f64; 2],
    sum_w: f64,
    /// Samples since the sums were last recomputed.
    since_rebase: u32,
    unchecked: usize,
    /// Window samples without a (fresh) encoder count.
    no_encoder: usize,
    run: usize,
    /// Consecutive windows the encoder test applied to.
    encoder_run: usize,
}

impl QuietDetector {
    /// A detector for samples `dt_s` apart.
    pub fn new(cfg: StopConfig, dt_s: f64) -> Self {
        let half = ((cfg.half_window_s / dt_s).round() as usize).max(1);
        let margin = (cfg.margin_s / dt_s).round() as usize;
        Self {
            cfg,
            half,
            margin,
            win: Ring::new(2 * half + 1, WinSample::BLANK),
            inv_len: 1.0 / (2 * half + 1) as f64,
            sum_a: [0.0; 2],
            sum_aa: [0.0; 2],
            sum_w: 0.0,
            since_rebase: 0,
            unchecked: 0,
            no_encoder: 0,
            // recordings start at rest: the first quiet window counts at once
            run: 2 * margin,
            encoder_run: 0,
        }
    }

    /// Raise the accelerometer thresholds above the white noise of the tested acceleration
    /// (`accel_noise_m_s2_sqrt_hz`, its density per axis; `None`: unknown, the configured
    /// thresholds stay). A still sensor's window then passes the tests whatever its noise: the
    /// spread test (before the level is known) needs at least 1.5 × the two axes' expected
    /// window standard deviation `√2·σ` (a window's sample standard deviation scatters by
    /// about 10 %), the mean test 4 × the standard deviation `σ/√n` of a window mean per
    /// axis (a false "moving" about once in e⁸ windows), with `σ = density·√(1/dt)` the
    /// per-sample noise. Without this a noisy sensor (10 × the default white noise) breaks
    /// the initial static period into pieces, and a navigator aligned once (`rims_single`)
    /// aligns on the first piece alone.
    pub fn with_accel_noise(mut self, accel_noise_m_s2_sqrt_hz: Option<f64>, dt_s: f64) -> Self {
        if let (Some(d), true) = (accel_noise_m_s2_sqrt_hz, dt_s > 0.0) {
            let sigma = d / dt_s.sqrt();
            let n = (2 * self.half + 1) as f64;
            let c = &mut self.cfg;
            c.accel_std_threshold_m_s2 = c
                .accel_std_threshold_m_s2
                .max(1.5 * std::f64::consts::SQRT_2 * sigma);
            c.accel_threshold_m_s2 = c.accel_threshold_m_s2.max(4.0 * sigma / n.sqrt());
        }
        self
    }

    /// The accelerometer thresholds in use `(mean test, spread test)`, m/s².
    pub fn accel_thresholds_m_s2(&self) -> (f64, f64) {
        (
            self.cfg.accel_threshold_m_s2,
            self.cfg.accel_std_threshold_m_s2,
        )
    }

    /// The look-ahead (latency) in samples: the flag for sample `j − lag()` is known once
    /// sample `j` was pushed.
    pub fn lag(&self) -> usize {
        self.half + self.margin
    }

    /// Whether the encoder test applied to every window behind the latest flag (every
    /// sample in them had a fresh encoder count): then the encoder, not the mechanised
    /// speed, tells a standing trolley from one cruising smoothly.
    #[inline]
    pub fn encoder_decides(&self) -> bool {
        self.encoder_run > 2 * self.margin
    }

    /// Push sample `j`; returns whether sample `j − lag()` is stationary (`None` while the
    /// window is still filling). `level` is the current level correction (`None` before the
    /// first stop: then the window's standard deviation is tested instead of its mean);
    /// `check_accel` is false while the platform rate is changing (spin-up), when the
    /// filtered acceleration carries transients; `gyro_error` is the current turn-rate error.
    /// `encoder_count` is `None` without an encoder and while it is stale (held): a window
    /// with such a sample gets the IMU criteria only (see [`Self::encoder_decides`]).
    #[inline(always)]
    pub fn push(
        &mut self,
        accel_trolley_m_s2: [f64; 2],
        turn_rate_rad_s: f64,
        encoder_count: Option<f64>,
        level_m_s2: Option<[f64; 2]>,
        check_accel: bool,
        gyro_error_rad_s: f64,
    ) -> Option<bool> {
        let s = WinSample {
            a: accel_trolley_m_s2,
            w: turn_rate_rad_s,
            enc: encoder_count.unwrap_or(0.0),
            has_enc: encoder_count.is_some(),
            check_accel,
        };
        let a = s.a;
        match self.win.push(s) {
            Some(old) => {
                for (i, (&x, &o)) in a.iter().zip(&old.a).enumerate() {
                    self.sum_a[i] += x - o;
                    self.sum_aa[i] += x * x - o * o;
                }
                self.sum_w += s.w - old.w;
                // counts of `!check_accel` and `!has_enc`: + the oldest's flag − the newest's
                self.unchecked =
                    self.unchecked + usize::from(old.check_accel) - usize::from(s.check_accel);
                self.no_encoder =
                    self.no_encoder + usize::from(old.has_enc) - usize::from(s.has_enc);
                self.since_rebase += 1;
                if self.since_rebase >= REBASE_EVERY {
                    self.rebase();
                }
            }
            None => {
                for (i, &x) in a.iter().enumerate() {
                    self.sum_a[i] += x;
                    self.sum_aa[i] += x * x;
                }
                self.sum_w += s.w;
                self.unchecked += usize::from(!s.check_accel);
                self.no_encoder += usize::from(!s.has_enc);
                if !self.win.is_full() {
                    return None;
                }
            }
        }
        Some(self.verdict(s, level_m_s2, gyro_error_rad_s))
    }

    /// The tests on the full window whose newest sample is `newest`.
    #[inline(always)]
    fn verdict(
        &mut self,
        newest: WinSample,
        level_m_s2: Option<[f64; 2]>,
        gyro_error_rad_s: f64,
    ) -> bool {
        let inv_n = self.inv_len;
        let w = self.sum_w * inv_n - gyro_error_rad_s;
        let mut quiet = w.abs() < self.cfg.gyro_threshold_rad_s;
        if self.unchecked == 0 {
            let m = [self.sum_a[0] * inv_n, self.sum_a[1] * inv_n];
            quiet &= match level_m_s2 {
                Some(l) => {
                    let (ax, ay) = (m[0] - l[0], m[1] - l[1]);
                    (ax * ax + ay * ay).sqrt() < self.cfg.accel_threshold_m_s2
                }
                None => {
                    let var = (self.sum_aa[0] * inv_n - m[0] * m[0]).max(0.0)
                        + (self.sum_aa[1] * inv_n - m[1] * m[1]).max(0.0);
                    var.sqrt() < self.cfg.accel_std_threshold_m_s2
                }
            };
        }
        // every window sample has a fresh count: the encoder must not have moved
        let encoder_tested = self.no_encoder == 0;
        if encoder_tested {
            let first = self.win.front().map_or(newest.enc, |s| s.enc);
            quiet &= (newest.enc - first).abs() <= self.cfg.encoder_threshold_ticks;
            self.encoder_run += 1;
        } else {
            self.encoder_run = 0;
        }
        self.run = if quiet { self.run + 1 } else { 0 };
        self.run > 2 * self.margin
    }

    /// Recompute the running sums from the window (oldest to newest).
    #[cold]
    #[inline(never)]
    fn rebase(&mut self) {
        self.since_rebase = 0;
        let (mut sa, mut saa, mut sw) = ([0.0; 2], [0.0; 2], 0.0);
        for i in 0..self.win.len() {
            if let Some(s) = self.win.get_ref(i) {
                for k in 0..2 {
                    sa[k] += s.a[k];
                    saa[k] += s.a[k] * s.a[k];
                }
                sw += s.w;
            }
        }
        self.sum_a = sa;
        self.sum_aa = saa;
        self.sum_w = sw;
    }
}

/// Causal ZUPT bookkeeping over one motion segment: accumulates `Σ τ̄_k dt_k` with
/// `τ = t − t₀`, so that at the next stop the linear-model position correction is
/// `e · Σ τ̄ dt / T`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SegmentAccumulator {
    tau_s: f64,
    sum_tau_dt: f64,
}

impl SegmentAccumulator {
    /// Start a segment (at the end of a stop).
    pub fn start(&mut self) {
        *self = Self::default();
    }

    /// Advance by `dt_s`.
    #[inline]
    pub fn step(&mut self, dt_s: f64) {
        let tau0 = self.tau_s;
        self.tau_s += dt_s;
        self.sum_tau_dt += 0.5 * (tau0 + self.tau_s) * dt_s;
    }

    /// The position correction (to subtract) for the velocity error `e_m_s` found at the
    /// segment's end.
    pub fn position_correction(&self, e_m_s: [f64; 2]) -> [f64; 2] {
        if self.tau_s <= 0.0 {
            return [0.0; 2];
        }
        let k = self.sum_tau_dt / self.tau_s;
        [e_m_s[0] * k, e_m_s[1] * k]
    }

    /// Segment duration so far, s.
    pub fn duration_s(&self) -> f64 {
        self.tau_s
    }
}

/// Offline ZUPT: remove the linear velocity-error model from `v` over one segment
/// (`v[0]` at the previous stop's end, `v[n−1]` the velocity found at the next stop), then
/// re-integrate position from `p0` with the trapezoidal rule. `t_s` are the sample times.
/// Returns the velocity error `e` that was removed.
pub fn linear_velocity_correction(
    t_s: &[f64],
    v: &mut [[f64; 2]],
    p: &mut [[f64; 2]],
    p0: [f64; 2],
) -> [f64; 2] {
    let n = v.len();
    if n == 0 {
        return [0.0; 2];
    }
    let v0 = v[0];
    let e = [v[n - 1][0] - v0[0], v[n - 1][1] - v0[1]];
    let t0 = t_s[0];
    let span = t_s[n - 1] - t0;
    for k in 0..n {
        let f = if span > 0.0 {
            (t_s[k] - t0) / span
        } else {
            1.0
        };
        v[k][0] -= v0[0] + e[0] * f;
        v[k][1] -= v0[1] + e[1] * f;
    }
    p[0] = p0;
    for k in 1..n {
        let dt = t_s[k] - t_s[k - 1];
        p[k][0] = p[k - 1][0] + 0.5 * (v[k - 1][0] + v[k][0]) * dt;
        p[k][1] = p[k - 1][1] + 0.5 * (v[k - 1][1] + v[k][1]) * dt;
    }
    e
}

/// A ZUPT correction applied at the start of a stop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ZuptCorrection {
    /// Start of the stop.
    pub t: TimestampNs,
    /// Velocity error found and removed (east/north), m/s.
    pub velocity_error_m_s: [f64; 2],
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A true velocity profile plus a linear drift: the correction returns the truth exactly.
    #[test]
    fn zupt_removes_a_linear_velocity_drift_exactly() {
        let n = 1001;
        let t: Vec<f64> = (0..n).map(|k| k as f64 * 0.01).collect();
        let span = t[n - 1];
        let truth = |x: f64| 0.4 * (std::f64::consts::PI * x / span).sin().powi(2);
        let drift = [0.013, -0.007];
        let mut v: Vec<[f64; 2]> = t
            .iter()
            .map(|&x| {
                [
                    truth(x) + drift[0] * x / span,
                    0.5 * truth(x) + drift[1] * x / span,
                ]
            })
            .collect();
        let mut p = vec![[0.0; 2]; n];
        let e = linear_velocity_correction(&t, &mut v, &mut p, [3.0, 4.0]);
        assert!((e[0] - drift[0]).abs() < 1e-15 && (e[1] - drift[1]).abs() < 1e-15);
        let mut p_true = [3.0, 4.0];
        for k in 0..n {
            assert!((v[k][0] - truth(t[k])).abs() < 1e-15);
            assert!((v[k][1] - 0.5 * truth(t[k])).abs() < 1e-15);
            if k > 0 {
                let dt = t[k] - t[k - 1];
                p_true[0] += 0.5 * (truth(t[k - 1]) + truth(t[k])) * dt;
                p_true[1] += 0.25 * (truth(t[k - 1]) + truth(t[k])) * dt;
            }
            assert!((p[k][0] - p_true[0]).abs() < 1e-12);
            assert!((p[k][1] - p_true[1]).abs() < 1e-12);
        }
        // the causal closed form gives the same end position
        let mut acc = SegmentAccumulator::default();
        let mut p_uncorr = [3.0, 4.0];
        let mut v_prev = [drift[0] * 0.0, 0.0];
        for k in 1..n {
            let dt = t[k] - t[k - 1];
            acc.step(dt);
            let vk = [
                truth(t[k]) + drift[0] * t[k] / span,
                0.5 * truth(t[k]) + drift[1] * t[k] / span,
            ];
            p_uncorr[0] += 0.5 * (v_prev[0] + vk[0]) * dt;
            p_uncorr[1] += 0.5 * (v_prev[1] + vk[1]) * dt;
            v_prev = vk;
        }
        let c = acc.position_correction(drift);
        assert!((p_uncorr[0] - c[0] - p[n - 1][0]).abs() < 1e-12);
        assert!((p_uncorr[1] - c[1] - p[n - 1][1]).abs() < 1e-12);
    }

    /// A still, noisy sensor (10 × the default white noise, about 0.07 m/s² per sample
    /// and axis): with the configured thresholds alone its initial static period breaks
    /// into pieces; with thresholds above its noise it is one stop.
    #[test]
    fn noise_aware_thresholds_keep_a_noisy_static_period_whole() {
        use proptest::prelude::Rng;
        use proptest::test_runner::{RngAlgorithm, TestRng};
        let dt: f64 = 0.01;
        let density = 7.07e-3;
        let sigma = density / dt.sqrt();
        let stops_of = |d: QuietDetector| {
            let mut d = d;
            let mut rng = TestRng::deterministic_rng(RngAlgorithm::ChaCha);
            // Irwin–Hall: twelve uniforms minus 6 is close to a unit normal
            let mut normal = || {
                (0..12)
                    .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
                    .sum::<f64>()
                    - 6.0
            };
            let (mut flags, mut pieces, mut prev) = (0usize, 0usize, false);
            for _ in 0..2000 {
                let a = [sigma * normal(), sigma * normal()];
                if let Some(f) = d.push(a, 0.0, None, None, true, 0.0) {
                    flags += usize::from(f);
                    pieces += usize::from(f && !prev);
                    prev = f;
                }
            }
            (pieces, flags)
        };
        let cfg = StopConfig::default();
        let (pieces, _) = stops_of(QuietDetector::new(cfg, dt));
        assert!(pieces != 1, "{pieces}");
        let aware = QuietDetector::new(cfg, dt).with_accel_noise(Some(density), dt);
        let (m, s) = aware.accel_thresholds_m_s2();
        assert!(m > 0.039 && s > 0.14, "{m} {s}");
        let (pieces, flags) = stops_of(aware);
        assert_eq!(pieces, 1);
        assert!(flags > 1900, "{flags}");
        // the default sensor's noise leaves the configured thresholds as they are
        let quiet = QuietDetector::new(cfg, dt).with_accel_noise(Some(7.07e-4), dt);
        assert_eq!(
            quiet.accel_thresholds_m_s2(),
            (cfg.accel_threshold_m_s2, cfg.accel_std_threshold_m_s2)
        );
    }

    #[test]
    fn detector_flags_a_stop_with_lag() {
        let dt = 0.01;
        let mut d = QuietDetector::new(StopConfig::default(), dt);
        let lag = d.lag();
        let mut flags = Vec::new();
        for k in 0..600 {
            // moving (accelerating) for 2 s, still for 2 s, moving for 2 s
            let a = if (200..400).contains(&k) { 0.0 } else { 0.2 };
            if let Some(f) = d.push([a, 0.0], 0.0, None, Some([0.0; 2]), true, 0.0) {
                flags.push((k - lag, f));
            }
        }
        let still: Vec<usize> = flags.iter().filter(|f| f.1).map(|f| f.0).collect();
        assert!(!still.is_empty());
        assert!(
            *still.first().unwrap() >= 200 && *still.last().unwrap() < 400,
            "{still:?}"
        );
        assert!(still.len() > 100);
    }

    /// Cruising smoothly (quiet IMU) with a moving encoder: the encoder decides "moving".
    /// While the encoder is stale (`None`: held during a gap) it neither votes "still" nor
    /// decides, so the caller falls back to the IMU criteria and the mechanised speed; once
    /// fresh over whole windows again, it decides again.
    #[test]
    fn stale_encoder_does_not_vote_still() {
        let dt = 0.01;
        let mut d = QuietDetector::new(StopConfig::default(), dt);
        let lag = d.lag();
        let mut out = Vec::new();
        for k in 0..600usize {
            // 0.5 m/s at 6366 counts/m; the encoder stale over samples 200..300
            let enc = (!(200..300).contains(&k)).then_some(k as f64 * dt * 0.5 * 6366.0);
            if let Some(f) = d.push([0.0, 0.0], 0.0, enc, Some([0.0; 2]), true, 0.0) {
                out.push((k - lag, f, d.encoder_decides()));
            }
        }
        for &(k, quiet, decides) in &out {
            // skip the start and the gap's edges (windows and erosion reaching across them)
            let near = |e: usize| k.abs_diff(e) < 2 * lag;
            if k < 2 * lag || near(200) || near(300) {
                continue;
            }
            let fresh = !(200..300).contains(&k);
            assert_eq!(decides, fresh, "sample {k}");
            // fresh: the encoder says moving; stale: only the (quiet) IMU criteria
            assert_eq!(quiet, !fresh, "sample {k}");
        }
        assert!(out.iter().any(|o| o.1) && out.iter().any(|o| o.2));
    }

    /// A plain reference detector (plain running sums, `Option` counts in the window): the
    /// flags the detector must reproduce.
    struct OldDetector {
        cfg: StopConfig,
        margin: usize,
        win: Ring<(WinSample, Option<f64>)>,
        inv_len: f64,
        sum_a: [f64; 2],
        sum_aa: [f64; 2],
        sum_w: f64,
        unchecked: usize,
        no_encoder: usize,
        run: usize,
        encoder_run: usize,
    }

    impl OldDetector {
        fn new(cfg: StopConfig, dt_s: f64) -> Self {
            let half = ((cfg.half_window_s / dt_s).round() as usize).max(1);
            let margin = (cfg.margin_s / dt_s).round() as usize;
            Self {
                cfg,
                margin,
                win: Ring::new(2 * half + 1, (WinSample::BLANK, None)),
                inv_len: 1.0 / (2 * half + 1) as f64,
                sum_a: [0.0; 2],
                sum_aa: [0.0; 2],
                sum_w: 0.0,
                unchecked: 0,
                no_encoder: 0,
                run: 2 * margin,
                encoder_run: 0,
            }
        }

        fn push(
            &mut self,
            a: [f64; 2],
            w: f64,
            enc: Option<f64>,
            level: Option<[f64; 2]>,
            check_accel: bool,
            gyro_error: f64,
        ) -> Option<(bool, bool)> {
            let s = WinSample {
                a,
                w,
                enc: 0.0,
                has_enc: false,
                check_accel,
            };
            if let Some((old, old_enc)) = self.win.push((s, enc)) {
                for i in 0..2 {
                    self.sum_a[i] -= old.a[i];
                    self.sum_aa[i] -= old.a[i] * old.a[i];
                }
                self.sum_w -= old.w;
                self.unchecked -= usize::from(!old.check_accel);
                self.no_encoder -= usize::from(old_enc.is_none());
            }
            for i in 0..2 {
                self.sum_a[i] += s.a[i];
                self.sum_aa[i] += s.a[i] * s.a[i];
            }
            self.sum_w += s.w;
            self.unchecked += usize::from(!s.check_accel);
            self.no_encoder += usize::from(enc.is_none());
            if !self.win.is_full() {
                return None;
            }
            let inv_n = self.inv_len;
            let w = self.sum_w * inv_n - gyro_error;
            let mut quiet = w.abs() < self.cfg.gyro_threshold_rad_s;
            if self.unchecked == 0 {
                let m = [self.sum_a[0] * inv_n, self.sum_a[1] * inv_n];
                quiet &= match level {
                    Some(l) => {
                        let (ax, ay) = (m[0] - l[0], m[1] - l[1]);
                        (ax * ax + ay * ay).sqrt() < self.cfg.accel_threshold_m_s2
                    }
                    None => {
                        let var = (self.sum_aa[0] * inv_n - m[0] * m[0]).max(0.0)
                            + (self.sum_aa[1] * inv_n - m[1] * m[1]).max(0.0);
                        var.sqrt() < self.cfg.accel_std_threshold_m_s2
                    }
                };
            }
            let mut encoder_tested = false;
            if let (0, Some(first), Some(last)) = (
                self.no_encoder,
                self.win.get_ref(0).and_then(|s| s.1),
                self.win.last_ref().and_then(|s| s.1),
            ) {
                quiet &= (last - first).abs() <= self.cfg.encoder_threshold_ticks;
                encoder_tested = true;
            }
            self.encoder_run = if encoder_tested {
                self.encoder_run + 1
            } else {
                0
            };
            self.run = if quiet { self.run + 1 } else { 0 };
            Some((
                self.run > 2 * self.margin,
                self.encoder_run > 2 * self.margin,
            ))
        }
    }

    fn xorshift(mut x: u64) -> impl FnMut() -> f64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Random stop-and-go input (noise, accelerating and cruising phases, spin-ups, stale
    /// and absent encoder, level known or not): the same flags, sample for sample, as the
    /// reference detector, through many rebasings of the sums.
    #[test]
    fn detector_matches_the_reference() {
        let mut rnd = xorshift(0x2545_f491_4f6c_dd1d);
        let mut flags = [0usize; 2];
        for case in 0..4 {
            let dt = [0.01, 0.005, 0.02, 0.01][case];
            let mut new = QuietDetector::new(StopConfig::default(), dt);
            let mut old = OldDetector::new(StopConfig::default(), dt);
            let (mut phase, mut left, mut count) = (0usize, 0usize, 0.0f64);
            for _ in 0..30_000 {
                if left == 0 {
                    phase = (rnd() * 5.0) as usize;
                    left = 20 + (rnd() * 400.0) as usize;
                }
                left -= 1;
                // 0 standing, 1 accelerating, 2 cruising, 3 turning, 4 standing, encoder stale
                let noise = [0.01, 0.02, 0.01, 0.01, 0.01][phase];
                let base = [0.0, 0.2, 0.0, 0.05, 0.0][phase];
                let a = [base + noise * (rnd() - 0.5), noise * (rnd() - 0.5)];
                let w = if phase == 3 {
                    0.3
                } else {
                    0.002 * (rnd() - 0.5)
                };
                if phase == 1 || phase == 2 {
                    count += 30.0;
                }
                let enc = match case {
                    1 => None,
                    _ if phase == 4 => None,
                    _ => Some(count + if rnd() < 0.1 { 1.0 } else { 0.0 }),
                };
                let level = (case != 2).then_some([0.001, -0.002]);
                let check = rnd() > 0.002;
                let ge = 1e-4 * (rnd() - 0.5);
                let f_new = new.push(a, w, enc, level, check, ge);
                let f_old = old.push(a, w, enc, level, check, ge);
                assert_eq!(f_new.map(|f| (f, new.encoder_decides())), f_old);
                if let Some((f, d)) = f_old {
                    flags[0] += usize::from(f);
                    flags[1] += usize::from(d);
                }
            }
        }
        assert!(flags[0] > 10_000 && flags[1] > 10_000, "{flags:?}");
    }

    /// The running sums stay within a few ulp (relative to the values summed) of the
    /// window's sums recomputed afresh, over a long run of large, cancelling values.
    #[test]
    fn running_sums_do_not_drift() {
        let mut rnd = xorshift(0x9e37_79b9_7f4a_7c15);
        let mut d = QuietDetector::new(StopConfig::default(), 0.01);
        let mut worst: f64 = 0.0;
        for k in 0..400_000 {
            let big = if (k / 1000) % 2 == 0 { 1.0e3 } else { 1.0 };
            let a = [big * (rnd() - 0.3), rnd() - 0.5];
            d.push(a, big * (rnd() - 0.5), None, None, true, 0.0);
            if k % 997 == 0 {
                let (mut sa, mut saa, mut sw) = (0.0, 0.0, 0.0);
                for i in 0..d.win.len() {
                    let s = d.win.get_ref(i).unwrap();
                    sa += s.a[0];
                    saa += s.a[0] * s.a[0];
                    sw += s.w;
                }
                // relative to the scale of the values summed (51 samples up to ~1e3)
                worst = worst
                    .max((d.sum_a[0] - sa).abs() / 5e4)
                    .max((d.sum_aa[0] - saa).abs() / 5e7)
                    .max((d.sum_w - sw).abs() / 5e4);
            }
        }
        assert!(worst < 64.0 * f64::EPSILON, "{worst:e}");
    }
}
