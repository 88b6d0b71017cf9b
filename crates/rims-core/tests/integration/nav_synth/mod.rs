//! A small, exact synthetic rig for the navigation tests: ideal sensors (no lever arm),
//! platforms turning at ±ω_r from the start, the trolley at rest, then driving straight
//! along its x axis with raised-cosine speed ramps, then at rest again.

#![allow(dead_code)]

use nalgebra::Vector3;
use rims_core::sample::{ControlPointMark, EncoderSample, ImuSample, PlatformSample};
use rims_core::setup::{ControlPoint, CourseSetup, ImuSetup, PlatformsSetup, Setup, TrolleySetup};
use rims_core::time::TimestampNs;
use std::f64::consts::PI;

/// One input event.
#[derive(Clone, Copy, Debug)]
pub enum Ev {
    Imu(rims_core::sample::ImuId, ImuSample),
    Enc(EncoderSample),
    Plat(PlatformSample),
    Mark(ControlPointMark),
}

pub const T0_NS: u64 = 1_700_000_000_000_000_000;
pub const FS: f64 = 100.0;
pub const F_ROT: f64 = 1.0;
pub const SPR: u32 = 3200;
pub const CPM: f64 = 5000.0;

pub fn setup(with_course: bool, ramp_s: f64) -> Setup {
    Setup {
        trolley: TrolleySetup {
            encoder_counts_per_metre: CPM,
            platform_positions_m: [[0.0, 0.25], [0.0, -0.25]],
        },
        platforms: PlatformsSetup {
            steps_per_revolution: SPR,
        },
        imu1: ImuSetup::ideal([0.0; 3]),
        imu2: ImuSetup::ideal([0.0; 3]),
        course: with_course.then(|| CourseSetup {
            initial_heading_deg: 30.0,
            control_points: vec![
                ControlPoint {
                    id: 1,
                    x: 2.0,
                    y: 3.0,
                },
                ControlPoint {
                    id: 2,
                    x: 2.0 + distance(ramp_s) * 30f64.to_radians().cos(),
                    y: 3.0 + distance(ramp_s) * 30f64.to_radians().sin(),
                },
            ],
        }),
    }
}

/// Forward speed profile: rest 20 s; a raised-cosine ramp of `ramp_s` to 0.4 m/s, 4 s
/// cruise, a ramp down; rest again.
pub fn speed(t: f64, ramp_s: f64) -> f64 {
    let ramp = |u: f64| 0.2 * (1.0 - (PI * u / ramp_s).cos());
    let (a, b, c) = (20.0 + ramp_s, 24.0 + ramp_s, 24.0 + 2.0 * ramp_s);
    match t {
        t if t < 20.0 => 0.0,
        t if t < a => ramp(t - 20.0),
        t if t < b => 0.4,
        t if t < c => 0.4 - ramp(t - b),
        _ => 0.0,
    }
}

/// Derivative of [`speed`].
pub fn accel(t: f64, ramp_s: f64) -> f64 {
    let d = |u: f64| 0.2 * PI / ramp_s * (PI * u / ramp_s).sin();
    let (a, b, c) = (20.0 + ramp_s, 24.0 + ramp_s, 24.0 + 2.0 * ramp_s);
    match t {
        t if (20.0..a).contains(&t) => d(t - 20.0),
        t if (b..c).contains(&t) => -d(t - b),
        _ => 0.0,
    }
}

/// Total distance: two ramps of `0.2·ramp_s` each plus 4 s at 0.4 m/s.
pub fn distance(ramp_s: f64) -> f64 {
    0.4 * ramp_s + 1.6
}

fn travelled(t: f64, ramp_s: f64) -> f64 {
    let ramp_d = |u: f64| 0.2 * (u - ramp_s / PI * (PI * u / ramp_s).sin());
    let (a, b, c) = (20.0 + ramp_s, 24.0 + ramp_s, 24.0 + 2.0 * ramp_s);
    match t {
        t if t < 20.0 => 0.0,
        t if t < a => ramp_d(t - 20.0),
        t if t < b => 0.2 * ramp_s + 0.4 * (t - a),
        t if t < c => 0.2 * ramp_s + 1.6 + 0.4 * (t - b) - ramp_d(t - b),
        _ => distance(ramp_s),
    }
}

/// Events in arrival order for `duration_s`; `encoder`, `platforms`, `marks` switch streams.
pub fn events(
    duration_s: f64,
    ramp_s: f64,
    encoder: bool,
    platforms: bool,
    marks: bool,
) -> Vec<Ev> {
    let n = (duration_s * FS) as usize;
    let w = std::f64::consts::TAU * F_ROT;
    let mut out = Vec::with_capacity(4 * n + 2);
    for k in 0..n {
        let t = k as f64 / FS;
        let tn = TimestampNs(T0_NS + (k as u64) * 10_000_000);
        let a_t = accel(t, ramp_s);
        for (id, sign) in [
            (rims_core::sample::ImuId::Imu1, 1.0),
            (rims_core::sample::ImuId::Imu2, -1.0),
        ] {
            let th: f64 = sign * w * t;
            // body_from_trolley = Rz(−θ)
            let (s, c) = th.sin_cos();
            let fx = c * a_t;
            let fy = -s * a_t;
            out.push(Ev::Imu(
                id,
                ImuSample {
                    t: tn,
                    gyro_body_rad_s: Vector3::new(0.0, 0.0, sign * w),
                    accel_body_m_s2: Vector3::new(fx, fy, 9.81),
                },
            ));
        }
        if platforms {
            let st = (w * t / std::f64::consts::TAU * SPR as f64).round() as i64;
            out.push(Ev::Plat(PlatformSample {
                t: tn,
                commanded_rate_rad_s: [w, -w],
                steps: [st, -st],
            }));
        }
        if encoder {
            out.push(Ev::Enc(EncoderSample {
                t: tn,
                count: (travelled(t, ramp_s) * CPM).round() as i64,
            }));
        }
        if marks && (k == (15.0 * FS) as usize || k == (45.0 * FS) as usize) {
            out.push(Ev::Mark(ControlPointMark {
                t: tn,
                id: if k < 3000 { 1 } else { 2 },
            }));
        }
    }
    out
}
