//! The pipeline: stages 1–10 wired together, live ([`LivePipeline`]) and offline
//! ([`Pipeline`](crate::nav::Pipeline), in `nav::offline`), and the methods `zupt`, `rims_single`, `rims_pair`, `encoder`, `fused`.

use crate::frames::{rotate_xy, TAU};
use crate::nav::align::{AlignStats, AlignedEpoch, Ring, TimeAligner};
use crate::nav::alignment::{BiasModel, BiasTracker, Leveling, RateRegression};
use crate::nav::fusion::{
    origin_accel_from_point, pair_mean, split_counter_rotation, OnePole, RateSteadiness,
};
use crate::nav::kalman::{FusedFilter, FusedInput, KalmanConfig};
use crate::nav::mechanize::Mechanizer;
use crate::nav::platform::{AngleSource, PlatformTracker};
use crate::nav::rotation_removal::{RotationFilterConfig, RotationRemover};
use crate::nav::spse::SpseCorrector;
use crate::nav::trig::F2;
use crate::nav::zupt::{QuietDetector, SegmentAccumulator, StopConfig};
use crate::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::setup::Setup;
use crate::time::TimestampNs;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Why the pipeline cannot run.
#[derive(Debug, thiserror::Error)]
pub enum NavError {
    /// The setup's error models are unusable.
    #[error(transparent)]
    Setup(#[from] crate::setup::SetupError),
    /// The configuration is unusable.
    #[error("navigation config: {0}")]
    Config(String),
    /// The rotation filter could not be built.
    #[error("rotation filter: {0}")]
    Filter(#[from] crate::filter::FilterError),
}

/// The five methods (names as used by `rims-cli analyze` and its JSON).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Stages 1–3, 5–8 without the rotation filter (the paper's ZUPT baseline).
    Zupt,
    /// With the filter, heading from IMU1 alone (static alignment only, like the paper's
    /// single RIMS; see [`NavConfig::zaru_single`]).
    RimsSingle,
    /// With the filter and the counter-rotating pair.
    RimsPair,
    /// Encoder distance with the pair's heading.
    Encoder,
    /// Error-state Kalman filter (+ RTS smoother offline).
    Fused,
}

impl Method {
    /// All methods in report order.
    pub const ALL: [Method; 5] = [
        Method::Zupt,
        Method::RimsSingle,
        Method::RimsPair,
        Method::Encoder,
        Method::Fused,
    ];

    /// The method's name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Zupt => "zupt",
            Method::RimsSingle => "rims_single",
            Method::RimsPair => "rims_pair",
            Method::Encoder => "encoder",
            Method::Fused => "fused",
        }
    }

    pub(crate) fn index(self) -> usize {
        self as usize
    }
}

/// Configuration of the whole pipeline. Every field has a documented default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NavConfig {
    /// Offline only: run exactly the live (causal) code instead of zero-phase filtering and
    /// smoothing; the result then equals what the live pipeline produced, bit for bit.
    pub causal: bool,
    /// IMU sample rate, Hz (`None`: from IMU1's first two samples).
    pub imu_rate_hz: Option<f64>,
    /// The rotation filter.
    pub filter: RotationFilterConfig,
    /// Time constant of the `ω_rot` smoother that drives the retune, s (offline the
    /// smoother runs forward and backward, without lag).
    pub omega_rot_smoothing_s: f64,
    /// Remove the centripetal and tangential specific force of each sensor about its
    /// platform axis (`−ω_z²·r + ω̇_z·ẑ×r`, lever arm `r` from the setup) before the rotation
    /// filter, which then only has the bias and residuals left to remove.
    pub lever_arm_compensation: bool,
    /// Stop detection.
    pub stop: StopConfig,
    /// At rest, samples count for alignment only after the platform rate has been steady
    /// this long, s …
    pub settle_s: f64,
    /// … and at least this many rotation periods.
    pub settle_periods: f64,
    /// Turn-rate error model between stops (bias random walk, rad/s/√s; drift-rate random
    /// walk, rad/s²/√s).
    pub gyro_bias: BiasModel,
    /// Level (trolley-frame leakage) model between stops, m/s²/√s.
    pub level: BiasModel,
    /// Also apply zero angular-rate updates at stops to `rims_single` (default false: the
    /// paper's single RIMS, aligned once in the initial static period).
    pub zaru_single: bool,
    /// The fused filter.
    pub kalman: KalmanConfig,
    /// Run the fused Kalman filter in the live pipeline (stage 10; the benchmark of stages
    /// 1–9 turns it off). Offline reprocessing always runs it.
    pub live_fused: bool,
    /// Capacity of each alignment buffer, samples.
    pub align_capacity: usize,
    /// How long IMU1 may run ahead of a late stream before it is held, ms.
    pub max_wait_ms: f64,
}

impl NavConfig {
    /// The configuration the daemon runs live: the defaults, causal. `rims-cli analyze
    /// --causal` uses this same function, which is what makes the two results agree.
    pub fn live() -> Self {
        Self {
            causal: true,
            ..Self::default()
        }
    }

    /// [`NavConfig::live`] when `causal`, else the offline defaults (zero-phase, smoother).
    pub fn for_processing(causal: bool) -> Self {
        if causal {
            Self::live()
        } else {
            Self::default()
        }
    }
}

impl Default for NavConfig {
    fn default() -> Self {
        Self {
            causal: false,
            imu_rate_hz: None,
            filter: RotationFilterConfig::default(),
            omega_rot_smoothing_s: 0.05,
            lever_arm_compensation: true,
            stop: StopConfig::default(),
            settle_s: 2.0,
            settle_periods: 3.0,
            gyro_bias: BiasModel {
                random_walk: 3e-6,
                rate_random_walk: 5e-8,
            },
            level: BiasModel {
                random_walk: 2e-5,
                rate_random_walk: 0.0,
            },
            zaru_single: false,
            kalman: KalmanConfig::default(),
            live_fused: true,
            align_capacity: 512,
            max_wait_ms: 50.0,
        }
    }
}

/// Stages 1–5 output for one epoch (before the rotation filter).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrontEpoch {
    /// Epoch time (IMU1's sample time).
    pub t: TimestampNs,
    /// Seconds since the previous epoch (0 for the first).
    pub dt_s: f64,
    /// Calibrated z rates of IMU1 and IMU2, rad/s.
    pub omega_z_rad_s: [f64; 2],
    /// `ω_rot = (ω_z,1 − ω_z,2)/2`, rad/s.
    pub omega_rot_rad_s: f64,
    /// Smoothed `ω_rot` (drives the filter), rad/s.
    pub omega_rot_smoothed_rad_s: f64,
    /// `ω_motion = ω_z,1 − ω_rot`, rad/s.
    pub omega_motion_rad_s: f64,
    /// `ω_z,1 − θ̇_1` (steps), rad/s, when step counts exist: the single-IMU turn rate over
    /// the interval since the previous epoch (`θ̇_1` the step difference over `dt`, `ω_z,1`
    /// the mean of the two samples).
    pub omega_single_rad_s: Option<f64>,
    /// Trolley-frame horizontal specific force of IMU1 and IMU2, m/s², unfiltered.
    pub accel_trolley_m_s2: [[f64; 2]; 2],
    /// Encoder distance since the first epoch, m (signed, forward positive).
    pub encoder_m: Option<f64>,
    /// Encoder count (interpolated); `None` also while the encoder is held at its last
    /// value (a late stream or a gap), so that a stale count never votes "standing".
    pub encoder_count: Option<f64>,
    /// How long the platform rate has been steady, s.
    pub rate_steady_s: f64,
    /// Where the platform angles came from.
    pub angle_source: AngleSource,
}

struct Frontend {
    spse: SpseCorrector,
    platform: PlatformTracker,
    inv_cpm: f64,
    inv_dt: Recip,
    smooth: OnePole,
    steady: RateSteadiness,
    last_t: Option<TimestampNs>,
    enc0: Option<f64>,
    /// Per IMU the lever arm `r` (x, y) and `ẑ×r`, m.
    lever_m: Option<[[[f64; 2]; 2]; 2]>,
    /// The previous epoch's calibrated z rates (read only when `dt > 0`, i.e. from the
    /// second epoch on, when they are set).
    last_wz: [f64; 2],
    last_w1: f64,
}

impl Frontend {
    fn new(setup: &Setup, cfg: &NavConfig) -> Result<Self, NavError> {
        Ok(Self {
            spse: SpseCorrector::from_setup(setup)?,
            platform: PlatformTracker::new(setup.platforms.steps_per_revolution),
            inv_cpm: 1.0 / setup.trolley.encoder_counts_per_metre,
            inv_dt: Recip::new(),
            smooth: OnePole::new(cfg.omega_rot_smoothing_s),
            steady: RateSteadiness::new(1.0),
            last_t: None,
            enc0: None,
            lever_m: cfg.lever_arm_compensation.then(|| {
                let l = |i: usize| {
                    let r = &setup.imu(i).lever_arm_m;
                    [[r[0], r[1]], [-r[1], r[0]]]
                };
                [l(0), l(1)]
            }),
            last_wz: [0.0; 2],
            last_w1: 0.0,
        })
    }

    /// Stages 1–5 of epoch `e`; `remover` (the rotation filter) is retuned as soon as the
    /// smoothed rate is known, so that its divisions overlap the rest of the front end.
    #[inline(always)]
    fn process(&mut self, e: &AlignedEpoch, remover: Option<&mut RotationRemover>) -> FrontEpoch {
        let mut out = NavInput::blank().front;
        self.process_into(e, remover, &mut out);
        out
    }

    /// [`Frontend::process`] written into `out` (in place, without a copy).
    #[inline(always)]
    fn process_into(
        &mut self,
        e: &AlignedEpoch,
        remover: Option<&mut RotationRemover>,
        out: &mut FrontEpoch,
    ) {
        let dt = self.last_t.map_or(0.0, |l| e.t.seconds_since(l));
        self.last_t = Some(e.t);
        out.t = e.t;
        out.dt_s = dt;
        let inv_dt = self.inv_dt.of(dt);
        let c1 = self.spse.correct_planar(0, &e.imu[0]);
        let c2 = if e.imu2_present {
            self.spse.correct_planar(1, &e.imu[1])
        } else {
            c1
        };
        let w1 = c1.gyro_z_rad_s;
        let (w2, omega_rot, omega_motion) = if e.imu2_present {
            let w2 = c2.gyro_z_rad_s;
            let (r, m) = split_counter_rotation(w1, w2);
            (w2, r, m)
        } else {
            (f64::NAN, f64::NAN, f64::NAN)
        };
        let omega_rot_or_0 = if omega_rot.is_finite() {
            omega_rot
        } else {
            0.0
        };
        let angles = if e.steps_held {
            self.platform
                .extrapolate(e.steps, e.commanded_rate_rad_s, omega_rot_or_0, dt)
        } else {
            self.platform.update(e.steps, omega_rot_or_0, dt)
        };
        let step_rate = angles.dtheta_steps_rad.map(|d| {
            if dt > 0.0 {
                d[0] * inv_dt
            } else {
                e.commanded_rate_rad_s.map_or(0.0, |c| c[0])
            }
        });
        // Without IMU2 the platform rate comes from the steps (or the command).
        let omega_rot = if omega_rot.is_finite() {
            omega_rot
        } else {
            step_rate
                .or(e.commanded_rate_rad_s.map(|c| c[0]))
                .unwrap_or(0.0)
        };
        let omega_motion = if omega_motion.is_finite() {
            omega_motion
        } else {
            w1 - omega_rot
        };
        out.omega_rot_rad_s = omega_rot;
        out.omega_motion_rad_s = omega_motion;
        let smoothed = self.smooth.update(omega_rot, dt);
        out.omega_rot_smoothed_rad_s = smoothed;
        if let Some(r) = remover {
            r.retune(smoothed);
        }
        // the steadiness detector's fast smoother is `smooth`
        let steady = self.steady.update(smoothed, omega_rot, dt);
        out.rate_steady_s = steady;
        let (sin_t, cos_t) = (angles.sin_theta, angles.cos_theta);
        let mut fb = [[0.0; 2]; 2];
        for (i, c) in [c1, c2].iter().enumerate() {
            let mut f = c.accel_xy_m_s2;
            if let Some(lever) = self.lever_m {
                // the sensor turns with the body at ω_z (platform and trolley together):
                // remove its centripetal and tangential specific force about the axis
                let w = c.gyro_z_rad_s;
                let wd = if dt > 0.0 {
                    (w - self.last_wz[i]) * inv_dt
                } else {
                    0.0
                };
                self.last_wz[i] = w;
                // the specific force at body-frame lever arm r of a body turning about z at
                // ω with angular acceleration ω̇, `−ω²·r + ω̇·ẑ×r`, on the (x, y) lanes
                // (`x − y·b` as `x + y·(−b)`: the same bits)
                let [r, zr] = lever[i];
                let l =
                    F2::splat(-w * w) * F2::new(r[0], r[1]) + F2::splat(wd) * F2::new(zr[0], zr[1]);
                let fl = F2::new(f[0], f[1]) - l;
                f = [fl.lo(), fl.hi()];
            }
            fb[i] = f;
        }
        // `body_xy_to_trolley` of both IMUs at once, IMU i in lane i
        let (fx, fy) = (F2::new(fb[0][0], fb[1][0]), F2::new(fb[0][1], fb[1][1]));
        let (s, co) = (F2::new(sin_t[0], sin_t[1]), F2::new(cos_t[0], cos_t[1]));
        let ax = co * fx - s * fy;
        let ay = s * fx + co * fy;
        let mut accel = [[ax.lo(), ay.lo()], [ax.hi(), ay.hi()]];
        if !e.imu2_present {
            accel[1] = accel[0];
        }
        out.accel_trolley_m_s2 = accel;
        // the step-derived rate is the platform's mean rate over (t − dt, t]: pair it with
        // IMU1's mean rate over the same interval (trapezoid of the two samples), not with
        // the rate at t, or every platform-rate change leaves a lasting heading offset of
        // Δθ̇·dt/2 in the integrated single-IMU heading
        let w1_mean = if dt > 0.0 {
            0.5 * (self.last_w1 + w1)
        } else {
            w1
        };
        self.last_w1 = w1;
        let single = step_rate.map(|r| w1_mean - r);
        if self.enc0.is_none() {
            self.enc0 = e.encoder_count;
        }
        let encoder_m = match (e.encoder_count, self.enc0) {
            (Some(c), Some(c0)) => Some((c - c0) * self.inv_cpm),
            _ => None,
        };
        out.omega_single_rad_s = single;
        out.encoder_m = encoder_m;
        out.encoder_count = if e.encoder_held {
            None
        } else {
            e.encoder_count
        };
        out.angle_source = angles.source;
        out.omega_z_rad_s = [w1, w2];
    }
}

/// `1/dt` for a sample interval that rarely changes: one division per new interval, then a
/// multiplication per use.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Recip {
    bits: u64,
    inv: f64,
}

impl Recip {
    pub(crate) fn new() -> Self {
        Self {
            bits: 0,
            inv: f64::INFINITY,
        }
    }

    /// `1/x` (∞ for 0, as the division gives).
    #[inline]
    pub(crate) fn of(&mut self, x: f64) -> f64 {
        if x.to_bits() != self.bits {
            self.bits = x.to_bits();
            self.inv = 1.0 / x;
        }
        self.inv
    }
}

/// Stage 1–5 output plus the rotation-filtered accelerations (the navigators' input).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavInput {
    /// Stages 1–5.
    pub front: FrontEpoch,
    /// Trolley-frame horizontal specific force of IMU1 and IMU2 with the rotation component
    /// removed, m/s².
    pub accel_filtered_m_s2: [[f64; 2]; 2],
    /// The frequency the filter was tuned to, Hz.
    pub f_rot_hz: f64,
}

impl NavInput {
    /// The fused filter's (stage 10) input for this epoch, exactly as the live pipeline
    /// builds it: the pair's turn rate, the smoothed platform rate, the mean of both IMUs'
    /// filtered accelerations, the encoder distance, the stop detector's verdict
    /// (`stationary`, from [`LiveEstimate::stationary`]) and whether the platform rate has
    /// settled for `cfg`'s settle time.
    pub fn fused_input(&self, stationary: bool, cfg: &NavConfig) -> FusedInput {
        self.fused_input_with(stationary, cfg.settle_s, cfg.settle_periods)
    }

    #[inline]
    fn fused_input_with(&self, stationary: bool, settle_s: f64, settle_periods: f64) -> FusedInput {
        FusedInput {
            dt_s: self.front.dt_s,
            omega_motion_rad_s: self.front.omega_motion_rad_s,
            omega_rot_rad_s: self.front.omega_rot_smoothed_rad_s,
            accel_trolley_m_s2: pair_mean(self.accel_filtered_m_s2[0], self.accel_filtered_m_s2[1]),
            // `encoder_count` is `None` while the encoder is held: no distance then
            encoder_m: self.front.encoder_count.and(self.front.encoder_m),
            stationary,
            rate_settled: settled(self, settle_s, settle_periods),
        }
    }
}

/// Pose estimate of one method at one epoch.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize)]
pub struct Pose {
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from east (unwrapped).
    pub heading_rad: f64,
    /// Velocity east, m/s.
    pub vx_m_s: f64,
    /// Velocity north, m/s.
    pub vy_m_s: f64,
}

/// What the live pipeline emits per epoch (latency: the stop detector's look-ahead).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveEstimate {
    /// Epoch time.
    pub t: TimestampNs,
    /// Whether the trolley is detected standing.
    pub stationary: bool,
    /// Pose per method ([`Method::ALL`] order); `None` when the method cannot run.
    pub poses: [Option<Pose>; 5],
    /// The stages' inputs at this epoch.
    pub input: NavInput,
}

/// A ZUPT correction applied at the start of a stop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ZuptCorrection {
    /// Start of the stop.
    pub t: TimestampNs,
    /// Velocity error found and removed (east/north), m/s.
    pub velocity_error_m_s: [f64; 2],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    Zupt,
    Single,
    Pair,
}

/// Gyro + level error model of one inertial method.
#[derive(Clone, Debug)]
pub(crate) struct ErrorState {
    pub(crate) slope: f64,
    pub(crate) gyro: BiasTracker,
    pub(crate) level: [BiasTracker; 2],
}

pub(crate) struct StopAcc {
    pub(crate) reg: RateRegression,
    pub(crate) level: Leveling,
    pub(crate) t_sum: f64,
    pub(crate) n: f64,
}

impl StopAcc {
    /// Add one stationary sample. The gyro regression takes every settled sample (also
    /// those before a spin-up, which fix the rate sensitivity); the level only the last
    /// contiguous settled stretch, since a body-frame bias is constant in the trolley frame
    /// while the platform stands and averages out only once it turns steadily.
    #[inline(always)]
    pub(crate) fn add(
        &mut self,
        x: &NavInput,
        t_s: f64,
        rate: f64,
        accel: [f64; 2],
        settle_s: f64,
        settle_periods: f64,
    ) {
        self.add_settled(settled(x, settle_s, settle_periods), x, t_s, rate, accel);
    }

    /// [`StopAcc::add`] with [`settled`] of `x` given.
    #[inline(always)]
    pub(crate) fn add_settled(
        &mut self,
        settled: bool,
        x: &NavInput,
        t_s: f64,
        rate: f64,
        accel: [f64; 2],
    ) {
        if settled {
            self.reg.add(x.front.omega_rot_smoothed_rad_s, rate);
            self.level.add(accel);
            self.t_sum += t_s;
            self.n += 1.0;
        } else {
            self.level = Leveling::default();
        }
    }

    /// [`StopAcc::add_settled`] for the level only (a navigator whose turn rate is
    /// another's).
    #[inline(always)]
    pub(crate) fn add_level_settled(&mut self, settled: bool, t_s: f64, accel: [f64; 2]) {
        if settled {
            self.level.add(accel);
            self.t_sum += t_s;
            self.n += 1.0;
        } else {
            self.level = Leveling::default();
        }
    }

    pub(crate) fn new() -> Self {
        Self {
            reg: RateRegression::default(),
            level: Leveling::default(),
            t_sum: 0.0,
            n: 0.0,
        }
    }
}

const RATE_SIGMA0: f64 = 1e-5;

/// Smoothing of the turn rate used for the turning terms of an off-centre point, s.
pub(crate) const TURN_RATE_SMOOTHING_S: f64 = 0.1;

pub(crate) fn stop_update(err: &mut ErrorState, acc: &StopAcc, first: bool, zaru: bool) {
    if acc.n < 1.0 {
        return;
    }
    let t = acc.t_sum / acc.n;
    if first || !err.gyro.is_initialised() {
        // the initial alignment; when the first stop had no settled sample (a short initial
        // static period) it happens at the first stop that has some; without a rate
        // sensitivity fit (the rate-correlated error then stays in the bias) when the
        // platform rate did not vary enough there
        if let Some(fit) = acc.reg.fit(0.5) {
            err.slope = fit.slope;
            let r = (fit.residual_std.powi(2) / fit.count).max(1e-16);
            err.gyro.update(t, fit.bias, r, RATE_SIGMA0);
        } else if let Some((m, s)) = acc.reg.mean_with_slope(err.slope) {
            let r = (s * s / acc.reg.count()).max(1e-16);
            err.gyro.update(t, m, r, RATE_SIGMA0);
        }
    } else if zaru {
        if let Some((m, s)) = acc.reg.mean_with_slope(err.slope) {
            let r = (s * s / acc.reg.count()).max(1e-16);
            err.gyro.update(t, m, r, RATE_SIGMA0);
        }
    }
    if let Some((m, s)) = acc.level.mean() {
        for i in 0..2 {
            // samples after the rotation filter are correlated: inflate
            let r = (4.0 * s[i] * s[i] / acc.level.count()).max(1e-12);
            err.level[i].update(t, m[i], r, 0.0);
        }
    }
}

/// A navigator's error model ([`ErrorState`]) as lines in time, refreshed at each stop
/// update: what every epoch evaluates, without the trackers' `Option`s. A tracker without a
/// measurement is the zero line (`t_s`, bias and rate 0): `0 + (t − 0).max(0)·0` is the same
/// `+0` as the tracker's `unwrap_or(0.0)` for every finite `t`.
#[derive(Clone, Copy, Debug, Default)]
struct ErrorLines {
    /// Gyro bias line `(t_s, bias, drift rate)`.
    gyro: (f64, f64, f64),
    /// Rate sensitivity of the gyro error.
    slope: f64,
    /// Level lines per axis `(t_s, bias, drift rate)`.
    level: [(f64, f64, f64); 2],
    /// Both level drift rates are zero (the default level model): the level is `level_c`
    /// at every time.
    level_const: bool,
    /// `bias + 0·rate` per axis: `bias + d·rate` for every finite `d ≥ 0` (a signed zero).
    level_c: [f64; 2],
}

impl ErrorLines {
    fn of(err: &ErrorState) -> Self {
        let line = |b: &BiasTracker| b.line().unwrap_or((0.0, 0.0, 0.0));
        let level = [line(&err.level[0]), line(&err.level[1])];
        Self {
            gyro: line(&err.gyro),
            slope: err.slope,
            level,
            level_const: level[0].2 == 0.0 && level[1].2 == 0.0,
            level_c: [level[0].1 + 0.0 * level[0].2, level[1].1 + 0.0 * level[1].2],
        }
    }

    /// [`BiasTracker::bias_at`] of the gyro (0 before the first measurement) plus the rate
    /// sensitivity at `omega_rot`.
    #[inline(always)]
    fn gyro_error(&self, t_s: f64, omega_rot: f64) -> f64 {
        let (t, b, r) = self.gyro;
        (b + (t_s - t).max(0.0) * r) + self.slope * omega_rot
    }

    /// [`BiasTracker::bias_at`] of both level trackers (0 before the first measurement).
    #[inline(always)]
    fn level(&self, t_s: f64) -> [f64; 2] {
        if self.level_const {
            return self.level_c;
        }
        let at = |(t, b, r): (f64, f64, f64)| b + (t_s - t).max(0.0) * r;
        [at(self.level[0]), at(self.level[1])]
    }
}

struct InertialNav {
    kind: Kind,
    mech: Mechanizer,
    err: ErrorState,
    /// `err` as lines (refreshed with it).
    lines: ErrorLines,
    zaru: bool,
    in_stop: bool,
    stops_done: usize,
    acc: StopAcc,
    /// The smoothed turn rate of the previous epoch (valid when `has_prev_rate`).
    prev_rate: f64,
    has_prev_rate: bool,
    /// The smoothed turn rate of the previous epoch as this epoch's turning terms used it.
    turn_prev: f64,
    turn_smooth: OnePole,
    point_m: [f64; 2],
    /// `point_m` is off the trolley origin (turning terms to remove).
    off_origin: bool,
    settle_s: f64,
    settle_periods: f64,
    last_correction: Option<ZuptCorrection>,
}

/// A navigator's turn rate before its error model: the pair's `ω_motion`, or the single
/// IMU's `ω_z,1 − θ̇_1`, which before the first platform sample falls back on the measured
/// rotation rate (so there always is one).
#[inline(always)]
pub(crate) fn method_rate(kind: Kind, f: &FrontEpoch) -> f64 {
    match kind {
        Kind::Single => f
            .omega_single_rad_s
            .unwrap_or(f.omega_z_rad_s[0] - f.omega_rot_rad_s),
        _ => f.omega_motion_rad_s,
    }
}

pub(crate) fn method_accel(kind: Kind, x: &NavInput) -> [f64; 2] {
    match kind {
        Kind::Zupt => pair_mean(x.front.accel_trolley_m_s2[0], x.front.accel_trolley_m_s2[1]),
        Kind::Pair => pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]),
        Kind::Single => x.accel_filtered_m_s2[0],
    }
}

pub(crate) fn settled(x: &NavInput, settle_s: f64, settle_periods: f64) -> bool {
    // steady for max(settle_s, settle_periods / f_rot) (f_rot > 1 mHz), without dividing:
    // steady ≥ periods / f  ⇔  steady · |ω| ≥ periods · 2π
    let w = x.front.omega_rot_smoothed_rad_s.abs();
    let steady = x.front.rate_steady_s;
    steady >= settle_s && (w.is_nan() || w <= 1e-3 * TAU || steady * w >= settle_periods * TAU)
}

impl InertialNav {
    fn new(
        kind: Kind,
        p0: [f64; 2],
        psi0: f64,
        point_m: [f64; 2],
        cfg: &NavConfig,
        history: bool,
    ) -> Self {
        let zaru = match kind {
            Kind::Single => cfg.zaru_single,
            _ => true,
        };
        Self {
            kind,
            mech: Mechanizer::new(p0, psi0),
            err: ErrorState {
                slope: 0.0,
                gyro: BiasTracker::new(cfg.gyro_bias, history),
                level: [
                    BiasTracker::new(cfg.level, history),
                    BiasTracker::new(cfg.level, history),
                ],
            },
            lines: ErrorLines {
                level_const: true,
                ..ErrorLines::default()
            },
            zaru,
            in_stop: false,
            stops_done: 0,
            acc: StopAcc::new(),
            prev_rate: 0.0,
            has_prev_rate: false,
            turn_prev: 0.0,
            turn_smooth: OnePole::new(TURN_RATE_SMOOTHING_S),
            point_m,
            off_origin: point_m != [0.0, 0.0],
            settle_s: cfg.settle_s,
            settle_periods: cfg.settle_periods,
            last_correction: None,
        }
    }

    #[inline(always)]
    fn gyro_error(&self, t_s: f64, omega_rot: f64) -> f64 {
        self.lines.gyro_error(t_s, omega_rot)
    }

    #[inline(always)]
    fn level(&self, t_s: f64) -> [f64; 2] {
        self.lines.level(t_s)
    }

    /// One epoch ([`InertialNav::turn`] then [`InertialNav::motion`]). `kind` is this
    /// navigator's (a constant at each call, so that its matches fold); `settled`:
    /// [`settled`] of `x` (read only when `stationary`); `seg`: the motion segment since the
    /// last stop, common to the navigators (read only when `stationary`, advanced by the
    /// caller when not).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn step(
        &mut self,
        kind: Kind,
        x: &NavInput,
        t_s: f64,
        inv_dt: f64,
        stationary: bool,
        settled: bool,
        seg: &SegmentAccumulator,
    ) -> Pose {
        let turn = self.turn(kind, x, t_s, stationary, settled, seg);
        // brings the cached sine and cosine up to the heading
        self.mech.heading_sin_cos();
        self.motion(x, t_s, inv_dt, stationary, turn)
    }

    /// At the start of a stop: the ZUPT correction, a fresh stop accumulator.
    #[inline(always)]
    fn enter_stop(&mut self, x: &NavInput, seg: &SegmentAccumulator) {
        // (read only at stationary epochs)
        self.last_correction = None;
        if !self.in_stop {
            let e = self.mech.state.v_m_s;
            let c = seg.position_correction(e);
            if self.stops_done > 0 || seg.duration_s() > 0.0 {
                self.mech.state.p_m[0] -= c[0];
                self.mech.state.p_m[1] -= c[1];
                self.last_correction = Some(ZuptCorrection {
                    t: x.front.t,
                    velocity_error_m_s: e,
                });
            }
            self.in_stop = true;
            self.acc = StopAcc::new();
        }
    }

    /// At the end of a stop: the stop's measurements update the error model.
    #[inline(always)]
    fn leave_stop(&mut self) {
        if self.in_stop {
            let first = self.stops_done == 0;
            stop_update(&mut self.err, &self.acc, first, self.zaru);
            self.lines = ErrorLines::of(&self.err);
            self.stops_done += 1;
            self.in_stop = false;
        }
    }

    /// The first half of [`InertialNav::step`] without a lead: the stop bookkeeping and the
    /// heading. The caller then makes sure the mechaniser's sine and cosine are the new
    /// heading's and finishes with [`InertialNav::motion`].
    #[inline(always)]
    fn turn(
        &mut self,
        kind: Kind,
        x: &NavInput,
        t_s: f64,
        stationary: bool,
        settled: bool,
        seg: &SegmentAccumulator,
    ) -> Turn {
        debug_assert_eq!(kind, self.kind);
        let rate_raw = method_rate(kind, &x.front);
        let a_raw = method_accel(kind, x);
        let dt = x.front.dt_s;
        let wrot = x.front.omega_rot_smoothed_rad_s;
        if stationary {
            self.enter_stop(x, seg);
            self.acc.add_settled(settled, x, t_s, rate_raw, a_raw);
            let hold = self.zaru || self.stops_done == 0;
            let rate = rate_raw - self.gyro_error(t_s, wrot);
            self.mech.heading_step(rate, dt, hold);
            self.prev_rate = self.turn_smooth.update(0.0, dt);
            self.has_prev_rate = true;
            Turn {
                a_raw,
                rs: 0.0,
                prev: 0.0,
            }
        } else {
            self.leave_stop();
            let rate = rate_raw - self.gyro_error(t_s, wrot);
            self.mech.heading_step(rate, dt, false);
            // turning terms from a smoothed rate: a step-derived platform rate is
            // quantised (one step per sample is 0.2 rad/s at 100 Hz), and ψ̇² would
            // rectify that noise
            let rs = self.turn_smooth.update(rate, dt);
            Turn {
                a_raw,
                rs,
                prev: if self.has_prev_rate {
                    self.prev_rate
                } else {
                    rs
                },
            }
        }
    }

    /// The second half of [`InertialNav::step`]: velocity and position. When moving, the
    /// mechaniser's cached sine and cosine must be the current heading's (at a stop they
    /// are not needed: [`Mechanizer::hold_still_zero`]).
    #[inline(always)]
    fn motion(
        &mut self,
        x: &NavInput,
        t_s: f64,
        inv_dt: f64,
        stationary: bool,
        turn: Turn,
    ) -> Pose {
        if stationary {
            self.mech.hold_still_zero();
        } else {
            let (s, c) = self.mech.cached_sin_cos();
            let dt = x.front.dt_s;
            let Turn { a_raw, rs, prev } = turn;
            let lv = self.level(t_s);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            if self.off_origin {
                let wd = if dt > 0.0 { (rs - prev) * inv_dt } else { 0.0 };
                a = origin_accel_from_point(a, self.point_m, rs, wd);
            }
            self.turn_prev = prev;
            self.prev_rate = rs;
            self.has_prev_rate = true;
            self.mech.accel_step_with(a, dt, s, c);
        }
        self.pose()
    }

    /// One epoch of a navigator (`zupt`) that integrates the same corrected turn rate as
    /// `lead` (the pair's navigator, already stepped at this epoch) — the same `ω_motion`,
    /// and a gyro error model fed the same stop data — so that the heading, its sine and
    /// cosine `(s, c)` and the turning terms are taken from it instead of being computed
    /// again (bit for bit the same values). This navigator's own turn-rate state is never
    /// used.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn follow(
        &mut self,
        kind: Kind,
        x: &NavInput,
        t_s: f64,
        inv_dt: f64,
        stationary: bool,
        settled: bool,
        seg: &SegmentAccumulator,
        l: &InertialNav,
        s: f64,
        c: f64,
    ) -> Pose {
        debug_assert_eq!(kind, self.kind);
        let a_raw = method_accel(kind, x);
        let dt = x.front.dt_s;
        if stationary {
            self.enter_stop(x, seg);
            // the turn rate's stop statistics are the lead's
            self.acc.add_level_settled(settled, t_s, a_raw);
            self.mech.state.heading_rad = l.mech.state.heading_rad;
            self.mech.hold_still_zero();
        } else {
            self.leave_stop();
            let lv = self.level(t_s);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            self.mech.state.heading_rad = l.mech.state.heading_rad;
            if self.off_origin {
                let rs = if l.has_prev_rate { l.prev_rate } else { 0.0 };
                let prev = l.turn_prev;
                let wd = if dt > 0.0 { (rs - prev) * inv_dt } else { 0.0 };
                a = origin_accel_from_point(a, self.point_m, rs, wd);
            }
            self.mech.accel_step_with(a, dt, s, c);
        }
        self.pose()
    }

    #[inline(always)]
    fn pose(&self) -> Pose {
        let s = self.mech.state;
        Pose {
            x_m: s.p_m[0],
            y_m: s.p_m[1],
            heading_rad: s.heading_rad,
            vx_m_s: s.v_m_s[0],
            vy_m_s: s.v_m_s[1],
        }
    }
}

/// What [`InertialNav::turn`] leaves for [`InertialNav::motion`]: the method's
/// acceleration, the smoothed turn rate and the previous epoch's (moving epochs only).
#[derive(Clone, Copy, Debug)]
struct Turn {
    a_raw: [f64; 2],
    rs: f64,
    prev: f64,
}

/// What [`NavBank`] does with its estimates: the ZUPT corrections of an epoch (rare: at
/// the start of a stop), then the completed estimate, which the sink either takes at once or
/// leaves in the bank's delay line for [`NavBank::take_ref`].
pub(crate) trait EstimateSink {
    /// A ZUPT correction method `index` (0 `zupt`, 1 `rims_single`, 2 `rims_pair`)
    /// applied at this epoch.
    fn correction(&mut self, index: usize, c: ZuptCorrection);
    /// The estimate is complete: whether the bank keeps it for taking later.
    fn done(&mut self, est: &LiveEstimate) -> bool;
}

/// A sink that hands each estimate to a closure (and drops the corrections).
struct ClosureSink<F> {
    f: F,
}

impl<F: FnMut(&LiveEstimate)> EstimateSink for ClosureSink<F> {
    #[inline]
    fn correction(&mut self, _: usize, _: ZuptCorrection) {}
    #[inline]
    fn done(&mut self, est: &LiveEstimate) -> bool {
        (self.f)(est);
        false
    }
}

/// The live pipeline's sink: estimates stay in the bank until polled; corrections go to
/// the log, if one is kept.
struct PendingSink<'a> {
    log: &'a mut Option<[Vec<ZuptCorrection>; 3]>,
}

impl EstimateSink for PendingSink<'_> {
    #[inline]
    fn correction(&mut self, index: usize, c: ZuptCorrection) {
        if let Some(l) = self.log {
            l[index].push(c);
        }
    }
    #[inline]
    fn done(&mut self, _: &LiveEstimate) -> bool {
        true
    }
}

impl NavInput {
    /// A placeholder (storage fill; never navigated).
    pub(crate) fn blank() -> Self {
        Self {
            front: FrontEpoch {
                t: TimestampNs(0),
                dt_s: 0.0,
                omega_z_rad_s: [0.0; 2],
                omega_rot_rad_s: 0.0,
                omega_rot_smoothed_rad_s: 0.0,
                omega_motion_rad_s: 0.0,
                omega_single_rad_s: None,
                accel_trolley_m_s2: [[0.0; 2]; 2],
                encoder_m: None,
                encoder_count: None,
                rate_steady_s: 0.0,
                angle_source: AngleSource::Steps,
            },
            accel_filtered_m_s2: [[0.0; 2]; 2],
            f_rot_hz: 0.0,
        }
    }
}

impl LiveEstimate {
    /// A placeholder (storage fill).
    pub(crate) fn blank() -> Self {
        Self {
            t: TimestampNs(0),
            stationary: false,
            poses: [None; 5],
            input: NavInput::blank(),
        }
    }
}

/// The causal navigators behind the stop detector's delay line.
///
/// The delay line holds estimate slots: each epoch's input is written into the `input` of a
/// new slot, and the slot is completed in place once the detector's verdict for it is
/// known. A sink that keeps estimates (the live pipeline's queue) leaves the completed ones
/// at the front of the line until they are taken ([`NavBank::take_ref`]), so an estimate is
/// never copied between the input, the navigators and the caller.
pub(crate) struct NavBank {
    delay: Ring<LiveEstimate>,
    /// Completed estimates at the front of `delay`, not taken yet.
    ready: usize,
    /// Room for completed estimates left untaken (older ones are dropped beyond that).
    keep_capacity: usize,
    /// Where an input goes before [`NavBank::init`] (dropped).
    scratch: NavInput,
    pub(crate) flag_seen: bool,
    pub(crate) core: NavCore,
}

/// Everything of [`NavBank`] but its delay line: what completing an estimate changes.
pub(crate) struct NavCore {
    pub(crate) detector: Option<QuietDetector>,
    navs: [InertialNav; 3],
    pub(crate) encoder: crate::nav::encoder::LiveEncoder,
    pub(crate) fused: Option<FusedFilter>,
    pub(crate) fused_cfg: (KalmanConfig, [f64; 2], f64, f64, f64, usize),
    /// The point whose acceleration the fused filter gets (the baseline's midpoint).
    pub(crate) fused_point: [f64; 2],
    pub(crate) t0: Option<TimestampNs>,
    pub(crate) cfg_stop: StopConfig,
    pub(crate) has_pair: bool,
    pub(crate) live_fused: bool,
    /// Step only the pair's navigator (the offline pass that needs only the stop flags).
    pub(crate) flags_only: bool,
    inv_dt: Recip,
    /// The motion segment since the last stop: the same for every navigator (they all
    /// enter and leave stops at the same epochs), read by them at stationary epochs,
    /// advanced in [`NavCore::emit`] at the others.
    seg: SegmentAccumulator,
}

impl NavBank {
    pub(crate) fn new(
        setup: &Setup,
        cfg: &NavConfig,
        p0: [f64; 2],
        psi0: f64,
        history: bool,
        history_blocks: usize,
    ) -> Self {
        let p1 = setup.platform_position_m(0);
        let p2 = setup.platform_position_m(1);
        let mid = [0.5 * (p1.x + p2.x), 0.5 * (p1.y + p2.y)];
        let accel_noise = cfg.kalman.accel_noise_m_s2_sqrt_hz.unwrap_or_else(|| {
            let n = [
                setup.imu1.accel_noise_density_m_s2_sqrt_hz,
                setup.imu2.accel_noise_density_m_s2_sqrt_hz,
            ];
            match n {
                [Some(a), Some(b)] => 0.5 * (a * a + b * b).sqrt(),
                _ => 1e-3,
            }
        });
        let gyro_noise = cfg.kalman.gyro_noise_rad_s_sqrt_hz.unwrap_or_else(|| {
            let n = [
                setup.imu1.gyro_noise_density_rad_s_sqrt_hz,
                setup.imu2.gyro_noise_density_rad_s_sqrt_hz,
            ];
            match n {
                [Some(a), Some(b)] => 0.5 * (a * a + b * b).sqrt(),
                _ => 1e-4,
            }
        });
        let core = NavCore {
            detector: None,
            navs: [
                InertialNav::new(Kind::Zupt, p0, psi0, mid, cfg, history),
                InertialNav::new(Kind::Single, p0, psi0, [p1.x, p1.y], cfg, history),
                InertialNav::new(Kind::Pair, p0, psi0, mid, cfg, history),
            ],
            encoder: crate::nav::encoder::LiveEncoder::new(p0),
            fused: None,
            fused_cfg: (
                cfg.kalman,
                p0,
                psi0,
                accel_noise,
                gyro_noise,
                history_blocks,
            ),
            fused_point: mid,
            t0: None,
            cfg_stop: cfg.stop,
            has_pair: true,
            live_fused: cfg.live_fused,
            flags_only: false,
            inv_dt: Recip::new(),
            seg: SegmentAccumulator::default(),
        };
        Self {
            delay: Ring::with_capacity(2),
            ready: 0,
            keep_capacity: 0,
            scratch: NavInput::blank(),
            flag_seen: false,
            core,
        }
    }

    /// Ready the bank for samples `dt_s` apart, keeping up to `keep` completed estimates
    /// for a sink that keeps them.
    pub(crate) fn init(&mut self, dt_s: f64, keep: usize) {
        let c = &mut self.core;
        let d = QuietDetector::new(c.cfg_stop, dt_s);
        self.delay = Ring::with_capacity(2 * d.lag() + 4 + keep);
        self.keep_capacity = keep;
        c.detector = Some(d);
        let (k, p0, psi0, an, gn, hb) = c.fused_cfg;
        if c.live_fused {
            c.fused =
                Some(FusedFilter::new(k, p0, psi0, dt_s, an, gn, hb).with_point(c.fused_point));
        }
    }

    /// The oldest completed estimate not taken yet, if any (valid until the next push).
    #[inline]
    pub(crate) fn take_ref(&mut self) -> Option<&LiveEstimate> {
        if self.ready == 0 {
            return None;
        }
        self.ready -= 1;
        self.delay.pop_ref()
    }

    /// Push one input; emits zero or more delayed outputs through `out`.
    pub(crate) fn push(&mut self, x: NavInput, out: &mut impl FnMut(&LiveEstimate)) {
        self.push_with(|slot| *slot = x, &mut ClosureSink { f: out });
    }

    /// [`NavBank::push`] with the input written by `write` straight into its slot of the
    /// delay line, and the estimates completed there and handed to `sink`.
    #[inline(always)]
    pub(crate) fn push_with(
        &mut self,
        write: impl FnOnce(&mut NavInput),
        sink: &mut impl EstimateSink,
    ) {
        write(self.input_slot());
        self.commit(sink);
    }

    /// The slot for the next input, to be written and then [`NavBank::commit`]ted (before
    /// [`NavBank::init`], a scratch slot that `commit` ignores).
    #[inline(always)]
    pub(crate) fn input_slot(&mut self) -> &mut NavInput {
        if self.core.detector.is_none() {
            return &mut self.scratch;
        }
        // never full: it holds at most the detector's first window (`2·lag + 1` pending)
        // plus `keep_capacity` completed ones, which `emit_oldest` keeps to that
        debug_assert!(!self.delay.is_full());
        &mut self.delay.push_slot(LiveEstimate::blank).input
    }

    /// Run the stop detector on the input just written into [`NavBank::input_slot`], and
    /// complete the estimates its verdict releases.
    #[inline(always)]
    pub(crate) fn commit(&mut self, sink: &mut impl EstimateSink) {
        let c = &mut self.core;
        let Some(det) = &mut c.detector else {
            return;
        };
        let Some(newest) = self.delay.last_ref() else {
            return;
        };
        let x = &newest.input;
        let pair = &c.navs[2];
        let t_s = c.t0.map_or(0.0, |t0| x.front.t.seconds_since(t0));
        let a = pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]);
        // the level is known after the first stop; before, the detector tests the window's
        // spread instead of its mean
        let level = (pair.stops_done > 0).then(|| pair.level(t_s));
        let check_accel = settled(x, pair.settle_s, pair.settle_periods);
        let flag = det.push(
            a,
            x.front.omega_motion_rad_s,
            x.front.encoder_count,
            level,
            check_accel,
            pair.gyro_error(t_s, x.front.omega_rot_smoothed_rad_s),
        );
        if let Some(f) = flag {
            // one estimate per verdict; at the first verdict, also the backlog beyond the
            // detector's look-ahead (the epochs before the window was first full)
            let first = !self.flag_seen;
            self.flag_seen = true;
            let lag = det.lag();
            loop {
                self.emit_oldest(f, sink);
                if !first || self.delay.len() - self.ready <= lag {
                    break;
                }
            }
        }
    }

    pub(crate) fn flush(&mut self, out: &mut impl FnMut(&LiveEstimate)) {
        self.flush_with(&mut ClosureSink { f: out });
    }

    /// [`NavBank::flush`] into `sink`.
    pub(crate) fn flush_with(&mut self, sink: &mut impl EstimateSink) {
        let last = self.core.navs[2].in_stop;
        while self.delay.len() > self.ready {
            self.emit_oldest(last, sink);
        }
    }

    /// Complete the oldest pending estimate of the delay line (if any) in place.
    #[inline(always)]
    fn emit_oldest(&mut self, quiet: bool, sink: &mut impl EstimateSink) {
        let Some(est) = self.delay.get_mut(self.ready) else {
            return;
        };
        self.core.emit(est, quiet, sink);
        if sink.done(est) {
            self.ready += 1;
            if self.ready > self.keep_capacity {
                // nobody takes them: the oldest goes
                self.ready -= 1;
                self.delay.discard();
            }
        } else {
            // handed over: the slot is free (it is the front one: nothing is kept)
            self.delay.discard();
        }
    }
}

impl NavCore {
    /// Complete estimate `est` of its input in place; its ZUPT corrections go to `sink`.
    #[inline(always)]
    pub(crate) fn emit(
        &mut self,
        est: &mut LiveEstimate,
        quiet: bool,
        sink: &mut impl EstimateSink,
    ) {
        // disjoint borrows: the input is read while the rest is written
        let LiveEstimate {
            t: est_t,
            stationary: est_stationary,
            poses,
            input: x,
        } = est;
        let x = &*x;
        let t0 = *self.t0.get_or_insert(x.front.t);
        let t_s = x.front.t.seconds_since(t0);
        let before_first_stop = self.navs[2].stops_done == 0;
        // the mechanised speed decides only when nothing else does (the encoder decides only
        // while it is fresh over the stop detector's windows: a held count is no evidence)
        let encoder_decides = self
            .detector
            .as_ref()
            .is_some_and(QuietDetector::encoder_decides);
        let stationary = quiet
            && (self.navs[2].in_stop || before_first_stop || encoder_decides || {
                let pair = &mut self.navs[2];
                let v = pair.mech.state.v_m_s;
                let a = pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]);
                let lv = pair.level(t_s);
                let an = pair.mech.to_nav([a[0] - lv[0], a[1] - lv[1]]);
                let v1 = [v[0] + an[0] * x.front.dt_s, v[1] + an[1] * x.front.dt_s];
                (v1[0] * v1[0] + v1[1] * v1[1]).sqrt() < self.cfg_stop.speed_threshold_m_s
            });
        let inv_dt = self.inv_dt.of(x.front.dt_s);
        let flags_only = self.flags_only;
        let settled = stationary && settled(x, self.navs[2].settle_s, self.navs[2].settle_periods);
        let leaving_stop = !stationary && self.navs[2].in_stop;
        let seg = &self.seg;
        // the pair first: `zupt` takes its heading and turning terms
        let [zupt, single, pair] = &mut self.navs;
        let (s_pair, c_pair);
        if !flags_only {
            // both headings first, then their sines and cosines together
            let turn_pair = pair.turn(Kind::Pair, x, t_s, stationary, settled, seg);
            let turn_single = single.turn(Kind::Single, x, t_s, stationary, settled, seg);
            if stationary {
                // no rotation at a stop (`hold_still_zero`) but the encoder's heading unit
                // (the pair holds its heading at stops: the cache is current)
                pair.mech.heading_sin_cos();
            } else {
                Mechanizer::update_sin_cos2(&mut pair.mech, &mut single.mech);
            }
            (s_pair, c_pair) = pair.mech.cached_sin_cos();
            poses[2] = Some(pair.motion(x, t_s, inv_dt, stationary, turn_pair));
            poses[0] = Some(zupt.follow(
                Kind::Zupt,
                x,
                t_s,
                inv_dt,
                stationary,
                settled,
                seg,
                pair,
                s_pair,
                c_pair,
            ));
            poses[1] = Some(single.motion(x, t_s, inv_dt, stationary, turn_single));
        } else {
            poses[2] = Some(pair.step(Kind::Pair, x, t_s, inv_dt, stationary, settled, seg));
            (s_pair, c_pair) = pair.mech.cached_sin_cos();
            poses[0] = None;
            poses[1] = None;
        }
        if leaving_stop {
            self.seg.start();
        }
        if !stationary {
            self.seg.step(x.front.dt_s);
        }
        if !self.has_pair {
            poses[0] = None;
            poses[2] = None;
        }
        if x.front.angle_source != AngleSource::Steps {
            poses[1] = None;
        }
        // encoder: distance increments along the pair's heading, gaps in /encoder bridged
        // with the pair's along-track speed (nav::encoder)
        if let Some(e) = x.front.encoder_m {
            let pair = &mut self.navs[2];
            let p = self.encoder.step(&crate::nav::encoder::LiveEncoderEpoch {
                encoder_m: e,
                fresh: x.front.encoder_count.is_some(),
                dt_s: x.front.dt_s,
                inv_dt,
                heading_rad: pair.mech.state.heading_rad,
                heading_unit: {
                    // `pair.mech.to_nav([1.0, 0.0])`
                    let u = rotate_xy(Vector2::new(1.0, 0.0), c_pair, s_pair);
                    [u.x, u.y]
                },
                velocity_m_s: pair.mech.state.v_m_s,
                stationary,
            });
            poses[3] = self.has_pair.then_some(p);
        } else {
            poses[3] = None;
        }
        poses[4] = None;
        if let (Some(f), true) = (&mut self.fused, self.has_pair) {
            f.step(&x.fused_input_with(
                stationary,
                self.navs[2].settle_s,
                self.navs[2].settle_periods,
            ));
            let s = f.state;
            poses[4] = Some(Pose {
                x_m: s.p_m[0],
                y_m: s.p_m[1],
                heading_rad: s.heading_rad,
                vx_m_s: s.v_m_s[0],
                vy_m_s: s.v_m_s[1],
            });
        }
        *est_t = x.front.t;
        *est_stationary = stationary;
        // a correction happens only where a stop starts
        if stationary {
            for (i, n) in self.navs.iter().enumerate() {
                if let Some(c) = n.last_correction {
                    sink.correction(i, c);
                }
            }
        }
    }
}

/// Stages 1–5 and the rotation filter of epoch `e`, written into `x`.
#[inline(always)]
fn front_and_filter(
    front: &mut Frontend,
    remover: &mut Option<RotationRemover>,
    e: &AlignedEpoch,
    x: &mut NavInput,
) {
    front.process_into(e, remover.as_mut(), &mut x.front);
    let f = &x.front;
    let mut fr = [
        f.accel_trolley_m_s2[0][0],
        f.accel_trolley_m_s2[0][1],
        f.accel_trolley_m_s2[1][0],
        f.accel_trolley_m_s2[1][1],
    ];
    let mut f_rot = 0.0;
    if let Some(r) = remover {
        // retuned to `f.omega_rot_smoothed_rad_s` in `front.process`
        r.filter(&mut fr);
        f_rot = r.f_rot_hz();
    }
    x.accel_filtered_m_s2 = [[fr[0], fr[1]], [fr[2], fr[3]]];
    x.f_rot_hz = f_rot;
}

/// Whether the CPU has AVX2 and FMA (x86-64 only).
fn has_x86_64_v3() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        crate::filter::retune::simd::has_avx2()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

pub(crate) fn initial_pose(setup: &Setup, first_mark: Option<u32>) -> ([f64; 2], f64) {
    let Some(course) = &setup.course else {
        return ([0.0; 2], 0.0);
    };
    let psi0 = course.initial_heading_deg.to_radians();
    let cp = first_mark
        .and_then(|id| course.control_points.iter().find(|c| c.id == id))
        .or(course.control_points.first());
    (cp.map_or([0.0; 2], |c| [c.x, c.y]), psi0)
}

/// The live (causal) pipeline: push samples in arrival order, poll estimates. Nothing
/// allocates per sample after the first two IMU1 samples (which fix the sample rate).
pub struct LivePipeline {
    cfg: NavConfig,
    setup: Setup,
    aligner: TimeAligner,
    front: Frontend,
    remover: Option<RotationRemover>,
    bank: Option<NavBank>,
    first_t: Option<TimestampNs>,
    pending_first: Option<AlignedEpoch>,
    start_pose: Option<([f64; 2], f64)>,
    first_mark: Option<u32>,
    pub(crate) zupt_log: Option<[Vec<ZuptCorrection>; 3]>,
    /// Offline (zero-phase) reprocessing needs only stages 1–5 of the causal pass: when set,
    /// each epoch's front-end output goes here and the causal filter and navigators are
    /// skipped.
    pub(crate) front_log: Option<Vec<FrontEpoch>>,
    /// The CPU has AVX2 and FMA ([`LivePipeline::drain`]).
    x86_64_v3: bool,
}

impl LivePipeline {
    /// A live pipeline for this rig.
    pub fn new(setup: &Setup, cfg: &NavConfig) -> Result<Self, NavError> {
        if cfg.align_capacity < 4 {
            return Err(NavError::Config("align_capacity must be at least 4".into()));
        }
        Ok(Self {
            cfg: cfg.clone(),
            setup: setup.clone(),
            aligner: TimeAligner::new(cfg.align_capacity, (cfg.max_wait_ms * 1e6) as i64),
            front: Frontend::new(setup, cfg)?,
            remover: None,
            bank: None,
            first_t: None,
            pending_first: None,
            start_pose: None,
            first_mark: None,
            zupt_log: None,
            front_log: None,
            x86_64_v3: has_x86_64_v3(),
        })
    }

    /// Start from this position and heading instead of CP1 and `initial_heading_deg`.
    pub fn set_start_pose(&mut self, p_m: [f64; 2], heading_rad: f64) {
        self.start_pose = Some((p_m, heading_rad));
    }

    /// Push an IMU sample.
    #[inline]
    pub fn push_imu(&mut self, imu: ImuId, s: &ImuSample) {
        // between calls on the pipeline the aligner has nothing to release (every push and
        // `flush` drain it), so whether this push made an epoch ready is known from what
        // the push changed (`TimeAligner::push_imu_ready`); so for the other streams
        debug_assert!(!self.aligner.ready(false));
        let ready = self.aligner.push_imu_ready(imu, s);
        debug_assert_eq!(ready, self.aligner.ready(false));
        // most pushes release nothing: skip the drain then
        if ready {
            self.drain_ready();
        }
    }

    /// Push an encoder sample.
    #[inline]
    pub fn push_encoder(&mut self, s: &EncoderSample) {
        debug_assert!(!self.aligner.ready(false));
        let ready = self.aligner.push_encoder_ready(s);
        debug_assert_eq!(ready, self.aligner.ready(false));
        if ready {
            self.drain_ready();
        }
    }

    /// Push a platform sample.
    #[inline]
    pub fn push_platforms(&mut self, s: &PlatformSample) {
        debug_assert!(!self.aligner.ready(false));
        let ready = self.aligner.push_platforms_ready(s);
        debug_assert_eq!(ready, self.aligner.ready(false));
        if ready {
            self.drain_ready();
        }
    }

    /// A control-point mark (the first one fixes the start position when it comes before
    /// the first estimate).
    pub fn push_control_point(&mut self, s: &ControlPointMark) {
        if self.first_mark.is_none() {
            self.first_mark = Some(s.id);
        }
    }

    /// The next estimate, if any.
    #[inline]
    pub fn poll(&mut self) -> Option<LiveEstimate> {
        self.bank.as_mut()?.take_ref().copied()
    }

    /// The next estimate, if any, borrowed from the pipeline's queue instead of copied out
    /// (the same sequence as [`LivePipeline::poll`]; valid until the next call on the
    /// pipeline).
    #[inline]
    pub fn poll_ref(&mut self) -> Option<&LiveEstimate> {
        self.bank.as_mut()?.take_ref()
    }

    /// End of input: release everything still buffered.
    pub fn flush(&mut self) {
        self.drain(true);
        if let Some(b) = &mut self.bank {
            b.flush_with(&mut PendingSink {
                log: &mut self.zupt_log,
            });
        }
    }

    /// Alignment counters.
    pub fn align_stats(&self) -> AlignStats {
        self.aligner.stats()
    }

    fn fs_hz(&self, second: TimestampNs) -> f64 {
        self.cfg.imu_rate_hz.unwrap_or_else(|| {
            let dt = self.first_t.map_or(0.01, |f| second.seconds_since(f));
            if dt > 0.0 {
                1.0 / dt
            } else {
                100.0
            }
        })
    }

    /// Release and process every epoch the aligner can release: the per-epoch work.
    ///
    /// One epoch at a time ([`LivePipeline::drain_one`]): a drain after a push usually
    /// releases one, and a loop inside would set up its invariants (addresses kept in
    /// registers or spilled) on every call.
    #[inline(always)]
    fn drain(&mut self, flush: bool) {
        while self.aligner.ready(flush) {
            self.drain_one();
        }
    }

    /// [`LivePipeline::drain`] after a push that made an epoch ready.
    #[inline(always)]
    fn drain_ready(&mut self) {
        loop {
            self.drain_one();
            if !self.aligner.ready(false) {
                break;
            }
        }
    }

    /// Release and process one epoch, which the aligner has ready.
    ///
    /// On x86-64 CPUs with AVX2 and FMA it runs as a copy compiled for them
    /// ([`LivePipeline::drain_x86_64_v3`]; checked once, in [`LivePipeline::new`]): the
    /// same source, so the same operations and the same bits (Rust never fuses a multiply
    /// and an add on its own), in about a tenth fewer instructions (three-operand VEX
    /// encodings). Elsewhere the portable build runs. Inlined into the callers: a test
    /// and a call.
    #[inline(always)]
    fn drain_one(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if self.x86_64_v3 {
            // SAFETY: the CPU has AVX2 and FMA (`x86_64_v3` is set only then)
            #[allow(unsafe_code)]
            unsafe {
                self.drain_x86_64_v3()
            };
            return;
        }
        self.drain_other()
    }

    /// [`LivePipeline::drain_one`] compiled for AVX2 and FMA.
    ///
    /// # Safety
    /// Only on a CPU with both.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    unsafe fn drain_x86_64_v3(&mut self) {
        self.drain_portable()
    }

    /// [`LivePipeline::drain_one`] on other CPUs (the portable build, out of line).
    #[inline(never)]
    fn drain_other(&mut self) {
        self.drain_portable()
    }

    /// Release and process one epoch, which the aligner has ready.
    #[inline(always)]
    fn drain_portable(&mut self) {
        let e = self.aligner.pop_ready();
        if self.bank.is_none() {
            if self.pending_first.is_none() {
                self.first_t = Some(e.t);
                self.pending_first = Some(e);
                return;
            }
            // (not `&e`: the epoch stays in registers)
            self.start(e.t, e.imu2_present);
        }
        self.process(&e);
    }

    /// The second epoch, at `t`, fixes the sample rate: set up the navigators and the
    /// rotation filter, and process the first epoch (waiting in `pending_first`). Once, out
    /// of line (so that the drain's frame stays small).
    #[cold]
    #[inline(never)]
    fn start(&mut self, t: TimestampNs, imu2_present: bool) {
        let fs = self.fs_hz(t);
        let (p0, psi0) = self
            .start_pose
            .unwrap_or_else(|| initial_pose(&self.setup, self.first_mark));
        let mut bank = NavBank::new(&self.setup, &self.cfg, p0, psi0, false, 0);
        bank.core.has_pair = imu2_present;
        // completed estimates wait in the bank until polled
        bank.init(1.0 / fs, self.cfg.align_capacity);
        self.bank = Some(bank);
        self.remover = RotationRemover::new(&self.cfg.filter, fs).ok();
        if let Some(first) = self.pending_first {
            self.process(&first);
        }
    }

    #[inline(always)]
    fn process(&mut self, e: &AlignedEpoch) {
        if let Some(log) = &mut self.front_log {
            log.push(self.front.process(e, None));
            return;
        }
        let Some(b) = &mut self.bank else {
            return;
        };
        // stages 1–5 and the rotation filter write the navigators' input in place
        front_and_filter(&mut self.front, &mut self.remover, e, b.input_slot());
        b.commit(&mut PendingSink {
            log: &mut self.zupt_log,
        });
    }
}
