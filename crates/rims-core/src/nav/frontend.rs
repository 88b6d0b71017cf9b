//! Stages 1–5 of one epoch, wired together: the calibrated rates and accelerations of both
//! IMUs ([`crate::nav::spse`]), the platform angles ([`crate::nav::platform`]), the
//! counter-rotation split and each sensor's lever-arm term ([`crate::nav::fusion`]), the
//! body→trolley rotation, and the retuning of the rotation filter to the smoothed platform
//! rate. Its output, [`FrontEpoch`], and with the filtered accelerations [`NavInput`], is
//! what every navigator reads.

use crate::dsp::smooth::{OnePole, RateSteadiness};
use crate::dsp::Recip;
use crate::frames::TAU;
use crate::nav::config::{NavConfig, NavError};
use crate::nav::fusion::{origin_accel_from_point, pair_mean, split_counter_rotation};
use crate::nav::kalman::FusedInput;
use crate::nav::platform::{body_xy_to_trolley, AngleSource, PlatformTracker};
use crate::nav::rotation_removal::RotationRemover;
use crate::nav::spse::SpseCorrector;
use crate::nav::time_align::AlignedEpoch;
use crate::setup::Setup;
use crate::time::TimestampNs;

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

pub(crate) struct Frontend {
    spse: SpseCorrector,
    platform: PlatformTracker,
    inv_cpm: f64,
    inv_dt: Recip,
    smooth: OnePole,
    steady: RateSteadiness,
    last_t: Option<TimestampNs>,
    enc0: Option<f64>,
    /// Per IMU the body-frame lever arm `r` (x, y), m.
    lever_m: Option<[[f64; 2]; 2]>,
    /// The previous epoch's calibrated z rates (read only when `dt > 0`, i.e. from the
    /// second epoch on, when they are set).
    last_wz: [f64; 2],
    last_w1: f64,
}

impl Frontend {
    pub(crate) fn new(setup: &Setup, cfg: &NavConfig) -> Result<Self, NavError> {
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
                    [r[0], r[1]]
                };
                [l(0), l(1)]
            }),
            last_wz: [0.0; 2],
            last_w1: 0.0,
        })
    }

    /// Stages 1–5 of epoch `e`; `remover` (the rotation filter) is retuned as soon as the
    /// smoothed rate is known, so that its divisions overlap the rest of the front end.
    #[inline]
    pub(crate) fn process(
        &mut self,
        e: &AlignedEpoch,
        remover: Option<&mut RotationRemover>,
    ) -> FrontEpoch {
        let mut out = NavInput::blank().front;
        self.process_into(e, remover, &mut out);
        out
    }

    /// [`Frontend::process`] written into `out` (in place, without a copy).
    #[inline(always)]
    pub(crate) fn process_into(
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
        let mut accel = [[0.0; 2]; 2];
        for (i, c) in [c1, c2].iter().enumerate() {
            let mut f = c.accel_xy_m_s2;
            if let Some(lever) = self.lever_m {
                // the sensor turns with the body at ω_z (platform and trolley together):
                // remove its turning terms about the axis at its body-frame lever arm
                let w = c.gyro_z_rad_s;
                let wd = if dt > 0.0 {
                    (w - self.last_wz[i]) * inv_dt
                } else {
                    0.0
                };
                self.last_wz[i] = w;
                f = origin_accel_from_point(f, lever[i], w, wd);
            }
            accel[i] = body_xy_to_trolley(f[0], f[1], cos_t[i], sin_t[i]);
        }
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
    /// (`stationary`, from [`LiveEstimate::stationary`](crate::nav::LiveEstimate::stationary)) and whether the platform rate has
    /// settled for `cfg`'s settle time.
    pub fn fused_input(&self, stationary: bool, cfg: &NavConfig) -> FusedInput {
        self.fused_input_with(stationary, cfg.settle_s, cfg.settle_periods)
    }

    #[inline]
    pub(crate) fn fused_input_with(
        &self,
        stationary: bool,
        settle_s: f64,
        settle_periods: f64,
    ) -> FusedInput {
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

/// How long the platform rate must be steady, s, before a sample at rest counts for static
/// alignment: `max(settle_s, settle_periods / f_rot)` at the smoothed
/// platform rate `omega_rot_rad_s` (just `settle_s` at or below 1 mHz, or without a rate).
/// The per-sample test (`settled` in this file) checks the same condition without the
/// division.
pub fn settle_time_s(omega_rot_rad_s: f64, settle_s: f64, settle_periods: f64) -> f64 {
    let w = omega_rot_rad_s.abs();
    if w.is_nan() || w <= 1e-3 * TAU {
        settle_s
    } else {
        settle_s.max(settle_periods * TAU / w)
    }
}

/// Whether the platform rate at `x` has been steady long enough for a sample at rest to
/// count for static alignment (see [`settle_time_s`]).
pub(crate) fn settled(x: &NavInput, settle_s: f64, settle_periods: f64) -> bool {
    // steady for max(settle_s, settle_periods / f_rot) (f_rot > 1 mHz), without dividing:
    // steady ≥ periods / f  ⇔  steady · |ω| ≥ periods · 2π
    let w = x.front.omega_rot_smoothed_rad_s.abs();
    let steady = x.front.rate_steady_s;
    steady >= settle_s && (w.is_nan() || w <= 1e-3 * TAU || steady * w >= settle_periods * TAU)
}
