//! The bridge between the navigation pipeline (`rims_core::nav`, offline [`Pipeline`]) and the
//! report layer: records go in as they stream from the reader, and [`Navigator::finish`] runs
//! the offline stages with [`Pipeline::finish_into`], so the full-rate results stream past an
//! [`OutputSink`] that keeps only what the outputs show — trajectories at the output rate,
//! figure curves reduced to plotting size, the Welch PSD sums — and turns the rest of the
//! pipeline's [`NavOutput`] (metrics, corrections, stops) into an [`Analysis`]. Nothing here
//! grows with the length of the run except the output-rate trajectories.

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
use rims_core::nav::offline::{EpochSignals, OutputSink, RunInfo, TrackSink};
use rims_core::nav::{self, Method, NavConfig, NavOutput, Pipeline, Pose, ZuptCorrection};
use rims_core::setup::Setup;
use rims_core::time::TimestampNs;
use rims_record::Record;
use std::collections::VecDeque;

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
        let mut sink = AnalysisSink::new(
            collector.start_ns(),
            collector.imu_rate_hz(),
            self.trajectory_rate_hz,
        );
        let out = self
            .pipeline
            .finish_into(&mut sink)
            .map_err(|e| fail(Failure::Data, format!("navigation: {e}")))?;
        let mut analysis = Analysis {
            warnings: out.warnings.clone(),
            ..Analysis::default()
        };
        for m in &out.methods {
            let name = m.method.name();
            let trajectory = sink.tracks[slot(m.method)]
                .as_mut()
                .map(|t| std::mem::take(&mut t.trajectory))
                .unwrap_or_default();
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
            analysis.methods.push(method_result(m, trajectory));
        }
        analysis.diagnostics = sink.diagnostics(&out, &self.config);
        analysis.diagnostics.platform_rates = collector.platform_rates();
        Ok(analysis)
    }
}

/// The epoch rate from the epoch times (median interval), else `fallback`.
fn epoch_rate_hz(t: &[TimestampNs], fallback: f64) -> f64 {
    if t.len() < 3 {
        return fallback;
    }
    let step = (t.len() / 4096).max(1);
    let mut dts: Vec<i64> = t
        .windows(2)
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

/// Position of `m` in [`Method::ALL`].
fn slot(m: Method) -> usize {
    Method::ALL.iter().position(|x| *x == m).unwrap_or(0)
}

/// Largest number of `f_rot` values sampled for the median rotation frequency.
const F_ROT_SAMPLES: usize = 20_000;

/// What [`Navigator::finish`] keeps of the pipeline's full-rate results.
struct AnalysisSink {
    start_ns: u64,
    fallback_rate_hz: f64,
    trajectory_rate_hz: f64,
    /// Epoch rate, Hz.
    fs: f64,
    /// Every `stride`-th epoch goes into the output trajectories.
    stride: usize,
    epochs: usize,
    seen: usize,
    stops: Vec<(TimestampNs, TimestampNs)>,
    first_t: Option<TimestampNs>,
    rates: Decimator,
    rotation: Decimator,
    /// Welch PSDs of IMU1's trolley-frame x acceleration before and after the filter.
    psd: Option<(WelchPsd, WelchPsd, usize)>,
    f_rot_step: usize,
    f_rot: Vec<f64>,
    tracks: Vec<Option<MethodTrack>>,
}

impl AnalysisSink {
    fn new(start_ns: u64, fallback_rate_hz: f64, trajectory_rate_hz: f64) -> Self {
        Self {
            start_ns,
            fallback_rate_hz,
            trajectory_rate_hz,
            fs: fallback_rate_hz,
            stride: 1,
            epochs: 0,
            seen: 0,
            stops: Vec::new(),
            first_t: None,
            rates: Decimator::new(&RATE_CURVES, PLOT_BUCKETS, 0.01),
            rotation: Decimator::new(
                &["measured by the gyro pair", "filter tuning"],
                PLOT_BUCKETS,
                0.01,
            ),
            psd: None,
            f_rot_step: 1,
            f_rot: Vec::new(),
            tracks: (0..Method::ALL.len()).map(|_| None).collect(),
        }
    }

    /// Figures 3–6 from what streamed past.
    fn diagnostics(&mut self, out: &NavOutput, config: &NavConfig) -> Diagnostics {
        let mut d = Diagnostics::default();
        // Figure 3b/c: calibrated z rates and their split.
        if self.rates.samples() > 0 {
            d.rates = Some(self.rates.finish());
        } else {
            d.missing.push((
                3,
                "no epochs with both IMUs: the pair's rates cannot be formed".into(),
            ));
        }
        // Figure 6: measured rotation frequency and the filter's tuning.
        if self.rotation.samples() > 0 {
            d.rotation = Some(self.rotation.finish());
        }
        // Figure 4: PSD of IMU1's trolley-frame x acceleration before and after the filter.
        match self.psd(config) {
            Some(p) => d.psd = Some(p),
            None => d.missing.push((
                4,
                "too few filtered epochs for a spectrum (needs at least 512)".into(),
            )),
        }
        // Figure 5: along-track velocity of the zupt method with its corrections.
        let zupt = out.methods.iter().find(|m| m.method == Method::Zupt);
        let start_ns = self.start_ns;
        let fig = self
            .zupt_track()
            .filter(|_| zupt.is_some_and(|m| m.skipped.is_none()))
            .and_then(|t| t.zupt.as_mut())
            .filter(|z| z.poses > 0);
        match fig {
            Some(z) => {
                z.resolve(true, start_ns);
                d.zupt = Some(ZuptData {
                    velocity: z.dec.finish(),
                    stops: out
                        .stops
                        .iter()
                        .map(|s| (rel_s(s.0, start_ns), rel_s(s.1, start_ns)))
                        .collect(),
                });
            }
            None => d
                .missing
                .push((5, "the zupt method did not run: no velocity to show".into())),
        }
        d
    }

    fn zupt_track(&mut self) -> Option<&mut MethodTrack> {
        self.tracks[slot(Method::Zupt)].as_mut()
    }

    fn psd(&mut self, config: &NavConfig) -> Option<PsdData> {
        let (before, after, seg) = self.psd.take()?;
        let fs = self.fs;
        let (freq_hz, b) = before.finish()?;
        let (_, a) = after.finish()?;
        let mut f: Vec<f64> = std::mem::take(&mut self.f_rot)
            .into_iter()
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
}

impl OutputSink for AnalysisSink {
    type Track = MethodTrack;

    fn begin(&mut self, run: &RunInfo<'_>) {
        let n = run.t.len();
        self.epochs = n;
        self.first_t = run.t.first().copied();
        self.stops = run.stops.to_vec();
        let fs = epoch_rate_hz(run.t, self.fallback_rate_hz);
        self.fs = fs;
        self.stride = if fs.is_finite() && fs > self.trajectory_rate_hz {
            (fs / self.trajectory_rate_hz).floor().max(1.0) as usize
        } else {
            1
        };
        if n >= 512 && fs.is_finite() && fs > 0.0 {
            // Segments of about 20 s (a power of two), at most a quarter of the record.
            let target = (20.0 * fs) as usize;
            let mut seg = 256usize;
            while seg * 2 <= target && seg * 2 <= n / 4 {
                seg *= 2;
            }
            self.psd = Some((WelchPsd::new(seg, fs), WelchPsd::new(seg, fs), seg));
        }
        self.f_rot_step = (n / F_ROT_SAMPLES).max(1);
        self.f_rot = Vec::with_capacity(n.div_ceil(self.f_rot_step));
    }

    fn epoch(&mut self, e: &EpochSignals) {
        let deg = f64::to_degrees;
        let t = rel_s(e.t, self.start_ns);
        let [z1, z2] = e.omega_z_rad_s;
        self.rates.push(
            t,
            &[
                deg(z1),
                deg(z2),
                deg(e.omega_rot_rad_s),
                deg(e.omega_motion_rad_s),
            ],
        );
        self.rotation
            .push(t, &[e.omega_rot_rad_s.abs() / TAU, e.f_rot_hz]);
        if let Some((before, after, _)) = &mut self.psd {
            before.push(e.accel_trolley_m_s2[0][0]);
            after.push(e.accel_filtered_m_s2[0][0]);
        }
        if self.seen.is_multiple_of(self.f_rot_step) {
            self.f_rot.push(e.f_rot_hz);
        }
        self.seen += 1;
    }

    fn track(&mut self, m: Method) -> MethodTrack {
        MethodTrack {
            stride: self.stride,
            count: 0,
            last: None,
            trajectory: Vec::with_capacity(self.epochs / self.stride + 2),
            zupt: (m == Method::Zupt).then(|| ZuptFigure {
                start_ns: self.start_ns,
                stops: self.stops.clone(),
                first_t: None,
                corrections: VecDeque::new(),
                pending: VecDeque::new(),
                poses: 0,
                dec: Decimator::new(
                    &[
                        "before the ZUPT correction",
                        "after the ZUPT correction",
                        "velocity error removed",
                    ],
                    PLOT_BUCKETS,
                    0.01,
                ),
            }),
        }
    }

    fn end_track(&mut self, m: Method, mut track: MethodTrack) {
        if let Some(last) = track.last {
            if !(track.count - 1).is_multiple_of(track.stride) {
                track.trajectory.push(last);
            }
        }
        self.tracks[slot(m)] = Some(track);
    }
}

/// One method's output-rate trajectory (every `stride`-th epoch and the last one) and, for
/// `zupt`, figure 5.
struct MethodTrack {
    stride: usize,
    count: usize,
    last: Option<TrajectoryPoint>,
    trajectory: Vec<TrajectoryPoint>,
    zupt: Option<ZuptFigure>,
}

impl TrackSink for MethodTrack {
    fn pose(&mut self, t: TimestampNs, p: &Pose) {
        let q = TrajectoryPoint {
            t_ns: t.0,
            x_m: p.x_m,
            y_m: p.y_m,
            heading_rad: p.heading_rad,
        };
        if self.count.is_multiple_of(self.stride) {
            self.trajectory.push(q);
        }
        self.last = Some(q);
        self.count += 1;
        if let Some(z) = &mut self.zupt {
            z.pose(t, p);
        }
    }

    fn zupt(&mut self, c: &ZuptCorrection) {
        if let Some(z) = &mut self.zupt {
            z.correction(c);
        }
    }
}

/// Along-track velocity of the `zupt` method, and the same without its corrections: the
/// paper's correction removes a velocity error growing linearly from the end of one stop to
/// the start of the next, so adding that ramp back gives the uncorrected velocity. A pose
/// waits (in `pending`) until the correction of its segment — the first one at or after it
/// — is known; only the poses of one stop ever wait.
struct ZuptFigure {
    start_ns: u64,
    stops: Vec<(TimestampNs, TimestampNs)>,
    first_t: Option<TimestampNs>,
    /// Corrections `(time, velocity error)` not yet passed by the poses.
    corrections: VecDeque<(u64, [f64; 2])>,
    pending: VecDeque<(TimestampNs, Pose)>,
    poses: u64,
    dec: Decimator,
}

impl ZuptFigure {
    fn pose(&mut self, t: TimestampNs, p: &Pose) {
        self.first_t.get_or_insert(t);
        self.poses += 1;
        self.pending.push_back((t, *p));
        self.resolve(false, self.start_ns);
    }

    fn correction(&mut self, c: &ZuptCorrection) {
        self.corrections.push_back((c.t.0, c.velocity_error_m_s));
        self.resolve(false, self.start_ns);
    }

    /// Start of the segment a correction at `b` closes: the end of the last stop before it.
    fn segment_start(&self, b: u64) -> u64 {
        let i = self.stops.partition_point(|s| s.1 .0 < b);
        if i > 0 {
            self.stops[i - 1].1 .0
        } else {
            self.first_t.map_or(0, |t| t.0)
        }
    }

    /// Plot every pending pose whose correction is known (all of them at the end).
    fn resolve(&mut self, end: bool, start_ns: u64) {
        while let Some(&(t, p)) = self.pending.front() {
            while self.corrections.front().is_some_and(|c| c.0 < t.0) {
                self.corrections.pop_front();
            }
            let seg = match self.corrections.front() {
                Some(&(b, e)) => Some((self.segment_start(b), b, e)),
                None if end => None,
                None => return,
            };
            self.pending.pop_front();
            let (c, s) = (p.heading_rad.cos(), p.heading_rad.sin());
            let v = p.vx_m_s * c + p.vy_m_s * s;
            let ramp = match seg {
                Some((a, b, e)) if t.0 >= a && b > a => {
                    let frac = (t.0 - a) as f64 / (b - a) as f64;
                    (e[0] * c + e[1] * s) * frac
                }
                _ => 0.0,
            };
            self.dec.push(rel_s(t, start_ns), &[v + ramp, v, ramp]);
        }
    }
}

fn method_result(m: &nav::MethodResult, trajectory: Vec<TrajectoryPoint>) -> MethodResult {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn figure(stops: &[(TimestampNs, TimestampNs)]) -> ZuptFigure {
        ZuptFigure {
            start_ns: 1_000,
            stops: stops.to_vec(),
            first_t: None,
            corrections: VecDeque::new(),
            pending: VecDeque::new(),
            poses: 0,
            dec: Decimator::new(&["a", "b", "c"], PLOT_BUCKETS, 0.01),
        }
    }

    /// Figure 5 from the streamed poses equals the whole-trajectory computation, whether the
    /// corrections come first (causal) or interleaved with the poses (offline: a correction
    /// before its segment's poses, a stop's poses before the next correction).
    #[test]
    fn zupt_figure_streamed_equals_batch() {
        let t = |k: u64| TimestampNs(1_000 + k * 10_000_000);
        let n = 3000u64;
        let stationary = |k: u64| k < 100 || (1000..1200).contains(&k) || k >= 2500;
        let poses: Vec<(TimestampNs, Pose)> = (0..n)
            .map(|k| {
                let s = stationary(k);
                let x = k as f64 * 0.01;
                (
                    t(k),
                    Pose {
                        x_m: x,
                        y_m: 0.0,
                        heading_rad: 0.3 + 0.001 * x,
                        vx_m_s: if s { 0.0 } else { 1.0 + 0.1 * x.sin() },
                        vy_m_s: if s { 0.0 } else { -0.2 * x.cos() },
                    },
                )
            })
            .collect();
        let stops = vec![(t(0), t(99)), (t(1000), t(1199)), (t(2500), t(n - 1))];
        let corrections = [
            ZuptCorrection {
                t: t(1000),
                velocity_error_m_s: [0.01, -0.02],
            },
            ZuptCorrection {
                t: t(2500),
                velocity_error_m_s: [-0.03, 0.005],
            },
        ];
        // the whole-trajectory computation
        let mut batch = Decimator::new(&["a", "b", "c"], PLOT_BUCKETS, 0.01);
        let segments: Vec<(u64, u64, [f64; 2])> = corrections
            .iter()
            .map(|c| {
                let a = stops
                    .iter()
                    .filter(|s| s.1 < c.t)
                    .map(|s| s.1 .0)
                    .next_back()
                    .unwrap_or(poses[0].0 .0);
                (a, c.t.0, c.velocity_error_m_s)
            })
            .collect();
        let mut seg = segments.iter().peekable();
        for (pt, p) in &poses {
            while seg.peek().is_some_and(|s| s.1 < pt.0) {
                seg.next();
            }
            let (c, s) = (p.heading_rad.cos(), p.heading_rad.sin());
            let v = p.vx_m_s * c + p.vy_m_s * s;
            let ramp = match seg.peek() {
                Some(&&(a, b, e)) if pt.0 >= a && b > a => {
                    (e[0] * c + e[1] * s) * ((pt.0 - a) as f64 / (b - a) as f64)
                }
                _ => 0.0,
            };
            batch.push(rel_s(*pt, 1_000), &[v + ramp, v, ramp]);
        }
        let expected = batch.finish();
        // corrections first
        let mut f = figure(&stops);
        for c in &corrections {
            f.correction(c);
        }
        for (pt, p) in &poses {
            f.pose(*pt, p);
        }
        f.resolve(true, 1_000);
        assert_eq!(f.dec.finish(), expected);
        // interleaved: each correction just before the poses of its segment
        let mut f = figure(&stops);
        for (k, (pt, p)) in poses.iter().enumerate() {
            if k == 101 {
                f.correction(&corrections[0]);
            }
            if k == 1200 {
                f.correction(&corrections[1]);
                // the poses of the stop before it waited for it
                assert!(f.pending.is_empty());
            }
            f.pose(*pt, p);
        }
        assert!(!f.pending.is_empty(), "the last stop waits for the end");
        f.resolve(true, 1_000);
        assert_eq!(f.dec.finish(), expected);
    }
}
