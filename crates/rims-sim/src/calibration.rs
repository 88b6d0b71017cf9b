//! Calibration recordings: what `rims-cli calibrate` consumes, with a known truth.
//!
//! * [`CalibrationKind::SixPosition`]: each IMU, taken off its platform and put in a cube,
//!   rests with each body axis up and down in turn (`+x, −x, +y, −y, +z, −z`), and between
//!   rests is turned by 90° or 180° about a body axis with a smooth (raised-cosine) profile.
//!   Optionally the cube then turns a whole revolution about the vertical with x, y and z up
//!   (Ferraris), which excites the full gyro matrix.
//! * [`CalibrationKind::RotatingPlatform`]: the trolley stands level and still; each platform
//!   runs a rate schedule (still, `±ω₁`, `±ω₂`, still) with raised-cosine ramps, and reports
//!   its step counts, so the z gyro scale can be read against an exact reference. The
//!   sensors see the centripetal and tangential accelerations of their lever arms.
//!
//! Sensor errors come from the simulator's own model ([`ImuErrorModel`], drawn from the
//! scenario's `errors` and `imuN` tables exactly as [`Simulator`] draws them for the same
//! seed); the Earth rate is added when `earth.enabled`. The setup embedded in the recording is
//! the scenario's ([`Simulator::setup`]); the truth to recover is in
//! [`CalibrationRun::true_models`].

use crate::kinematics::BodyTruth;
use crate::platform::steps_from_angle;
use crate::scenario::Scenario;
use crate::sensor::ImuErrorModel;
use crate::simulator::{SimEvent, Simulator};
use crate::SimError;
use nalgebra::{Rotation3, Unit, Vector3};
use rims_core::sample::{ImuId, ImuSample, PlatformSample};
use rims_core::setup::{ErrorModel, Setup};
use rims_core::time::TimestampNs;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Which calibration recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalibrationKind {
    /// Six static poses (each axis up and down), then optionally turns about the vertical.
    SixPosition,
    /// Platform rate schedule on a still, level trolley.
    RotatingPlatform,
}

impl CalibrationKind {
    /// Parse the scenario name used on the command line: `six-position` or
    /// `rotating-platform`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "six-position" => Some(Self::SixPosition),
            "rotating-platform" => Some(Self::RotatingPlatform),
            _ => None,
        }
    }
}

/// Timing and motion of a calibration recording.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationPlan {
    /// The recording.
    pub kind: CalibrationKind,
    /// Each static rest, s.
    pub rest_s: f64,
    /// Each pose change (six-position) or rate ramp (platform), s; 0 for a platform makes
    /// each rate change an instantaneous step.
    pub move_s: f64,
    /// Six-position: also turn once about the vertical with x, y and z up.
    pub turns: bool,
    /// Platform: the rates of the schedule after the first rest, rad/s (IMU1; IMU2 turns
    /// the opposite way), each held for `rest_s`, with a still rest at the end.
    pub platform_rates_rad_s: Vec<f64>,
}

impl CalibrationPlan {
    /// Defaults: 20 s rests, 3 s moves; six-position with turns; platform at ±π and ±2π
    /// rad/s (0.5 and 1 revolution per second).
    pub fn new(kind: CalibrationKind) -> Self {
        Self {
            kind,
            rest_s: 20.0,
            move_s: 3.0,
            turns: true,
            platform_rates_rad_s: vec![PI, -PI, TAU, -TAU],
        }
    }

    /// A rotating-platform recording whose rate changes are instantaneous steps (no ramps,
    /// `move_s = 0`): still, `±π`, `±2π` rad/s, still, each held `rest_s`. The worst case
    /// for a regression over fixed windows, which straddle the steps.
    pub fn rate_steps(rest_s: f64) -> Self {
        Self {
            rest_s,
            move_s: 0.0,
            ..Self::new(CalibrationKind::RotatingPlatform)
        }
    }
}

/// A generated calibration recording.
#[derive(Clone, Debug)]
pub struct CalibrationRun {
    /// The setup the recording carries (the scenario's nominal calibration).
    pub setup: Setup,
    /// The true static error models `(gyro, accel)` of IMU1 and IMU2.
    pub true_models: [(ErrorModel, ErrorModel); 2],
    /// Rotation-correlated z-gyro scale of each IMU after warm-up (adds to the z scale when
    /// the platform turns; see [`ImuErrorModel::rotation_scale_z`]).
    pub rotation_scale_z: [f64; 2],
    /// The events in time order (IMU samples of both IMUs; platform samples).
    pub events: Vec<SimEvent>,
}

/// Raised-cosine progress 0 → 1 over `u ∈ [0, 1]` and its derivative d/du.
fn ramp(u: f64) -> (f64, f64) {
    let u = u.clamp(0.0, 1.0);
    (0.5 - 0.5 * (PI * u).cos(), 0.5 * PI * (PI * u).sin())
}

/// Body orientation (`nav_from_body`) and body rate at one instant.
#[derive(Clone, Copy)]
struct Attitude {
    nav_from_body: Rotation3<f64>,
    rate_body: Vector3<f64>,
}

/// One move: start time, duration, start attitude, body axis, angle.
type Move = (f64, f64, Rotation3<f64>, Unit<Vector3<f64>>, f64);

/// The six-position motion: piecewise rests, smooth pose changes, optional vertical turns.
struct SixPositionMotion {
    /// The moves; rests between.
    segments: Vec<Move>,
    end_s: f64,
}

impl SixPositionMotion {
    fn new(plan: &CalibrationPlan) -> Self {
        let x = Vector3::x_axis();
        let y = Vector3::y_axis();
        let z = Vector3::z_axis();
        // Body-frame moves from the level pose (z up): after each, the next axis is up.
        //   z up → x up: −90° about body y;  x up → x down: 180° about body y;
        //   x down → y up: back to level, then y up is −90° about body x; …
        // Expressed as a sequence of (body axis, angle) from the current attitude.
        let mut moves: Vec<(Unit<Vector3<f64>>, f64)> = vec![
            (y, -FRAC_PI_2), // +x up
            (y, PI),         // −x up
            (y, -FRAC_PI_2), // back to +z up… then
            (x, -FRAC_PI_2), // +y up
            (x, PI),         // −y up
            (x, -FRAC_PI_2), // +z up
            (x, PI),         // −z up
        ];
        let mut rest_after = vec![true, true, false, true, true, true, true];
        if plan.turns {
            // Back to +z up, turn; to +x up, turn; to +y up, turn (each a full −360°/+360°).
            moves.extend([
                (x, PI),
                (z, -TAU),
                (y, -FRAC_PI_2),
                (x, TAU),
                (y, FRAC_PI_2),
                (x, -FRAC_PI_2),
                (y, TAU),
            ]);
            rest_after.extend([true, true, true, true, false, true, true]);
        }
        let mut t = plan.rest_s;
        let mut att = Rotation3::identity();
        let mut segments = Vec::new();
        for ((axis, angle), rest) in moves.into_iter().zip(rest_after) {
            let dur = plan.move_s * (angle.abs() / FRAC_PI_2).max(1.0).sqrt();
            segments.push((t, dur, att, axis, angle));
            att *= Rotation3::from_axis_angle(&axis, angle);
            t += dur;
            if rest {
                t += plan.rest_s;
            }
        }
        Self { segments, end_s: t }
    }

    fn at(&self, t: f64) -> Attitude {
        let mut current = Rotation3::identity();
        for &(t0, dur, start, axis, angle) in &self.segments {
            if t < t0 {
                break;
            }
            if t < t0 + dur {
                let (s, ds) = ramp((t - t0) / dur);
                return Attitude {
                    nav_from_body: start * Rotation3::from_axis_angle(&axis, angle * s),
                    rate_body: axis.into_inner() * angle * ds / dur,
                };
            }
            current = start * Rotation3::from_axis_angle(&axis, angle);
        }
        Attitude {
            nav_from_body: current,
            rate_body: Vector3::zeros(),
        }
    }
}

/// Platform angle, rate and acceleration of the rate schedule at `t` (IMU1 sign).
fn platform_schedule(plan: &CalibrationPlan, t: f64) -> (f64, f64, f64) {
    // Levels: 0, r1, r2, …, 0; each held `rest_s` after a `move_s` ramp.
    let mut levels = vec![0.0];
    levels.extend(plan.platform_rates_rad_s.iter().copied());
    levels.push(0.0);
    let (rest, ramp_s) = (plan.rest_s, plan.move_s);
    let mut angle = 0.0;
    let mut t0 = 0.0;
    // First rest.
    if t < rest {
        return (0.0, 0.0, 0.0);
    }
    angle += 0.0;
    t0 += rest;
    for w in levels.windows(2) {
        let (a, b) = (w[0], w[1]);
        // Ramp: rate = a + (b − a)·s(u); its integral over the ramp is (a + b)/2 · ramp_s.
        if t < t0 + ramp_s {
            let u = (t - t0) / ramp_s;
            // ∫₀ᵘ s = u/2 − sin(πu)/(2π).
            let int_s = 0.5 * u - (PI * u).sin() / (2.0 * PI);
            let (s, ds) = ramp(u);
            return (
                angle + a * (t - t0) + (b - a) * int_s * ramp_s,
                a + (b - a) * s,
                (b - a) * ds / ramp_s,
            );
        }
        angle += 0.5 * (a + b) * ramp_s;
        t0 += ramp_s;
        if t < t0 + rest {
            return (angle + b * (t - t0), b, 0.0);
        }
        angle += b * rest;
        t0 += rest;
    }
    (angle, 0.0, 0.0)
}

fn platform_schedule_end(plan: &CalibrationPlan) -> f64 {
    let levels = plan.platform_rates_rad_s.len() + 1;
    plan.rest_s + levels as f64 * (plan.move_s + plan.rest_s)
}

/// Generate a calibration recording for `scenario` (its sampling, errors, Earth, geometry)
/// and `seed`.
pub fn generate(
    scenario: &Scenario,
    plan: &CalibrationPlan,
    seed: u64,
) -> Result<CalibrationRun, SimError> {
    let sim = Simulator::new(scenario, seed)?;
    let setup = sim.setup();
    let mut models: [ImuErrorModel; 2] = [
        sim.imu_error_model(0).clone(),
        sim.imu_error_model(1).clone(),
    ];
    let true_models = [0, 1].map(|i| (models[i].gyro.true_model, models[i].accel.true_model));
    let rotation_scale_z = [models[0].rotation_scale_z, models[1].rotation_scale_z];
    let rate_hz = scenario.sampling.imu_rate_hz;
    let start_ns = scenario.sampling.start_epoch_s * 1_000_000_000;
    let g = scenario.gravity_m_s2;
    let earth_nav = if scenario.earth.enabled {
        let lat = scenario.earth.latitude_deg.to_radians();
        7.292_115e-5 * Vector3::new(0.0, lat.cos(), lat.sin())
    } else {
        Vector3::zeros()
    };
    let up_nav = Vector3::new(0.0, 0.0, g);
    let six = SixPositionMotion::new(plan);
    let end_s = match plan.kind {
        CalibrationKind::SixPosition => six.end_s + plan.rest_s,
        CalibrationKind::RotatingPlatform => platform_schedule_end(plan),
    };
    let spr = setup.platforms.steps_per_revolution;
    let lever = [0, 1].map(|i| Vector3::from(scenario.imu(i).lever_arm_m));
    let offsets = [0.0, scenario.sampling.imu2_time_offset_s];
    let n = (end_s * rate_hz).floor() as usize;
    let mut events = Vec::with_capacity(2 * n + 2);
    for k in 0..n {
        for i in 0..2 {
            let t = k as f64 / rate_hz + offsets[i];
            let sign = if i == 0 { 1.0 } else { -1.0 };
            let (truth, platform_rate) = match plan.kind {
                CalibrationKind::SixPosition => {
                    let a = six.at(t);
                    let body_from_nav = a.nav_from_body.inverse();
                    (
                        BodyTruth {
                            gyro_body_rad_s: a.rate_body + body_from_nav * earth_nav,
                            accel_body_m_s2: body_from_nav * up_nav,
                        },
                        0.0,
                    )
                }
                CalibrationKind::RotatingPlatform => {
                    let (theta, w, wdot) = platform_schedule(plan, t);
                    let (theta, w, wdot) = (sign * theta, sign * w, sign * wdot);
                    let body_from_nav = rims_core::frames::rot_z(theta).inverse();
                    let r = lever[i];
                    let r_xy = Vector3::new(r.x, r.y, 0.0);
                    let tangential = wdot * Vector3::z().cross(&r);
                    (
                        BodyTruth {
                            gyro_body_rad_s: Vector3::new(0.0, 0.0, w) + body_from_nav * earth_nav,
                            accel_body_m_s2: Vector3::new(0.0, 0.0, g) + tangential - w * w * r_xy,
                        },
                        w,
                    )
                }
            };
            let (gyro, accel) = models[i].measure(t, &truth, platform_rate);
            let ts = TimestampNs(start_ns + (t * 1e9).round() as u64);
            let id = if i == 0 { ImuId::Imu1 } else { ImuId::Imu2 };
            events.push(SimEvent::Imu(
                id,
                ImuSample {
                    t: ts,
                    gyro_body_rad_s: gyro,
                    accel_body_m_s2: accel,
                },
            ));
        }
    }
    if plan.kind == CalibrationKind::RotatingPlatform {
        let pr = scenario.sampling.platforms_rate_hz;
        let m = (end_s * pr).floor() as usize;
        for k in 0..m {
            let t = k as f64 / pr;
            let (theta, w, _) = platform_schedule(plan, t);
            events.push(SimEvent::Platforms(PlatformSample {
                t: TimestampNs(start_ns + (t * 1e9).round() as u64),
                commanded_rate_rad_s: [w, -w],
                steps: [steps_from_angle(theta, spr), steps_from_angle(-theta, spr)],
            }));
        }
    }
    events.sort_by_key(|e| e.t());
    Ok(CalibrationRun {
        setup,
        true_models,
        rotation_scale_z,
        events,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn six_position_poses_cover_each_axis_up_and_down() {
        let plan = CalibrationPlan::new(CalibrationKind::SixPosition);
        let m = SixPositionMotion::new(&plan);
        let mut ups = Vec::new();
        let mut t = plan.rest_s / 2.0;
        while t < m.end_s {
            let a = m.at(t);
            if a.rate_body == Vector3::zeros() {
                let up = a.nav_from_body.inverse() * Vector3::z();
                let k = (0..3)
                    .max_by(|&p, &q| up[p].abs().total_cmp(&up[q].abs()))
                    .unwrap();
                assert!((up[k].abs() - 1.0).abs() < 1e-12, "{up:?}");
                let tag = (k, up[k] > 0.0);
                if ups.last() != Some(&tag) {
                    ups.push(tag);
                }
            }
            t += 0.25;
        }
        for k in 0..3 {
            assert!(
                ups.contains(&(k, true)) && ups.contains(&(k, false)),
                "{ups:?}"
            );
        }
    }

    #[test]
    fn platform_schedule_is_continuous_and_integrates() {
        let plan = CalibrationPlan::new(CalibrationKind::RotatingPlatform);
        let dt = 1e-3;
        let mut prev = platform_schedule(&plan, 0.0);
        let mut t = dt;
        let end = platform_schedule_end(&plan);
        while t < end {
            let cur = platform_schedule(&plan, t);
            // Angle advances by the mean rate; rate changes by the mean acceleration.
            assert!(
                (cur.0 - prev.0 - 0.5 * (cur.1 + prev.1) * dt).abs() < 1e-6,
                "t {t}"
            );
            assert!((cur.1 - prev.1).abs() < 0.01, "t {t}");
            prev = cur;
            t += dt;
        }
        assert_eq!(prev.1, 0.0);
    }
}
