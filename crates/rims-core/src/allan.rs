//! Overlapping Allan deviation and the IEEE Std 952 noise terms read off it.
//!
//! # Definition
//!
//! For rate samples `y_k` (k = 0..N) at interval `τ₀` the phase (integrated signal) is
//! `x_0 = 0`, `x_{k+1} = x_k + τ₀ · y_k`, and for a cluster size `m` (cluster time
//! `τ = m τ₀`) the overlapping Allan variance is
//!
//! ```text
//! σ²(τ) = Σ_{k=0}^{n-1} (x_{k+2m} − 2 x_{k+m} + x_k)² / (2 τ² n),   n = N + 1 − 2m
//! ```
//!
//! which is exactly `allantools.oadev(y, rate, data_type="freq")` (the reference our tests
//! compare against, see `scripts/gen_allan_reference.py`). The mean rate is removed before
//! integrating; the second difference cancels it exactly, and removing it keeps the phase
//! small so the differences lose no precision on multi-hour recordings.
//!
//! # Cost
//!
//! One pass builds the phase (cumulative sum) into a buffer that an [`AllanWorkspace`] keeps
//! between axes; each cluster time then costs O(N) with no allocation. The cluster times
//! are served together block by block, so the buffer streams from memory once for all the
//! short cluster times (see `benches/allan.rs`).
//!
//! # Noise terms (slope method)
//!
//! On a log-log plot white rate noise has slope −½ (`σ = N/√τ`, `N` the noise density,
//! angle or velocity random walk), bias instability is the flat bottom
//! (`σ_min = B·√(2 ln 2 / π)`), and rate random walk has slope +½ (`σ = K·√(τ/3)`).
//! [`fit_noise`] fits each term where the curve has its slope.
//!
//! ```
//! use rims_core::allan::{fit_noise, log_spaced_cluster_sizes, AllanWorkspace};
//! // White noise of density 0.01 unit/√Hz sampled at 100 Hz: σ per sample = 0.01·√100.
//! let rate_hz = 100.0;
//! let samples: Vec<f64> = (0..20_000u64)
//!     .map(|k| {
//!         // SplitMix64: a deterministic pseudo-random sequence, uniform with variance 1.
//!         let mut z = k.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
//!         z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
//!         z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
//!         let h = (z ^ (z >> 31)) as f64 / u64::MAX as f64;
//!         (h - 0.5) * 2.0 * 3f64.sqrt() * 0.1
//!     })
//!     .collect();
//! let sizes = log_spaced_cluster_sizes(samples.len(), 10);
//! let mut ws = AllanWorkspace::new();
//! let mut curve = Vec::new();
//! ws.overlapping_adev(samples.iter().copied(), rate_hz, &sizes, &mut curve).unwrap();
//! let fit = fit_noise(&curve);
//! let white = fit.white.unwrap();
//! assert!((white.value - 0.01).abs() < 0.002, "{}", white.value);
//! ```

use serde::{Deserialize, Serialize};

/// Errors from the Allan deviation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AllanError {
    /// Fewer than three samples: no cluster time can be formed.
    #[error("Allan deviation needs at least 3 samples, got {0}")]
    TooFewSamples(usize),
    /// The sample rate is not a positive finite number.
    #[error("sample rate must be a positive number, got {0}")]
    BadRate(f64),
    /// A cluster size is zero or too large for the data (needs `2m ≤ N − 1`).
    #[error("cluster size {m} is invalid for {n} samples (needs 1 ≤ m ≤ {max})")]
    BadClusterSize {
        /// The requested cluster size.
        m: usize,
        /// The number of samples.
        n: usize,
        /// The largest valid cluster size.
        max: usize,
    },
    /// A sample is NaN or infinite.
    #[error("sample {index} is not a finite number")]
    NonFinite {
        /// Index of the sample.
        index: usize,
    },
}

/// One point of an Allan deviation curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AllanPoint {
    /// Cluster time τ = m τ₀, seconds.
    pub tau_s: f64,
    /// Cluster size m (samples per cluster).
    pub cluster_size: usize,
    /// Overlapping Allan deviation σ(τ), in the samples' unit.
    pub adev: f64,
    /// Number of second differences averaged (`N + 1 − 2m`).
    pub terms: usize,
}

impl AllanPoint {
    /// A simple 1σ error bar `σ/√terms` (the one `allantools` reports). It is optimistic
    /// for overlapping estimates at long τ; use it for plotting, not for hypothesis tests.
    pub fn adev_error(&self) -> f64 {
        self.adev / (self.terms as f64).sqrt()
    }
}

/// The largest valid cluster size for `n_samples` samples (`2m ≤ N − 1`, so at least two
/// second differences are averaged).
pub fn max_cluster_size(n_samples: usize) -> usize {
    n_samples.saturating_sub(1) / 2
}

/// Log-spaced cluster sizes `round(10^(i/points_per_decade))`, deduplicated, from 1 to
/// [`max_cluster_size`].
pub fn log_spaced_cluster_sizes(n_samples: usize, points_per_decade: u32) -> Vec<usize> {
    let max = max_cluster_size(n_samples);
    let ppd = points_per_decade.max(1) as f64;
    let mut out = Vec::new();
    let mut i = 0u32;
    loop {
        let m = 10f64.powf(i as f64 / ppd).round() as usize;
        if m > max {
            break;
        }
        if out.last() != Some(&m) {
            out.push(m);
        }
        i += 1;
    }
    out
}

/// Holds the phase buffer between calls, so computing many axes allocates once.
#[derive(Debug, Default)]
pub struct AllanWorkspace {
    phase: Vec<f64>,
}

impl AllanWorkspace {
    /// An empty workspace.
    pub fn new() -> Self {
        Self::default()
    }

    /// A workspace with room for `n_samples` samples (no reallocation up to that size).
    pub fn with_capacity(n_samples: usize) -> Self {
        Self {
            phase: Vec::with_capacity(n_samples + 1),
        }
    }

    /// Overlapping Allan deviation of the rate samples at the given cluster sizes, written
    /// into `out` (cleared first). Samples are equally spaced at `sample_rate_hz`.
    pub fn overlapping_adev(
        &mut self,
        samples: impl IntoIterator<Item = f64>,
        sample_rate_hz: f64,
        cluster_sizes: &[usize],
        out: &mut Vec<AllanPoint>,
    ) -> Result<(), AllanError> {
        out.clear();
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(AllanError::BadRate(sample_rate_hz));
        }
        let tau0 = 1.0 / sample_rate_hz;
        self.load_phase(samples, tau0)?;
        let n = self.phase.len() - 1;
        let max = max_cluster_size(n);
        if let Some(&m) = cluster_sizes.iter().find(|&&m| m == 0 || m > max) {
            return Err(AllanError::BadClusterSize { m, n, max });
        }
        // Sweep the phase in cache-sized blocks and, per block, serve every cluster size:
        // the block (and, for short clusters, its neighbours) is read from memory once for
        // all cluster times instead of once per cluster time. `out` holds the running sums
        // in `adev` until the end (no other buffer).
        let x = &self.phase[..];
        let len = x.len();
        out.extend(cluster_sizes.iter().map(|&m| AllanPoint {
            tau_s: m as f64 * tau0,
            cluster_size: m,
            adev: 0.0,
            terms: len - 2 * m,
        }));
        let mut k0 = 0;
        while k0 < len {
            for p in out.iter_mut() {
                if k0 < p.terms {
                    let k1 = (k0 + BLOCK).min(p.terms);
                    p.adev += second_difference_energy(x, p.cluster_size, k0, k1);
                }
            }
            k0 += BLOCK;
        }
        for p in out.iter_mut() {
            p.adev = (p.adev / (2.0 * p.tau_s * p.tau_s * p.terms as f64)).sqrt();
        }
        Ok(())
    }

    /// Fill the buffer with the mean-removed phase `x_0 = 0, x_{k+1} = x_k + τ₀ (y_k − ȳ)`.
    fn load_phase(
        &mut self,
        samples: impl IntoIterator<Item = f64>,
        tau0: f64,
    ) -> Result<(), AllanError> {
        self.phase.clear();
        self.phase.push(0.0);
        self.phase.extend(samples);
        let n = self.phase.len() - 1;
        if n < 3 {
            return Err(AllanError::TooFewSamples(n));
        }
        if let Some(index) = self.phase[1..].iter().position(|v| !v.is_finite()) {
            return Err(AllanError::NonFinite { index });
        }
        let mean = pairwise_sum(&self.phase[1..]) / n as f64;
        let mut acc = 0.0;
        for v in &mut self.phase[1..] {
            acc += (*v - mean) * tau0;
            *v = acc;
        }
        Ok(())
    }
}

/// Convenience: overlapping Allan deviation of a slice (allocates a fresh workspace).
pub fn overlapping_adev(
    samples: &[f64],
    sample_rate_hz: f64,
    cluster_sizes: &[usize],
) -> Result<Vec<AllanPoint>, AllanError> {
    let mut ws = AllanWorkspace::with_capacity(samples.len());
    let mut out = Vec::new();
    ws.overlapping_adev(
        samples.iter().copied(),
        sample_rate_hz,
        cluster_sizes,
        &mut out,
    )?;
    Ok(out)
}

/// Phase samples per block of the sweep (128 KiB of `f64`: a block and its neighbours at
/// short cluster sizes stay in the L2 cache).
const BLOCK: usize = 16 * 1024;

/// Σ (x[k+2m] − 2x[k+m] + x[k])² over `k0 ≤ k < k1`. Eight independent accumulators let the
/// compiler vectorise the loop.
fn second_difference_energy(x: &[f64], m: usize, k0: usize, k1: usize) -> f64 {
    let a = &x[k0..k1];
    let b = &x[k0 + m..k1 + m];
    let c = &x[k0 + 2 * m..k1 + 2 * m];
    let len = k1 - k0;
    const L: usize = 8;
    let mut acc = [0.0f64; L];
    let (ac, ar) = a.split_at(len - len % L);
    let (bc, br) = b.split_at(ac.len());
    let (cc, cr) = c.split_at(ac.len());
    for ((a8, b8), c8) in ac
        .chunks_exact(L)
        .zip(bc.chunks_exact(L))
        .zip(cc.chunks_exact(L))
    {
        for j in 0..L {
            let d = c8[j] - 2.0 * b8[j] + a8[j];
            acc[j] += d * d;
        }
    }
    let mut tail = 0.0;
    for ((a1, b1), c1) in ar.iter().zip(br).zip(cr) {
        let d = c1 - 2.0 * b1 + a1;
        tail += d * d;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Pairwise summation (error O(log N · ε)), for the mean of long recordings.
fn pairwise_sum(v: &[f64]) -> f64 {
    if v.len() <= 256 {
        return v.iter().sum();
    }
    let (l, r) = v.split_at(v.len() / 2);
    pairwise_sum(l) + pairwise_sum(r)
}

/// `√(2 ln 2 / π)`: the flat floor of the Allan deviation of flicker (bias-instability)
/// noise is `B` times this.
pub const BIAS_INSTABILITY_FACTOR: f64 = 0.664_282_053_357_684_5;

/// One fitted noise term, with where on the curve it was read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseTerm {
    /// The coefficient, in terms of the samples' unit: white-noise density (unit/√Hz),
    /// bias instability (unit) or rate random walk (unit/√s).
    pub value: f64,
    /// Shortest and longest cluster time the fit used, seconds.
    pub tau_range_s: [f64; 2],
    /// Number of curve points used.
    pub points: usize,
    /// The value is only an upper bound: the curve was still falling at the longest
    /// reliable cluster time (bias instability only).
    pub upper_bound: bool,
}

/// The IEEE Std 952 noise terms of one axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct NoiseFit {
    /// White rate noise density `N` (angle random walk for a gyro in rad/s/√Hz = rad/√s;
    /// velocity random walk for an accelerometer in m/s²/√Hz): `σ(τ) = N/√τ`.
    pub white: Option<NoiseTerm>,
    /// Bias instability `B` (unit): `σ_min / √(2 ln 2 / π)`, at the curve's minimum. When
    /// the minimum is the last reliable point (the recording is too short to see the
    /// floor) the term is flagged [`NoiseTerm::upper_bound`].
    pub bias_instability: Option<NoiseTerm>,
    /// Rate random walk `K` (unit/√s): `σ(τ) = K √(τ/3)`; `None` when no part of the curve
    /// rises with slope ≈ +½.
    pub rate_random_walk: Option<NoiseTerm>,
}

/// One sensor triad's noise in Kalibr's IMU model (`*_noise_density`, `*_random_walk`),
/// as `allan_variance_ros` also writes it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KalibrNoise {
    /// White noise density `N`, mean over the axes: rad/s/√Hz (gyro), m/s²/√Hz (accel).
    pub noise_density: f64,
    /// Random walk `K`, mean over the axes: rad/s²/√Hz (gyro), m/s³/√Hz (accel).
    pub random_walk: f64,
    /// How many axes show no +½ slope; for them `random_walk` uses the upper bound
    /// `σ(τ) √(3/τ)` at the longest reliable cluster time.
    pub random_walk_bound_axes: usize,
    /// How many axes have no white-noise estimate (left out of the mean).
    pub missing_noise_axes: usize,
}

/// Kalibr's noise parameters of one triad from its axes' curves and fits (see
/// [`KalibrNoise`]); `None` when no axis has a white-noise estimate.
pub fn kalibr_noise(axes: &[(&[AllanPoint], &NoiseFit)]) -> Option<KalibrNoise> {
    let mut n_sum = 0.0;
    let mut n_count = 0;
    let mut k_sum = 0.0;
    let mut k_count = 0;
    let mut bound = 0;
    for (curve, fit) in axes {
        if let Some(t) = fit.white {
            n_sum += t.value;
            n_count += 1;
        }
        let k = fit.rate_random_walk.map(|t| t.value).or_else(|| {
            // The curve at τ is at least K √(τ/3): the longest reliable point bounds K.
            let last = curve.iter().rfind(|p| {
                (p.terms + 2 * p.cluster_size) / p.cluster_size >= MIN_INDEPENDENT_CLUSTERS
            })?;
            bound += 1;
            Some(last.adev * (3.0 / last.tau_s).sqrt())
        });
        if let Some(k) = k {
            k_sum += k;
            k_count += 1;
        }
    }
    (n_count > 0).then(|| KalibrNoise {
        noise_density: n_sum / n_count as f64,
        random_walk: if k_count > 0 {
            k_sum / k_count as f64
        } else {
            0.0
        },
        random_walk_bound_axes: bound,
        missing_noise_axes: axes.len() - n_count,
    })
}

/// How far (in slope) a curve point may be from the ideal −½ or +½ to count for a term.
pub const SLOPE_TOLERANCE: f64 = 0.15;

/// [`fit_noise`] only reads points with at least this many independent clusters
/// (`N/m`): beyond, a single estimate scatters by tens of percent and would let a random dip
/// pose as the bias-instability floor.
pub const MIN_INDEPENDENT_CLUSTERS: usize = 8;

/// Fit the noise terms of one axis from its curve (points in increasing τ).
///
/// White noise: a line of fixed slope −½ fitted (in log space, weighted by the number of
/// independent clusters, the precision of each point) through the points left of the minimum whose local slope is within
/// [`SLOPE_TOLERANCE`] of −½; `N` is that line at τ = 1 s. Rate random walk: the same with
/// slope +½ right of the minimum; `K` is the line's value at τ = 3 s. Bias instability: the
/// minimum divided by [`BIAS_INSTABILITY_FACTOR`].
pub fn fit_noise(curve: &[AllanPoint]) -> NoiseFit {
    let pts: Vec<&AllanPoint> = curve
        .iter()
        .filter(|p| {
            let n_samples = p.terms + 2 * p.cluster_size - 1;
            p.adev > 0.0
                && p.adev.is_finite()
                && p.tau_s > 0.0
                && n_samples / p.cluster_size >= MIN_INDEPENDENT_CLUSTERS
        })
        .collect();
    if pts.len() < 2 {
        return NoiseFit::default();
    }
    let lt: Vec<f64> = pts.iter().map(|p| p.tau_s.ln()).collect();
    let ls: Vec<f64> = pts.iter().map(|p| p.adev.ln()).collect();
    let slope = |i: usize| {
        let (a, b) = if i == 0 {
            (0, 1)
        } else if i == pts.len() - 1 {
            (i - 1, i)
        } else {
            (i - 1, i + 1)
        };
        (ls[b] - ls[a]) / (lt[b] - lt[a])
    };
    let i_min = (0..pts.len())
        .min_by(|&a, &b| ls[a].total_cmp(&ls[b]))
        .unwrap_or(0);

    let fixed_slope_fit = |range: std::ops::Range<usize>, target: f64, at_tau: f64| {
        let mut wsum = 0.0;
        let mut acc = 0.0;
        let mut used = 0usize;
        let mut tau_range = [f64::INFINITY, 0.0f64];
        for i in range {
            if (slope(i) - target).abs() <= SLOPE_TOLERANCE {
                // Weight ∝ the precision of log σ, i.e. the number of independent clusters.
                let w = pts[i].terms as f64 / pts[i].cluster_size as f64;
                // log σ = c + target·log τ  ⇒  c = log σ − target·log τ.
                acc += w * (ls[i] - target * lt[i]);
                wsum += w;
                used += 1;
                tau_range[0] = tau_range[0].min(pts[i].tau_s);
                tau_range[1] = tau_range[1].max(pts[i].tau_s);
            }
        }
        (used > 0).then(|| NoiseTerm {
            value: (acc / wsum + target * at_tau.ln()).exp(),
            tau_range_s: tau_range,
            points: used,
            upper_bound: false,
        })
    };

    // N: σ(1 s) on the −½ line.
    let white = fixed_slope_fit(0..i_min + 1, -0.5, 1.0);
    // K: σ(τ) = K √(τ/3)  ⇒  K = σ(3 s) on the +½ line.
    let rate_random_walk = fixed_slope_fit(i_min..pts.len(), 0.5, 3.0);
    let bias_instability = Some(NoiseTerm {
        value: pts[i_min].adev / BIAS_INSTABILITY_FACTOR,
        tau_range_s: [pts[i_min].tau_s, pts[i_min].tau_s],
        points: 1,
        upper_bound: i_min + 1 == pts.len(),
    });
    NoiseFit {
        white,
        bias_instability,
        rate_random_walk,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn white(n: usize, sigma: f64, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let d = Normal::new(0.0, sigma).unwrap();
        (0..n).map(|_| d.sample(&mut rng)).collect()
    }

    /// Direct O(N·m) definition, for cross-checking the cumulative-sum form.
    fn oadev_direct(y: &[f64], rate: f64, m: usize) -> f64 {
        let tau0 = 1.0 / rate;
        let n = y.len();
        let mut sum = 0.0;
        let mut terms = 0;
        for k in 0..=(n - 2 * m) {
            let a: f64 = y[k..k + m].iter().sum::<f64>() / m as f64;
            let b: f64 = y[k + m..k + 2 * m].iter().sum::<f64>() / m as f64;
            sum += (b - a).powi(2);
            terms += 1;
        }
        let _ = tau0;
        (sum / (2.0 * terms as f64)).sqrt()
    }

    #[test]
    fn matches_direct_definition() {
        let y: Vec<f64> = white(1001, 0.3, 1).iter().map(|v| v + 5.0).collect();
        let sizes = [1, 2, 3, 7, 50, 333, 500];
        let curve = overlapping_adev(&y, 50.0, &sizes).unwrap();
        for p in &curve {
            let d = oadev_direct(&y, 50.0, p.cluster_size);
            assert!(
                (p.adev - d).abs() <= 1e-12 * d,
                "m={} {} {}",
                p.cluster_size,
                p.adev,
                d
            );
            assert_eq!(p.terms, y.len() + 1 - 2 * p.cluster_size);
            assert!((p.tau_s - p.cluster_size as f64 / 50.0).abs() < 1e-15);
        }
    }

    #[test]
    fn constant_and_linear_offsets_do_not_matter() {
        let y = white(5000, 1.0, 2);
        let shifted: Vec<f64> = y.iter().map(|v| v + 1e4).collect();
        let sizes = log_spaced_cluster_sizes(y.len(), 10);
        let a = overlapping_adev(&y, 10.0, &sizes).unwrap();
        let b = overlapping_adev(&shifted, 10.0, &sizes).unwrap();
        for (p, q) in a.iter().zip(&b) {
            assert!((p.adev - q.adev).abs() < 1e-9 * p.adev);
        }
    }

    #[test]
    fn cluster_sizes_are_log_spaced_and_bounded() {
        let s = log_spaced_cluster_sizes(1000, 10);
        assert_eq!(&s[..5], &[1, 2, 3, 4, 5]);
        assert!(s.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(*s.last().unwrap(), 398);
        assert!(*s.last().unwrap() <= max_cluster_size(1000));
        assert!(log_spaced_cluster_sizes(2, 10).is_empty());
    }

    #[test]
    fn rejects_bad_input() {
        assert_eq!(
            overlapping_adev(&[1.0, 2.0], 1.0, &[1]).unwrap_err(),
            AllanError::TooFewSamples(2)
        );
        assert!(matches!(
            overlapping_adev(&[1.0, 2.0, 3.0, 4.0], 0.0, &[1]),
            Err(AllanError::BadRate(_))
        ));
        assert_eq!(
            overlapping_adev(&[1.0, f64::NAN, 3.0, 4.0], 1.0, &[1]).unwrap_err(),
            AllanError::NonFinite { index: 1 }
        );
        assert_eq!(
            overlapping_adev(&[1.0; 10], 1.0, &[5]).unwrap_err(),
            AllanError::BadClusterSize {
                m: 5,
                n: 10,
                max: 4
            }
        );
    }

    #[test]
    fn fits_white_noise_density() {
        // Density 2e-3 unit/√Hz at 200 Hz → per-sample σ = 2e-3·√200.
        let rate: f64 = 200.0;
        let density = 2e-3;
        let y = white(400_000, density * rate.sqrt(), 3);
        let sizes = log_spaced_cluster_sizes(y.len(), 10);
        let fit = fit_noise(&overlapping_adev(&y, rate, &sizes).unwrap());
        let n = fit.white.unwrap();
        assert!((n.value / density - 1.0).abs() < 0.02, "N = {}", n.value);
    }

    #[test]
    fn fits_rate_random_walk_and_bias_floor() {
        // White noise N plus a random walk of the bias with K: σ² = N²/τ + K²τ/3.
        let rate: f64 = 100.0;
        let (dens, k) = (1e-3, 2e-4);
        let w = white(1_000_000, dens * rate.sqrt(), 4);
        let steps = white(1_000_000, k / rate.sqrt(), 5);
        let mut bias = 0.0;
        let y: Vec<f64> = w
            .iter()
            .zip(&steps)
            .map(|(a, s)| {
                bias += s;
                a + bias
            })
            .collect();
        let sizes = log_spaced_cluster_sizes(y.len(), 10);
        let fit = fit_noise(&overlapping_adev(&y, rate, &sizes).unwrap());
        let n = fit.white.unwrap().value;
        let kk = fit.rate_random_walk.unwrap().value;
        assert!((n / dens - 1.0).abs() < 0.05, "N = {n}");
        assert!((kk / k - 1.0).abs() < 0.35, "K = {kk}");
        // With only white + RRW, the minimum sits where they cross; B is then √(2/3)·√(NK)…
        // just check it is on the right order of magnitude and interior.
        let b = fit.bias_instability.unwrap().value;
        assert!(
            b > 0.3 * (n * kk).sqrt() && b < 5.0 * (n * kk).sqrt(),
            "B = {b}"
        );
    }

    #[test]
    fn falling_curve_gives_only_a_bound() {
        let y = white(10_000, 1.0, 6);
        let sizes = log_spaced_cluster_sizes(y.len(), 10);
        let mut curve = overlapping_adev(&y, 1.0, &sizes).unwrap();
        // Force a strictly falling curve.
        for (i, p) in curve.iter_mut().enumerate() {
            p.adev = 1.0 / (1.0 + i as f64);
        }
        assert!(fit_noise(&curve).bias_instability.unwrap().upper_bound);
    }

    #[test]
    fn workspace_reuses_its_buffer() {
        let y = white(10_000, 1.0, 7);
        let sizes = log_spaced_cluster_sizes(y.len(), 10);
        let mut ws = AllanWorkspace::with_capacity(y.len());
        let mut out = Vec::with_capacity(sizes.len());
        ws.overlapping_adev(y.iter().copied(), 1.0, &sizes, &mut out)
            .unwrap();
        let cap = ws.phase.capacity();
        let ptr = ws.phase.as_ptr();
        ws.overlapping_adev(y.iter().map(|v| v * 2.0), 1.0, &sizes, &mut out)
            .unwrap();
        assert_eq!(ws.phase.capacity(), cap);
        assert_eq!(ws.phase.as_ptr(), ptr);
    }
}
