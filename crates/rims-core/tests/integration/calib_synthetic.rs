//! Calibration against synthetic recordings with a known error model: the estimates must
//! fall within 3σ of the estimator (bias) and 1e-4 (scale, misalignment).

#![allow(clippy::needless_range_loop)] // matrix element checks read best with indices

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rims_core::calib::{
    calibrate, calibrate_accel, detect_static_intervals, gyro_bias_from_static,
    gyro_matrix_from_rotations, platform_gyro_fit, AccelMethod, AccelOptions, CalibError,
    CalibrationOptions, StaticDetector, STANDARD_GRAVITY,
};
use rims_core::sample::{ImuSample, PlatformSample};
use rims_core::setup::ErrorModel;
use rims_core::time::TimestampNs;

const RATE: f64 = 100.0;
const G: f64 = STANDARD_GRAVITY;

struct Gen {
    rng: ChaCha8Rng,
    accel: ErrorModel,
    gyro: ErrorModel,
    sa: Normal<f64>,
    sg: Normal<f64>,
    out: Vec<ImuSample>,
}

impl Gen {
    fn new(seed: u64) -> Self {
        let accel = ErrorModel::new(
            Matrix3::new(1.004, 0.0, 0.0, 0.002, 0.997, 0.0, -0.003, 0.001, 1.002),
            Vector3::new(0.12, -0.08, 0.2),
        )
        .unwrap();
        let gyro = ErrorModel::new(
            Matrix3::new(
                1.01, 0.004, -0.002, -0.003, 0.99, 0.005, 0.002, -0.001, 1.003,
            ),
            Vector3::new(0.01, -0.02, 0.005),
        )
        .unwrap();
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            accel,
            gyro,
            sa: Normal::new(0.0, 0.01).unwrap(),
            sg: Normal::new(0.0, 0.002).unwrap(),
            out: Vec::new(),
        }
    }

    fn push(&mut self, gyro_true: Vector3<f64>, accel_true: Vector3<f64>) {
        let t = TimestampNs(1_000_000_000 + (self.out.len() as f64 * 1e9 / RATE) as u64);
        let n = |d: &Normal<f64>, r: &mut ChaCha8Rng| {
            Vector3::new(d.sample(r), d.sample(r), d.sample(r))
        };
        let g = self.gyro.distort(&gyro_true) + n(&self.sg, &mut self.rng);
        let a = self.accel.distort(&accel_true) + n(&self.sa, &mut self.rng);
        self.out.push(ImuSample {
            t,
            gyro_body_rad_s: g,
            accel_body_m_s2: a,
        });
    }

    /// Rest in `nav_from_body` for `secs`.
    fn rest(&mut self, nav_from_body: &Rotation3<f64>, secs: f64) {
        let f = nav_from_body.inverse() * Vector3::new(0.0, 0.0, G);
        for _ in 0..(secs * RATE) as usize {
            self.push(Vector3::zeros(), f);
        }
    }

    /// Handling between poses: shaking with zero net rotation.
    fn shake(&mut self, secs: f64) {
        for k in 0..(secs * RATE) as usize {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            self.push(
                Vector3::new(0.5, -0.4, 0.3) * s,
                Vector3::new(3.0, 2.0, 12.0) * s,
            );
        }
    }

    /// Turn about the vertical by `angle` at `rate` while in `nav_from_body`.
    fn turn(&mut self, nav_from_body: &Rotation3<f64>, angle: f64, rate: f64) {
        let up_body = nav_from_body.inverse() * Vector3::z();
        let n = (angle.abs() / rate * RATE).round() as usize;
        let w = up_body * angle / (n as f64 / RATE);
        for _ in 0..n {
            self.push(w, up_body * G);
        }
    }
}

fn poses_axis_aligned() -> Vec<Rotation3<f64>> {
    use std::f64::consts::{FRAC_PI_2, PI};
    // nav_from_body for x up, x down, y up, y down, z up, z down.
    vec![
        Rotation3::from_euler_angles(0.0, -FRAC_PI_2, 0.0),
        Rotation3::from_euler_angles(0.0, FRAC_PI_2, 0.0),
        Rotation3::from_euler_angles(FRAC_PI_2, 0.0, 0.0),
        Rotation3::from_euler_angles(-FRAC_PI_2, 0.0, 0.0),
        Rotation3::identity(),
        Rotation3::from_euler_angles(PI, 0.0, 0.0),
    ]
}

fn poses_random(n: usize, seed: u64) -> Vec<Rotation3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let u = rand_distr::Uniform::new(-std::f64::consts::PI, std::f64::consts::PI).unwrap();
    (0..n)
        .map(|_| {
            Rotation3::from_euler_angles(u.sample(&mut rng), u.sample(&mut rng), u.sample(&mut rng))
        })
        .collect()
}

fn detector() -> StaticDetector {
    StaticDetector::default()
}

#[test]
fn six_position_recovers_full_model() {
    let mut g = Gen::new(1);
    for p in poses_axis_aligned() {
        g.rest(&p, 20.0);
        g.shake(2.0);
    }
    let det = detect_static_intervals(&g.out, &detector()).unwrap();
    assert_eq!(det.intervals.len(), 6, "{:?}", det.intervals);
    let cal = calibrate_accel(&det.intervals, &AccelOptions::default()).unwrap();
    assert_eq!(cal.method, AccelMethod::SixPosition);
    for i in 0..3 {
        let e = cal.bias_m_s2[i] - g.accel.bias[i];
        assert!(
            e.abs() < 3.0 * cal.bias_std_m_s2[i],
            "bias {i}: {e} vs σ {}",
            cal.bias_std_m_s2[i]
        );
        for j in 0..3 {
            let e = cal.matrix[i][j] - g.accel.matrix[(i, j)];
            assert!(e.abs() < 1e-4, "M[{i}][{j}] off by {e}");
            assert!(
                e.abs() <= 4.0 * cal.matrix_std[i][j],
                "M[{i}][{j}] off by {e}, σ {}",
                cal.matrix_std[i][j]
            );
        }
    }
    assert!(cal.rms_residual_m_s2 < 1e-3, "{}", cal.rms_residual_m_s2);
    // Gyro bias: within 3σ.
    let gb = gyro_bias_from_static(&det.intervals).unwrap();
    for i in 0..3 {
        let e = gb.bias_rad_s[i] - g.gyro.bias[i];
        assert!(
            e.abs() < 3.0 * gb.std_rad_s[i],
            "gyro bias {i}: {e} vs σ {}",
            gb.std_rad_s[i]
        );
    }
}

#[test]
fn magnitude_fit_recovers_model_up_to_frame() {
    let mut g = Gen::new(2);
    for p in poses_random(18, 7) {
        g.rest(&p, 15.0);
        g.shake(1.5);
    }
    let det = detect_static_intervals(&g.out, &detector()).unwrap();
    assert_eq!(det.intervals.len(), 18);
    let cal = calibrate_accel(&det.intervals, &AccelOptions::default()).unwrap();
    assert_eq!(cal.method, AccelMethod::Magnitude);
    assert!(cal.misalignment_estimated);
    for i in 0..3 {
        let e = cal.bias_m_s2[i] - g.accel.bias[i];
        assert!(
            e.abs() < 3.0 * cal.bias_std_m_s2[i],
            "bias {i}: {e} vs σ {}",
            cal.bias_std_m_s2[i]
        );
    }
    // The magnitude sees M only up to a rotation: the truth's matrix is lower triangular
    // here (its frame is the accelerometer's), so compare directly.
    for i in 0..3 {
        for j in 0..3 {
            let e = cal.matrix[i][j] - g.accel.matrix[(i, j)];
            assert!(e.abs() < 1e-4, "M[{i}][{j}] off by {e}");
            assert!(
                e.abs() <= 4.0 * cal.matrix_std[i][j],
                "M[{i}][{j}] off by {e}, σ {}",
                cal.matrix_std[i][j]
            );
        }
    }
    assert!(cal.reduced_chi2 < 3.0, "χ² {}", cal.reduced_chi2);
}

#[test]
fn refuses_planar_orientations() {
    let mut g = Gen::new(3);
    // Eight poses all turned about body x: gravity stays in the body yz plane.
    for k in 0..8 {
        let p = Rotation3::from_euler_angles(k as f64 * 0.785, 0.0, 0.0);
        g.rest(&p, 5.0);
        g.shake(1.0);
    }
    let det = detect_static_intervals(&g.out, &detector()).unwrap();
    let err = calibrate_accel(&det.intervals, &AccelOptions::default()).unwrap_err();
    assert!(matches!(err, CalibError::NotSpanning(_)), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("span 3D") && msg.contains("[1.00, 0.00, 0.00]") || msg.contains("[-1.00"),
        "{msg}"
    );
}

#[test]
fn refuses_too_few_orientations() {
    let mut g = Gen::new(4);
    for p in &poses_axis_aligned()[..4] {
        g.rest(p, 5.0);
        g.shake(1.0);
    }
    let det = detect_static_intervals(&g.out, &detector()).unwrap();
    let err = calibrate_accel(&det.intervals, &AccelOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            CalibError::TooFewOrientations {
                found: 4,
                needed: 6,
                ..
            }
        ),
        "{err}"
    );
    let six = AccelOptions {
        method: AccelMethod::SixPosition,
        ..AccelOptions::default()
    };
    let mut g = Gen::new(5);
    for p in poses_random(7, 3) {
        g.rest(&p, 5.0);
        g.shake(1.0);
    }
    let det = detect_static_intervals(&g.out, &detector()).unwrap();
    let err = calibrate_accel(&det.intervals, &six).unwrap_err();
    assert!(matches!(err, CalibError::NotAxisAligned(_)), "{err}");
}

#[test]
fn turns_about_three_axes_give_the_gyro_matrix() {
    let mut g = Gen::new(6);
    let poses = poses_axis_aligned();
    for p in &poses {
        g.rest(p, 10.0);
        g.shake(1.0);
    }
    // Ferraris: one turn with x, y and z up (−360° about x, +360° about y, −720° about z).
    for (p, ang) in [(&poses[0], -1.0), (&poses[2], 1.0), (&poses[4], -2.0)] {
        g.rest(p, 5.0);
        g.turn(p, ang * std::f64::consts::TAU, 3.0);
        g.rest(p, 5.0);
    }
    let rep = calibrate(&g.out, None, &CalibrationOptions::default()).unwrap();
    let used = rep
        .rotations
        .rotations
        .iter()
        .filter(|r| r.rejected.is_none())
        .count();
    assert_eq!(used, 3, "{:#?}", rep.rotations.rotations);
    let m = rep.rotations.matrix.expect("full gyro matrix");
    for i in 0..3 {
        for j in 0..3 {
            // Accel frame = truth frame here (axis-aligned), so compare directly.
            let e = m[i][j] - g.gyro.matrix[(i, j)];
            assert!(e.abs() < 5e-4, "G[{i}][{j}] off by {e}");
        }
    }
    assert!(rep.rotations.residuals_rad.iter().all(|r| r.abs() < 1e-3));
    let _ = gyro_matrix_from_rotations; // also exported on its own
}

#[test]
fn platform_steps_give_the_z_scale() {
    let mut g = Gen::new(8);
    let spr = 3200u32;
    let mut platforms = Vec::new();
    let mut steps = 0.0f64;
    let mut prev_rate = 0.0;
    // Still, then ±1, ±2 rad/s for 20 s each, platform samples at 50 Hz. The rate is
    // sampled at each IMU sample; the platform angle is its exact integral for a rate that
    // varies linearly between samples (what the trapezoid rule integrates).
    let schedule = [0.0, 1.0, -1.0, 2.0, -2.0, 0.0];
    for &rate in &schedule {
        for k in 0..(20.0 * RATE) as usize {
            if !g.out.is_empty() {
                steps += 0.5 * (prev_rate + rate) / RATE / std::f64::consts::TAU * spr as f64;
            }
            prev_rate = rate;
            let before = g.out.len();
            g.push(Vector3::new(0.0, 0.0, rate), Vector3::new(0.0, 0.0, G));
            let t = g.out[before].t;
            if k % 2 == 0 {
                platforms.push(PlatformSample {
                    t,
                    commanded_rate_rad_s: [rate, -rate],
                    steps: [steps.round() as i64, -(steps.round() as i64)],
                });
            }
        }
    }
    let fit = platform_gyro_fit(&g.out, &platforms, 0, spr, 2.0, None).unwrap();
    for i in 0..3 {
        let e = fit.z_column[i] - g.gyro.matrix[(i, 2)];
        assert!(
            e.abs() < 1e-4,
            "column z[{i}] off by {e} (σ {})",
            fit.z_column_std[i]
        );
        let e = fit.bias_rad_s[i] - g.gyro.bias[i];
        assert!(
            e.abs() < 3.0 * fit.bias_std_rad_s[i].max(1e-6),
            "bias {i} off by {e}"
        );
    }
    // One constant rate cannot separate scale from bias.
    let n = (20.0 * RATE) as usize;
    let err = platform_gyro_fit(&g.out[n..2 * n], &platforms, 0, spr, 2.0, None).unwrap_err();
    assert!(
        err.to_string().contains("two different platform rates"),
        "{err}"
    );
}

#[test]
fn detector_ignores_constant_rate_turning() {
    let mut g = Gen::new(9);
    g.rest(&Rotation3::identity(), 5.0);
    g.turn(&Rotation3::identity(), 20.0, 1.0);
    g.rest(&Rotation3::identity(), 5.0);
    let det = detect_static_intervals(&g.out, &detector()).unwrap();
    assert_eq!(det.intervals.len(), 2, "{:?}", det.intervals);
    let d = det.intervals[0].duration_s;
    assert!((3.5..=5.0).contains(&d), "{d}");
}
