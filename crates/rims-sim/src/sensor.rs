//! Sensor error model of one IMU: the true static part (SPSE: bias, scale, misalignment), the
//! calibration the setup claims (true + residual), and the dynamic part (bias random walk,
//! warm-up drift, scale-factor random walk, the rotation-correlated z-gyro error), white noise
//! by density, quantisation and saturation.
//!
//! ```text
//! raw = M_true · truth + diag(δs(t)) · truth + b_true + b_rw(t) + b_warm · (1 − e^(−t/τ))
//!       + [0, 0, k_i (1 − e^(−t/τ_g)) θ̇_i]  (gyro only)  + n,     n ~ N(0, (density·√rate)²)
//! then rounded to the LSB and clipped to ±full scale.
//! ```
//!
//! `M_true = I + diag(scale) + misalignment` and `b_true` are drawn once per seed (or given in
//! the scenario); the setup gets `M_true + residual`, `b_true + residual` with residuals of
//! the configured magnitude and random sign per element. Reusable by the calibration
//! scenarios: build an [`ImuErrorModel`] and call [`ImuErrorModel::measure`] with any
//! [`BodyTruth`].

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rims_core::setup::{matrix_from_rows, rows_from_matrix, ErrorModel, ImuSetup};

use crate::kinematics::BodyTruth;
use crate::scenario::{ErrorsScenario, ImuScenario};
use crate::SimError;

/// Standard gravity used to convert mg and µg, m/s².
pub const G0_M_S2: f64 = 9.806_65;

/// Dynamic error parameters of one sensor triad, SI units of the sensor (rad/s or m/s²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriadDynamics {
    /// White noise density, unit/√Hz.
    pub noise_density: f64,
    /// Bias random walk, unit/√s.
    pub bias_random_walk: f64,
    /// Warm-up bias amplitude per axis (signed), unit.
    pub warmup_bias: Vector3<f64>,
    /// Warm-up time constant, s.
    pub warmup_time_constant_s: f64,
    /// Scale-factor random walk, 1/√s.
    pub scale_random_walk_sqrt_s: f64,
    /// Quantisation step, unit (0: none).
    pub lsb: f64,
    /// Saturation, unit.
    pub full_scale: f64,
}

/// One triad (gyro or accelerometer): true static model, calibrated model, dynamic state.
#[derive(Clone, Debug, PartialEq)]
pub struct TriadModel {
    /// The true static error model (`raw = matrix · true + bias`).
    pub true_model: ErrorModel,
    /// What the calibration says (written to the setup).
    pub calibrated_model: ErrorModel,
    /// Dynamic parameters.
    pub dynamics: TriadDynamics,
    noise_sigma: f64,
    bias_step_sigma: f64,
    scale_step_sigma: f64,
    bias_rw: Vector3<f64>,
    scale_rw: Vector3<f64>,
}

impl TriadModel {
    /// A triad sampled every `1 / rate_hz` seconds.
    pub fn new(
        true_model: ErrorModel,
        calibrated_model: ErrorModel,
        dynamics: TriadDynamics,
        rate_hz: f64,
    ) -> Self {
        let dt = 1.0 / rate_hz;
        Self {
            true_model,
            calibrated_model,
            dynamics,
            noise_sigma: dynamics.noise_density * rate_hz.sqrt(),
            bias_step_sigma: dynamics.bias_random_walk * dt.sqrt(),
            scale_step_sigma: dynamics.scale_random_walk_sqrt_s * dt.sqrt(),
            bias_rw: Vector3::zeros(),
            scale_rw: Vector3::zeros(),
        }
    }

    /// Current random-walk bias, unit.
    pub fn bias_random_walk(&self) -> Vector3<f64> {
        self.bias_rw
    }

    /// Current scale-factor random walk (added to the diagonal).
    pub fn scale_random_walk(&self) -> Vector3<f64> {
        self.scale_rw
    }

    /// One raw reading of `truth` at `t_s` (seconds since the start) with an additional
    /// error `extra`; then the random walks advance by one sample.
    #[inline]
    pub fn measure(
        &mut self,
        t_s: f64,
        truth: &Vector3<f64>,
        extra: &Vector3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> Vector3<f64> {
        let d = &self.dynamics;
        let warm = if d.warmup_bias == Vector3::zeros() {
            Vector3::zeros()
        } else {
            d.warmup_bias * (1.0 - (-t_s / d.warmup_time_constant_s).exp())
        };
        let mut raw = self.true_model.distort(truth)
            + self.scale_rw.component_mul(truth)
            + self.bias_rw
            + warm
            + extra;
        if self.noise_sigma > 0.0 {
            raw += self.noise_sigma * normal3(rng);
        }
        if d.lsb > 0.0 {
            raw = raw.map(|v| (v / d.lsb).round() * d.lsb);
        }
        raw = raw.map(|v| v.clamp(-d.full_scale, d.full_scale));
        if self.bias_step_sigma > 0.0 {
            self.bias_rw += self.bias_step_sigma * normal3(rng);
        }
        if self.scale_step_sigma > 0.0 {
            self.scale_rw += self.scale_step_sigma * normal3(rng);
        }
        raw
    }
}

#[inline]
fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// The whole error model of one IMU.
#[derive(Clone, Debug, PartialEq)]
pub struct ImuErrorModel {
    /// Gyroscopes (rad/s).
    pub gyro: TriadModel,
    /// Accelerometers (m/s²).
    pub accel: TriadModel,
    /// Rotation-correlated z-gyro scale `k_i` on this platform's rate (after warm-up).
    pub rotation_scale_z: f64,
    /// Its warm-up time constant, s.
    pub rotation_warmup_s: f64,
    rng: ChaCha8Rng,
}

impl ImuErrorModel {
    /// Assemble from its parts; `rng` drives noise and random walks.
    pub fn new(
        gyro: TriadModel,
        accel: TriadModel,
        rotation_scale_z: f64,
        rotation_warmup_s: f64,
        rng: ChaCha8Rng,
    ) -> Self {
        Self {
            gyro,
            accel,
            rotation_scale_z,
            rotation_warmup_s,
            rng,
        }
    }

    /// Draw the model of IMU `index` (0 or 1) from a scenario's error statistics, for
    /// samples at `rate_hz`. Deterministic in `seed`; the two IMUs use separate streams.
    /// `ideal`: exact calibration and no dynamic errors (noise and quantisation stay).
    ///
    /// Fails with [`SimError::Invalid`], naming the scenario keys, when a drawn matrix (the
    /// true one, or the calibrated one: the truth plus the residual) is singular or nearly so,
    /// as scale errors near 1 can make it.
    pub fn from_scenario(
        errors: &ErrorsScenario,
        imu: &ImuScenario,
        index: usize,
        ideal: bool,
        rate_hz: f64,
        seed: u64,
    ) -> Result<Self, SimError> {
        let mut draw = ChaCha8Rng::seed_from_u64(seed);
        draw.set_stream(10 + index as u64);
        let mut dynamic = ChaCha8Rng::seed_from_u64(seed);
        dynamic.set_stream(20 + index as u64);
        let deg = 1f64.to_radians();
        let mg = 1e-3 * G0_M_S2;
        let ug = 1e-6 * G0_M_S2;
        let g = &errors.gyro;
        let a = &errors.accel;
        let live = if ideal { 0.0 } else { 1.0 };

        let imu_name = format!("imu{}", index + 1);
        let singular = |what: &str, keys: &str, reason: String| {
            SimError::Invalid {
            key: keys.to_string(),
            reason: format!("{imu_name}'s {what} is not usable ({reason}); these errors must be small against 1"),
        }
        };
        let gyro_true = draw_static(
            &mut draw,
            g.bias_sigma_deg_s * deg,
            g.scale_sigma,
            g.misalignment_sigma_rad,
            imu.gyro_bias_deg_s.map(|b| Vector3::from(b) * deg),
            imu.gyro_matrix.map(|m| matrix_from_rows(&m)),
        )
        .map_err(|r| {
            singular(
                "drawn gyro matrix",
                "errors.gyro.scale_sigma, errors.gyro.misalignment_sigma_rad",
                r,
            )
        })?;
        let accel_true = draw_static(
            &mut draw,
            a.bias_sigma_mg * mg,
            a.scale_sigma,
            a.misalignment_sigma_rad,
            imu.accel_bias_mg.map(|b| Vector3::from(b) * mg),
            imu.accel_matrix.map(|m| matrix_from_rows(&m)),
        )
        .map_err(|r| {
            singular(
                "drawn accel matrix",
                "errors.accel.scale_sigma, errors.accel.misalignment_sigma_rad",
                r,
            )
        })?;
        let gyro_cal = add_residual(
            &mut draw,
            &gyro_true,
            live * g.residual_bias_deg_s * deg,
            live * g.residual_scale,
            live * g.residual_misalignment_rad,
        )
        .map_err(|r| {
            singular(
                "calibrated gyro matrix (truth plus residual)",
                "errors.gyro.residual_scale, errors.gyro.residual_misalignment_rad",
                r,
            )
        })?;
        let accel_cal = add_residual(
            &mut draw,
            &accel_true,
            live * a.residual_bias_mg * mg,
            live * a.residual_scale,
            live * a.residual_misalignment_rad,
        )
        .map_err(|r| {
            singular(
                "calibrated accel matrix (truth plus residual)",
                "errors.accel.residual_scale, errors.accel.residual_misalignment_rad",
                r,
            )
        })?;
        let gyro_warm = live * g.warmup_bias_deg_s * deg * random_signs(&mut draw);
        let accel_warm = live * a.warmup_bias_mg * mg * random_signs(&mut draw);
        let gyro = TriadModel::new(
            gyro_true,
            gyro_cal,
            TriadDynamics {
                noise_density: g.noise_density_deg_s_sqrt_hz * deg,
                bias_random_walk: live * g.bias_random_walk_deg_s_sqrt_s * deg,
                warmup_bias: gyro_warm,
                warmup_time_constant_s: g.warmup_time_constant_s,
                scale_random_walk_sqrt_s: live * g.scale_random_walk_sqrt_s,
                lsb: g.lsb_deg_s * deg,
                full_scale: g.full_scale_deg_s * deg,
            },
            rate_hz,
        );
        let accel = TriadModel::new(
            accel_true,
            accel_cal,
            TriadDynamics {
                noise_density: a.noise_density_ug_sqrt_hz * ug,
                bias_random_walk: live * a.bias_random_walk_ug_sqrt_s * ug,
                warmup_bias: accel_warm,
                warmup_time_constant_s: a.warmup_time_constant_s,
                scale_random_walk_sqrt_s: live * a.scale_random_walk_sqrt_s,
                lsb: a.lsb_mg * mg,
                full_scale: a.full_scale_g * G0_M_S2,
            },
            rate_hz,
        );
        let half = if index == 0 { 0.5 } else { -0.5 };
        let k = live * g.rotation_scale_z * (1.0 + half * g.rotation_scale_mismatch);
        Ok(Self::new(gyro, accel, k, g.warmup_time_constant_s, dynamic))
    }

    /// Raw `(gyro rad/s, accel m/s²)` body-frame readings at `t_s` (seconds since the start)
    /// of a sensor that truly experiences `truth` on a platform turning at
    /// `platform_rate_rad_s`.
    #[inline]
    pub fn measure(
        &mut self,
        t_s: f64,
        truth: &BodyTruth,
        platform_rate_rad_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let rot = if self.rotation_scale_z == 0.0 {
            0.0
        } else {
            self.rotation_scale_z
                * (1.0 - (-t_s / self.rotation_warmup_s).exp())
                * platform_rate_rad_s
        };
        let gyro = self.gyro.measure(
            t_s,
            &truth.gyro_body_rad_s,
            &Vector3::new(0.0, 0.0, rot),
            &mut self.rng,
        );
        let accel = self.accel.measure(
            t_s,
            &truth.accel_body_m_s2,
            &Vector3::zeros(),
            &mut self.rng,
        );
        (gyro, accel)
    }

    /// The setup entry for this IMU: lever arm, calibrated models, noise densities.
    pub fn imu_setup(&self, lever_arm_m: [f64; 3]) -> ImuSetup {
        let g = &self.gyro.calibrated_model;
        let a = &self.accel.calibrated_model;
        ImuSetup {
            lever_arm_m,
            gyro_bias_rad_s: g.bias.into(),
            gyro_matrix: rows_from_matrix(&g.matrix),
            accel_bias_m_s2: a.bias.into(),
            accel_matrix: rows_from_matrix(&a.matrix),
            gyro_noise_density_rad_s_sqrt_hz: Some(self.gyro.dynamics.noise_density),
            accel_noise_density_m_s2_sqrt_hz: Some(self.accel.dynamics.noise_density),
            gyro_bias_instability_rad_s: None,
            accel_bias_instability_m_s2: None,
        }
    }
}

fn draw_static(
    rng: &mut ChaCha8Rng,
    bias_sigma: f64,
    scale_sigma: f64,
    misalignment_sigma: f64,
    bias: Option<Vector3<f64>>,
    matrix: Option<Matrix3<f64>>,
) -> Result<ErrorModel, String> {
    // Always draw, so explicit values for one part do not shift the other draws.
    let b = bias_sigma * normal3(rng);
    let mut m = Matrix3::identity();
    for i in 0..3 {
        for j in 0..3 {
            let n: f64 = rng.sample(StandardNormal);
            m[(i, j)] += if i == j {
                scale_sigma
            } else {
                misalignment_sigma
            } * n;
        }
    }
    ErrorModel::new(matrix.unwrap_or(m), bias.unwrap_or(b))
}

fn add_residual(
    rng: &mut ChaCha8Rng,
    truth: &ErrorModel,
    bias: f64,
    scale: f64,
    misalignment: f64,
) -> Result<ErrorModel, String> {
    let b = truth.bias + bias * random_signs(rng);
    let mut m = truth.matrix;
    for i in 0..3 {
        for j in 0..3 {
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            m[(i, j)] += sign * if i == j { scale } else { misalignment };
        }
    }
    ErrorModel::new(m, b)
}

fn random_signs(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::from_fn(|_, _| if rng.random::<bool>() { 1.0 } else { -1.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> BodyTruth {
        BodyTruth {
            gyro_body_rad_s: Vector3::new(0.0, 0.0, 6.0),
            accel_body_m_s2: Vector3::new(0.0, 0.0, 9.81),
        }
    }

    /// A scale residual of 1 (which `Scenario::validate` refuses) cancels a diagonal of the
    /// calibrated matrix in some draws: those fail with the keys to change, never panic.
    #[test]
    fn singular_draws_are_errors_naming_their_keys() {
        let mut e = ErrorsScenario::default();
        e.gyro.residual_scale = 1.0;
        let mut failed = 0;
        for seed in 0..16 {
            for index in [0, 1] {
                let r = ImuErrorModel::from_scenario(
                    &e,
                    &ImuScenario::default(),
                    index,
                    false,
                    100.0,
                    seed,
                );
                if let Err(err) = r {
                    failed += 1;
                    let text = err.to_string();
                    assert!(text.contains("errors.gyro.residual_scale"), "{text}");
                    assert!(text.contains("singular"), "{text}");
                }
            }
        }
        assert!(
            failed > 0,
            "no singular draw in 32: the test no longer reaches the error path"
        );
        // ideal: no residual, every draw is usable.
        for seed in 0..16 {
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 0, true, 100.0, seed)
                .unwrap();
        }
    }

    #[test]
    fn residual_has_the_configured_magnitude() {
        let e = ErrorsScenario::default();
        let m =
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 0, false, 100.0, 7).unwrap();
        let db = m.gyro.calibrated_model.bias - m.gyro.true_model.bias;
        for v in db.iter() {
            assert!((v.abs() - 0.05f64.to_radians()).abs() < 1e-15);
        }
        let da = m.accel.calibrated_model.bias - m.accel.true_model.bias;
        for v in da.iter() {
            assert!((v.abs() - 5e-3 * G0_M_S2).abs() < 1e-15);
        }
        let dm = m.gyro.calibrated_model.matrix - m.gyro.true_model.matrix;
        assert!((dm[(2, 2)].abs() - 1e-4).abs() < 1e-15);
    }

    #[test]
    fn ideal_is_exact_calibration_and_noise_only() {
        let e = ErrorsScenario::default();
        let mut m =
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 1, true, 100.0, 7).unwrap();
        assert_eq!(m.gyro.calibrated_model, m.gyro.true_model);
        assert_eq!(m.rotation_scale_z, 0.0);
        // mean of the corrected reading over many samples is the truth within noise/√n
        let n = 20_000;
        let mut sum = Vector3::zeros();
        for k in 0..n {
            let (g, _) = m.measure(k as f64 * 0.01, &truth(), 6.0);
            sum += m.gyro.calibrated_model.correct(&g);
        }
        let mean = sum / n as f64;
        let sigma = 0.005f64.to_radians() * 10.0 / (n as f64).sqrt();
        assert!(
            (mean - truth().gyro_body_rad_s).abs().max() < 5.0 * sigma,
            "{mean}"
        );
        assert_eq!(m.gyro.bias_random_walk(), Vector3::zeros());
    }

    #[test]
    fn rotation_error_has_opposite_sign_on_the_two_platforms() {
        let e = ErrorsScenario::default();
        let a =
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 0, false, 100.0, 3).unwrap();
        let b =
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 1, false, 100.0, 3).unwrap();
        // e_z,i = k_i θ̇_i with θ̇_2 = −θ̇_1: opposite signs, equal up to the mismatch
        let (e1, e2) = (a.rotation_scale_z * 6.0, b.rotation_scale_z * -6.0);
        assert!(e1 > 0.0 && e2 < 0.0);
        assert!(((e1 + e2) / (0.5 * (e1 - e2)) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn noise_sigma_follows_the_density() {
        let mut e = ErrorsScenario::default();
        e.gyro.lsb_deg_s = 0.0;
        let mut m =
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 0, true, 400.0, 11).unwrap();
        let n = 40_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for k in 0..n {
            let (g, _) = m.measure(k as f64 / 400.0, &truth(), 0.0);
            let x = g.x;
            s += x;
            s2 += x * x;
        }
        let var = s2 / n as f64 - (s / n as f64).powi(2);
        let expect = 0.005f64.to_radians() * 20.0;
        assert!(
            (var.sqrt() / expect - 1.0).abs() < 0.02,
            "{}",
            var.sqrt() / expect
        );
    }

    #[test]
    fn quantisation_and_saturation() {
        let mut e = ErrorsScenario::default();
        e.gyro.noise_density_deg_s_sqrt_hz = 0.0;
        let mut m =
            ImuErrorModel::from_scenario(&e, &ImuScenario::default(), 0, true, 100.0, 1).unwrap();
        let big = BodyTruth {
            gyro_body_rad_s: Vector3::new(0.1, 0.0, 20.0),
            accel_body_m_s2: Vector3::zeros(),
        };
        let (g, _) = m.measure(0.0, &big, 0.0);
        assert_eq!(g.z, 1000f64.to_radians());
        let lsb = (1.0f64 / 32.8).to_radians();
        assert!(((g.x / lsb) - (g.x / lsb).round()).abs() < 1e-9);
    }
}
