//! The offline pipeline ([`Pipeline`]): the causal front end of [`LivePipeline`], then
//! zero-phase filtering, smoothed error tracks, exact ZUPT re-integration and the Kalman
//! filter with its RTS smoother, and the metrics of every method.
//!
//! # Two ways to take the result
//!
//! * [`Pipeline::finish`] returns a [`NavOutput`] with every method's full-rate trajectory
//!   and the full-rate stage [`Signals`]: convenient for tests and short runs, but its size
//!   grows with the run (about 380 bytes per epoch on top of the store described below).
//! * [`Pipeline::finish_into`] streams the same per-epoch values, in time order, into an
//!   [`OutputSink`] (the stage signals through [`OutputSink::epoch`], each method's poses and
//!   ZUPT corrections through its [`TrackSink`]) and returns a [`NavOutput`] whose
//!   trajectories and signals are empty. The metrics are the same in both cases: they are
//!   accumulated while the poses stream past, at full rate (the pose at the epoch nearest
//!   each control-point mark, heading sums over each straight part), with the same
//!   arithmetic in the same order as [`compute`](crate::nav::metrics::compute), so they
//!   are bit-identical.
//!   `rims-cli analyze` uses this path and keeps only what it outputs (a decimated
//!   trajectory, figure curves of a few thousand points, Welch PSD sums).
//!
//! # Memory
//!
//! While samples are pushed, the offline pipeline keeps the front end's output for every IMU1
//! epoch (stages 1–5, the exact [`FrontEpoch`] values), column by column: 121 bytes per
//! epoch. The zero-phase filter runs forward and backward over the whole run, and the smoothed
//! bias tracks of the ZUPT re-integration need every stop before the first pose can be
//! computed, so this store is what the offline stages truly need. [`Pipeline::finish_into`]
//! then adds, per epoch: the filtered accelerations (32 bytes) and the stop flag (1); while
//! the zero-phase filter runs, the filter tuning along the rate track (8) and the filter's
//! padded working copy with its rate track (40); while a method is re-integrated, its
//! zero-phase turn-rate track (8, at most two methods at a time) and the poses of its current
//! segment between two stops. The fused filter keeps one smoother record per
//! `KalmanConfig::block_s` block and runs its forward pass twice instead of storing it.
//! Nothing else grows with the run: about 200 bytes per epoch at the peak (during the
//! zero-phase filter) and 170 after it — for one hour at 1 kHz (3.6 M epochs) `rims-cli
//! analyze` peaks at about 0.73 GB resident.
//!
//! The causal mode ([`NavConfig::causal`]) streams too, by running the live pipeline twice
//! instead of keeping its [`LiveEstimate`]s (about 460 bytes per epoch): while samples are
//! pushed, a first pass (without the fused filter, which feeds nothing back into the stop
//! detector or the other methods) keeps each epoch's time and stop flag (9 bytes), the ZUPT
//! corrections, and the samples themselves in arrival order, column by column (a kind byte
//! per sample, 56 bytes per IMU sample: about 115 bytes per epoch for the two IMUs, plus the
//! encoder and platform samples at their own rates); [`Pipeline::finish_into`] then knows
//! what the sink and the metrics need first (the epoch times, the stops), pushes the samples
//! through a second, complete live pipeline in the same order and streams each estimate to
//! the sink as it comes. Same code, same inputs, same order: the same estimates, bit for bit.
//! About 140 bytes per epoch measured (1 kHz, encoder and platforms at 100 Hz): one hour
//! `rims-cli analyze --causal` peaks at 525 MB resident instead of 1678 MB.
//! [`Pipeline::finish`] additionally keeps the full-rate trajectories and [`Signals`] (about
//! 380 bytes per epoch).
//!
//! # Threads
//!
//! [`Pipeline::finish_into`] runs the methods on two threads (`std::thread::scope`): the
//! stage signals, `zupt` and `rims_single` on the caller's thread, `rims_pair` with
//! `encoder` (which needs the pair's heading) and `fused` on the other. Each method's
//! arithmetic is sequential and unchanged, so the results do not depend on the threads.

use crate::filter::zero_phase;
use crate::nav::alignment::{BiasTrack, BiasTracker};
use crate::nav::encoder::GapDistributor;
use crate::nav::fusion::{origin_accel_from_point, pair_mean, OnePole};
use crate::nav::kalman::{for_each_epoch_correction, rts_smooth, FusedFilter, FusedInput};
use crate::nav::mechanize::trolley_to_nav;
use crate::nav::metrics::{assemble as assemble_metrics, MarkAcc, MethodMetrics, Plan, TravelAcc};
use crate::nav::pipeline::{
    initial_pose, method_accel, method_rate, settled, stop_update, ErrorState, FrontEpoch, Kind,
    LiveEstimate, LivePipeline, Method, NavBank, NavConfig, NavError, NavInput, Pose, StopAcc,
    ZuptCorrection, TURN_RATE_SMOOTHING_S,
};
use crate::nav::platform::AngleSource;
use crate::nav::zupt::linear_velocity_correction;
use crate::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::setup::{ControlPoint, Setup};
use crate::time::TimestampNs;
use serde::Serialize;

/// One trajectory point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrajectoryPoint {
    /// Epoch time.
    pub t: TimestampNs,
    /// The pose.
    #[serde(flatten)]
    pub pose: Pose,
}

/// A method's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodResult {
    /// Which method.
    pub method: Method,
    /// Why the method was skipped (then `trajectory` is empty).
    pub skipped: Option<String>,
    /// One point per epoch ([`Pipeline::finish`]); empty from [`Pipeline::finish_into`],
    /// which streams the poses into the sink instead.
    pub trajectory: Vec<TrajectoryPoint>,
    /// ZUPT corrections (inertial methods).
    pub zupt_corrections: Vec<ZuptCorrection>,
    /// Metrics.
    pub metrics: MethodMetrics,
}

/// Per-epoch signals of the stages (for plots: PSD, rate split, stops).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Signals {
    /// Epoch times.
    pub t: Vec<TimestampNs>,
    /// Calibrated z rates of IMU1 and IMU2, rad/s.
    pub omega_z_rad_s: Vec<[f64; 2]>,
    /// `ω_rot` (eq. 4), rad/s.
    pub omega_rot_rad_s: Vec<f64>,
    /// Smoothed `ω_rot`, rad/s.
    pub omega_rot_smoothed_rad_s: Vec<f64>,
    /// `ω_motion` (eq. 5), rad/s.
    pub omega_motion_rad_s: Vec<f64>,
    /// IMU1 minus step-derived platform rate, rad/s (NaN without steps).
    pub omega_single_rad_s: Vec<f64>,
    /// Filter tuning, Hz.
    pub f_rot_hz: Vec<f64>,
    /// Trolley-frame horizontal specific force per IMU, unfiltered, m/s².
    pub accel_trolley_m_s2: Vec<[[f64; 2]; 2]>,
    /// Same after the rotation filter, m/s².
    pub accel_filtered_m_s2: Vec<[[f64; 2]; 2]>,
    /// Stop detector output.
    pub stationary: Vec<bool>,
    /// Travelled length since the start (encoder, else `rims_pair` path), m.
    pub travelled_m: Vec<f64>,
}

/// Everything the offline pipeline produces.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NavOutput {
    /// Whether this is the causal (live-equivalent) result.
    pub causal: bool,
    /// Per method, in [`Method::ALL`] order.
    pub methods: Vec<MethodResult>,
    /// Stage signals (empty from [`Pipeline::finish_into`]).
    pub signals: Signals,
    /// Detected stops `(start, end)`.
    pub stops: Vec<(TimestampNs, TimestampNs)>,
    /// Control-point marks `(time, id)`.
    pub marks: Vec<(TimestampNs, u32)>,
    /// Warnings (missing streams, held samples, …).
    pub warnings: Vec<String>,
}

impl NavOutput {
    /// The result of one method.
    pub fn method(&self, m: Method) -> &MethodResult {
        &self.methods[m.index()]
    }
}

/// One epoch's stage signals, as [`Pipeline::finish_into`] hands them to
/// [`OutputSink::epoch`] (the values [`Signals`] holds at that epoch).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpochSignals {
    /// Epoch time.
    pub t: TimestampNs,
    /// Calibrated z rates of IMU1 and IMU2, rad/s.
    pub omega_z_rad_s: [f64; 2],
    /// `ω_rot` (eq. 4), rad/s.
    pub omega_rot_rad_s: f64,
    /// Smoothed `ω_rot`, rad/s.
    pub omega_rot_smoothed_rad_s: f64,
    /// `ω_motion` (eq. 5), rad/s.
    pub omega_motion_rad_s: f64,
    /// IMU1 minus step-derived platform rate, rad/s (NaN without steps).
    pub omega_single_rad_s: f64,
    /// Filter tuning, Hz.
    pub f_rot_hz: f64,
    /// Trolley-frame horizontal specific force per IMU, unfiltered, m/s².
    pub accel_trolley_m_s2: [[f64; 2]; 2],
    /// Same after the rotation filter, m/s².
    pub accel_filtered_m_s2: [[f64; 2]; 2],
    /// Stop detector output.
    pub stationary: bool,
    /// Encoder distance since the first epoch, m, when there is an encoder.
    pub encoder_m: Option<f64>,
}

impl EpochSignals {
    /// The signals of one epoch's stage inputs, with the stop detector's verdict.
    fn of(x: &NavInput, stationary: bool) -> Self {
        let f = &x.front;
        Self {
            t: f.t,
            omega_z_rad_s: f.omega_z_rad_s,
            omega_rot_rad_s: f.omega_rot_rad_s,
            omega_rot_smoothed_rad_s: f.omega_rot_smoothed_rad_s,
            omega_motion_rad_s: f.omega_motion_rad_s,
            omega_single_rad_s: f.omega_single_rad_s.unwrap_or(f64::NAN),
            f_rot_hz: x.f_rot_hz,
            accel_trolley_m_s2: f.accel_trolley_m_s2,
            accel_filtered_m_s2: x.accel_filtered_m_s2,
            stationary,
            encoder_m: f.encoder_m,
        }
    }
}

/// What the offline stages know before they stream their results.
#[derive(Clone, Copy, Debug)]
pub struct RunInfo<'a> {
    /// Every epoch's time, in order (the epochs the sink will receive).
    pub t: &'a [TimestampNs],
    /// Detected stops `(start, end)`.
    pub stops: &'a [(TimestampNs, TimestampNs)],
    /// Whether this is the causal (live-equivalent) result.
    pub causal: bool,
}

/// Receives one method's results from [`Pipeline::finish_into`], possibly on another thread.
pub trait TrackSink: Send {
    /// The pose at one epoch; called in time order, at most once per epoch.
    fn pose(&mut self, t: TimestampNs, pose: &Pose);
    /// A ZUPT correction. Corrections come in time order; one may come before or after the
    /// poses of the epochs it concerns, but always before [`OutputSink::end_track`].
    fn zupt(&mut self, _correction: &ZuptCorrection) {}
}

/// Receives the per-epoch results of [`Pipeline::finish_into`] instead of keeping them.
///
/// Call order: [`begin`](Self::begin) once; [`track`](Self::track) once per method in
/// [`Method::ALL`] order; then [`epoch`](Self::epoch) for every epoch in time order, while
/// the tracks receive their poses (on up to two threads); finally
/// [`end_track`](Self::end_track) per method in [`Method::ALL`] order.
pub trait OutputSink {
    /// The per-method receiver.
    type Track: TrackSink;
    /// Before anything else: the epoch times and the stops.
    fn begin(&mut self, _run: &RunInfo<'_>) {}
    /// One epoch's stage signals.
    fn epoch(&mut self, _signals: &EpochSignals) {}
    /// The receiver of method `m`'s poses (also for a method that then gets none).
    fn track(&mut self, m: Method) -> Self::Track;
    /// Method `m` is complete.
    fn end_track(&mut self, m: Method, track: Self::Track);
}

/// The sink behind [`Pipeline::finish`]: keeps everything at full rate.
#[derive(Default)]
struct Collect {
    signals: Signals,
    encoder_m: Vec<Option<f64>>,
    trajectories: Vec<Vec<TrajectoryPoint>>,
}

/// One method's full-rate trajectory.
struct CollectTrack(Vec<TrajectoryPoint>);

impl TrackSink for CollectTrack {
    fn pose(&mut self, t: TimestampNs, pose: &Pose) {
        self.0.push(TrajectoryPoint { t, pose: *pose });
    }
}

impl OutputSink for Collect {
    type Track = CollectTrack;
    fn begin(&mut self, run: &RunInfo<'_>) {
        let n = run.t.len();
        let s = &mut self.signals;
        s.t.reserve_exact(n);
        s.omega_z_rad_s.reserve_exact(n);
        s.omega_rot_rad_s.reserve_exact(n);
        s.omega_rot_smoothed_rad_s.reserve_exact(n);
        s.omega_motion_rad_s.reserve_exact(n);
        s.omega_single_rad_s.reserve_exact(n);
        s.f_rot_hz.reserve_exact(n);
        s.accel_trolley_m_s2.reserve_exact(n);
        s.accel_filtered_m_s2.reserve_exact(n);
        s.stationary.reserve_exact(n);
        self.encoder_m.reserve_exact(n);
    }
    fn epoch(&mut self, e: &EpochSignals) {
        let s = &mut self.signals;
        s.t.push(e.t);
        s.omega_z_rad_s.push(e.omega_z_rad_s);
        s.omega_rot_rad_s.push(e.omega_rot_rad_s);
        s.omega_rot_smoothed_rad_s.push(e.omega_rot_smoothed_rad_s);
        s.omega_motion_rad_s.push(e.omega_motion_rad_s);
        s.omega_single_rad_s.push(e.omega_single_rad_s);
        s.f_rot_hz.push(e.f_rot_hz);
        s.accel_trolley_m_s2.push(e.accel_trolley_m_s2);
        s.accel_filtered_m_s2.push(e.accel_filtered_m_s2);
        s.stationary.push(e.stationary);
        self.encoder_m.push(e.encoder_m);
    }
    fn track(&mut self, _m: Method) -> CollectTrack {
        CollectTrack(Vec::new())
    }
    fn end_track(&mut self, _m: Method, track: CollectTrack) {
        self.trajectories.push(track.0);
    }
}

/// How many raw samples the offline pipeline keeps for the short-recording fallback.
const EARLY_EVENTS: usize = 4096;

/// A raw sample as pushed (short-recording fallback).
#[derive(Clone, Copy, Debug)]
enum Event {
    Imu(ImuId, ImuSample),
    Encoder(EncoderSample),
    Platforms(PlatformSample),
    ControlPoint(ControlPointMark),
}

/// The offline pipeline: push everything in arrival order, then [`Pipeline::finish`].
pub struct Pipeline {
    cfg: NavConfig,
    setup: Setup,
    live: LivePipeline,
    /// Causal mode: the samples as pushed and what the first causal pass keeps.
    causal: Option<CausalRun>,
    /// The causal estimates of a recording too short for the offline stages.
    short: Vec<LiveEstimate>,
    /// Offline: the front end's output, drained from the live pipeline after every push.
    fronts: FrontStore,
    /// Offline: the first raw samples, to rerun the causal pipeline when the recording is
    /// too short for the offline stages (`None` once more than [`EARLY_EVENTS`] arrived).
    early: Option<Vec<Event>>,
    marks: Vec<(TimestampNs, u32)>,
    saw_encoder: bool,
    saw_platforms: bool,
    saw_imu2: bool,
}

impl Pipeline {
    /// A pipeline for this rig.
    pub fn new(setup: &Setup, cfg: &NavConfig) -> Result<Self, NavError> {
        // causal: a first pass for the epoch times, stop flags and ZUPT corrections (the fused
        // filter does not feed back into them: it is left out), the estimates themselves
        // recomputed in `finish_into` from the samples kept meanwhile
        let first_pass = NavConfig {
            live_fused: false,
            ..cfg.clone()
        };
        let mut live = LivePipeline::new(setup, if cfg.causal { &first_pass } else { cfg })?;
        if cfg.causal {
            live.zupt_log = Some([Vec::new(), Vec::new(), Vec::new()]);
        } else {
            // the offline stages redo filtering, stop detection and navigation from the
            // front-end outputs: the causal pass keeps only those
            live.front_log = Some(Vec::new());
        }
        Ok(Self {
            cfg: cfg.clone(),
            setup: setup.clone(),
            live,
            causal: cfg.causal.then(CausalRun::default),
            short: Vec::new(),
            fronts: FrontStore::default(),
            early: (!cfg.causal).then(Vec::new),
            marks: Vec::new(),
            saw_encoder: false,
            saw_platforms: false,
            saw_imu2: false,
        })
    }

    fn collect(&mut self) {
        while let Some(e) = self.live.poll() {
            match &mut self.causal {
                Some(c) => {
                    c.t.push(e.t);
                    c.flags.push(e.stationary);
                    c.use_enc |= e.input.front.encoder_m.is_some();
                }
                None => self.short.push(e),
            }
        }
        if let Some(log) = &mut self.live.front_log {
            for f in log.drain(..) {
                self.fronts.push(&f);
            }
        }
    }

    fn keep(&mut self, e: Event) {
        if let Some(v) = &mut self.early {
            if v.len() < EARLY_EVENTS {
                v.push(e);
            } else {
                self.early = None;
            }
        }
    }

    /// Push an IMU sample.
    pub fn push_imu(&mut self, imu: ImuId, s: &ImuSample) {
        self.saw_imu2 |= imu == ImuId::Imu2;
        self.keep(Event::Imu(imu, *s));
        if let Some(c) = &mut self.causal {
            c.events.push(Event::Imu(imu, *s));
        }
        self.live.push_imu(imu, s);
        self.collect();
    }

    /// Push an encoder sample.
    pub fn push_encoder(&mut self, s: &EncoderSample) {
        self.saw_encoder = true;
        self.keep(Event::Encoder(*s));
        if let Some(c) = &mut self.causal {
            c.events.push(Event::Encoder(*s));
        }
        self.live.push_encoder(s);
        self.collect();
    }

    /// Push a platform sample.
    pub fn push_platforms(&mut self, s: &PlatformSample) {
        self.saw_platforms = true;
        self.keep(Event::Platforms(*s));
        if let Some(c) = &mut self.causal {
            c.events.push(Event::Platforms(*s));
        }
        self.live.push_platforms(s);
        self.collect();
    }

    /// Push a control-point mark.
    pub fn push_control_point(&mut self, s: &ControlPointMark) {
        self.marks.push((s.t, s.id));
        self.keep(Event::ControlPoint(*s));
        if let Some(c) = &mut self.causal {
            c.events.push(Event::ControlPoint(*s));
        }
        self.live.push_control_point(s);
    }

    /// Too short for the offline stages: rerun the kept samples through the full causal
    /// pipeline (exactly what the offline pipeline did before keeping only the front end).
    fn rerun_causal(&mut self) -> Result<(), NavError> {
        let Some(early) = self.early.take() else {
            return Ok(());
        };
        let mut live = LivePipeline::new(&self.setup, &self.cfg)?;
        live.zupt_log = Some([Vec::new(), Vec::new(), Vec::new()]);
        let mut out = Vec::new();
        for e in &early {
            match e {
                Event::Imu(i, s) => live.push_imu(*i, s),
                Event::Encoder(s) => live.push_encoder(s),
                Event::Platforms(s) => live.push_platforms(s),
                Event::ControlPoint(s) => live.push_control_point(s),
            }
            while let Some(x) = live.poll() {
                out.push(x);
            }
        }
        live.flush();
        while let Some(x) = live.poll() {
            out.push(x);
        }
        self.short = out;
        self.live.zupt_log = live.zupt_log.take();
        Ok(())
    }

    /// Run the offline stages and compute the metrics, keeping every method's full-rate
    /// trajectory and the full-rate [`Signals`] in the result. For long runs prefer
    /// [`Pipeline::finish_into`], which streams them instead (same values, same metrics).
    pub fn finish(self) -> Result<NavOutput, NavError> {
        let mut c = Collect::default();
        let mut out = self.finish_into(&mut c)?;
        let n = c.signals.t.len();
        // travelled distance, as the metrics used it
        let use_enc = c.encoder_m.iter().any(|e| e.is_some());
        let mut travelled = vec![0.0; n];
        {
            let pair = &c.trajectories[Method::RimsPair.index()];
            for k in 1..n {
                let d = if use_enc {
                    encoder_step(c.encoder_m[k], c.encoder_m[k - 1])
                } else if pair.len() == n {
                    path_step(&pair[k - 1].pose, &pair[k].pose)
                } else {
                    0.0
                };
                travelled[k] = travelled[k - 1] + d;
            }
        }
        c.signals.travelled_m = travelled;
        for (m, traj) in out.methods.iter_mut().zip(c.trajectories) {
            m.trajectory = traj;
        }
        out.signals = c.signals;
        Ok(out)
    }

    /// Run the offline stages and stream every per-epoch result into `sink` (see
    /// [`OutputSink`] for the call order) instead of keeping it: the returned [`NavOutput`]
    /// has empty trajectories and signals, and the same metrics, ZUPT corrections, stops,
    /// marks and warnings as [`Pipeline::finish`]. Memory: see the module documentation.
    pub fn finish_into<S: OutputSink>(mut self, sink: &mut S) -> Result<NavOutput, NavError> {
        self.live.flush();
        self.collect();
        let mut warnings = Vec::new();
        let st = self.live.align_stats();
        if st.out_of_order > 0 {
            warnings.push(format!(
                "{} samples dropped: time went backwards",
                st.out_of_order
            ));
        }
        if st.overflow > 0 {
            warnings.push(format!(
                "{} samples dropped: alignment buffer overflow",
                st.overflow
            ));
        }
        if st.held > 0 {
            warnings.push(format!(
                "{} epochs with a stream held at its last value",
                st.held
            ));
        }
        if st.platform_gaps > 0 {
            warnings.push(format!(
                "{} gap(s) in /platforms (longest {:.3} s, {:.3} s in all): platform angles \
                 extrapolated at the commanded rate meanwhile",
                st.platform_gaps,
                st.platform_gap_longest_ns as f64 * 1e-9,
                st.platform_gap_total_ns as f64 * 1e-9
            ));
        }
        if !self.saw_imu2 {
            warnings.push("no IMU2 samples: only rims_single can run".into());
        }
        if !self.saw_platforms {
            warnings.push("no platform samples: platform angles integrated from ω_rot".into());
        }
        self.marks.sort_by_key(|m| m.0);
        let fronts: Option<FrontStore> = match self.live.front_log.take() {
            Some(_) if self.fronts.len() >= 4 => {
                self.early = None;
                Some(std::mem::take(&mut self.fronts))
            }
            Some(_) => {
                self.rerun_causal()?;
                None
            }
            None => None,
        };
        let cps: Vec<ControlPoint> = self
            .setup
            .course
            .as_ref()
            .map(|c| c.control_points.clone())
            .unwrap_or_default();
        let zlog = self.live.zupt_log.take().unwrap_or_default();
        let fronts = match fronts {
            Some(f) => f,
            // too short, or causal: the fronts of the causal estimates
            None if self.cfg.causal || self.short.len() < 4 => FrontStore::default(),
            None => {
                let mut store = FrontStore::default();
                for e in &self.short {
                    store.push(&e.input.front);
                }
                store
            }
        };
        let streamed = if fronts.len() < 4 {
            match self.causal.take() {
                Some(run) => {
                    let CausalRun {
                        t,
                        flags,
                        use_enc,
                        events,
                    } = run;
                    // the causal estimates again, now with the fused filter, straight to the sink
                    let mut live = LivePipeline::new(&self.setup, &self.cfg)?;
                    let (marks, causal) = (&self.marks, self.cfg.causal);
                    let first = (t, flags, use_enc);
                    stream_causal(marks, causal, &cps, zlog, first, sink, |f| {
                        events.replay(&mut live, f)
                    })
                }
                None => {
                    let est = std::mem::take(&mut self.short);
                    let first = (
                        est.iter().map(|e| e.input.front.t).collect(),
                        est.iter().map(|e| e.stationary).collect(),
                        est.iter().any(|e| e.input.front.encoder_m.is_some()),
                    );
                    stream_causal(&self.marks, self.cfg.causal, &cps, zlog, first, sink, |f| {
                        est.iter().for_each(f)
                    })
                }
            }
        } else {
            self.stream_offline(fronts, &cps, sink)?
        };
        warnings.extend(streamed.notes.iter().cloned());
        let n = streamed.n;
        let mut methods = Vec::new();
        for (m, (count, (acc, zupts))) in Method::ALL.into_iter().zip(
            streamed
                .counts
                .into_iter()
                .zip(streamed.accs.into_iter().zip(streamed.zupts)),
        ) {
            let skipped = if count > 0 {
                None
            } else {
                Some(match m {
                    Method::Encoder if !self.saw_encoder => "no encoder samples in the recording".to_string(),
                    Method::RimsSingle if !self.saw_platforms => {
                        "no platform step counts: the single-IMU heading needs the step-derived platform rate".to_string()
                    }
                    _ if !self.saw_imu2 => "no IMU2 samples: the pair is missing".to_string(),
                    _ => "not enough samples".to_string(),
                })
            };
            let metrics = if count == n && n > 0 {
                assemble_metrics(&streamed.plan, &acc, &streamed.travelled)
            } else {
                MethodMetrics {
                    notes: vec![skipped.clone().unwrap_or_default()],
                    ..MethodMetrics::default()
                }
            };
            methods.push(MethodResult {
                method: m,
                skipped,
                trajectory: Vec::new(),
                zupt_corrections: zupts,
                metrics,
            });
        }
        Ok(NavOutput {
            causal: self.cfg.causal,
            methods,
            signals: Signals::default(),
            stops: streamed.stops,
            marks: self.marks,
            warnings,
        })
    }

    /// Offline stages: zero-phase filter, smoothed error tracks, exact ZUPT re-integration,
    /// Kalman filter + RTS smoother; results streamed into `sink`.
    fn stream_offline<S: OutputSink>(
        &self,
        fronts: FrontStore,
        cps: &[ControlPoint],
        sink: &mut S,
    ) -> Result<Streamed, NavError> {
        let n = fronts.len();
        let cfg = &self.cfg;
        let fs = cfg.imu_rate_hz.unwrap_or_else(|| {
            let span = fronts.t[n - 1].seconds_since(fronts.t[0]);
            (n - 1) as f64 / span.max(1e-9)
        });
        let mut frames = fronts.accel.clone();
        // zero-lag rate track for the zero-phase filter: the raw rate smoothed forward and
        // backward with the live smoother's time constant
        let mut track = fronts.omega_rot.clone();
        let mut sm = OnePole::new(cfg.omega_rot_smoothing_s);
        for (k, w) in track.iter_mut().enumerate() {
            *w = sm.update(*w, fronts.dt[k]);
        }
        let mut sm = OnePole::new(cfg.omega_rot_smoothing_s);
        for k in (0..n).rev() {
            let dt = fronts.dt[(k + 1).min(n - 1)];
            track[k] = sm.update(track[k], dt);
        }
        // the filter tuning along the track, in place (what `zero_phase_accels` computes
        // into a second vector)
        for w in track.iter_mut() {
            *w = cfg.filter.f_rot_for(*w);
        }
        zero_phase(&cfg.filter.spec(), fs, &track, 4, &mut frames)?;
        drop(track);
        let t0 = fronts.t[0];
        let mut store = Store {
            fronts: &fronts,
            frames: &frames,
            flags: &[],
            cfg,
            t0,
        };
        // Causal pass over the zero-phase inputs: stop flags.
        let (p0, psi0) = initial_pose(&self.setup, self.marks.first().map(|m| m.1));
        let mut bank = NavBank::new(&self.setup, cfg, p0, psi0, false, 0);
        bank.core.has_pair = self.saw_imu2;
        // this pass only needs the stop flags: the fused filter runs below, with its smoother
        bank.core.live_fused = false;
        bank.core.flags_only = true;
        bank.init(1.0 / fs, 0);
        let mut flags = Vec::with_capacity(n);
        for k in 0..n {
            bank.push(store.input(k), &mut |e| flags.push(e.stationary));
        }
        bank.flush(&mut |e| flags.push(e.stationary));
        let (kcfg, _, _, an, gn, _) = bank.core.fused_cfg;
        drop(bank);
        debug_assert_eq!(flags.len(), n);
        store.flags = &flags;
        let t = &fronts.t;
        let stops = stop_intervals(t, &flags);
        let motion_start = motion_start(t, &stops);
        let notes = initial_static_notes(&store, &stops, cfg);
        let plan = Plan::new(t, &self.marks, cps);
        let ctx = Ctx {
            plan: &plan,
            t,
            flags: &flags,
            motion_start,
        };
        sink.begin(&RunInfo {
            t,
            stops: &stops,
            causal: false,
        });
        let use_enc = fronts.has_encoder();
        let mut zupt = Tracker::new(sink.track(Method::Zupt), &ctx, false);
        let mut single = Tracker::new(sink.track(Method::RimsSingle), &ctx, false);
        let mut pair = Tracker::new(sink.track(Method::RimsPair), &ctx, !use_enc);
        let mut encoder = Tracker::new(sink.track(Method::Encoder), &ctx, false);
        let mut fused = Tracker::new(sink.track(Method::Fused), &ctx, false);
        let p1 = self.setup.platform_position_m(0);
        let p2 = self.setup.platform_position_m(1);
        let mid = [0.5 * (p1.x + p2.x), 0.5 * (p1.y + p2.y)];
        let (saw_imu2, saw_platforms, saw_encoder) =
            (self.saw_imu2, self.saw_platforms, self.saw_encoder);
        let store = &store;
        let mut zupts: [Vec<ZuptCorrection>; 5] = Default::default();
        let pair_zupts = std::thread::scope(|scope| {
            // the pair (with the encoder, which follows its heading) and the fused filter
            let other = scope.spawn(|| {
                let mut z = Vec::new();
                if saw_imu2 {
                    let mut out = PairOut {
                        pair: &mut pair,
                        encoder: saw_encoder.then(|| (&mut encoder, GapDistributor::new(p0))),
                        fronts: store.fronts,
                    };
                    z = reintegrate(Kind::Pair, store, p0, psi0, mid, &mut out);
                    // a gap in /encoder at the end of the run
                    if let Some((tr, dr)) = &mut out.encoder {
                        dr.finish(&mut |j, e| Emit::pose(*tr, j, e));
                    }
                    let fc = FusedCfg {
                        kalman: kcfg,
                        accel_noise: an,
                        gyro_noise: gn,
                        fs,
                        p0,
                        psi0,
                        point: mid,
                    };
                    fused_track(store, &fc, &mut fused);
                }
                z
            });
            // this thread: the stage signals, zupt and rims_single
            for k in 0..n {
                sink.epoch(&EpochSignals::of(&store.input(k), store.flags[k]));
            }
            if saw_imu2 {
                zupts[Method::Zupt.index()] =
                    reintegrate(Kind::Zupt, store, p0, psi0, mid, &mut zupt);
            }
            if saw_platforms {
                zupts[Method::RimsSingle.index()] =
                    reintegrate(Kind::Single, store, p0, psi0, [p1.x, p1.y], &mut single);
            }
            match other.join() {
                Ok(z) => z,
                Err(panic) => std::panic::resume_unwind(panic),
            }
        });
        zupts[Method::RimsPair.index()] = pair_zupts;
        let travelled = if use_enc {
            let mut tv = TravelAcc::new(&plan);
            for k in 0..n {
                let d = if k > 0 {
                    encoder_step(fronts.encoder_m(k), fronts.encoder_m(k - 1))
                } else {
                    0.0
                };
                tv.step(&plan, k, d);
            }
            tv.at
        } else {
            match &pair.travel {
                Some(tv) if pair.count == n => tv.at.clone(),
                _ => vec![0.0; plan.used.len()],
            }
        };
        let counts = [
            zupt.count,
            single.count,
            pair.count,
            encoder.count,
            fused.count,
        ];
        let mut accs = Vec::with_capacity(5);
        for (m, tr) in Method::ALL
            .into_iter()
            .zip([zupt, single, pair, encoder, fused])
        {
            accs.push(tr.acc);
            sink.end_track(m, tr.sink);
        }
        let accs: [MarkAcc; 5] = match accs.try_into() {
            Ok(a) => a,
            Err(_) => unreachable!("five methods"),
        };
        Ok(Streamed {
            n,
            counts,
            accs,
            zupts,
            travelled,
            plan,
            stops,
            notes,
        })
    }
}

/// Causal (or too short for the offline stages): what the live pipeline produced. `first`
/// holds what the sink and the metrics need before the first estimate (every epoch's time
/// and stop flag, and whether any epoch has an encoder distance); `replay` then hands the
/// estimates over in time order, each streamed straight to the sink.
fn stream_causal<S: OutputSink>(
    marks: &[(TimestampNs, u32)],
    causal: bool,
    cps: &[ControlPoint],
    zlog: [Vec<ZuptCorrection>; 3],
    first: (Vec<TimestampNs>, Vec<bool>, bool),
    sink: &mut S,
    replay: impl FnOnce(&mut dyn FnMut(&LiveEstimate)),
) -> Streamed {
    let (t, flags, use_enc) = first;
    let n = t.len();
    let stops = stop_intervals(&t, &flags);
    let motion_start = motion_start(&t, &stops);
    let plan = Plan::new(&t, marks, cps);
    sink.begin(&RunInfo {
        t: &t,
        stops: &stops,
        causal,
    });
    let ctx = Ctx {
        plan: &plan,
        t: &t,
        flags: &flags,
        motion_start,
    };
    let mut zupts: [Vec<ZuptCorrection>; 5] = Default::default();
    zupts[..3].clone_from_slice(&zlog);
    let mut tracks: Vec<Tracker<'_, S::Track>> = Method::ALL
        .iter()
        .enumerate()
        .map(|(mi, &m)| {
            let pair = mi == Method::RimsPair.index();
            let mut tr = Tracker::new(sink.track(m), &ctx, pair && !use_enc);
            for c in &zupts[mi] {
                tr.sink.zupt(c);
            }
            tr
        })
        .collect();
    let mut tv = use_enc.then(|| TravelAcc::new(&plan));
    let mut k = 0usize;
    let mut prev_enc: Option<f64> = None;
    replay(&mut |e: &LiveEstimate| {
        debug_assert!(k < n && t[k] == e.t && flags[k] == e.stationary);
        sink.epoch(&EpochSignals::of(&e.input, e.stationary));
        for (tr, p) in tracks.iter_mut().zip(&e.poses) {
            if let Some(p) = p {
                tr.pose(e.t, p);
            }
        }
        if let Some(tv) = &mut tv {
            let d = if k > 0 {
                encoder_step(e.input.front.encoder_m, prev_enc)
            } else {
                0.0
            };
            tv.step(&plan, k, d);
        }
        prev_enc = e.input.front.encoder_m;
        k += 1;
    });
    debug_assert_eq!(k, n, "the replay gives the first pass's epochs");
    let mut counts = [0usize; 5];
    let mut accs: [MarkAcc; 5] = std::array::from_fn(|_| MarkAcc::new(&plan));
    let mut travelled = vec![0.0; plan.used.len()];
    let mut done = Vec::with_capacity(5);
    for (mi, mut tr) in tracks.drain(..).enumerate() {
        if mi == Method::RimsPair.index() && !use_enc && tr.count == n {
            if let Some(tv) = &tr.travel {
                travelled.clone_from(&tv.at);
            }
        }
        counts[mi] = tr.count;
        accs[mi] = std::mem::replace(&mut tr.acc, MarkAcc::new(&plan));
        done.push(tr.sink);
    }
    if let Some(tv) = tv {
        travelled = tv.at;
    }
    for (m, track) in Method::ALL.into_iter().zip(done) {
        sink.end_track(m, track);
    }
    Streamed {
        n,
        counts,
        accs,
        zupts,
        travelled,
        plan,
        stops,
        notes: Vec::new(),
    }
}

/// The samples of a causal run, as pushed (arrival order), column by column: a kind byte per
/// sample and one column per kind (an IMU sample is 56 bytes plus its kind byte).
#[derive(Default)]
struct EventLog {
    /// 0 IMU1, 1 IMU2, 2 encoder, 3 platforms, 4 control-point mark.
    kinds: Vec<u8>,
    imu: Vec<ImuSample>,
    encoder: Vec<EncoderSample>,
    platforms: Vec<PlatformSample>,
    marks: Vec<ControlPointMark>,
}

impl EventLog {
    fn push(&mut self, e: Event) {
        let kind = match e {
            Event::Imu(id, s) => {
                self.imu.push(s);
                u8::from(id == ImuId::Imu2)
            }
            Event::Encoder(s) => {
                self.encoder.push(s);
                2
            }
            Event::Platforms(s) => {
                self.platforms.push(s);
                3
            }
            Event::ControlPoint(s) => {
                self.marks.push(s);
                4
            }
        };
        self.kinds.push(kind);
    }

    /// Push every sample into `live` in the original order, handing each estimate to `f`
    /// (polled after every push, as the first pass did, then flushed).
    fn replay(self, live: &mut LivePipeline, f: &mut dyn FnMut(&LiveEstimate)) {
        let (mut imu, mut enc) = (self.imu.iter(), self.encoder.iter());
        let (mut plat, mut marks) = (self.platforms.iter(), self.marks.iter());
        for &kind in &self.kinds {
            match kind {
                0 | 1 => {
                    if let Some(s) = imu.next() {
                        let id = if kind == 0 { ImuId::Imu1 } else { ImuId::Imu2 };
                        live.push_imu(id, s);
                    }
                }
                2 => {
                    if let Some(s) = enc.next() {
                        live.push_encoder(s);
                    }
                }
                3 => {
                    if let Some(s) = plat.next() {
                        live.push_platforms(s);
                    }
                }
                _ => {
                    if let Some(s) = marks.next() {
                        live.push_control_point(s);
                    }
                }
            }
            while let Some(e) = live.poll() {
                f(&e);
            }
        }
        live.flush();
        while let Some(e) = live.poll() {
            f(&e);
        }
    }
}

/// What the first causal pass keeps over the whole run.
#[derive(Default)]
struct CausalRun {
    /// Every epoch's time …
    t: Vec<TimestampNs>,
    /// … and stop flag.
    flags: Vec<bool>,
    /// Whether any epoch has an encoder distance.
    use_enc: bool,
    /// The samples, to compute the estimates again at the end.
    events: EventLog,
}

/// What the streaming stages hand back for the metrics and the output.
struct Streamed {
    n: usize,
    counts: [usize; 5],
    accs: [MarkAcc; 5],
    zupts: [Vec<ZuptCorrection>; 5],
    /// Travelled length at each used mark.
    travelled: Vec<f64>,
    plan: Plan,
    stops: Vec<(TimestampNs, TimestampNs)>,
    /// Warnings found while streaming.
    notes: Vec<String>,
}

/// The front end's output for every epoch, column by column: the exact [`FrontEpoch`]s in
/// 121 bytes per epoch instead of 152 (options as flag bits, no padding).
#[derive(Default)]
struct FrontStore {
    t: Vec<TimestampNs>,
    dt: Vec<f64>,
    omega_z: Vec<[f64; 2]>,
    omega_rot: Vec<f64>,
    omega_rot_smoothed: Vec<f64>,
    omega_motion: Vec<f64>,
    omega_single: Vec<f64>,
    /// Unfiltered trolley-frame accelerations, four per epoch (x, y of IMU1, then IMU2): the
    /// zero-phase filter's frame layout.
    accel: Vec<f64>,
    encoder_m: Vec<f64>,
    encoder_count: Vec<f64>,
    rate_steady: Vec<f64>,
    /// [`FrontStore::SINGLE`], [`FrontStore::ENCODER_M`], [`FrontStore::ENCODER_COUNT`],
    /// [`FrontStore::STEPS`].
    bits: Vec<u8>,
}

impl FrontStore {
    const SINGLE: u8 = 1;
    const ENCODER_M: u8 = 2;
    const ENCODER_COUNT: u8 = 4;
    const STEPS: u8 = 8;

    fn len(&self) -> usize {
        self.t.len()
    }

    fn push(&mut self, f: &FrontEpoch) {
        let mut bits = 0;
        let mut opt = |v: Option<f64>, bit: u8| {
            v.map_or(0.0, |x| {
                bits |= bit;
                x
            })
        };
        let single = opt(f.omega_single_rad_s, Self::SINGLE);
        let enc_m = opt(f.encoder_m, Self::ENCODER_M);
        let enc_c = opt(f.encoder_count, Self::ENCODER_COUNT);
        if f.angle_source == AngleSource::Steps {
            bits |= Self::STEPS;
        }
        self.t.push(f.t);
        self.dt.push(f.dt_s);
        self.omega_z.push(f.omega_z_rad_s);
        self.omega_rot.push(f.omega_rot_rad_s);
        self.omega_rot_smoothed.push(f.omega_rot_smoothed_rad_s);
        self.omega_motion.push(f.omega_motion_rad_s);
        self.omega_single.push(single);
        let a = f.accel_trolley_m_s2;
        self.accel
            .extend_from_slice(&[a[0][0], a[0][1], a[1][0], a[1][1]]);
        self.encoder_m.push(enc_m);
        self.encoder_count.push(enc_c);
        self.rate_steady.push(f.rate_steady_s);
        self.bits.push(bits);
    }

    #[inline]
    fn opt(&self, k: usize, bit: u8, v: &[f64]) -> Option<f64> {
        (self.bits[k] & bit != 0).then(|| v[k])
    }

    #[inline]
    fn encoder_m(&self, k: usize) -> Option<f64> {
        self.opt(k, Self::ENCODER_M, &self.encoder_m)
    }

    /// Whether the encoder count at epoch `k` is fresh (not held).
    #[inline]
    fn encoder_fresh(&self, k: usize) -> bool {
        self.bits[k] & Self::ENCODER_COUNT != 0
    }

    fn has_encoder(&self) -> bool {
        self.bits.iter().any(|b| b & Self::ENCODER_M != 0)
    }

    /// Epoch `k` as the front end produced it.
    #[inline]
    fn get(&self, k: usize) -> FrontEpoch {
        let a = &self.accel[4 * k..4 * k + 4];
        FrontEpoch {
            t: self.t[k],
            dt_s: self.dt[k],
            omega_z_rad_s: self.omega_z[k],
            omega_rot_rad_s: self.omega_rot[k],
            omega_rot_smoothed_rad_s: self.omega_rot_smoothed[k],
            omega_motion_rad_s: self.omega_motion[k],
            omega_single_rad_s: self.opt(k, Self::SINGLE, &self.omega_single),
            accel_trolley_m_s2: [[a[0], a[1]], [a[2], a[3]]],
            encoder_m: self.encoder_m(k),
            encoder_count: self.opt(k, Self::ENCODER_COUNT, &self.encoder_count),
            rate_steady_s: self.rate_steady[k],
            angle_source: if self.bits[k] & Self::STEPS != 0 {
                AngleSource::Steps
            } else {
                AngleSource::IntegratedRate
            },
        }
    }
}

/// The per-epoch store of the offline stages: the front-end epochs, the zero-phase filtered
/// accelerations (four per epoch) and the stop flags.
struct Store<'a> {
    fronts: &'a FrontStore,
    frames: &'a [f64],
    flags: &'a [bool],
    cfg: &'a NavConfig,
    t0: TimestampNs,
}

impl Store<'_> {
    /// The navigators' input at epoch `k`.
    #[inline]
    fn input(&self, k: usize) -> NavInput {
        let f = self.fronts.get(k);
        let a = &self.frames[4 * k..4 * k + 4];
        NavInput {
            front: f,
            accel_filtered_m_s2: [[a[0], a[1]], [a[2], a[3]]],
            f_rot_hz: self.cfg.filter.f_rot_for(f.omega_rot_smoothed_rad_s),
        }
    }

    /// Seconds since the first epoch.
    #[inline]
    fn ts(&self, k: usize) -> f64 {
        self.fronts.t[k].seconds_since(self.t0)
    }
}

/// Where a method's poses go: epoch index `k` in order.
trait Emit {
    fn pose(&mut self, k: usize, p: &Pose);
    fn zupt(&mut self, _c: &ZuptCorrection) {}
}

/// What the metrics need that is shared by all methods.
struct Ctx<'a> {
    plan: &'a Plan,
    t: &'a [TimestampNs],
    flags: &'a [bool],
    motion_start: TimestampNs,
}

/// One method's poses on their way to the sink, accumulating its metrics.
struct Tracker<'a, T> {
    sink: T,
    ctx: &'a Ctx<'a>,
    acc: MarkAcc,
    count: usize,
    /// The pair's path length at the marks (when there is no encoder).
    travel: Option<TravelAcc>,
    prev: Option<Pose>,
}

impl<'a, T: TrackSink> Tracker<'a, T> {
    fn new(sink: T, ctx: &'a Ctx<'a>, travel: bool) -> Self {
        Self {
            sink,
            ctx,
            acc: MarkAcc::new(ctx.plan),
            count: 0,
            travel: travel.then(|| TravelAcc::new(ctx.plan)),
            prev: None,
        }
    }

    /// The next pose (the `count`-th).
    fn pose(&mut self, t: TimestampNs, p: &Pose) {
        let j = self.count;
        let c = self.ctx;
        if j < c.t.len() {
            self.acc.add(
                c.plan,
                j,
                [p.x_m, p.y_m, p.heading_rad],
                !c.flags[j],
                c.t[j],
                c.motion_start,
            );
            if let Some(tv) = &mut self.travel {
                let d = self.prev.as_ref().map_or(0.0, |a| path_step(a, p));
                tv.step(c.plan, j, d);
            }
        }
        self.prev = Some(*p);
        self.sink.pose(t, p);
        self.count += 1;
    }
}

impl<T: TrackSink> Emit for Tracker<'_, T> {
    fn pose(&mut self, k: usize, p: &Pose) {
        Tracker::pose(self, self.ctx.t[k], p);
    }
    fn zupt(&mut self, c: &ZuptCorrection) {
        self.sink.zupt(c);
    }
}

/// The pair's poses, also driving the encoder method.
struct PairOut<'x, 'a, T> {
    pair: &'x mut Tracker<'a, T>,
    encoder: Option<(&'x mut Tracker<'a, T>, GapDistributor)>,
    fronts: &'x FrontStore,
}

impl<T: TrackSink> Emit for PairOut<'_, '_, T> {
    fn pose(&mut self, k: usize, p: &Pose) {
        Emit::pose(self.pair, k, p);
        if let Some((tr, dr)) = &mut self.encoder {
            let f = self.fronts;
            dr.step(
                k,
                f.encoder_m(k),
                f.encoder_fresh(k),
                f.dt[k],
                p.heading_rad,
                [p.x_m, p.y_m],
                &mut |j, e| Emit::pose(*tr, j, e),
            );
        }
    }
    fn zupt(&mut self, c: &ZuptCorrection) {
        self.pair.sink.zupt(c);
    }
}

/// A warning when the run starts standing but the platform rate never settles during that
/// initial static period (too short after the spin-up): the initial alignment (gyro bias,
/// rate sensitivity, level) then waits for the next stop whose rate has settled, and the
/// estimates before it go without.
fn initial_static_notes(
    st: &Store<'_>,
    stops: &[(TimestampNs, TimestampNs)],
    cfg: &NavConfig,
) -> Vec<String> {
    let t = &st.fronts.t;
    let Some(&(a, b)) = stops.first() else {
        return Vec::new();
    };
    if t.is_empty() || a != t[0] {
        return Vec::new();
    }
    let mut k = 0;
    while k < t.len() && t[k] <= b {
        if settled(&st.input(k), cfg.settle_s, cfg.settle_periods) {
            return Vec::new();
        }
        k += 1;
    }
    vec![format!(
        "the initial static period ({:.1} s) ended before the platform rate had settled (steady \
         for {} s and {} rotation periods): the initial alignment waits for the next stop with \
         a settled rate; start moving later after the spin-up",
        b.seconds_since(a),
        cfg.settle_s,
        cfg.settle_periods
    )]
}

/// Travelled-length increment from the encoder between two epochs.
fn encoder_step(now: Option<f64>, before: Option<f64>) -> f64 {
    match (now, before) {
        (Some(a), Some(b)) => (a - b).abs(),
        _ => 0.0,
    }
}

/// Travelled-length increment along a path between two poses.
fn path_step(a: &Pose, b: &Pose) -> f64 {
    ((b.x_m - a.x_m).powi(2) + (b.y_m - a.y_m).powi(2)).sqrt()
}

/// The end of the initial static period (the start when the run does not begin standing).
fn motion_start(t: &[TimestampNs], stops: &[(TimestampNs, TimestampNs)]) -> TimestampNs {
    let first = t.first().copied().unwrap_or_default();
    stops
        .first()
        .filter(|s| s.0 == first)
        .map_or(first, |s| s.1)
}

/// Maximal runs of `stationary` as `(start, end)` times.
fn stop_intervals(t: &[TimestampNs], stationary: &[bool]) -> Vec<(TimestampNs, TimestampNs)> {
    let mut out = Vec::new();
    let mut start = None;
    for (k, &s) in stationary.iter().enumerate() {
        match (s, start) {
            (true, None) => start = Some(k),
            (false, Some(b)) => {
                out.push((t[b], t[k - 1]));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(b) = start {
        out.push((t[b], t[t.len() - 1]));
    }
    out
}

/// The fused filter's configuration as the flag pass resolved it.
struct FusedCfg {
    kalman: crate::nav::kalman::KalmanConfig,
    accel_noise: f64,
    gyro_noise: f64,
    fs: f64,
    p0: [f64; 2],
    psi0: f64,
    /// The baseline's midpoint (trolley frame), whose acceleration the filter gets.
    point: [f64; 2],
}

/// `fused`: the forward filter with its block history, the RTS smoother over the blocks,
/// then the forward filter once more, each epoch's state plus its smoothed correction going
/// straight to `out` (the forward states are recomputed instead of stored).
fn fused_track(st: &Store<'_>, fc: &FusedCfg, out: &mut impl Emit) {
    let n = st.fronts.len();
    let cfg = st.cfg;
    let input = |j: usize| {
        let x = st.input(j);
        FusedInput {
            dt_s: x.front.dt_s,
            omega_motion_rad_s: x.front.omega_motion_rad_s,
            omega_rot_rad_s: x.front.omega_rot_smoothed_rad_s,
            accel_trolley_m_s2: pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]),
            // as `NavInput::fused_input`: no distance while the encoder is held
            encoder_m: x.front.encoder_count.and(x.front.encoder_m),
            stationary: st.flags[j],
            rate_settled: settled(&x, cfg.settle_s, cfg.settle_periods),
        }
    };
    let new = |blocks: usize| {
        FusedFilter::new(
            fc.kalman,
            fc.p0,
            fc.psi0,
            1.0 / fc.fs,
            fc.accel_noise,
            fc.gyro_noise,
            blocks,
        )
        .with_point(fc.point)
    };
    let blocks = n / ((fc.kalman.block_s * fc.fs).round() as usize).max(1) + 2;
    let mut f = new(blocks);
    for j in 0..n {
        f.step(&input(j));
    }
    let sm = rts_smooth(f.history());
    let mut g = new(0);
    let mut next = 0usize;
    let pose = |s: &crate::nav::kalman::FusedState, c: ([f64; 2], [f64; 2], f64)| Pose {
        x_m: s.p_m[0] + c.0[0],
        y_m: s.p_m[1] + c.0[1],
        heading_rad: s.heading_rad + c.2,
        vx_m_s: s.v_m_s[0] + c.1[0],
        vy_m_s: s.v_m_s[1] + c.1[1],
    };
    let uncorrected = |s: &crate::nav::kalman::FusedState| Pose {
        x_m: s.p_m[0],
        y_m: s.p_m[1],
        heading_rad: s.heading_rad,
        vx_m_s: s.v_m_s[0],
        vy_m_s: s.v_m_s[1],
    };
    for_each_epoch_correction(f.history(), &sm, n, |j, c| {
        while next < j.min(n) {
            g.step(&input(next));
            out.pose(next, &uncorrected(&g.state));
            next += 1;
        }
        if j == next && j < n {
            g.step(&input(j));
            out.pose(j, &pose(&g.state, c));
            next += 1;
        }
    });
    while next < n {
        g.step(&input(next));
        out.pose(next, &uncorrected(&g.state));
        next += 1;
    }
}

/// The heading of an inertial method, epoch by epoch (held at stops where ZARU applies).
struct Heading {
    gi: usize,
    stops_seen: usize,
    prev_r: Option<f64>,
    psi: f64,
}

impl Heading {
    fn new(psi0: f64) -> Self {
        Self {
            gi: 0,
            stops_seen: 0,
            prev_r: None,
            psi: psi0,
        }
    }

    /// Heading at epoch `k` (in order) and the turn rate used there (0 at stops).
    #[inline]
    fn step(&mut self, kind: Kind, st: &Store<'_>, k: usize, e: &HeadingModel<'_>) -> (f64, f64) {
        let f = &st.fronts.get(k);
        let flags = st.flags;
        let r = method_rate(kind, f)
            - e.gyro.at(st.ts(k), &mut self.gi)
            - e.slope * f.omega_rot_smoothed_rad_s;
        if k > 0 && !flags[k] && flags[k - 1] {
            self.stops_seen += 1;
        }
        let hold = flags[k] && (e.zaru || self.stops_seen == 0);
        let psi_prev = if k > 0 { self.psi } else { e.psi0 };
        let pr = self.prev_r.unwrap_or(r);
        let h = if hold || k == 0 {
            psi_prev
        } else {
            psi_prev + 0.5 * (pr + r) * f.dt_s
        };
        self.psi = h;
        let rate = if flags[k] { 0.0 } else { r };
        self.prev_r = Some(rate);
        (h, rate)
    }
}

/// The smoothed gyro error of one method.
struct HeadingModel<'a> {
    gyro: &'a BiasTrack,
    slope: f64,
    zaru: bool,
    psi0: f64,
}

/// Offline re-integration of one inertial method: smoothed error tracks from every stop,
/// heading held at stops (ZARU, where enabled), velocity from zero after each stop, the
/// paper's linear velocity-error correction over each segment, position re-integrated.
/// Poses go to `out` in epoch order as soon as they are final (a segment's at its closing
/// stop); only the current segment is buffered. Returns the ZUPT corrections.
fn reintegrate(
    kind: Kind,
    st: &Store<'_>,
    p0: [f64; 2],
    psi0: f64,
    point: [f64; 2],
    out: &mut impl Emit,
) -> Vec<ZuptCorrection> {
    let n = st.fronts.len();
    let cfg = st.cfg;
    let flags = st.flags;
    let zaru = kind != Kind::Single || cfg.zaru_single;
    let mut err = ErrorState {
        slope: 0.0,
        gyro: BiasTracker::new(cfg.gyro_bias, true),
        level: [
            BiasTracker::new(cfg.level, true),
            BiasTracker::new(cfg.level, true),
        ],
    };
    // stop measurements
    let mut k = 0;
    let mut stop_no = 0;
    while k < n {
        if !flags[k] {
            k += 1;
            continue;
        }
        let mut acc = StopAcc::new();
        while k < n && flags[k] {
            let r = method_rate(kind, &st.fronts.get(k));
            let x = st.input(k);
            let a = method_accel(kind, &x);
            acc.add(&x, st.ts(k), r, a, cfg.settle_s, cfg.settle_periods);
            k += 1;
        }
        stop_update(&mut err, &acc, stop_no == 0, zaru);
        stop_no += 1;
    }
    let track =
        |b: &BiasTracker| BiasTrack::new(b.smooth().into_iter().map(|(t, b, _)| (t, b)).collect());
    let gyro_track = track(&err.gyro);
    let level_tracks = [track(&err.level[0]), track(&err.level[1])];
    let model = HeadingModel {
        gyro: &gyro_track,
        slope: err.slope,
        zaru,
        psi0,
    };
    // zero-phase smoothed turn rate for the turning terms (forward and backward one-pole)
    let mut rate_s = vec![0.0; n];
    let mut head = Heading::new(psi0);
    let mut f = OnePole::new(TURN_RATE_SMOOTHING_S);
    for (k, r) in rate_s.iter_mut().enumerate() {
        let (_, rate) = head.step(kind, st, k, &model);
        *r = f.update(rate, st.fronts.dt[k]);
    }
    let mut f = OnePole::new(TURN_RATE_SMOOTHING_S);
    for k in (0..n).rev() {
        let dt = st.fronts.dt[(k + 1).min(n - 1)];
        rate_s[k] = f.update(rate_s[k], dt);
    }
    // velocity per segment, corrected, position; the heading once more (same arithmetic)
    let mut head = Heading::new(psi0);
    let (mut li0, mut li1) = (0usize, 0usize);
    let mut a_prev: Option<[f64; 2]> = None;
    // v and p of the previous epoch
    let mut v_prev = [0.0; 2];
    let mut p_prev = p0;
    // the last stationary epoch, not yet emitted: it opens the next segment if one follows
    let mut held: Option<(usize, f64, [f64; 2])> = None;
    let mut in_seg = false;
    let mut seg_k0 = 0usize;
    let mut seg_ts: Vec<f64> = Vec::new();
    let mut seg_v: Vec<[f64; 2]> = Vec::new();
    let mut seg_p: Vec<[f64; 2]> = Vec::new();
    let mut seg_h: Vec<f64> = Vec::new();
    let mut corrections: Vec<ZuptCorrection> = Vec::new();
    for k in 0..n {
        let (h, _) = head.step(kind, st, k, &model);
        if !flags[k] && !in_seg {
            in_seg = true;
            seg_ts.clear();
            seg_v.clear();
            seg_p.clear();
            seg_h.clear();
            a_prev = None;
            if k > 0 {
                // v[k−1] = 0: the held stationary epoch opens the segment
                v_prev = [0.0; 2];
                let (kh, hh, ph) = held.take().unwrap_or((k - 1, h, p_prev));
                seg_k0 = kh;
                seg_ts.push(st.ts(kh));
                seg_v.push([0.0; 2]);
                seg_p.push(ph);
                seg_h.push(hh);
            } else {
                seg_k0 = 0;
                seg_ts.push(st.ts(0));
                seg_v.push([0.0; 2]);
                seg_p.push(p0);
                seg_h.push(h);
            }
        }
        if in_seg && k > 0 {
            let ts = st.ts(k);
            let lv = [
                level_tracks[0].at(ts, &mut li0),
                level_tracks[1].at(ts, &mut li1),
            ];
            let x = st.input(k);
            let a_raw = method_accel(kind, &x);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            let dt = x.front.dt_s;
            if point != [0.0, 0.0] {
                let wd = if dt > 0.0 {
                    (rate_s[k] - rate_s[k - 1]) / dt
                } else {
                    0.0
                };
                a = origin_accel_from_point(a, point, rate_s[k], wd);
            }
            let an = trolley_to_nav(a, h);
            let ap = a_prev.unwrap_or(an);
            let v = [
                v_prev[0] + 0.5 * (ap[0] + an[0]) * dt,
                v_prev[1] + 0.5 * (ap[1] + an[1]) * dt,
            ];
            let p = [
                p_prev[0] + 0.5 * (v_prev[0] + v[0]) * dt,
                p_prev[1] + 0.5 * (v_prev[1] + v[1]) * dt,
            ];
            a_prev = Some(an);
            v_prev = v;
            p_prev = p;
            seg_ts.push(ts);
            seg_v.push(v);
            seg_p.push(p);
            seg_h.push(h);
        }
        if flags[k] {
            if in_seg {
                in_seg = false;
                // segment seg_k0..=k: k is the first stationary sample, where v must be zero
                let start = seg_p[0];
                let e = linear_velocity_correction(&seg_ts, &mut seg_v, &mut seg_p, start);
                let c = ZuptCorrection {
                    t: st.fronts.t[k],
                    velocity_error_m_s: e,
                };
                // the correction goes first, then the poses it concerns
                out.zupt(&c);
                corrections.push(c);
                let last = seg_p.len() - 1;
                for i in 0..last {
                    emit_pose(out, seg_k0 + i, seg_h[i], seg_v[i], seg_p[i]);
                }
                p_prev = seg_p[last];
                held = Some((k, seg_h[last], p_prev));
            } else {
                // v[k] = 0, p[k] = p[k−1] (p0 at the first epoch)
                if let Some((kh, hh, ph)) = held.take() {
                    emit_pose(out, kh, hh, [0.0; 2], ph);
                }
                held = Some((k, h, p_prev));
            }
            v_prev = [0.0; 2];
        }
    }
    // the run ends moving: the last segment stays uncorrected
    if in_seg {
        for i in 0..seg_p.len() {
            emit_pose(out, seg_k0 + i, seg_h[i], seg_v[i], seg_p[i]);
        }
    }
    if let Some((kh, hh, ph)) = held.take() {
        emit_pose(out, kh, hh, [0.0; 2], ph);
    }
    corrections
}

/// One pose of an inertial method to `out`.
#[inline]
fn emit_pose(out: &mut impl Emit, k: usize, h: f64, v: [f64; 2], p: [f64; 2]) {
    out.pose(
        k,
        &Pose {
            x_m: p[0],
            y_m: p[1],
            heading_rad: h,
            vx_m_s: v[0],
            vy_m_s: v[1],
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::metrics::{compute, TrackView};

    /// The streamed metrics equal `metrics::compute` on the full-rate track, bit for bit,
    /// including marks that share an epoch, unsurveyed marks, stops inside straight parts and
    /// a turn that disqualifies a part.
    #[test]
    fn streamed_metrics_equal_full_rate_compute() {
        let n = 5000;
        let t: Vec<TimestampNs> = (0..n)
            .map(|k| TimestampNs(1_000_000_000 + k as u64 * 10_000_000))
            .collect();
        let mut poses = Vec::with_capacity(n);
        let mut flags = Vec::with_capacity(n);
        for k in 0..n {
            let s = k as f64 * 0.01;
            let heading = if k < 3000 { 0.001 * s } else { 0.5 + 0.001 * s };
            poses.push(Pose {
                x_m: s.cos() * s,
                y_m: 0.3 * s + 0.01 * (7.0 * s).sin(),
                heading_rad: heading,
                vx_m_s: 0.0,
                vy_m_s: 0.0,
            });
            flags.push(k < 200 || (1500..1600).contains(&k) || k % 997 == 0);
        }
        let cps = [
            ControlPoint {
                id: 1,
                x: 0.0,
                y: 0.0,
            },
            ControlPoint {
                id: 2,
                x: 10.0,
                y: 3.0,
            },
            ControlPoint {
                id: 3,
                x: 20.0,
                y: 6.1,
            },
            ControlPoint {
                id: 4,
                x: 30.0,
                y: 9.0,
            },
        ];
        let at = |k: usize| TimestampNs(t[k].0 + 3_000_000);
        let marks = vec![
            (t[0], 1),
            (at(1000), 2),
            (at(1000), 2),
            (at(2000), 9),
            (at(2500), 3),
            (at(4000), 4),
            (TimestampNs(t[n - 1].0 + 1), 1),
        ];
        let stops = stop_intervals(&t, &flags);
        let ms = motion_start(&t, &stops);
        let plan = Plan::new(&t, &marks, &cps);
        let ctx = Ctx {
            plan: &plan,
            t: &t,
            flags: &flags,
            motion_start: ms,
        };
        struct Null;
        impl TrackSink for Null {
            fn pose(&mut self, _t: TimestampNs, _pose: &Pose) {}
        }
        let mut tr = Tracker::new(Null, &ctx, true);
        for (k, p) in poses.iter().enumerate() {
            tr.pose(t[k], p);
        }
        let travelled_at = tr.travel.as_ref().unwrap().at.clone();
        let streamed = assemble_metrics(&plan, &tr.acc, &travelled_at);
        let mut travelled = vec![0.0; n];
        for k in 1..n {
            travelled[k] = travelled[k - 1] + path_step(&poses[k - 1], &poses[k]);
        }
        let x: Vec<f64> = poses.iter().map(|p| p.x_m).collect();
        let y: Vec<f64> = poses.iter().map(|p| p.y_m).collect();
        let h: Vec<f64> = poses.iter().map(|p| p.heading_rad).collect();
        let moving: Vec<bool> = flags.iter().map(|s| !s).collect();
        let view = TrackView {
            t: &t,
            x_m: &x,
            y_m: &y,
            heading_rad: &h,
            moving: &moving,
            travelled_m: &travelled,
        };
        let full = compute(&view, &marks, &cps, ms);
        assert_eq!(streamed, full);
        assert!(!full.heading_errors.is_empty() && full.control_points.len() == 6);
        // no control points / no marks: the same notes
        let empty = Plan::new(&t, &marks, &[]);
        let acc = MarkAcc::new(&empty);
        assert_eq!(
            assemble_metrics(&empty, &acc, &[]),
            compute(&view, &marks, &[], ms)
        );
        let none = Plan::new(&t, &[], &cps);
        let acc = MarkAcc::new(&none);
        assert_eq!(
            assemble_metrics(&none, &acc, &[]),
            compute(&view, &[], &cps, ms)
        );
    }
}
