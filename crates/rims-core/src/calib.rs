//! Sensor calibration: the static part of the systematic error (SPSE) from a calibration
//! recording, in the setup's convention `raw = matrix · true + bias`
//! ([`crate::setup::ErrorModel`], frames in [`crate::frames`]).
//!
//! The pipeline, each step usable on its own:
//!
//! 1. [`detect_static_intervals`]: windowed standard deviation of accelerometer and gyro
//!    against automatic thresholds (a multiple of a low quantile of the recording's own
//!    window spreads), plus a rate limit so a platform turning at constant rate is never
//!    taken for "static".
//! 2. [`calibrate_accel`]: from the static means, either
//!    * **magnitude** (orientation-free; Gauss-Newton with Levenberg–Marquardt damping):
//!      `true = T (raw − b)` with `T` lower triangular (the accelerometer's x axis defines
//!      body x, its xy plane the body xy plane), minimising `Σ w_k (|T(a_k − b)| − g)²`.
//!      Needs ≥ 9 distinct orientations for all 9 parameters (6 to 8 give bias and scale
//!      only);
//!    * **axis-aligned six-position** (IEEE Std 1293 / Ferraris): the sensor rests in a cube
//!      with each axis up and down, so each pose's true specific force is `±g eᵢ`; a linear
//!      least-squares fit gives the full matrix (frame = the cube's) and bias.
//!
//!    The positions must span 3D, or the fit refuses with the reason.
//! 3. [`gyro_bias_from_static`]: weighted mean of the static gyro means; its σ is the
//!    pooled white noise, scaled by √χ² of the intervals' scatter when that is significant
//!    ([`chi2_scale`]).
//! 4. [`gyro_matrix_from_rotations`]: for each turn between two static intervals about the
//!    vertical (a turntable or a table top), the integrated rate minus the adjacent rests'
//!    bias is `matrix · u · θ` with `u` the (calibrated) gravity direction and `θ` the nearest
//!    whole number of turns; three independent axes give the full gyro matrix, with σ from
//!    each turn's white noise, its bias σ and the turn axis' σ (from the accelerometer fit).
//! 5. [`platform_gyro_fit`]: on the rig the stepper counts give the exact platform angle.
//!    Over every whole constant-rate stretch (a run of one commanded rate whose step counts
//!    agree with it; IMU samples strictly inside, so instantaneous rate steps do not enter)
//!    the integrated gyro is regressed on the angle: `∫ω_i = c_i θ + b_i T`, each stretch
//!    weighted by its white noise and the ±½-step quantisation of its two end counts, with
//!    the static bias as a prior observation. This gives the z column of the gyro matrix
//!    (z scale and the x/y cross-coupling to z rotation); long stretches keep the step
//!    quantisation (±½ step, ±1e-3 rad at 3200 steps/rev) negligible against the angle.
//!
//! [`calibrate`] runs them all on one recording and combines the estimates by their
//! uncertainty: the gyro bias from the static intervals (through the platform regression's
//! prior when there is one), the gyro matrix from the turns, its z column also from the
//! platform (inverse-variance mean). Each parameter comes with its 1σ and its sources
//! ([`CalibrationReport::parameters`]); [`CalibrationReport::warnings`] says when sources
//! disagree beyond 3σ or one is ≥ 3× worse than another. Over 20 simulated seeds of the
//! six-position, rotating-platform and rate-step recordings the normalised errors have an RMS
//! of 0.71–1.23 per parameter (`cargo test --test integration calib_honest -- --nocapture`).
//!
//! Limitations: the Earth's rotation (7.3e-5 rad/s at most) is not modelled, so gyro biases
//! carry its projection; the gravity magnitude is an input (default [`STANDARD_GRAVITY`]).

use crate::sample::{ImuSample, PlatformSample};
use crate::setup::{rows_from_matrix, ErrorModel};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::Serialize;

/// Standard gravity, m/s².
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// Why a calibration cannot be done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    /// Not enough samples, or timestamps not increasing.
    #[error("calibration: {0}")]
    BadInput(String),
    /// Too few static intervals or distinct orientations.
    #[error("calibration: {found} distinct static orientation(s) found, at least {needed} needed ({detail})")]
    TooFewOrientations {
        /// Distinct orientations found.
        found: usize,
        /// Needed for the requested method.
        needed: usize,
        /// What was detected.
        detail: String,
    },
    /// The orientations do not span 3D.
    #[error("calibration: the static orientations do not span 3D ({0})")]
    NotSpanning(String),
    /// Axis-aligned method requested but the poses are not ± each axis.
    #[error("calibration: six-position method needs each axis up and down; {0}")]
    NotAxisAligned(String),
    /// The fit did not converge or is not observable.
    #[error("calibration: {0}")]
    Fit(String),
    /// The platform fit cannot separate scale from bias.
    #[error("calibration: platform: {0}")]
    Platform(String),
}

/// Settings of the static-interval detector.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StaticDetector {
    /// Window length, seconds.
    pub window_s: f64,
    /// Shortest static interval kept, seconds.
    pub min_duration_s: f64,
    /// Threshold = `factor ×` the `quantile` of the window spreads (automatic thresholds).
    pub factor: f64,
    /// The quantile of the window spreads that is taken as "still" (0.1: at least 10 % of
    /// the recording must be static).
    pub quantile: f64,
    /// Explicit accelerometer spread threshold (norm of per-axis std), m/s²; `None`: automatic.
    pub accel_threshold_m_s2: Option<f64>,
    /// Explicit gyro spread threshold, rad/s; `None`: automatic.
    pub gyro_threshold_rad_s: Option<f64>,
    /// Floors of the automatic thresholds (for quantised sensors whose still spread is 0).
    pub accel_floor_m_s2: f64,
    /// See `accel_floor_m_s2`, rad/s.
    pub gyro_floor_rad_s: f64,
    /// A window whose mean rate exceeds this is turning, not static, rad/s.
    pub max_rate_rad_s: f64,
}

impl Default for StaticDetector {
    fn default() -> Self {
        Self {
            window_s: 1.0,
            min_duration_s: 2.0,
            factor: 3.0,
            quantile: 0.1,
            accel_threshold_m_s2: None,
            gyro_threshold_rad_s: None,
            accel_floor_m_s2: 2e-3,
            gyro_floor_rad_s: 2e-4,
            max_rate_rad_s: 0.1,
        }
    }
}

/// One detected static interval (sample indices `start..end`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StaticInterval {
    /// First sample.
    pub start: usize,
    /// One past the last sample.
    pub end: usize,
    /// Start time, seconds since the first sample.
    pub t_start_s: f64,
    /// Duration, seconds.
    pub duration_s: f64,
    /// Mean specific force, raw, m/s².
    pub mean_accel_m_s2: [f64; 3],
    /// Mean rate, raw, rad/s.
    pub mean_gyro_rad_s: [f64; 3],
    /// Per-axis standard deviation of the accelerometer samples, m/s².
    pub std_accel_m_s2: [f64; 3],
    /// Per-axis standard deviation of the gyro samples, rad/s.
    pub std_gyro_rad_s: [f64; 3],
}

impl StaticInterval {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.end - self.start
    }

    /// Whether the interval is empty (never, for detected intervals).
    pub fn is_empty(&self) -> bool {
        self.end == self.start
    }
}

/// The detected intervals and the thresholds used.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StaticDetection {
    /// Static intervals in time order.
    pub intervals: Vec<StaticInterval>,
    /// Accelerometer spread threshold used, m/s².
    pub accel_threshold_m_s2: f64,
    /// Gyro spread threshold used, rad/s.
    pub gyro_threshold_rad_s: f64,
    /// Median sample rate, Hz.
    pub sample_rate_hz: f64,
}

fn seconds(samples: &[ImuSample], i: usize) -> f64 {
    samples[i].t.seconds_since(samples[0].t)
}

/// Median sample rate from the timestamps; errors if they do not increase.
pub fn sample_rate_hz(samples: &[ImuSample]) -> Result<f64, CalibError> {
    if samples.len() < 3 {
        return Err(CalibError::BadInput(format!(
            "{} IMU samples: too few",
            samples.len()
        )));
    }
    let mut dts: Vec<i64> = samples
        .windows(2)
        .map(|w| w[1].t.ns_since(w[0].t))
        .collect();
    if let Some(i) = dts.iter().position(|&d| d <= 0) {
        return Err(CalibError::BadInput(format!(
            "timestamps do not increase at sample {}",
            i + 1
        )));
    }
    let mid = dts.len() / 2;
    let (_, median, _) = dts.select_nth_unstable(mid);
    Ok(1e9 / *median as f64)
}

/// Find the static intervals of a recording (see [`StaticDetector`]).
pub fn detect_static_intervals(
    samples: &[ImuSample],
    cfg: &StaticDetector,
) -> Result<StaticDetection, CalibError> {
    let rate = sample_rate_hz(samples)?;
    let n = samples.len();
    let w = ((cfg.window_s * rate).round() as usize).max(3);
    if n < w {
        return Err(CalibError::BadInput(format!(
            "{n} samples are shorter than one {} s detection window",
            cfg.window_s
        )));
    }
    // Prefix sums of value and square per axis, relative to the first sample (precision).
    let axis = |s: &ImuSample, k: usize| {
        if k < 3 {
            s.accel_body_m_s2[k]
        } else {
            s.gyro_body_rad_s[k - 3]
        }
    };
    let r0: [f64; 6] = std::array::from_fn(|k| axis(&samples[0], k));
    let mut p1 = vec![[0.0f64; 6]; n + 1];
    let mut p2 = vec![[0.0f64; 6]; n + 1];
    for (i, s) in samples.iter().enumerate() {
        for k in 0..6 {
            let v = axis(s, k) - r0[k];
            p1[i + 1][k] = p1[i][k] + v;
            p2[i + 1][k] = p2[i][k] + v * v;
        }
    }
    // Window statistics centred on each sample (windows clipped at the ends are not used).
    let half = w / 2;
    let mut spread_a = vec![f64::INFINITY; n];
    let mut spread_g = vec![f64::INFINITY; n];
    let mut rate_ok = vec![false; n];
    for c in half..n.saturating_sub(w - half - 1) {
        let (a, b) = (c - half, c - half + w);
        let mut va = 0.0;
        let mut vg = 0.0;
        let mut mean_g = [0.0; 3];
        for k in 0..6 {
            let s1 = p1[b][k] - p1[a][k];
            let s2 = p2[b][k] - p2[a][k];
            let var = ((s2 - s1 * s1 / w as f64) / (w - 1) as f64).max(0.0);
            if k < 3 {
                va += var;
            } else {
                vg += var;
                mean_g[k - 3] = s1 / w as f64 + r0[k];
            }
        }
        spread_a[c] = va.sqrt();
        spread_g[c] = vg.sqrt();
        rate_ok[c] = Vector3::from(mean_g).norm() <= cfg.max_rate_rad_s;
    }
    let quantile = |v: &[f64]| {
        let mut f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        f.sort_by(f64::total_cmp);
        let i = ((f.len() as f64 - 1.0) * cfg.quantile.clamp(0.0, 1.0)).round() as usize;
        f.get(i).copied().unwrap_or(0.0)
    };
    let thr_a = cfg
        .accel_threshold_m_s2
        .unwrap_or_else(|| (cfg.factor * quantile(&spread_a)).max(cfg.accel_floor_m_s2));
    let thr_g = cfg
        .gyro_threshold_rad_s
        .unwrap_or_else(|| (cfg.factor * quantile(&spread_g)).max(cfg.gyro_floor_rad_s));
    let still: Vec<bool> = (0..n)
        .map(|i| rate_ok[i] && spread_a[i] <= thr_a && spread_g[i] <= thr_g)
        .collect();
    let min_len = ((cfg.min_duration_s * rate).round() as usize).max(2);
    let mut intervals = Vec::new();
    let mut i = 0;
    while i < n {
        if !still[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i < n && still[i] {
            i += 1;
        }
        if i - start >= min_len {
            intervals.push(interval_stats(samples, start, i));
        }
    }
    Ok(StaticDetection {
        intervals,
        accel_threshold_m_s2: thr_a,
        gyro_threshold_rad_s: thr_g,
        sample_rate_hz: rate,
    })
}

/// Means and standard deviations of `samples[start..end]` (two-pass).
pub fn interval_stats(samples: &[ImuSample], start: usize, end: usize) -> StaticInterval {
    let s = &samples[start..end];
    let n = s.len() as f64;
    let mean_a = s.iter().map(|x| x.accel_body_m_s2).sum::<Vector3<f64>>() / n;
    let mean_g = s.iter().map(|x| x.gyro_body_rad_s).sum::<Vector3<f64>>() / n;
    let dof = (n - 1.0).max(1.0);
    let var_a = s
        .iter()
        .map(|x| (x.accel_body_m_s2 - mean_a).map(|v| v * v))
        .sum::<Vector3<f64>>()
        / dof;
    let var_g = s
        .iter()
        .map(|x| (x.gyro_body_rad_s - mean_g).map(|v| v * v))
        .sum::<Vector3<f64>>()
        / dof;
    StaticInterval {
        start,
        end,
        t_start_s: seconds(samples, start),
        duration_s: samples[end - 1].t.seconds_since(samples[start].t),
        mean_accel_m_s2: mean_a.into(),
        mean_gyro_rad_s: mean_g.into(),
        std_accel_m_s2: var_a.map(f64::sqrt).into(),
        std_gyro_rad_s: var_g.map(f64::sqrt).into(),
    }
}

/// How to fit the accelerometer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AccelMethod {
    /// Magnitude fit with ≥ 9 distinct orientations; else axis-aligned six-position when the
    /// poses are ± each axis; else a bias-and-scale magnitude fit with ≥ 6 orientations.
    Auto,
    /// Magnitude fit (full with ≥ 9 orientations, bias and scale with 6 to 8).
    Magnitude,
    /// Axis-aligned six-position fit.
    SixPosition,
}

/// Accelerometer calibration options.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AccelOptions {
    /// Method.
    pub method: AccelMethod,
    /// Local gravity magnitude, m/s².
    pub gravity_m_s2: f64,
    /// Two intervals whose gravity directions are closer than this are one orientation, rad.
    pub same_orientation_rad: f64,
    /// For the six-position method, how far a pose may tilt from ± an axis, rad.
    pub axis_tolerance_rad: f64,
}

impl Default for AccelOptions {
    fn default() -> Self {
        Self {
            method: AccelMethod::Auto,
            gravity_m_s2: STANDARD_GRAVITY,
            same_orientation_rad: 15f64.to_radians(),
            axis_tolerance_rad: 10f64.to_radians(),
        }
    }
}

/// What the accelerometer fit produced.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AccelCalibration {
    /// Method actually used.
    pub method: AccelMethod,
    /// Whether misalignment was estimated (false for a bias-and-scale magnitude fit).
    pub misalignment_estimated: bool,
    /// `raw = matrix · true + bias`: matrix rows.
    pub matrix: [[f64; 3]; 3],
    /// Bias, m/s².
    pub bias_m_s2: [f64; 3],
    /// 1σ of each matrix element (0 where not estimated).
    pub matrix_std: [[f64; 3]; 3],
    /// 1σ of the bias, m/s².
    pub bias_std_m_s2: [f64; 3],
    /// Indices (into the detected intervals) used by the fit.
    pub intervals_used: Vec<usize>,
    /// Distinct orientations among them.
    pub orientations: usize,
    /// Per used interval: `|calibrated mean| − g`, m/s².
    pub residuals_m_s2: Vec<f64>,
    /// RMS of `residuals_m_s2`, m/s².
    pub rms_residual_m_s2: f64,
    /// Reduced χ² of the fit against the intervals' own noise (≈1 when the model explains
    /// the data; the reported σ are scaled by √χ² when it exceeds 1).
    pub reduced_chi2: f64,
    /// Gravity magnitude assumed, m/s².
    pub gravity_m_s2: f64,
}

impl AccelCalibration {
    /// The fitted model.
    pub fn model(&self) -> Result<ErrorModel, CalibError> {
        ErrorModel::new(
            crate::setup::matrix_from_rows(&self.matrix),
            Vector3::from(self.bias_m_s2),
        )
        .map_err(CalibError::Fit)
    }
}

fn unit(v: &[f64; 3]) -> Vector3<f64> {
    Vector3::from(*v).normalize()
}

/// Group intervals into distinct orientations (greedy, by gravity direction): returns the
/// representative direction of each group.
fn orientations(intervals: &[StaticInterval], same_rad: f64) -> Vec<Vector3<f64>> {
    let mut reps: Vec<Vector3<f64>> = Vec::new();
    for iv in intervals {
        let u = unit(&iv.mean_accel_m_s2);
        if !reps
            .iter()
            .any(|r| r.dot(&u).clamp(-1.0, 1.0).acos() < same_rad)
        {
            reps.push(u);
        }
    }
    reps
}

/// Refuse when the orientations do not span 3D: the smallest eigenvalue of the directions'
/// scatter `Σ u uᵀ / K` must be at least 0.05 (for the six axis poses it is 1/3).
fn check_span(dirs: &[Vector3<f64>]) -> Result<(), CalibError> {
    let k = dirs.len() as f64;
    let scatter = dirs.iter().map(|u| u * u.transpose()).sum::<Matrix3<f64>>() / k;
    let eig = scatter.symmetric_eigen();
    let (i_min, &l_min) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("3 eigenvalues");
    if l_min < 0.05 {
        let axis = eig.eigenvectors.column(i_min);
        return Err(CalibError::NotSpanning(format!(
            "they lie near a plane or line: almost no gravity along [{:.2}, {:.2}, {:.2}] \
             (spread {l_min:.3}, needs ≥ 0.05); add poses with that direction up and down",
            axis[0], axis[1], axis[2]
        )));
    }
    Ok(())
}

/// Calibrate the accelerometer from static intervals (see the module docs).
pub fn calibrate_accel(
    intervals: &[StaticInterval],
    opts: &AccelOptions,
) -> Result<AccelCalibration, CalibError> {
    let dirs = orientations(intervals, opts.same_orientation_rad);
    let detail = format!("{} static interval(s)", intervals.len());
    if dirs.len() < 6 {
        return Err(CalibError::TooFewOrientations {
            found: dirs.len(),
            needed: 6,
            detail,
        });
    }
    check_span(&dirs)?;
    let aligned = six_pose_labels(intervals, opts.axis_tolerance_rad);
    match opts.method {
        AccelMethod::SixPosition => {
            let labels = aligned.map_err(CalibError::NotAxisAligned)?;
            six_position_fit(intervals, &labels, dirs.len(), opts)
        }
        AccelMethod::Magnitude => magnitude_fit(intervals, dirs.len(), dirs.len() >= 9, opts),
        AccelMethod::Auto => {
            if dirs.len() >= 9 {
                magnitude_fit(intervals, dirs.len(), true, opts)
            } else if let Ok(labels) = aligned {
                six_position_fit(intervals, &labels, dirs.len(), opts)
            } else {
                magnitude_fit(intervals, dirs.len(), false, opts)
            }
        }
    }
}

/// Per interval: `Some((axis, sign))` when gravity is within tolerance of ± that axis.
/// Errors unless all six poses are present.
fn six_pose_labels(
    intervals: &[StaticInterval],
    tol: f64,
) -> Result<Vec<Option<(usize, f64)>>, String> {
    let labels: Vec<Option<(usize, f64)>> = intervals
        .iter()
        .map(|iv| {
            let u = unit(&iv.mean_accel_m_s2);
            let (k, c) = (0..3)
                .map(|k| (k, u[k]))
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .expect("3 axes");
            (c.abs().clamp(0.0, 1.0).acos() <= tol).then_some((k, c.signum()))
        })
        .collect();
    let mut missing = Vec::new();
    for k in 0..3 {
        for s in [1.0, -1.0] {
            if !labels.contains(&Some((k, s))) {
                missing.push(format!(
                    "{}{}",
                    if s > 0.0 { "+" } else { "-" },
                    ["x", "y", "z"][k]
                ));
            }
        }
    }
    if missing.is_empty() {
        Ok(labels)
    } else {
        Err(format!("no static pose with {} up", missing.join(", ")))
    }
}

/// Variance of the mean of interval `iv` along the unit direction `u` (raw frame).
fn mean_var_along(iv: &StaticInterval, u: &Vector3<f64>) -> f64 {
    let s = Vector3::from(iv.std_accel_m_s2);
    let var = (0..3).map(|k| (u[k] * s[k]).powi(2)).sum::<f64>();
    // Quantised sensors can show no spread at all: floor at a tenth of 1 mg² per sample.
    var.max(1e-10) / iv.len() as f64
}

fn six_position_fit(
    intervals: &[StaticInterval],
    labels: &[Option<(usize, f64)>],
    n_orient: usize,
    opts: &AccelOptions,
) -> Result<AccelCalibration, CalibError> {
    let g = opts.gravity_m_s2;
    let used: Vec<usize> = (0..intervals.len())
        .filter(|&i| labels[i].is_some())
        .collect();
    let mut matrix = Matrix3::zeros();
    let mut bias = Vector3::zeros();
    let mut matrix_std = [[0.0; 3]; 3];
    let mut bias_std = [0.0; 3];
    let mut chi2 = 0.0;
    // Each raw axis i: a_i = Σ_j M_ij t_j + b_i, weighted by the interval's own noise.
    for i in 0..3 {
        let mut ata = SMatrix::<f64, 4, 4>::zeros();
        let mut atb = SVector::<f64, 4>::zeros();
        for &k in &used {
            let (ax, s) = labels[k].expect("used");
            let mut x = SVector::<f64, 4>::zeros();
            x[ax] = s * g;
            x[3] = 1.0;
            let iv = &intervals[k];
            let w = iv.len() as f64 / iv.std_accel_m_s2[i].powi(2).max(1e-10);
            ata += w * x * x.transpose();
            atb += w * x * iv.mean_accel_m_s2[i];
        }
        let cov = ata
            .try_inverse()
            .ok_or_else(|| CalibError::Fit("six-position normal equations are singular".into()))?;
        let p = cov * atb;
        for k in &used {
            let (ax, s) = labels[*k].expect("used");
            let iv = &intervals[*k];
            let w = iv.len() as f64 / iv.std_accel_m_s2[i].powi(2).max(1e-10);
            let pred = p[ax] * s * g + p[3];
            chi2 += w * (iv.mean_accel_m_s2[i] - pred).powi(2);
        }
        for j in 0..3 {
            matrix[(i, j)] = p[j];
            matrix_std[i][j] = cov[(j, j)].sqrt();
        }
        bias[i] = p[3];
        bias_std[i] = cov[(3, 3)].sqrt();
    }
    let dof = (3 * used.len()).saturating_sub(12).max(1) as f64;
    let reduced_chi2 = chi2 / dof;
    let scale = reduced_chi2.max(1.0).sqrt();
    finish(
        AccelMethod::SixPosition,
        true,
        matrix,
        bias,
        matrix_std.map(|r| r.map(|v| v * scale)),
        bias_std.map(|v| v * scale),
        intervals,
        used,
        n_orient,
        reduced_chi2,
        g,
    )
}

#[allow(clippy::too_many_arguments)]
fn finish(
    method: AccelMethod,
    misalignment_estimated: bool,
    matrix: Matrix3<f64>,
    bias: Vector3<f64>,
    matrix_std: [[f64; 3]; 3],
    bias_std_m_s2: [f64; 3],
    intervals: &[StaticInterval],
    used: Vec<usize>,
    orientations: usize,
    reduced_chi2: f64,
    g: f64,
) -> Result<AccelCalibration, CalibError> {
    let model = ErrorModel::new(matrix, bias).map_err(CalibError::Fit)?;
    let residuals: Vec<f64> = used
        .iter()
        .map(|&k| {
            model
                .correct(&Vector3::from(intervals[k].mean_accel_m_s2))
                .norm()
                - g
        })
        .collect();
    let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
    Ok(AccelCalibration {
        method,
        misalignment_estimated,
        matrix: rows_from_matrix(&matrix),
        bias_m_s2: bias.into(),
        matrix_std,
        bias_std_m_s2,
        intervals_used: used,
        orientations,
        residuals_m_s2: residuals,
        rms_residual_m_s2: rms,
        reduced_chi2,
        gravity_m_s2: g,
    })
}

/// Indices of the lower-triangular `T` entries in the parameter vector.
const T_INDEX: [(usize, usize); 6] = [(0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2)];

fn t_from_params(p: &SVector<f64, 9>) -> Matrix3<f64> {
    let mut t = Matrix3::zeros();
    for (q, &(i, j)) in T_INDEX.iter().enumerate() {
        t[(i, j)] = p[q];
    }
    t
}

fn magnitude_fit(
    intervals: &[StaticInterval],
    n_orient: usize,
    full: bool,
    opts: &AccelOptions,
) -> Result<AccelCalibration, CalibError> {
    let g = opts.gravity_m_s2;
    let free: [bool; 9] = if full {
        [true; 9]
    } else {
        [true, false, true, false, false, true, true, true, true]
    };
    let n_free = free.iter().filter(|f| **f).count();
    let a: Vec<Vector3<f64>> = intervals
        .iter()
        .map(|iv| Vector3::from(iv.mean_accel_m_s2))
        .collect();
    let w: Vec<f64> = intervals
        .iter()
        .zip(&a)
        .map(|(iv, ak)| 1.0 / mean_var_along(iv, &ak.normalize()))
        .collect();
    // Start: identity scale, zero bias.
    let mut p = SVector::<f64, 9>::zeros();
    p[0] = 1.0;
    p[2] = 1.0;
    p[5] = 1.0;
    let normal = |p: &SVector<f64, 9>| {
        let t = t_from_params(p);
        let b = Vector3::new(p[6], p[7], p[8]);
        let mut jtj = SMatrix::<f64, 9, 9>::zeros();
        let mut jtr = SVector::<f64, 9>::zeros();
        let mut cost = 0.0;
        for (ak, &wk) in a.iter().zip(&w) {
            let v = ak - b;
            let y = t * v;
            let n = y.norm();
            let r = n - g;
            let yh = y / n;
            let mut j = SVector::<f64, 9>::zeros();
            for (q, &(i, jj)) in T_INDEX.iter().enumerate() {
                j[q] = yh[i] * v[jj];
            }
            let db = -(t.transpose() * yh);
            j[6] = db[0];
            j[7] = db[1];
            j[8] = db[2];
            for q in 0..9 {
                if !free[q] {
                    j[q] = 0.0;
                }
            }
            jtj += wk * j * j.transpose();
            jtr += wk * j * r;
            cost += wk * r * r;
        }
        for q in 0..9 {
            if !free[q] {
                jtj[(q, q)] = 1.0;
            }
        }
        (jtj, jtr, cost)
    };
    let mut lambda = 1e-3;
    let (mut jtj, mut jtr, mut cost) = normal(&p);
    let mut converged = false;
    for _ in 0..200 {
        let mut damped = jtj;
        for q in 0..9 {
            damped[(q, q)] *= 1.0 + lambda;
        }
        let Some(step) = damped.cholesky().map(|c| c.solve(&(-jtr))) else {
            lambda *= 10.0;
            continue;
        };
        let trial = p + step;
        let (tj, tr, tc) = normal(&trial);
        if tc.is_finite() && tc <= cost {
            let small = step.norm() < 1e-13 * (1.0 + p.norm()) || cost - tc <= 1e-15 * cost;
            p = trial;
            jtj = tj;
            jtr = tr;
            cost = tc;
            lambda = (lambda * 0.3).max(1e-12);
            if small {
                converged = true;
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                converged = true; // no further decrease possible: at the minimum
                break;
            }
        }
    }
    if !converged {
        return Err(CalibError::Fit(
            "magnitude fit did not converge in 200 iterations".into(),
        ));
    }
    // Observability: the normal matrix must be well conditioned.
    let eig = jtj.symmetric_eigen();
    let (emin, emax) = eig
        .eigenvalues
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
            (lo.min(e), hi.max(e))
        });
    if !(emin > 0.0 && emax / emin < 1e14) {
        return Err(CalibError::Fit(format!(
            "the parameters are not observable from these orientations (condition {:.1e})",
            emax / emin.max(f64::MIN_POSITIVE)
        )));
    }
    let dof = (intervals.len() as f64 - n_free as f64).max(1.0);
    let reduced_chi2 = cost / dof;
    let cov = jtj
        .try_inverse()
        .ok_or_else(|| CalibError::Fit("singular normal matrix".into()))?
        * reduced_chi2.max(1.0);
    let t = t_from_params(&p);
    let m = t
        .try_inverse()
        .ok_or_else(|| CalibError::Fit("fitted scale matrix is singular".into()))?;
    // σ of M = T⁻¹ by first-order propagation: dM = −M dT M.
    let mut m_std = [[0.0; 3]; 3];
    let mut jm = SMatrix::<f64, 9, 9>::zeros(); // rows: M entries (3i+j), cols: params
    for (q, &(a_i, a_j)) in T_INDEX.iter().enumerate() {
        if !free[q] {
            continue;
        }
        for i in 0..3 {
            for j in 0..3 {
                jm[(3 * i + j, q)] = -m[(i, a_i)] * m[(a_j, j)];
            }
        }
    }
    let cov_m = jm * cov * jm.transpose();
    for i in 0..3 {
        for j in 0..3 {
            m_std[i][j] = cov_m[(3 * i + j, 3 * i + j)].max(0.0).sqrt();
        }
    }
    let bias = Vector3::new(p[6], p[7], p[8]);
    let bias_std = [cov[(6, 6)].sqrt(), cov[(7, 7)].sqrt(), cov[(8, 8)].sqrt()];
    finish(
        AccelMethod::Magnitude,
        full,
        m,
        bias,
        m_std,
        bias_std,
        intervals,
        (0..intervals.len()).collect(),
        n_orient,
        reduced_chi2,
        g,
    )
}

/// Gyro bias from the static intervals.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GyroBias {
    /// Bias, rad/s (includes the Earth-rate projection, see the module docs).
    pub bias_rad_s: [f64; 3],
    /// 1σ of the estimate, rad/s: white noise of the pooled samples, scaled by √χ² of the
    /// intervals' scatter about the bias when that is significant ([`chi2_scale`]: drift,
    /// Earth rate in different poses).
    pub std_rad_s: [f64; 3],
    /// Pooled per-sample standard deviation of the static gyro samples, rad/s.
    pub sample_std_rad_s: [f64; 3],
    /// Reduced χ² of the interval means about the bias, per axis (1 for a single interval).
    pub reduced_chi2: [f64; 3],
    /// Largest deviation of one interval's mean from the bias, rad/s (drift indicator).
    pub max_interval_deviation_rad_s: f64,
}

/// Sample-weighted mean of the static gyro means.
pub fn gyro_bias_from_static(intervals: &[StaticInterval]) -> Result<GyroBias, CalibError> {
    let total: usize = intervals.iter().map(|iv| iv.len()).sum();
    if total == 0 {
        return Err(CalibError::TooFewOrientations {
            found: 0,
            needed: 1,
            detail: "no static interval for the gyro bias".into(),
        });
    }
    let mut sum = Vector3::zeros();
    let mut var = Vector3::zeros();
    for iv in intervals {
        let n = iv.len() as f64;
        sum += Vector3::from(iv.mean_gyro_rad_s) * n;
        var += Vector3::from(iv.std_gyro_rad_s).map(|s| s * s) * n;
    }
    let bias = sum / total as f64;
    // Quantised sensors can show no spread: floor at 1e-7 rad/s per sample.
    let sample_var = (var / total as f64).map(|v| v.max(1e-14));
    let mut chi2 = Vector3::zeros();
    for iv in intervals {
        let d = Vector3::from(iv.mean_gyro_rad_s) - bias;
        chi2 += d.component_mul(&d).component_div(&sample_var) * iv.len() as f64;
    }
    let reduced = if intervals.len() > 1 {
        chi2 / (intervals.len() - 1) as f64
    } else {
        Vector3::repeat(1.0)
    };
    let dof = intervals.len().saturating_sub(1);
    let std = Vector3::from_fn(|i, _| {
        (sample_var[i] / total as f64).sqrt() * chi2_scale(reduced[i], dof)
    });
    let dev = intervals
        .iter()
        .map(|iv| (Vector3::from(iv.mean_gyro_rad_s) - bias).norm())
        .fold(0.0, f64::max);
    Ok(GyroBias {
        bias_rad_s: bias.into(),
        std_rad_s: std.into(),
        sample_std_rad_s: sample_var.map(f64::sqrt).into(),
        reduced_chi2: reduced.into(),
        max_interval_deviation_rad_s: dev,
    })
}

/// One turn between two static intervals.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rotation {
    /// First and one-past-last sample of the motion.
    pub samples: [usize; 2],
    /// Start time of the integral, seconds since the first sample.
    pub t_start_s: f64,
    /// Duration of the integral, seconds.
    pub duration_s: f64,
    /// Rotation axis (calibrated gravity direction, up), body frame.
    pub axis: [f64; 3],
    /// Reference angle (whole turns), rad.
    pub reference_angle_rad: f64,
    /// Integrated raw rate minus the bias of the adjacent rests, rad.
    pub integrated_rad: [f64; 3],
    /// 1σ of each component of `integrated_rad`: the gyro white noise, that bias' σ times
    /// the duration and, when the
    /// accelerometer fit's σ are known, the turn axis' uncertainty times the angle, rad.
    pub integrated_std_rad: [f64; 3],
    /// Whether it was used; if not, why.
    pub rejected: Option<String>,
}

/// Gyro matrix from turns about the vertical.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GyroRotationFit {
    /// All turns found (used and rejected).
    pub rotations: Vec<Rotation>,
    /// Full matrix rows (when the used turns span 3 axes).
    pub matrix: Option<[[f64; 3]; 3]>,
    /// 1σ of each matrix element: each turn's integral σ (white noise, turn axis, the
    /// adjacent rests' bias), propagated through the fit.
    pub matrix_std: Option<[[f64; 3]; 3]>,
    /// Per used turn: angle error after calibration, rad.
    pub residuals_rad: Vec<f64>,
}

/// Trapezoidal integral of `gyro − bias` from sample `a` to sample `b` (inclusive), seconds
/// from the timestamps.
fn integrate_gyro(samples: &[ImuSample], a: usize, b: usize, bias: &Vector3<f64>) -> Vector3<f64> {
    let mut acc = Vector3::zeros();
    for k in a + 1..=b {
        let dt = samples[k].t.seconds_since(samples[k - 1].t);
        acc +=
            0.5 * (samples[k].gyro_body_rad_s + samples[k - 1].gyro_body_rad_s - 2.0 * bias) * dt;
    }
    acc
}

/// Variance of the trapezoidal integral of white noise (`sigma` per sample) over
/// `samples[a..=b]`: `Σ (Δt_k/2)²` weights, each inner sample counted from both sides.
fn integral_var(samples: &[ImuSample], a: usize, b: usize, sigma: f64) -> f64 {
    let mut w2 = 0.0;
    let mut prev_half = 0.0;
    for k in a..=b {
        let next_half = if k < b {
            0.5 * samples[k + 1].t.seconds_since(samples[k].t)
        } else {
            0.0
        };
        w2 += (prev_half + next_half).powi(2);
        prev_half = next_half;
    }
    sigma * sigma * w2
}

/// Factor by which a σ from a weighted fit is scaled for its reduced χ² over `dof` degrees of
/// freedom: `√χ²` when the misfit is significant (above `1 + 3 √(2/dof)`, beyond what the
/// modelled noise explains about 99.9 % of the time), else 1. Scaling by `√χ²` whenever it
/// exceeds 1 would inflate honest σ of fits with few degrees of freedom.
pub fn chi2_scale(reduced_chi2: f64, dof: usize) -> f64 {
    if dof == 0 || !reduced_chi2.is_finite() {
        return 1.0;
    }
    if reduced_chi2 > 1.0 + 3.0 * (2.0 / dof as f64).sqrt() {
        reduced_chi2.sqrt()
    } else {
        1.0
    }
}

/// Find the turns between consecutive static intervals and fit the gyro matrix (see the
/// module docs). A motion whose integrated rate is under 90° is not a turn and is ignored.
/// `gyro_bias` is the static estimate: its value is subtracted, its per-sample noise and its
/// uncertainty give the σ of the integrals and of the matrix.
pub fn gyro_matrix_from_rotations(
    samples: &[ImuSample],
    intervals: &[StaticInterval],
    accel: &ErrorModel,
    gyro_bias: &GyroBias,
) -> GyroRotationFit {
    gyro_matrix_from_rotations_with(samples, intervals, accel, None, gyro_bias)
}

/// Per axis, the 1σ of the calibrated vertical `u` perpendicular to itself from the
/// accelerometer fit's σ: `(1 − u_i²) (Σ_j σ(M_ij)² u_j² + σ(b_i)²/g²)`.
fn axis_std(u: &Vector3<f64>, fit: &AccelCalibration) -> Vector3<f64> {
    Vector3::from_fn(|i, _| {
        let m: f64 = (0..3).map(|j| (fit.matrix_std[i][j] * u[j]).powi(2)).sum();
        let b = (fit.bias_std_m_s2[i] / fit.gravity_m_s2).powi(2);
        ((1.0 - u[i] * u[i]).max(0.0) * (m + b)).sqrt()
    })
}

/// [`gyro_matrix_from_rotations`] with the accelerometer fit's σ: the turn axes (the
/// calibrated vertical) are then uncertain too, and each turn's integral gets the variance
/// `θ² σ(u_i)²` of that uncertainty ([`CalibrationReport`] uses this form).
pub fn gyro_matrix_from_rotations_with(
    samples: &[ImuSample],
    intervals: &[StaticInterval],
    accel: &ErrorModel,
    accel_fit: Option<&AccelCalibration>,
    gyro_bias: &GyroBias,
) -> GyroRotationFit {
    let bias = Vector3::from(gyro_bias.bias_rad_s);
    let sigma = Vector3::from(gyro_bias.sample_std_rad_s);
    let mut rotations = Vec::new();
    for pair in intervals.windows(2) {
        let (before, after) = (&pair[0], &pair[1]);
        // Integrate from the last sample of one static interval to the first of the next:
        // the detector trims half a window off each interval, so the motion lies inside, and
        // no more rest noise than needed enters the integral.
        let a = before.end - 1;
        let b = after.start;
        // The bias of this turn: the mean of the two adjacent rests (the same pose), which
        // carries its pose-dependent part (g-sensitivity, Earth rate) and the drift up to
        // then, with the white-noise σ of those rests. The global bias only decides whether
        // the motion is a turn at all.
        let (n0, n1) = (before.len() as f64, after.len() as f64);
        let local = (Vector3::from(before.mean_gyro_rad_s) * n0
            + Vector3::from(after.mean_gyro_rad_s) * n1)
            / (n0 + n1);
        let local_std = sigma / (n0 + n1).sqrt();
        let d_global = integrate_gyro(samples, a, b, &bias);
        if d_global.norm() < std::f64::consts::FRAC_PI_2 {
            continue;
        }
        let d = integrate_gyro(samples, a, b, &local);
        let up0 = accel
            .correct(&Vector3::from(before.mean_accel_m_s2))
            .normalize();
        let up1 = accel
            .correct(&Vector3::from(after.mean_accel_m_s2))
            .normalize();
        let seg = &samples[before.end..after.start.max(before.end + 1)];
        let mean_f = seg
            .iter()
            .map(|s| accel.correct(&s.accel_body_m_s2))
            .sum::<Vector3<f64>>()
            / seg.len() as f64;
        let u = (up0 + up1).normalize();
        let turns = (d.dot(&u) / crate::frames::TAU).round();
        let mut rejected = None;
        let ang =
            |x: &Vector3<f64>, y: &Vector3<f64>| x.dot(y).clamp(-1.0, 1.0).acos().to_degrees();
        if ang(&up0, &up1) > 10.0 {
            rejected = Some(format!(
                "gravity direction before and after differs by {:.1}°: not a turn about the vertical",
                ang(&up0, &up1)
            ));
        } else if ang(&mean_f, &u) > 10.0
            || mean_f.norm() < 0.8 * accel.correct(&Vector3::from(before.mean_accel_m_s2)).norm()
        {
            rejected = Some(format!(
                "mean specific force during the motion is {:.1}° off the vertical: axis not vertical",
                ang(&mean_f, &u)
            ));
        } else if turns == 0.0 {
            rejected = Some("no whole turn about the vertical".into());
        }
        rotations.push(Rotation {
            samples: [a, b],
            t_start_s: seconds(samples, a),
            duration_s: samples[b].t.seconds_since(samples[a].t),
            axis: u.into(),
            reference_angle_rad: turns * crate::frames::TAU,
            integrated_rad: d.into(),
            integrated_std_rad: {
                let ax = accel_fit.map_or_else(Vector3::zeros, |f| axis_std(&u, f));
                let dur = samples[b].t.seconds_since(samples[a].t);
                Vector3::from_fn(|i, _| {
                    (integral_var(samples, a, b, sigma[i])
                        + (turns * crate::frames::TAU * ax[i]).powi(2)
                        + (dur * local_std[i]).powi(2))
                    .sqrt()
                })
                .into()
            },
            rejected,
        });
    }
    let used: Vec<&Rotation> = rotations.iter().filter(|r| r.rejected.is_none()).collect();
    let mut uu = Matrix3::zeros();
    let mut du = Matrix3::zeros();
    for r in &used {
        let uth = Vector3::from(r.axis) * r.reference_angle_rad;
        uu += uth * uth.transpose();
        du += Vector3::from(r.integrated_rad) * uth.transpose();
    }
    let eig_min = uu.symmetric_eigen().eigenvalues.min();
    let fit = if used.len() >= 3 && eig_min > 0.5 {
        uu.try_inverse().map(|inv| (du * inv, inv))
    } else {
        None
    };
    // Row i of the matrix is m_i = uu⁻¹ Σ_r (u θ)_r D_ir, each turn's integral with its
    // own, independent error (noise, axis, its local bias).
    let matrix_std = fit.as_ref().map(|(_, inv)| {
        let mut out = [[0.0; 3]; 3];
        for (i, row) in out.iter_mut().enumerate() {
            let mut cov = Matrix3::zeros();
            for r in &used {
                let g = inv * (Vector3::from(r.axis) * r.reference_angle_rad);
                cov += g * g.transpose() * r.integrated_std_rad[i].powi(2);
            }
            for (j, v) in row.iter_mut().enumerate() {
                *v = cov[(j, j)].max(0.0).sqrt();
            }
        }
        out
    });
    let residuals_rad = match &fit {
        Some((m, _)) => {
            let inv = m.try_inverse().unwrap_or_else(Matrix3::identity);
            used.iter()
                .map(|r| {
                    (inv * Vector3::from(r.integrated_rad)).dot(&Vector3::from(r.axis))
                        - r.reference_angle_rad
                })
                .collect()
        }
        None => Vec::new(),
    };
    GyroRotationFit {
        rotations,
        matrix: fit.map(|(m, _)| rows_from_matrix(&m)),
        matrix_std,
        residuals_rad,
    }
}

/// One constant-rate stretch of a platform: a run of platform samples with the same
/// commanded rate whose step counts advance at that rate.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RateStretch {
    /// First and last IMU sample of the integral (both inside the stretch).
    pub samples: [usize; 2],
    /// Start of the integral, seconds since the first IMU sample.
    pub t_start_s: f64,
    /// Duration of the integral, seconds.
    pub duration_s: f64,
    /// Commanded platform rate, rad/s.
    pub rate_rad_s: f64,
    /// Platform angle increment over the integral from the step counts, rad.
    pub angle_rad: f64,
    /// 1σ of `angle_rad` from the ±½-step quantisation of the two end counts, rad.
    pub angle_std_rad: f64,
    /// Integrated raw gyro, rad.
    pub integrated_rad: [f64; 3],
    /// 1σ of each component of `integrated_rad` from the white noise in the stretch, rad.
    pub integrated_std_rad: [f64; 3],
    /// Residual `∫ω − c θ − b T` after the fit, rad.
    pub residual_rad: [f64; 3],
    /// Whether it entered the regression (still stretches do not when the static
    /// intervals give the bias: they are those intervals).
    pub used: bool,
}

/// Result of regressing the gyro on the platform angle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlatformGyroFit {
    /// Which platform (0 or 1).
    pub platform: usize,
    /// Column z of the gyro matrix: response of each gyro axis to a unit rate about the
    /// platform axis (`[0]`, `[1]` cross-coupling x, y; `[2]` the z scale factor).
    pub z_column: [f64; 3],
    /// 1σ of `z_column`.
    pub z_column_std: [f64; 3],
    /// Bias, rad/s (with the static estimate as a prior when one was given).
    pub bias_rad_s: [f64; 3],
    /// 1σ of the bias, rad/s.
    pub bias_std_rad_s: [f64; 3],
    /// The bias from the platform stretches alone and its 1σ, when they hold two
    /// different rates.
    pub bias_alone: Option<([f64; 3], [f64; 3])>,
    /// Every constant-rate stretch found.
    pub stretches: Vec<RateStretch>,
    /// Range of the commanded rates used, rad/s.
    pub rate_range_rad_s: [f64; 2],
    /// Reduced χ² of the regression per axis (the σ are scaled by its root when the misfit is
    /// significant, [`chi2_scale`]).
    pub reduced_chi2: [f64; 3],
}

/// Platform angle (unwrapped, rad) at time `t_ns` by linear interpolation of the step counts.
fn platform_angle_at(
    platforms: &[PlatformSample],
    index: usize,
    steps_per_rev: u32,
    t_ns: u64,
) -> Option<f64> {
    let k = platforms.partition_point(|p| p.t.0 <= t_ns);
    if k == 0 || k == platforms.len() {
        return None;
    }
    let (p0, p1) = (&platforms[k - 1], &platforms[k]);
    let f = (t_ns - p0.t.0) as f64 / (p1.t.0 - p0.t.0) as f64;
    let s = p0.steps[index] as f64 + f * (p1.steps[index] - p0.steps[index]) as f64;
    Some(crate::frames::TAU * s / steps_per_rev as f64)
}

/// Runs of platform samples with one commanded rate, at least `min_s` long, whose step
/// counts agree with that rate (within two steps plus 0.1 %): `(first, last, rate)`.
fn constant_rate_runs(
    platforms: &[PlatformSample],
    index: usize,
    steps_per_rev: u32,
    min_s: f64,
) -> Vec<(usize, usize, f64)> {
    let mut runs = Vec::new();
    let mut k = 0;
    while k < platforms.len() {
        let w = platforms[k].commanded_rate_rad_s[index];
        let tol = 1e-9 * w.abs().max(1.0);
        let mut m = k;
        while m + 1 < platforms.len()
            && (platforms[m + 1].commanded_rate_rad_s[index] - w).abs() <= tol
        {
            m += 1;
        }
        let (p0, p1) = (&platforms[k], &platforms[m]);
        let dt = p1.t.seconds_since(p0.t);
        if m > k && dt >= min_s {
            let steps = (p1.steps[index] - p0.steps[index]) as f64;
            let expect = w * dt / crate::frames::TAU * steps_per_rev as f64;
            if (steps - expect).abs() <= 2.0 + 1e-3 * expect.abs() {
                runs.push((k, m, w));
            }
        }
        k = m + 1;
    }
    runs
}

/// Regress the integrated gyro over whole constant-rate stretches on the platform angle
/// from the step counts: `∫ω_i = c_i θ + b_i T`, each stretch weighted by its own noise
/// (white noise integrated over it, and `c_i²` times the ±½-step quantisation of its two
/// end counts). With `prior` (the static bias), still stretches are left out (they are the
/// static intervals) and the bias enters as an observation with its σ; without it the
/// stretches must hold at least two different rates. Stretches shorter than `min_stretch_s`
/// are not used.
pub fn platform_gyro_fit(
    samples: &[ImuSample],
    platforms: &[PlatformSample],
    platform: usize,
    steps_per_revolution: u32,
    min_stretch_s: f64,
    prior: Option<&GyroBias>,
) -> Result<PlatformGyroFit, CalibError> {
    if platforms.len() < 2 || samples.len() < 3 || steps_per_revolution == 0 {
        return Err(CalibError::Platform(
            "needs IMU samples and at least two platform samples".into(),
        ));
    }
    let q = crate::frames::TAU / steps_per_revolution as f64;
    let mut stretches = Vec::new();
    for (k, m, w) in constant_rate_runs(platforms, platform, steps_per_revolution, min_stretch_s) {
        let (t0, t1) = (platforms[k].t, platforms[m].t);
        // IMU samples strictly inside the run: the rate may change anywhere between the
        // run's end samples and their neighbours.
        let a = samples.partition_point(|s| s.t <= t0);
        let b = samples.partition_point(|s| s.t < t1);
        if b < a + 3 {
            continue;
        }
        let b = b - 1;
        let run_s = t1.seconds_since(t0);
        let steps = (platforms[m].steps[platform] - platforms[k].steps[platform]) as f64;
        let dur = samples[b].t.seconds_since(samples[a].t);
        if dur < 0.5 * min_stretch_s {
            continue;
        }
        // The step counts measure the angle over the run; at constant rate the angle over
        // the integral is that times the ratio of durations.
        let frac = dur / run_s;
        let angle = steps * q * frac;
        let angle_std = q * (2.0f64 / 12.0).sqrt() * frac;
        let d = integrate_gyro(samples, a, b, &Vector3::zeros());
        let st = interval_stats(samples, a, b + 1);
        let std: [f64; 3] = std::array::from_fn(|i| {
            integral_var(samples, a, b, st.std_gyro_rad_s[i].max(1e-7)).sqrt()
        });
        stretches.push(RateStretch {
            samples: [a, b],
            t_start_s: seconds(samples, a),
            duration_s: dur,
            rate_rad_s: w,
            angle_rad: angle,
            angle_std_rad: angle_std,
            integrated_rad: d.into(),
            integrated_std_rad: std,
            residual_rad: [0.0; 3],
            used: prior.is_none() || w != 0.0,
        });
    }
    let used: Vec<usize> = (0..stretches.len())
        .filter(|&j| stretches[j].used)
        .collect();
    let rates: Vec<f64> = used.iter().map(|&j| stretches[j].rate_rad_s).collect();
    let (rmin, rmax) = rates
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
            (lo.min(r), hi.max(r))
        });
    let two_rates = !rates.is_empty() && rmax - rmin > 0.05;
    if !(two_rates || (prior.is_some() && rates.iter().any(|r| r.abs() > 0.05))) {
        return Err(CalibError::Platform(format!(
            "{} constant-rate stretch(es) of at least {min_stretch_s} s with platform rates \
             {rmin:.3}..{rmax:.3} rad/s: the recording needs at least two different platform \
             rates (e.g. still and turning) to separate scale from bias",
            rates.len(),
        )));
    }
    type M2 = nalgebra::Matrix2<f64>;
    type V2 = nalgebra::Vector2<f64>;
    // Weighted least squares for one axis; `with_prior` adds the static bias observation.
    let solve = |i: usize, c_nominal: f64, with_prior: bool| -> Option<(V2, M2, f64, usize)> {
        let mut ata = M2::zeros();
        let mut atb = V2::zeros();
        let mut rows = 0;
        for &j in &used {
            let s = &stretches[j];
            let v = s.integrated_std_rad[i].powi(2) + (c_nominal * s.angle_std_rad).powi(2);
            let x = V2::new(s.angle_rad, s.duration_s);
            ata += x * x.transpose() / v;
            atb += x * s.integrated_rad[i] / v;
            rows += 1;
        }
        if with_prior {
            let p = prior?;
            let v = p.std_rad_s[i].powi(2);
            ata[(1, 1)] += 1.0 / v;
            atb[1] += p.bias_rad_s[i] / v;
            rows += 1;
        }
        let cov = ata.try_inverse()?;
        let p = cov * atb;
        let mut chi2 = 0.0;
        for &j in &used {
            let s = &stretches[j];
            let v = s.integrated_std_rad[i].powi(2) + (c_nominal * s.angle_std_rad).powi(2);
            chi2 += (s.integrated_rad[i] - p[0] * s.angle_rad - p[1] * s.duration_s).powi(2) / v;
        }
        if with_prior {
            let pr = prior?;
            chi2 += (p[1] - pr.bias_rad_s[i]).powi(2) / pr.std_rad_s[i].powi(2);
        }
        Some((p, cov, chi2, rows))
    };
    let mut z = [0.0; 3];
    let mut z_std = [0.0; 3];
    let mut bias = [0.0; 3];
    let mut bias_std = [0.0; 3];
    let mut chi2_red = [1.0; 3];
    let mut alone = two_rates.then_some(([0.0; 3], [0.0; 3]));
    for i in 0..3 {
        let nominal = if i == 2 { 1.0 } else { 0.0 };
        // Two passes: the quantisation term scales with the fitted response.
        let mut c = nominal;
        let mut sol = None;
        for _ in 0..2 {
            sol = solve(i, c, prior.is_some());
            if let Some((p, ..)) = &sol {
                c = p[0];
            }
        }
        let (p, cov, chi2, rows) =
            sol.ok_or_else(|| CalibError::Platform("singular regression".into()))?;
        let dof = rows.saturating_sub(2);
        let red = if dof > 0 { chi2 / dof as f64 } else { 1.0 };
        let scale = chi2_scale(red, dof);
        z[i] = p[0];
        bias[i] = p[1];
        z_std[i] = cov[(0, 0)].sqrt() * scale;
        bias_std[i] = cov[(1, 1)].sqrt() * scale;
        chi2_red[i] = red;
        if let Some((b, s)) = alone.as_mut() {
            if let Some((p, cov, chi2, rows)) = solve(i, c, false) {
                let dof = rows.saturating_sub(2);
                let red = if dof > 0 { chi2 / dof as f64 } else { 1.0 };
                b[i] = p[1];
                s[i] = cov[(1, 1)].sqrt() * chi2_scale(red, dof);
            }
        }
    }
    for s in &mut stretches {
        for i in 0..3 {
            s.residual_rad[i] = s.integrated_rad[i] - z[i] * s.angle_rad - bias[i] * s.duration_s;
        }
    }
    Ok(PlatformGyroFit {
        platform,
        z_column: z,
        z_column_std: z_std,
        bias_rad_s: bias,
        bias_std_rad_s: bias_std,
        bias_alone: alone,
        stretches,
        rate_range_rad_s: [rmin, rmax],
        reduced_chi2: chi2_red,
    })
}

/// Options for [`calibrate`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CalibrationOptions {
    /// Static detection.
    pub detector: StaticDetector,
    /// Accelerometer fit.
    pub accel: AccelOptions,
    /// Shortest constant-rate platform stretch used by the platform regression, seconds.
    pub platform_min_stretch_s: f64,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            detector: StaticDetector::default(),
            accel: AccelOptions::default(),
            platform_min_stretch_s: 2.0,
        }
    }
}

/// One estimate of a parameter from one source.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SourceEstimate {
    /// Where it comes from (`static intervals`, `turns`, `platform stretches`, an
    /// accelerometer method).
    pub source: String,
    /// Value.
    pub value: f64,
    /// 1σ.
    pub std: f64,
}

/// One calibrated parameter: the value used, its 1σ, and the estimates it combines.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Parameter {
    /// `accel_bias_m_s2[i]`, `accel_matrix[i][j]`, `gyro_bias_rad_s[i]`, `gyro_matrix[i][j]`.
    pub name: String,
    /// Unit (`m/s²`, `rad/s`, `1`).
    pub unit: &'static str,
    /// Value used.
    pub value: f64,
    /// 1σ of `value`.
    pub std: f64,
    /// How `value` was formed from `sources`.
    pub how: String,
    /// The estimates available for this parameter.
    pub sources: Vec<SourceEstimate>,
}

/// Everything [`calibrate`] found, plus the resulting models.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationReport {
    /// Static detection.
    pub detection: StaticDetection,
    /// Accelerometer fit; `None` when the recording cannot support one but the platform
    /// regression succeeded (a rotating-platform recording rests in one orientation only).
    pub accel: Option<AccelCalibration>,
    /// Why there is no accelerometer fit.
    pub accel_note: Option<String>,
    /// Gyro bias from the static intervals.
    pub gyro_bias: GyroBias,
    /// Turns about the vertical (Ferraris-style), if any.
    pub rotations: GyroRotationFit,
    /// Platform regression, when platform samples were given and the rates varied.
    pub platform: Option<PlatformGyroFit>,
    /// Why the platform regression was not used, when platform samples were given.
    pub platform_note: Option<String>,
    /// Final gyro matrix rows (`raw = matrix · true + bias`).
    pub gyro_matrix: [[f64; 3]; 3],
    /// 1σ of the final gyro matrix (0 where not estimated).
    pub gyro_matrix_std: [[f64; 3]; 3],
    /// Final gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// 1σ of the final gyro bias, rad/s.
    pub gyro_bias_std_rad_s: [f64; 3],
    /// Which gyro matrix entries were estimated (the rest are nominal: 1 on, 0 off the
    /// diagonal).
    pub gyro_matrix_estimated: [[bool; 3]; 3],
    /// Every estimated parameter with its σ and sources.
    pub parameters: Vec<Parameter>,
    /// Estimates that disagree, or that are worse than another one available.
    pub warnings: Vec<String>,
}

/// Inverse-variance combination of independent estimates: `(value, σ, how)`. When they
/// disagree by more than 3σ of their difference the σ is scaled by the Birge ratio and a
/// warning says so; a source ≥ 3× worse than the best is named in a warning with its weight.
fn combine(
    name: &str,
    sources: &[SourceEstimate],
    warnings: &mut Vec<String>,
) -> (f64, f64, String) {
    let valid: Vec<&SourceEstimate> = sources
        .iter()
        .filter(|s| s.std.is_finite() && s.std > 0.0 && s.value.is_finite())
        .collect();
    if valid.len() == 1 || (valid.is_empty() && !sources.is_empty()) {
        let s = valid.first().copied().unwrap_or(&sources[0]);
        return (s.value, s.std, s.source.clone());
    }
    let wsum: f64 = valid.iter().map(|s| s.std.powi(-2)).sum();
    let mean = valid.iter().map(|s| s.value * s.std.powi(-2)).sum::<f64>() / wsum;
    let mut std = wsum.powf(-0.5);
    let chi2: f64 = valid
        .iter()
        .map(|s| ((s.value - mean) / s.std).powi(2))
        .sum();
    let best = valid.iter().map(|s| s.std).fold(f64::INFINITY, f64::min);
    let mut how = format!(
        "inverse-variance mean of {}",
        valid
            .iter()
            .map(|s| s.source.as_str())
            .collect::<Vec<_>>()
            .join(" and ")
    );
    for (a, x) in valid.iter().enumerate() {
        for y in &valid[a + 1..] {
            let z = (x.value - y.value) / x.std.hypot(y.std);
            if z.abs() > 3.0 {
                let birge = (chi2 / (valid.len() - 1) as f64).sqrt();
                std *= birge;
                how.push_str(&format!(", σ × {birge:.2} for their disagreement"));
                warnings.push(format!(
                    "{name}: {} {:.6e} ± {:.1e} and {} {:.6e} ± {:.1e} disagree by {:.1}σ; \
                     the combined σ is scaled by {birge:.2}",
                    x.source,
                    x.value,
                    x.std,
                    y.source,
                    y.value,
                    y.std,
                    z.abs()
                ));
            }
        }
    }
    for s in &valid {
        if s.std > 3.0 * best {
            let weight = s.std.powi(-2) / wsum;
            warnings.push(format!(
                "{name}: the estimate from {} (± {:.1e}) is {:.0}× worse than the best (± {:.1e}); \
                 it gets {:.1} % of the weight",
                s.source,
                s.std,
                s.std / best,
                best,
                100.0 * weight
            ));
        }
    }
    (mean, std, how)
}

/// Run the whole calibration on one IMU's samples; `platform` = `(samples, which platform,
/// steps per revolution)` when the recording has the stepper counts.
///
/// The estimates are combined by their uncertainty: the gyro bias from the static intervals
/// (and, through the prior, the platform stretches), the gyro matrix from the turns about
/// the vertical, its z column also from the platform stretches; see
/// [`CalibrationReport::parameters`].
pub fn calibrate(
    samples: &[ImuSample],
    platform: Option<(&[PlatformSample], usize, u32)>,
    opts: &CalibrationOptions,
) -> Result<CalibrationReport, CalibError> {
    let detection = detect_static_intervals(samples, &opts.detector)?;
    // Static intervals while the platform turns are not static (the detector's rate limit
    // catches fast turns; the step counts catch slow ones).
    let intervals: Vec<StaticInterval> = match platform {
        Some((p, idx, spr)) if p.len() >= 2 => detection
            .intervals
            .iter()
            .filter(|iv| {
                let a = platform_angle_at(p, idx, spr, samples[iv.start].t.0);
                let b = platform_angle_at(p, idx, spr, samples[iv.end - 1].t.0);
                match (a, b) {
                    (Some(a), Some(b)) => (b - a).abs() < 1e-9,
                    _ => true,
                }
            })
            .copied()
            .collect(),
        _ => detection.intervals.clone(),
    };
    let detection = StaticDetection {
        intervals,
        ..detection
    };
    let accel_fit = calibrate_accel(&detection.intervals, &opts.accel);
    let gyro_bias = gyro_bias_from_static(&detection.intervals)?;
    // Turns about the vertical need the calibrated vertical; without an accelerometer fit
    // the raw one serves (only to find the axis).
    let accel_model = match &accel_fit {
        Ok(a) => a.model()?,
        Err(_) => ErrorModel::identity(),
    };
    let rotations = gyro_matrix_from_rotations_with(
        samples,
        &detection.intervals,
        &accel_model,
        accel_fit.as_ref().ok(),
        &gyro_bias,
    );
    let (platform_fit, platform_note) = match platform {
        Some((p, idx, spr)) => {
            match platform_gyro_fit(
                samples,
                p,
                idx,
                spr,
                opts.platform_min_stretch_s,
                Some(&gyro_bias),
            ) {
                Ok(fit) => (Some(fit), None),
                Err(e) => (None, Some(e.to_string())),
            }
        }
        None => (None, None),
    };
    let (accel, accel_note) = match accel_fit {
        Ok(a) => (Some(a), None),
        // Without a platform fit there is nothing to report: the accelerometer is the point.
        Err(e) if platform_fit.is_none() => return Err(e),
        Err(e) => (None, Some(e.to_string())),
    };

    let mut warnings = Vec::new();
    let mut parameters = Vec::new();
    if let Some(a) = &accel {
        let src = match a.method {
            AccelMethod::SixPosition => "six-position fit",
            _ => "magnitude fit",
        };
        for i in 0..3 {
            parameters.push(Parameter {
                name: format!("accel_bias_m_s2[{i}]"),
                unit: "m/s²",
                value: a.bias_m_s2[i],
                std: a.bias_std_m_s2[i],
                how: src.into(),
                sources: vec![SourceEstimate {
                    source: src.into(),
                    value: a.bias_m_s2[i],
                    std: a.bias_std_m_s2[i],
                }],
            });
        }
        for i in 0..3 {
            for j in 0..3 {
                if a.matrix_std[i][j] > 0.0 {
                    parameters.push(Parameter {
                        name: format!("accel_matrix[{i}][{j}]"),
                        unit: "1",
                        value: a.matrix[i][j],
                        std: a.matrix_std[i][j],
                        how: src.into(),
                        sources: vec![SourceEstimate {
                            source: src.into(),
                            value: a.matrix[i][j],
                            std: a.matrix_std[i][j],
                        }],
                    });
                }
            }
        }
    }
    // Gyro bias: the static intervals; with the platform, the joint regression (the static
    // estimate is its prior, so its value is already the combination).
    let mut bias = Vector3::from(gyro_bias.bias_rad_s);
    let mut bias_std = Vector3::from(gyro_bias.std_rad_s);
    for i in 0..3 {
        let name = format!("gyro_bias_rad_s[{i}]");
        let mut sources = vec![SourceEstimate {
            source: "static intervals".into(),
            value: gyro_bias.bias_rad_s[i],
            std: gyro_bias.std_rad_s[i],
        }];
        let mut how = "static intervals".to_string();
        if let Some(p) = &platform_fit {
            if let Some((b, s)) = &p.bias_alone {
                sources.push(SourceEstimate {
                    source: "platform stretches".into(),
                    value: b[i],
                    std: s[i],
                });
                // Only for the consistency and weight warnings: the value is the joint fit's.
                let _ = combine(&name, &sources, &mut warnings);
                how = "joint regression of the platform stretches with the static bias as prior"
                    .into();
            } else {
                how = "static intervals (as the prior of the platform regression)".into();
            }
            bias[i] = p.bias_rad_s[i];
            bias_std[i] = p.bias_std_rad_s[i];
        }
        parameters.push(Parameter {
            name,
            unit: "rad/s",
            value: bias[i],
            std: bias_std[i],
            how,
            sources,
        });
    }
    let mut gyro_matrix = Matrix3::identity();
    let mut gyro_std = [[0.0; 3]; 3];
    let mut estimated = [[false; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let mut sources = Vec::new();
            if let (Some(m), Some(s)) = (&rotations.matrix, &rotations.matrix_std) {
                sources.push(SourceEstimate {
                    source: "turns".into(),
                    value: m[i][j],
                    std: s[i][j],
                });
            }
            if let (Some(p), 2) = (&platform_fit, j) {
                sources.push(SourceEstimate {
                    source: "platform stretches".into(),
                    value: p.z_column[i],
                    std: p.z_column_std[i],
                });
            }
            if sources.is_empty() {
                continue;
            }
            let name = format!("gyro_matrix[{i}][{j}]");
            let (v, s, how) = combine(&name, &sources, &mut warnings);
            gyro_matrix[(i, j)] = v;
            gyro_std[i][j] = s;
            estimated[i][j] = true;
            parameters.push(Parameter {
                name,
                unit: "1",
                value: v,
                std: s,
                how,
                sources,
            });
        }
    }
    Ok(CalibrationReport {
        detection,
        accel,
        accel_note,
        gyro_bias,
        rotations,
        platform: platform_fit,
        platform_note,
        gyro_matrix: rows_from_matrix(&gyro_matrix),
        gyro_matrix_std: gyro_std,
        gyro_bias_rad_s: bias.into(),
        gyro_bias_std_rad_s: bias_std.into(),
        gyro_matrix_estimated: estimated,
        parameters,
        warnings,
    })
}
