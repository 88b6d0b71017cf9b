//! The offline pipeline ([`Pipeline`]): the causal front end of [`LivePipeline`], then
//! zero-phase filtering, smoothed error tracks, exact ZUPT re-integration and the Kalman
//! filter with its RTS smoother, and the metrics of every method.

use crate::nav::alignment::{BiasTrack, BiasTracker};
use crate::nav::fusion::{origin_accel_from_point, pair_mean, OnePole};
use crate::nav::kalman::{for_each_epoch_correction, rts_smooth, FusedFilter, FusedInput};
use crate::nav::mechanize::trolley_to_nav;
use crate::nav::metrics::{self, MethodMetrics, TrackView};
use crate::nav::pipeline::{
    initial_pose, method_accel, method_rate, settled, stop_update, ErrorState, FrontEpoch, Kind,
    LiveEstimate, LivePipeline, Method, NavBank, NavConfig, NavError, NavInput, Pose, StopAcc,
    ZuptCorrection, TURN_RATE_SMOOTHING_S,
};
use crate::nav::rotation_removal::zero_phase_accels;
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
    /// One point per epoch.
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
    /// Stage signals.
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
    estimates: Vec<LiveEstimate>,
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
        let mut live = LivePipeline::new(setup, cfg)?;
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
            estimates: Vec::new(),
            early: (!cfg.causal).then(Vec::new),
            marks: Vec::new(),
            saw_encoder: false,
            saw_platforms: false,
            saw_imu2: false,
        })
    }

    fn collect(&mut self) {
        while let Some(e) = self.live.poll() {
            self.estimates.push(e);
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
        self.live.push_imu(imu, s);
        self.collect();
    }

    /// Push an encoder sample.
    pub fn push_encoder(&mut self, s: &EncoderSample) {
        self.saw_encoder = true;
        self.keep(Event::Encoder(*s));
        self.live.push_encoder(s);
        self.collect();
    }

    /// Push a platform sample.
    pub fn push_platforms(&mut self, s: &PlatformSample) {
        self.saw_platforms = true;
        self.keep(Event::Platforms(*s));
        self.live.push_platforms(s);
        self.collect();
    }

    /// Push a control-point mark.
    pub fn push_control_point(&mut self, s: &ControlPointMark) {
        self.marks.push((s.t, s.id));
        self.keep(Event::ControlPoint(*s));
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
        self.estimates = out;
        self.live.zupt_log = live.zupt_log.take();
        Ok(())
    }

    /// Run the offline stages and compute the metrics.
    pub fn finish(mut self) -> Result<NavOutput, NavError> {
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
        if !self.saw_imu2 {
            warnings.push("no IMU2 samples: only rims_single can run".into());
        }
        if !self.saw_platforms {
            warnings.push("no platform samples: platform angles integrated from ω_rot".into());
        }
        self.marks.sort_by_key(|m| m.0);
        let fronts: Vec<FrontEpoch> = match self.live.front_log.take() {
            Some(log) if log.len() >= 4 => {
                self.early = None;
                log
            }
            Some(_) => {
                self.rerun_causal()?;
                self.estimates.iter().map(|e| e.input.front).collect()
            }
            None => self.estimates.iter().map(|e| e.input.front).collect(),
        };
        let n = fronts.len();
        let cps: Vec<ControlPoint> = self
            .setup
            .course
            .as_ref()
            .map(|c| c.control_points.clone())
            .unwrap_or_default();
        let zlog = self.live.zupt_log.take().unwrap_or_default();
        // every per-epoch vector is allocated once at its final length (no growth copies)
        let mut signals = Signals {
            t: Vec::with_capacity(n),
            omega_z_rad_s: Vec::with_capacity(n),
            omega_rot_rad_s: Vec::with_capacity(n),
            omega_rot_smoothed_rad_s: Vec::with_capacity(n),
            omega_motion_rad_s: Vec::with_capacity(n),
            omega_single_rad_s: Vec::with_capacity(n),
            accel_trolley_m_s2: Vec::with_capacity(n),
            ..Signals::default()
        };
        for f in &fronts {
            signals.t.push(f.t);
            signals.omega_z_rad_s.push(f.omega_z_rad_s);
            signals.omega_rot_rad_s.push(f.omega_rot_rad_s);
            signals
                .omega_rot_smoothed_rad_s
                .push(f.omega_rot_smoothed_rad_s);
            signals.omega_motion_rad_s.push(f.omega_motion_rad_s);
            signals
                .omega_single_rad_s
                .push(f.omega_single_rad_s.unwrap_or(f64::NAN));
            signals.accel_trolley_m_s2.push(f.accel_trolley_m_s2);
        }
        let enc: Vec<Option<f64>> = fronts.iter().map(|f| f.encoder_m).collect();
        let mut trajectories: Vec<Vec<TrajectoryPoint>> = vec![Vec::new(); 5];
        let mut zupts: Vec<Vec<ZuptCorrection>> = vec![Vec::new(); 5];
        if self.cfg.causal || n < 4 {
            signals.f_rot_hz = self.estimates.iter().map(|e| e.input.f_rot_hz).collect();
            signals.stationary = self.estimates.iter().map(|e| e.stationary).collect();
            signals.accel_filtered_m_s2 = self
                .estimates
                .iter()
                .map(|e| e.input.accel_filtered_m_s2)
                .collect();
            for (mi, traj) in trajectories.iter_mut().enumerate() {
                traj.reserve_exact(n);
                for e in &self.estimates {
                    if let Some(p) = e.poses[mi] {
                        traj.push(TrajectoryPoint { t: e.t, pose: p });
                    }
                }
            }
            zupts[..3].clone_from_slice(&zlog);
        } else {
            let off = self.offline(fronts, &mut signals)?;
            trajectories = off.0;
            zupts = off.1;
        }
        // travelled distance
        let mut travelled = vec![0.0; n];
        let use_enc = enc.iter().any(|e| e.is_some());
        let pair_traj = &trajectories[Method::RimsPair.index()];
        for k in 1..n {
            let d = if use_enc {
                match (enc[k], enc[k - 1]) {
                    (Some(a), Some(b)) => (a - b).abs(),
                    _ => 0.0,
                }
            } else if pair_traj.len() == n {
                let a = &pair_traj[k - 1].pose;
                let b = &pair_traj[k].pose;
                ((b.x_m - a.x_m).powi(2) + (b.y_m - a.y_m).powi(2)).sqrt()
            } else {
                0.0
            };
            travelled[k] = travelled[k - 1] + d;
        }
        signals.travelled_m = travelled.clone();
        let stops = stop_intervals(&signals.t, &signals.stationary);
        let motion_start = stops
            .first()
            .filter(|s| s.0 == signals.t.first().copied().unwrap_or_default())
            .map_or(signals.t.first().copied().unwrap_or_default(), |s| s.1);
        let moving: Vec<bool> = signals.stationary.iter().map(|s| !s).collect();
        let mut methods = Vec::new();
        for m in Method::ALL {
            let traj = std::mem::take(&mut trajectories[m.index()]);
            let skipped = if !traj.is_empty() {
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
            let metrics = if traj.len() == n && n > 0 {
                let x: Vec<f64> = traj.iter().map(|p| p.pose.x_m).collect();
                let y: Vec<f64> = traj.iter().map(|p| p.pose.y_m).collect();
                let h: Vec<f64> = traj.iter().map(|p| p.pose.heading_rad).collect();
                let view = TrackView {
                    t: &signals.t,
                    x_m: &x,
                    y_m: &y,
                    heading_rad: &h,
                    moving: &moving,
                    travelled_m: &travelled,
                };
                metrics::compute(&view, &self.marks, &cps, motion_start)
            } else {
                MethodMetrics {
                    notes: vec![skipped.clone().unwrap_or_default()],
                    ..MethodMetrics::default()
                }
            };
            methods.push(MethodResult {
                method: m,
                skipped,
                trajectory: traj,
                zupt_corrections: std::mem::take(&mut zupts[m.index()]),
                metrics,
            });
        }
        Ok(NavOutput {
            causal: self.cfg.causal,
            methods,
            signals,
            stops,
            marks: self.marks,
            warnings,
        })
    }

    /// Offline stages: zero-phase filter, smoothed error tracks, exact ZUPT re-integration,
    /// Kalman filter + RTS smoother.
    #[allow(clippy::type_complexity)]
    fn offline(
        &self,
        fronts: Vec<FrontEpoch>,
        signals: &mut Signals,
    ) -> Result<(Vec<Vec<TrajectoryPoint>>, Vec<Vec<ZuptCorrection>>), NavError> {
        let n = fronts.len();
        let fs = self.cfg.imu_rate_hz.unwrap_or_else(|| {
            let span = fronts[n - 1].t.seconds_since(fronts[0].t);
            (n - 1) as f64 / span.max(1e-9)
        });
        let mut frames = Vec::with_capacity(4 * n);
        for f in &fronts {
            let a = f.accel_trolley_m_s2;
            frames.extend_from_slice(&[a[0][0], a[0][1], a[1][0], a[1][1]]);
        }
        // zero-lag rate track for the zero-phase filter: the raw rate smoothed forward and
        // backward with the live smoother's time constant
        let mut track = signals.omega_rot_rad_s.clone();
        let mut sm = OnePole::new(self.cfg.omega_rot_smoothing_s);
        for (k, w) in track.iter_mut().enumerate() {
            *w = sm.update(*w, fronts[k].dt_s);
        }
        let mut sm = OnePole::new(self.cfg.omega_rot_smoothing_s);
        for k in (0..n).rev() {
            let dt = fronts[(k + 1).min(n - 1)].dt_s;
            track[k] = sm.update(track[k], dt);
        }
        zero_phase_accels(&self.cfg.filter, fs, &track, &mut frames)?;
        drop(track);
        // the front-end epochs move into the navigators' inputs (no second full-rate copy)
        let inputs: Vec<NavInput> = fronts
            .into_iter()
            .enumerate()
            .map(|(k, f)| NavInput {
                front: f,
                accel_filtered_m_s2: [
                    [frames[4 * k], frames[4 * k + 1]],
                    [frames[4 * k + 2], frames[4 * k + 3]],
                ],
                f_rot_hz: self.cfg.filter.f_rot_for(f.omega_rot_smoothed_rad_s),
            })
            .collect();
        signals.accel_filtered_m_s2 = inputs.iter().map(|x| x.accel_filtered_m_s2).collect();
        signals.f_rot_hz = inputs.iter().map(|x| x.f_rot_hz).collect();
        drop(frames);
        // Causal pass over the zero-phase inputs: stop flags.
        let (p0, psi0) = initial_pose(&self.setup, self.marks.first().map(|m| m.1));
        let mut bank = NavBank::new(&self.setup, &self.cfg, p0, psi0, false, 0);
        bank.has_pair = self.saw_imu2;
        // this pass only needs the stop flags: the fused filter runs below, with its smoother
        bank.live_fused = false;
        bank.init(1.0 / fs);
        let mut flags = Vec::with_capacity(n);
        for x in &inputs {
            bank.push(*x, &mut |e, _| flags.push(e.stationary));
        }
        bank.flush(&mut |e, _| flags.push(e.stationary));
        signals.stationary = flags.clone();
        let t0 = inputs[0].front.t;
        let ts: Vec<f64> = inputs.iter().map(|x| x.front.t.seconds_since(t0)).collect();
        let mut trajs = vec![Vec::new(); 5];
        let mut zupts = vec![Vec::new(); 5];
        let p1 = self.setup.platform_position_m(0);
        let p2 = self.setup.platform_position_m(1);
        let mid = [0.5 * (p1.x + p2.x), 0.5 * (p1.y + p2.y)];
        let mut pair_heading = Vec::new();
        for (kind, mi, point) in [
            (Kind::Zupt, Method::Zupt, mid),
            (Kind::Single, Method::RimsSingle, [p1.x, p1.y]),
            (Kind::Pair, Method::RimsPair, mid),
        ] {
            if kind != Kind::Single && !self.saw_imu2 {
                continue;
            }
            if kind == Kind::Single && !self.saw_platforms {
                continue;
            }
            let (traj, z) = reintegrate(kind, &inputs, &ts, &flags, p0, psi0, point, &self.cfg);
            if kind == Kind::Pair {
                pair_heading = traj.iter().map(|p| p.pose.heading_rad).collect();
            }
            trajs[mi.index()] = traj;
            zupts[mi.index()] = z;
        }
        // encoder with the pair's (smoothed) heading
        if self.saw_encoder && pair_heading.len() == n {
            let mut p = p0;
            let mut traj = Vec::with_capacity(n);
            for k in 0..n {
                let (d, psi) = if k == 0 {
                    (0.0, pair_heading[0])
                } else {
                    let d = match (inputs[k].front.encoder_m, inputs[k - 1].front.encoder_m) {
                        (Some(a), Some(b)) => a - b,
                        _ => 0.0,
                    };
                    (d, 0.5 * (pair_heading[k] + pair_heading[k - 1]))
                };
                let dn = trolley_to_nav([d, 0.0], psi);
                p[0] += dn[0];
                p[1] += dn[1];
                let dt = inputs[k].front.dt_s;
                let v = if dt > 0.0 {
                    [dn[0] / dt, dn[1] / dt]
                } else {
                    [0.0; 2]
                };
                traj.push(TrajectoryPoint {
                    t: inputs[k].front.t,
                    pose: Pose {
                        x_m: p[0],
                        y_m: p[1],
                        heading_rad: pair_heading[k],
                        vx_m_s: v[0],
                        vy_m_s: v[1],
                    },
                });
            }
            trajs[Method::Encoder.index()] = traj;
        }
        // fused: forward filter with history, RTS smoother
        if self.saw_imu2 {
            let (k, _, _, an, gn, _) = bank.fused_cfg;
            let blocks = n / ((k.block_s * fs).round() as usize).max(1) + 2;
            let mut f = FusedFilter::new(k, p0, psi0, 1.0 / fs, an, gn, blocks);
            // the forward states go straight into the trajectory; the smoothed corrections
            // are added in place (no per-epoch copies of states or corrections)
            let mut traj = Vec::with_capacity(n);
            for (x, &st) in inputs.iter().zip(&flags) {
                let a = pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]);
                f.step(&FusedInput {
                    dt_s: x.front.dt_s,
                    omega_motion_rad_s: x.front.omega_motion_rad_s,
                    omega_rot_rad_s: x.front.omega_rot_smoothed_rad_s,
                    accel_trolley_m_s2: a,
                    encoder_m: x.front.encoder_m,
                    stationary: st,
                    rate_settled: settled(x, self.cfg.settle_s, self.cfg.settle_periods),
                });
                let s = f.state;
                traj.push(TrajectoryPoint {
                    t: x.front.t,
                    pose: Pose {
                        x_m: s.p_m[0],
                        y_m: s.p_m[1],
                        heading_rad: s.heading_rad,
                        vx_m_s: s.v_m_s[0],
                        vy_m_s: s.v_m_s[1],
                    },
                });
            }
            let sm = rts_smooth(f.history());
            for_each_epoch_correction(f.history(), &sm, n, |j, c| {
                let p = &mut traj[j].pose;
                p.x_m += c.0[0];
                p.y_m += c.0[1];
                p.heading_rad += c.2;
                p.vx_m_s += c.1[0];
                p.vy_m_s += c.1[1];
            });
            trajs[Method::Fused.index()] = traj;
        }
        Ok((trajs, zupts))
    }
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

/// Offline re-integration of one inertial method: smoothed error tracks from every stop,
/// heading held at stops (ZARU, where enabled), velocity from zero after each stop, the
/// paper's linear velocity-error correction over each segment, position re-integrated.
#[allow(clippy::too_many_arguments)]
fn reintegrate(
    kind: Kind,
    x: &[NavInput],
    ts: &[f64],
    flags: &[bool],
    p0: [f64; 2],
    psi0: f64,
    point: [f64; 2],
    cfg: &NavConfig,
) -> (Vec<TrajectoryPoint>, Vec<ZuptCorrection>) {
    let n = x.len();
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
            if let Some(r) = method_rate(kind, &x[k].front) {
                let a = method_accel(kind, &x[k]);
                acc.add(&x[k], ts[k], r, a, cfg.settle_s, cfg.settle_periods);
            }
            k += 1;
        }
        stop_update(&mut err, &acc, stop_no == 0, zaru);
        stop_no += 1;
    }
    let gyro_track = BiasTrack::new(
        err.gyro
            .smooth()
            .into_iter()
            .map(|(t, b, _)| (t, b))
            .collect(),
    );
    let level_tracks = [
        BiasTrack::new(
            err.level[0]
                .smooth()
                .into_iter()
                .map(|(t, b, _)| (t, b))
                .collect(),
        ),
        BiasTrack::new(
            err.level[1]
                .smooth()
                .into_iter()
                .map(|(t, b, _)| (t, b))
                .collect(),
        ),
    ];
    // heading
    let mut heading = vec![psi0; n];
    let mut rate = vec![0.0; n];
    let (mut gi, mut li0, mut li1) = (0usize, 0usize, 0usize);
    let mut stops_seen = 0usize;
    let mut prev_r: Option<f64> = None;
    for k in 0..n {
        let r = method_rate(kind, &x[k].front).unwrap_or(0.0)
            - gyro_track.at(ts[k], &mut gi)
            - err.slope * x[k].front.omega_rot_smoothed_rad_s;
        if k > 0 && !flags[k] && flags[k - 1] {
            stops_seen += 1;
        }
        let hold = flags[k] && (zaru || stops_seen == 0);
        let psi_prev = if k > 0 { heading[k - 1] } else { psi0 };
        let pr = prev_r.unwrap_or(r);
        heading[k] = if hold || k == 0 {
            psi_prev
        } else {
            psi_prev + 0.5 * (pr + r) * x[k].front.dt_s
        };
        rate[k] = if flags[k] { 0.0 } else { r };
        prev_r = Some(if flags[k] { 0.0 } else { r });
    }
    // zero-phase smoothed rate for the turning terms (forward and backward one-pole)
    let mut rate_s = rate.clone();
    let mut f = OnePole::new(TURN_RATE_SMOOTHING_S);
    for k in 0..n {
        rate_s[k] = f.update(rate_s[k], x[k].front.dt_s);
    }
    let mut f = OnePole::new(TURN_RATE_SMOOTHING_S);
    for k in (0..n).rev() {
        let dt = x[(k + 1).min(n - 1)].front.dt_s;
        rate_s[k] = f.update(rate_s[k], dt);
    }
    // velocity per segment, corrected, position
    let mut v = vec![[0.0; 2]; n];
    let mut p = vec![p0; n];
    let mut zupts = Vec::new();
    let mut a_prev: Option<[f64; 2]> = None;
    let mut seg_start: Option<usize> = None;
    for k in 0..n {
        if !flags[k] && seg_start.is_none() {
            seg_start = Some(k.saturating_sub(1));
            if k > 0 {
                v[k - 1] = [0.0; 2];
            }
            a_prev = None;
        }
        if seg_start.is_some() && k > 0 {
            let lv = [
                level_tracks[0].at(ts[k], &mut li0),
                level_tracks[1].at(ts[k], &mut li1),
            ];
            let a_raw = method_accel(kind, &x[k]);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            let dt = x[k].front.dt_s;
            if point != [0.0, 0.0] {
                let wd = if dt > 0.0 {
                    (rate_s[k] - rate_s[k - 1]) / dt
                } else {
                    0.0
                };
                a = origin_accel_from_point(a, point, rate_s[k], wd);
            }
            let an = trolley_to_nav(a, heading[k]);
            let ap = a_prev.unwrap_or(an);
            v[k] = [
                v[k - 1][0] + 0.5 * (ap[0] + an[0]) * dt,
                v[k - 1][1] + 0.5 * (ap[1] + an[1]) * dt,
            ];
            p[k] = [
                p[k - 1][0] + 0.5 * (v[k - 1][0] + v[k][0]) * dt,
                p[k - 1][1] + 0.5 * (v[k - 1][1] + v[k][1]) * dt,
            ];
            a_prev = Some(an);
        }
        if flags[k] {
            if let Some(s) = seg_start.take() {
                // segment s..=k: k is the first stationary sample, where v must be zero
                let start = p[s];
                let e = linear_velocity_correction(&ts[s..=k], &mut v[s..=k], &mut p[s..=k], start);
                zupts.push(ZuptCorrection {
                    t: x[k].front.t,
                    velocity_error_m_s: e,
                });
            } else if k > 0 {
                p[k] = p[k - 1];
            }
            v[k] = [0.0; 2];
        }
    }
    let traj = (0..n)
        .map(|k| TrajectoryPoint {
            t: x[k].front.t,
            pose: Pose {
                x_m: p[k][0],
                y_m: p[k][1],
                heading_rad: heading[k],
                vx_m_s: v[k][0],
                vy_m_s: v[k][1],
            },
        })
        .collect();
    (traj, zupts)
}
