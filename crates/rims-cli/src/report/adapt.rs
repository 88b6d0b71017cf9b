//! The bridge between the navigation pipeline (`rims_core::nav`, offline [`Pipeline`]) and the
//! report layer: records go in as they stream from the reader, and [`Navigator::finish`] turns
//! the pipeline's [`NavOutput`] into an [`Analysis`] — trajectories at the output rate, the
//! metrics, and the figure signals reduced to plotting size.

use super::collect::{Collector, PLOT_BUCKETS};
use super::psd::WelchPsd;
use super::series::Decimator;
use super::{
    Analysis, ControlPointResult, Diagnostics, HeadingErrors, MethodResult, PsdData, SkippedMethod,
    TrajectoryPoint, ZuptData,
};
use crate::exit::{fail, Failure};
use anyhow::Result;
use rims_core::filter::RotationFilter;
use rims_core::frames::TAU;
use rims_core::nav::{self, NavConfig, NavOutput, Pipeline, Signals};
use rims_core::setup::Setup;
use rims_core::time::TimestampNs;
use rims_record::Record;

/// Names of the curves of figure 3b/c, in push order.
pub const RATE_CURVES: [&str; 4] = [
    "ω_z1 (IMU1, +ω_r)",
    "ω_z2 (IMU2, −ω_r)",
    "ω_rot = (ω1 − ω2)/2",
    "ω_motion = ω1 − ω_rot",
];

/// What to run.
pub struct NavRequest<'a> {
    /// The rig description (control points already resolved).
    pub setup: &'a Setup,
    /// Requested methods, canonical names.
    pub methods: &'a [String],
    /// Causal processing (the daemon's live result) instead of zero-phase + smoother.
    pub causal: bool,
    /// Output rate of the trajectories, Hz.
    pub trajectory_rate_hz: f64,
}

/// The offline pipeline fed record by record.
pub struct Navigator {
    pipeline: Pipeline,
    config: NavConfig,
    methods: Vec<String>,
    trajectory_rate_hz: f64,
}

impl Navigator {
    /// Set up the pipeline for the rig; a setup it cannot use is a setup error.
    pub fn new(req: &NavRequest<'_>) -> Result<Self> {
        let config = NavConfig::for_processing(req.causal);
        let pipeline = Pipeline::new(req.setup, &config)
            .map_err(|e| fail(Failure::Setup, format!("navigation pipeline: {e}")))?;
        Ok(Self {
            pipeline,
            config,
            methods: req.methods.to_vec(),
            trajectory_rate_hz: req.trajectory_rate_hz,
        })
    }

    /// Feed one record.
    #[inline]
    pub fn push(&mut self, r: &Record) {
        match r {
            Record::Imu { imu, sample, .. } => self.pipeline.push_imu(*imu, sample),
            Record::Encoder { sample, .. } => self.pipeline.push_encoder(sample),
            Record::Platforms { sample, .. } => self.pipeline.push_platforms(sample),
            Record::ControlPoint { sample, .. } => self.pipeline.push_control_point(sample),
            Record::Other { .. } => {}
        }
    }

    /// Run the offline stages and build the analysis (recording summary filled in by the
    /// caller).
    pub fn finish(self, collector: &Collector) -> Result<Analysis> {
        let out = self
            .pipeline
            .finish()
            .map_err(|e| fail(Failure::Data, format!("navigation: {e}")))?;
        let start_ns = collector.start_ns();
        let fs = epoch_rate_hz(&out.signals, collector.imu_rate_hz());
        let stride = if fs.is_finite() && fs > self.trajectory_rate_hz {
            (fs / self.trajectory_rate_hz).floor().max(1.0) as usize
        } else {
            1
        };
        let mut analysis = Analysis {
            warnings: out.warnings.clone(),
            ..Analysis::default()
        };
        for m in &out.methods {
            let name = m.method.name();
            if !self.methods.iter().any(|w| w == name) {
                continue;
            }
            if let Some(reason) = &m.skipped {
                analysis.skipped.push(SkippedMethod {
                    name: name.into(),
                    reason: reason.clone(),
                });
                continue;
            }
            analysis.methods.push(method_result(m, stride));
        }
        analysis.diagnostics = diagnostics(&out, &self.config, fs, start_ns);
        analysis.diagnostics.platform_rates = collector.platform_rates();
        Ok(analysis)
    }
}

/// The epoch rate from the signals' time stamps (median interval), else `fallback`.
fn epoch_rate_hz(s: &Signals, fallback: f64) -> f64 {
    if s.t.len() < 3 {
        return fallback;
    }
    let step = (s.t.len() / 4096).max(1);
    let mut dts: Vec<i64> =
        s.t.windows(2)
            .step_by(step)
            .map(|w| w[1].ns_since(w[0]))
            .filter(|d| *d > 0)
            .collect();
    if dts.is_empty() {
        return fallback;
    }
    dts.sort_unstable();
    1e9 / dts[dts.len() / 2] as f64
}

fn method_result(m: &nav::MethodResult, stride: usize) -> MethodResult {
    let traj = &m.trajectory;
    let mut trajectory: Vec<TrajectoryPoint> = traj
        .iter()
        .step_by(stride)
        .map(|p| TrajectoryPoint {
            t_ns: p.t.0,
            x_m: p.pose.x_m,
            y_m: p.pose.y_m,
            heading_rad: p.pose.heading_rad,
        })
        .collect();
    if let Some(last) = traj.last() {
        if !(traj.len() - 1).is_multiple_of(stride) {
            trajectory.push(TrajectoryPoint {
                t_ns: last.t.0,
                x_m: last.pose.x_m,
                y_m: last.pose.y_m,
                heading_rad: last.pose.heading_rad,
            });
        }
    }
    let metrics = &m.metrics;
    // Distance errors are between consecutive marks, in mark order.
    let mut dist = metrics.distance_errors.iter().peekable();
    let mut prev_id: Option<u32> = None;
    let control_points = metrics
        .control_points
        .iter()
        .map(|c| {
            let distance_error_m = match (prev_id, dist.peek()) {
                (Some(from), Some(d)) if d.from_id == from && d.to_id == c.id => {
                    let e = d.error_m;
                    dist.next();
                    Some(e)
                }
                _ => None,
            };
            prev_id = Some(c.id);
            ControlPointResult {
                id: c.id,
                t_ns: c.t.0,
                estimated_x_m: c.estimated_m[0],
                estimated_y_m: c.estimated_m[1],
                error_m: c.error_m,
                travelled_m: c.travelled_m,
                relative_position_difference: c.relative_position_difference,
                distance_error_m,
            }
        })
        .collect();
    let heading: Vec<(f64, f64)> = metrics
        .heading_errors
        .iter()
        .map(|h| (h.t_since_motion_s, h.error_deg))
        .collect();
    MethodResult {
        name: m.method.name().into(),
        trajectory,
        control_points,
        mean_relative_position_difference: metrics.mean_relative_position_difference,
        heading_drift_deg_per_s: metrics.heading_drift_deg_s,
        max_position_error_m: metrics.max_error_m,
        heading_errors: HeadingErrors {
            parts: if heading.is_empty() {
                Vec::new()
            } else {
                vec![heading]
            },
        },
        notes: metrics.notes.clone(),
    }
}

fn rel_s(t: TimestampNs, start_ns: u64) -> f64 {
    t.0 as f64 * 1e-9 - start_ns as f64 * 1e-9
}

fn diagnostics(out: &NavOutput, config: &NavConfig, fs: f64, start_ns: u64) -> Diagnostics {
    let s = &out.signals;
    let mut d = Diagnostics::default();
    let n = s.t.len();
    let deg = f64::to_degrees;

    // Figure 3b/c: calibrated z rates and their split.
    let mut rates = Decimator::new(&RATE_CURVES, PLOT_BUCKETS, 0.01);
    for k in 0..n.min(s.omega_z_rad_s.len()).min(s.omega_motion_rad_s.len()) {
        let [z1, z2] = s.omega_z_rad_s[k];
        rates.push(
            rel_s(s.t[k], start_ns),
            &[
                deg(z1),
                deg(z2),
                deg(s.omega_rot_rad_s[k]),
                deg(s.omega_motion_rad_s[k]),
            ],
        );
    }
    if rates.samples() > 0 {
        d.rates = Some(rates.finish());
    } else {
        d.missing.push((
            3,
            "no epochs with both IMUs: the pair's rates cannot be formed".into(),
        ));
    }

    // Figure 6: measured rotation frequency and the filter's tuning.
    let mut rot = Decimator::new(
        &["measured by the gyro pair", "filter tuning"],
        PLOT_BUCKETS,
        0.01,
    );
    for k in 0..n.min(s.f_rot_hz.len()).min(s.omega_rot_rad_s.len()) {
        rot.push(
            rel_s(s.t[k], start_ns),
            &[s.omega_rot_rad_s[k].abs() / TAU, s.f_rot_hz[k]],
        );
    }
    if rot.samples() > 0 {
        d.rotation = Some(rot.finish());
    }

    // Figure 4: PSD of IMU1's trolley-frame x acceleration before and after the filter.
    match psd(s, config, fs) {
        Some(p) => d.psd = Some(p),
        None => d.missing.push((
            4,
            "too few filtered epochs for a spectrum (needs at least 512)".into(),
        )),
    }

    // Figure 5: along-track velocity of the zupt method with its corrections.
    match zupt_velocity(out, start_ns) {
        Some(z) => d.zupt = Some(z),
        None => d
            .missing
            .push((5, "the zupt method did not run: no velocity to show".into())),
    }
    d
}

fn psd(s: &Signals, config: &NavConfig, fs: f64) -> Option<PsdData> {
    let n = s.accel_trolley_m_s2.len().min(s.accel_filtered_m_s2.len());
    if n < 512 || !fs.is_finite() || fs <= 0.0 {
        return None;
    }
    // Segments of about 20 s (a power of two), at most a quarter of the record.
    let target = (20.0 * fs) as usize;
    let mut seg = 256usize;
    while seg * 2 <= target && seg * 2 <= n / 4 {
        seg *= 2;
    }
    let mut before = WelchPsd::new(seg, fs);
    let mut after = WelchPsd::new(seg, fs);
    for k in 0..n {
        before.push(s.accel_trolley_m_s2[k][0][0]);
        after.push(s.accel_filtered_m_s2[k][0][0]);
    }
    let (freq_hz, b) = before.finish()?;
    let (_, a) = after.finish()?;
    let mut f: Vec<f64> = s
        .f_rot_hz
        .iter()
        .step_by((s.f_rot_hz.len() / 20_000).max(1))
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    f.sort_by(f64::total_cmp);
    let f_med = *f.get(f.len() / 2)?;
    let filter = RotationFilter::new(&config.filter.spec(), fs, f_med).ok()?;
    let sos = filter.equivalent_sos().ok()?;
    let points = 600;
    let (lo, hi) = ((fs / seg as f64).max(1e-3), 0.4999 * fs);
    let response_freq_hz: Vec<f64> = (0..points)
        .map(|i| lo * (hi / lo).powf(i as f64 / (points - 1) as f64))
        .collect();
    let response_db = sos
        .response(fs, &response_freq_hz)
        .iter()
        .map(|p| p.db.max(-160.0))
        .collect();
    Some(PsdData {
        signal: "IMU1 trolley-frame x acceleration".into(),
        freq_hz,
        before: b,
        after: a,
        f_rot_median_hz: f_med,
        response_freq_hz,
        response_db,
    })
}

/// Along-track velocity of the `zupt` method, and the same without its corrections: the
/// paper's correction removes a velocity error growing linearly from the end of one stop to
/// the start of the next, so adding that ramp back gives the uncorrected velocity.
fn zupt_velocity(out: &NavOutput, start_ns: u64) -> Option<ZuptData> {
    let m = out.methods.iter().find(|m| m.method == nav::Method::Zupt)?;
    if m.skipped.is_some() || m.trajectory.is_empty() {
        return None;
    }
    // Segment of each correction: from the end of the last stop before it to its time.
    let segments: Vec<(u64, u64, [f64; 2])> = m
        .zupt_corrections
        .iter()
        .map(|c| {
            let seg_start = out
                .stops
                .iter()
                .filter(|s| s.1 < c.t)
                .map(|s| s.1 .0)
                .next_back()
                .unwrap_or(m.trajectory[0].t.0);
            (seg_start, c.t.0, c.velocity_error_m_s)
        })
        .collect();
    let mut dec = Decimator::new(
        &[
            "before the ZUPT correction",
            "after the ZUPT correction",
            "velocity error removed",
        ],
        PLOT_BUCKETS,
        0.01,
    );
    let mut seg = segments.iter().peekable();
    for p in &m.trajectory {
        while seg.peek().is_some_and(|s| s.1 < p.t.0) {
            seg.next();
        }
        let (c, s) = (p.pose.heading_rad.cos(), p.pose.heading_rad.sin());
        let v = p.pose.vx_m_s * c + p.pose.vy_m_s * s;
        let ramp = match seg.peek() {
            Some(&&(a, b, e)) if p.t.0 >= a && b > a => {
                let frac = (p.t.0 - a) as f64 / (b - a) as f64;
                (e[0] * c + e[1] * s) * frac
            }
            _ => 0.0,
        };
        dec.push(rel_s(p.t, start_ns), &[v + ramp, v, ramp]);
    }
    let stops = out
        .stops
        .iter()
        .map(|s| (rel_s(s.0, start_ns), rel_s(s.1, start_ns)))
        .collect();
    Some(ZuptData {
        velocity: dec.finish(),
        stops,
    })
}
