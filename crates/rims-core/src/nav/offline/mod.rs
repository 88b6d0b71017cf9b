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
//! epoch (stages 1–5, the exact [`FrontEpoch`](crate::nav::FrontEpoch) values), column by column: 121 bytes per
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

use crate::nav::config::{Method, NavConfig, NavError};
use crate::nav::frontend::NavInput;
use crate::nav::live::bank::LiveEstimate;
use crate::nav::live::LivePipeline;
use crate::nav::mechanize::Pose;
use crate::nav::metrics::{assemble as assemble_metrics, MethodMetrics};
use crate::nav::zupt::ZuptCorrection;
use crate::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::setup::{ControlPoint, Setup};
use crate::time::TimestampNs;
use serde::Serialize;

mod causal;
mod reintegrate;
mod store;

use causal::{stream_causal, CausalRun};
use store::{encoder_step, path_step, FrontStore};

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
}

#[cfg(test)]
mod tests {
    use super::store::{motion_start, stop_intervals, Ctx, Tracker};
    use super::*;
    use crate::nav::metrics::{compute, MarkAcc, Plan, TrackView};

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
