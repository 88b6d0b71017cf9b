//! The scenario: every parameter of a simulated run, as TOML.
//!
//! [`Scenario::default`] is the paper's experiment with a realistic low-cost MEMS IMU
//! (BMI088 / ICM-42688 class). Every field has a default, so a scenario file only needs the
//! keys it changes; unknown keys are an error that names the key (a typo must not silently
//! fall back to a default). Units are in the key names. The full default file, with a comment
//! on every key, is `scenarios/paper.toml`; `docs/simulator.md` describes the model.

use serde::{Deserialize, Serialize};

use crate::SimError;

/// 2026-01-01T00:00:00Z, the default start of the simulated clock (seconds since the epoch).
pub const DEFAULT_START_EPOCH_S: u64 = 1_767_225_600;

/// A whole simulated run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Short name, informational.
    pub name: String,
    /// Ideal switch: exact calibration (setup = true model), no dynamic errors, no tilt, no
    /// mounting yaw, no encoder scale error; white noise and quantisation only.
    pub ideal: bool,
    /// Run length, s from the start of the clock. `None`: one lap (or one pass of an open
    /// course) after the initial static period, ending when the last stop ends.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Default seed when the caller does not give one.
    pub seed: u64,
    /// Standard gravity at the site, m/s² (points down, so a level sensor reads `+g` on z).
    pub gravity_m_s2: f64,
    /// Clocks and output rates.
    pub sampling: SamplingScenario,
    /// The path the trolley follows.
    pub course: CourseScenario,
    /// Trolley geometry and attitude.
    pub trolley: TrolleyScenario,
    /// The wheel encoder.
    pub encoder: EncoderScenario,
    /// The stepper platforms.
    pub platforms: PlatformsScenario,
    /// Earth rotation (seen by the gyros only).
    pub earth: EarthScenario,
    /// IMU1 (turning at `+ω_r`).
    pub imu1: ImuScenario,
    /// IMU2 (turning at `−ω_r`).
    pub imu2: ImuScenario,
    /// Error statistics shared by both IMUs (each IMU draws its own values).
    pub errors: ErrorsScenario,
}

/// Clocks and output rates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingScenario {
    /// Start of the common clock, whole seconds since the UNIX epoch.
    pub start_epoch_s: u64,
    /// IMU sample rate (both IMUs), Hz.
    pub imu_rate_hz: f64,
    /// IMU2 samples this much later than IMU1, s (timestamps carry it; it is not an error).
    pub imu2_time_offset_s: f64,
    /// Encoder sample rate, Hz.
    pub encoder_rate_hz: f64,
    /// `/platforms` report rate, Hz.
    pub platforms_rate_hz: f64,
    /// Ground-truth output rate, Hz.
    pub truth_rate_hz: f64,
}

/// The kind of course.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CourseKind {
    /// Rounded rectangle `length_m × width_m` with `corner_radius_m` arcs, counter-clockwise,
    /// starting at the end of the arc of the corner at `origin_m` heading east.
    Rectangle,
    /// Polyline through `waypoints_m`, corners rounded with `corner_radius_m`; closed (laps)
    /// or open (one pass, then standing still at the end).
    Waypoints,
    /// The trolley stands still at `origin_m` for the whole run (bench and calibration runs).
    Static,
}

/// The path the trolley follows and how it is driven.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CourseScenario {
    /// `rectangle`, `waypoints` or `static`.
    pub kind: CourseKind,
    /// Rectangle: outer length along east, m.
    pub length_m: f64,
    /// Rectangle: outer width along north, m.
    pub width_m: f64,
    /// Radius of the arcs joining the straights, m.
    pub corner_radius_m: f64,
    /// Rectangle: its south-west corner; static: where the trolley stands (east, north), m.
    pub origin_m: [f64; 2],
    /// Waypoints: corner points (east, north), m.
    pub waypoints_m: Vec<[f64; 2]>,
    /// Waypoints: closed polygon (drives laps) or open polyline (one pass).
    pub closed: bool,
    /// Static course: trolley heading, degrees counter-clockwise from east.
    pub static_heading_deg: f64,
    /// Initial static period, s (the platforms spin up during it).
    pub initial_static_s: f64,
    /// Stop at every control point, s.
    pub stop_s: f64,
    /// The operator marks the control point this long after the stop begins, s.
    pub mark_offset_s: f64,
    /// Maximum speed, m/s.
    pub max_speed_m_s: f64,
    /// Duration of each acceleration (and deceleration) phase, s. Speed follows a raised
    /// cosine, so acceleration is continuous and peaks at `π·v/(2·accel_time_s)`.
    pub accel_time_s: f64,
}

/// Trolley geometry and attitude.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrolleyScenario {
    /// Platform axes in the trolley frame (x forward, y left), m: `[IMU1, IMU2]`.
    pub platform_positions_m: [[f64; 2]; 2],
    /// Constant roll of the trolley frame against local level (about trolley x), degrees.
    pub tilt_roll_deg: f64,
    /// Constant pitch of the trolley frame against local level (about trolley y), degrees.
    pub tilt_pitch_deg: f64,
}

/// The wheel encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderScenario {
    /// Nominal ticks per metre (written to the setup).
    pub counts_per_metre: f64,
    /// True ticks per metre = nominal · (1 + scale_error).
    pub scale_error: f64,
    /// Lateral position of the wheel in the trolley frame (y, left positive), m. A wheel off
    /// the centre line runs a different distance on arcs.
    pub wheel_y_m: f64,
}

/// One scheduled change of the platform rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateChange {
    /// When the ramp starts, s from the start of the clock.
    pub t_s: f64,
    /// New rotation frequency, Hz.
    pub f_rot_hz: f64,
    /// Ramp duration (raised cosine), s.
    pub ramp_s: f64,
}

/// The stepper platforms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlatformsScenario {
    /// Microsteps per platform revolution.
    pub steps_per_revolution: u32,
    /// Steady rotation frequency after spin-up, Hz (IMU1 turns at `+2π·f`, IMU2 at `−2π·f`).
    pub f_rot_hz: f64,
    /// Spin-up starts at this time, s.
    pub spinup_start_s: f64,
    /// Spin-up duration (raised cosine from rest), s.
    pub spinup_s: f64,
    /// Scheduled rate changes, in time order.
    pub rate_changes: Vec<RateChange>,
    /// External control (hardware emulator): the schedule is ignored, the platforms start at
    /// rest and follow [`crate::Simulator::set_platform_rate_command`].
    pub external_control: bool,
    /// External control: ramps to a new command with this peak angular acceleration, rad/s².
    pub max_accel_rad_s2: f64,
}

/// Earth rotation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EarthScenario {
    /// Add the earth rate to the gyros.
    pub enabled: bool,
    /// Site latitude, degrees.
    pub latitude_deg: f64,
}

/// Per-IMU geometry and optional explicit true static errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuScenario {
    /// Sensor origin from the platform axis, body frame, m (written to the setup).
    pub lever_arm_m: [f64; 3],
    /// Unknown mounting yaw: true body x is this far counter-clockwise from where the step
    /// count says, degrees (not written to the setup).
    pub mounting_yaw_deg: f64,
    /// True gyro bias, deg/s; drawn from `errors.gyro` when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gyro_bias_deg_s: Option<[f64; 3]>,
    /// True gyro matrix (rows, `raw = matrix · true + bias`); drawn when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gyro_matrix: Option<[[f64; 3]; 3]>,
    /// True accelerometer bias, mg; drawn when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel_bias_mg: Option<[f64; 3]>,
    /// True accelerometer matrix (rows); drawn when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel_matrix: Option<[[f64; 3]; 3]>,
}

/// Error statistics of both sensor triads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ErrorsScenario {
    /// Gyroscopes.
    pub gyro: GyroErrors,
    /// Accelerometers.
    pub accel: AccelErrors,
}

/// Gyroscope error statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GyroErrors {
    /// Standard deviation of the true static bias per axis, deg/s.
    pub bias_sigma_deg_s: f64,
    /// Standard deviation of the true scale error (diagonal), dimensionless.
    pub scale_sigma: f64,
    /// Standard deviation of the true misalignment (off-diagonal), rad.
    pub misalignment_sigma_rad: f64,
    /// Calibration residual of the bias (setup − true), magnitude per axis, random sign, deg/s.
    pub residual_bias_deg_s: f64,
    /// Calibration residual of the scale factors, magnitude, random sign.
    pub residual_scale: f64,
    /// Calibration residual of the misalignments, magnitude, random sign, rad.
    pub residual_misalignment_rad: f64,
    /// White noise density (angle random walk), deg/s/√Hz: σ per sample = density · √rate.
    pub noise_density_deg_s_sqrt_hz: f64,
    /// Bias random walk, deg/s/√s.
    pub bias_random_walk_deg_s_sqrt_s: f64,
    /// Warm-up drift of the bias: magnitude per axis (random sign) reached as `1 − e^(−t/τ)`,
    /// deg/s.
    pub warmup_bias_deg_s: f64,
    /// Warm-up time constant τ, s.
    pub warmup_time_constant_s: f64,
    /// Scale-factor random walk, 1/√s.
    pub scale_random_walk_sqrt_s: f64,
    /// Rotation-correlated z error: scale `k` on the platform rate (`e_z,i = k_i(t) · θ̇_i`, so
    /// opposite in sign on the two platforms), reached with the warm-up `1 − e^(−t/τ)`.
    pub rotation_scale_z: f64,
    /// Relative mismatch of `k` between the platforms: `k_1,2 = k · (1 ± mismatch/2)`.
    pub rotation_scale_mismatch: f64,
    /// Quantisation step (LSB), deg/s; 0 disables.
    pub lsb_deg_s: f64,
    /// Full scale (saturation), deg/s.
    pub full_scale_deg_s: f64,
}

/// Accelerometer error statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccelErrors {
    /// Standard deviation of the true static bias per axis, mg.
    pub bias_sigma_mg: f64,
    /// Standard deviation of the true scale error (diagonal).
    pub scale_sigma: f64,
    /// Standard deviation of the true misalignment (off-diagonal), rad.
    pub misalignment_sigma_rad: f64,
    /// Calibration residual of the bias, magnitude per axis, random sign, mg.
    pub residual_bias_mg: f64,
    /// Calibration residual of the scale factors, magnitude, random sign.
    pub residual_scale: f64,
    /// Calibration residual of the misalignments, magnitude, random sign, rad.
    pub residual_misalignment_rad: f64,
    /// White noise density (velocity random walk), µg/√Hz.
    pub noise_density_ug_sqrt_hz: f64,
    /// Bias random walk, µg/√s.
    pub bias_random_walk_ug_sqrt_s: f64,
    /// Warm-up drift of the bias, magnitude per axis (random sign), mg.
    pub warmup_bias_mg: f64,
    /// Warm-up time constant τ, s.
    pub warmup_time_constant_s: f64,
    /// Scale-factor random walk, 1/√s.
    pub scale_random_walk_sqrt_s: f64,
    /// Quantisation step (LSB), mg; 0 disables.
    pub lsb_mg: f64,
    /// Full scale (saturation), g.
    pub full_scale_g: f64,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "paper".into(),
            ideal: false,
            duration_s: None,
            seed: 1,
            gravity_m_s2: 9.81,
            sampling: SamplingScenario::default(),
            course: CourseScenario::default(),
            trolley: TrolleyScenario::default(),
            encoder: EncoderScenario::default(),
            platforms: PlatformsScenario::default(),
            earth: EarthScenario::default(),
            imu1: ImuScenario {
                lever_arm_m: [0.011, 0.004, 0.0],
                mounting_yaw_deg: 0.05,
                ..ImuScenario::default()
            },
            imu2: ImuScenario {
                lever_arm_m: [-0.011, 0.004, 0.0],
                mounting_yaw_deg: -0.05,
                ..ImuScenario::default()
            },
            errors: ErrorsScenario::default(),
        }
    }
}

impl Default for SamplingScenario {
    fn default() -> Self {
        Self {
            start_epoch_s: DEFAULT_START_EPOCH_S,
            imu_rate_hz: 100.0,
            imu2_time_offset_s: 0.0025,
            encoder_rate_hz: 100.0,
            platforms_rate_hz: 100.0,
            truth_rate_hz: 100.0,
        }
    }
}

impl Default for CourseScenario {
    fn default() -> Self {
        Self {
            kind: CourseKind::Rectangle,
            length_m: 12.0,
            width_m: 6.0,
            corner_radius_m: 1.0,
            origin_m: [0.0, 0.0],
            waypoints_m: Vec::new(),
            closed: true,
            static_heading_deg: 0.0,
            initial_static_s: 40.0,
            stop_s: 4.0,
            mark_offset_s: 2.0,
            max_speed_m_s: 0.4,
            accel_time_s: 2.0,
        }
    }
}

impl Default for TrolleyScenario {
    fn default() -> Self {
        Self {
            platform_positions_m: [[0.0, 0.25], [0.0, -0.25]],
            tilt_roll_deg: 0.03,
            tilt_pitch_deg: 0.0,
        }
    }
}

impl Default for EncoderScenario {
    fn default() -> Self {
        Self {
            counts_per_metre: 6366.2,
            scale_error: 0.002,
            wheel_y_m: 0.0,
        }
    }
}

impl Default for PlatformsScenario {
    fn default() -> Self {
        Self {
            steps_per_revolution: 3200,
            f_rot_hz: 1.0,
            spinup_start_s: 5.0,
            spinup_s: 5.0,
            rate_changes: Vec::new(),
            external_control: false,
            max_accel_rad_s2: 4.0 * std::f64::consts::PI,
        }
    }
}

impl Default for EarthScenario {
    fn default() -> Self {
        Self {
            enabled: false,
            latitude_deg: 48.15,
        }
    }
}

impl Default for ImuScenario {
    fn default() -> Self {
        Self {
            lever_arm_m: [0.0; 3],
            mounting_yaw_deg: 0.0,
            gyro_bias_deg_s: None,
            gyro_matrix: None,
            accel_bias_mg: None,
            accel_matrix: None,
        }
    }
}

impl Default for GyroErrors {
    fn default() -> Self {
        Self {
            bias_sigma_deg_s: 0.3,
            scale_sigma: 3e-3,
            misalignment_sigma_rad: 1e-3,
            residual_bias_deg_s: 0.05,
            residual_scale: 1e-4,
            residual_misalignment_rad: 1e-4,
            noise_density_deg_s_sqrt_hz: 0.005,
            bias_random_walk_deg_s_sqrt_s: 2e-4,
            warmup_bias_deg_s: 0.02,
            warmup_time_constant_s: 300.0,
            scale_random_walk_sqrt_s: 2e-7,
            rotation_scale_z: 6e-5,
            rotation_scale_mismatch: 0.05,
            lsb_deg_s: 1.0 / 32.8,
            full_scale_deg_s: 1000.0,
        }
    }
}

impl Default for AccelErrors {
    fn default() -> Self {
        Self {
            bias_sigma_mg: 10.0,
            scale_sigma: 3e-3,
            misalignment_sigma_rad: 1e-3,
            residual_bias_mg: 5.0,
            residual_scale: 1e-4,
            residual_misalignment_rad: 1e-4,
            noise_density_ug_sqrt_hz: 100.0,
            bias_random_walk_ug_sqrt_s: 5.0,
            warmup_bias_mg: 1.0,
            warmup_time_constant_s: 300.0,
            scale_random_walk_sqrt_s: 2e-7,
            lsb_mg: 1.0 / 8.192,
            full_scale_g: 4.0,
        }
    }
}

/// Upper bound (exclusive) of the scale and misalignment errors of the sensor model
/// (`scale_sigma`, `misalignment_sigma_rad`, `residual_scale`, `residual_misalignment_rad`):
/// they are fractions of the unit scale, and near 1 they can cancel an axis.
pub const MAX_MATRIX_ERROR: f64 = 0.1;

impl Scenario {
    /// Parse a scenario TOML. Missing keys take the paper defaults; an unknown key, a wrong
    /// type or an unusable value is an error naming the key (with line and column where the
    /// TOML parser knows them).
    pub fn from_toml_str(text: &str) -> Result<Scenario, SimError> {
        let scenario: Scenario =
            toml::from_str(text).map_err(|e| SimError::Scenario(format_toml_error(&e, text)))?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Serialise to TOML (every key, defaults included).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a Scenario always serialises to TOML")
    }

    /// The IMU scenario by index (0 = IMU1, 1 = IMU2).
    pub fn imu(&self, index: usize) -> &ImuScenario {
        if index == 0 {
            &self.imu1
        } else {
            &self.imu2
        }
    }

    /// Check that every value is usable; the error names the key.
    ///
    /// The drawn matrices can still be singular in a rare draw (a scale error many σ
    /// large): [`crate::Simulator::new`] then fails with the keys to change.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |key: &str, reason: &str| {
            Err(SimError::Invalid {
                key: key.into(),
                reason: reason.into(),
            })
        };
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(key, "must be a positive number")
            }
        };
        let non_negative = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                bad(key, "must be a finite number ≥ 0")
            }
        };
        let finite = |key: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                bad(key, "must be a finite number")
            }
        };
        if let Some(d) = self.duration_s {
            positive("duration_s", d)?;
        }
        positive("gravity_m_s2", self.gravity_m_s2)?;
        let s = &self.sampling;
        positive("sampling.imu_rate_hz", s.imu_rate_hz)?;
        if s.imu_rate_hz > 100_000.0 {
            return bad("sampling.imu_rate_hz", "must be at most 100 kHz");
        }
        non_negative("sampling.imu2_time_offset_s", s.imu2_time_offset_s)?;
        positive("sampling.encoder_rate_hz", s.encoder_rate_hz)?;
        positive("sampling.platforms_rate_hz", s.platforms_rate_hz)?;
        positive("sampling.truth_rate_hz", s.truth_rate_hz)?;
        if s.start_epoch_s > 9_000_000_000 {
            return bad("sampling.start_epoch_s", "must be before the year 2255");
        }
        let c = &self.course;
        non_negative("course.initial_static_s", c.initial_static_s)?;
        non_negative("course.stop_s", c.stop_s)?;
        non_negative("course.mark_offset_s", c.mark_offset_s)?;
        if c.mark_offset_s > c.stop_s {
            return bad("course.mark_offset_s", "must not exceed course.stop_s");
        }
        positive("course.max_speed_m_s", c.max_speed_m_s)?;
        positive("course.accel_time_s", c.accel_time_s)?;
        finite("course.origin_m", c.origin_m[0] + c.origin_m[1])?;
        finite("course.static_heading_deg", c.static_heading_deg)?;
        match c.kind {
            CourseKind::Rectangle => {
                positive("course.length_m", c.length_m)?;
                positive("course.width_m", c.width_m)?;
                positive("course.corner_radius_m", c.corner_radius_m)?;
                if 2.0 * c.corner_radius_m > c.length_m.min(c.width_m) {
                    return bad(
                        "course.corner_radius_m",
                        "must be at most half the rectangle's shorter side",
                    );
                }
            }
            CourseKind::Waypoints => {
                non_negative("course.corner_radius_m", c.corner_radius_m)?;
                let need = if c.closed { 3 } else { 2 };
                if c.waypoints_m.len() < need {
                    return bad(
                        "course.waypoints_m",
                        &format!("needs at least {need} points for this course"),
                    );
                }
                if c.waypoints_m.iter().flatten().any(|v| !v.is_finite()) {
                    return bad("course.waypoints_m", "must be finite numbers");
                }
            }
            CourseKind::Static => {}
        }
        let t = &self.trolley;
        if t.platform_positions_m
            .iter()
            .flatten()
            .any(|v| !v.is_finite())
        {
            return bad("trolley.platform_positions_m", "must be finite numbers");
        }
        for (key, v) in [
            ("trolley.tilt_roll_deg", t.tilt_roll_deg),
            ("trolley.tilt_pitch_deg", t.tilt_pitch_deg),
        ] {
            finite(key, v)?;
            if v.abs() > 10.0 {
                return bad(key, "must be within ±10°");
            }
        }
        let e = &self.encoder;
        positive("encoder.counts_per_metre", e.counts_per_metre)?;
        finite("encoder.scale_error", e.scale_error)?;
        if e.scale_error.abs() >= 0.5 {
            return bad("encoder.scale_error", "must be within ±0.5");
        }
        finite("encoder.wheel_y_m", e.wheel_y_m)?;
        let p = &self.platforms;
        if p.steps_per_revolution == 0 {
            return bad("platforms.steps_per_revolution", "must be positive");
        }
        finite("platforms.f_rot_hz", p.f_rot_hz)?;
        non_negative("platforms.spinup_start_s", p.spinup_start_s)?;
        non_negative("platforms.spinup_s", p.spinup_s)?;
        positive("platforms.max_accel_rad_s2", p.max_accel_rad_s2)?;
        let mut last = p.spinup_start_s;
        for (i, change) in p.rate_changes.iter().enumerate() {
            let key = format!("platforms.rate_changes[{i}]");
            if !(change.t_s.is_finite() && change.t_s >= last) {
                return bad(
                    &key,
                    "t_s must be finite and in time order (not before the spin-up start)",
                );
            }
            finite(&key, change.f_rot_hz)?;
            non_negative(&key, change.ramp_s)?;
            last = change.t_s;
        }
        finite("earth.latitude_deg", self.earth.latitude_deg)?;
        if self.earth.latitude_deg.abs() > 90.0 {
            return bad("earth.latitude_deg", "must be within ±90°");
        }
        for (name, imu) in [("imu1", &self.imu1), ("imu2", &self.imu2)] {
            if imu.lever_arm_m.iter().any(|v| !v.is_finite()) {
                return bad(&format!("{name}.lever_arm_m"), "must be finite numbers");
            }
            finite(&format!("{name}.mounting_yaw_deg"), imu.mounting_yaw_deg)?;
            for (key, m) in [
                ("gyro_matrix", imu.gyro_matrix),
                ("accel_matrix", imu.accel_matrix),
            ] {
                if let Some(m) = m {
                    rims_core::setup::ErrorModel::new(
                        rims_core::setup::matrix_from_rows(&m),
                        nalgebra::Vector3::zeros(),
                    )
                    .map_err(|reason| SimError::Invalid {
                        key: format!("{name}.{key}"),
                        reason,
                    })?;
                }
            }
            for (key, b) in [
                ("gyro_bias_deg_s", imu.gyro_bias_deg_s),
                ("accel_bias_mg", imu.accel_bias_mg),
            ] {
                if b.is_some_and(|b| b.iter().any(|v| !v.is_finite())) {
                    return bad(&format!("{name}.{key}"), "must be finite numbers");
                }
            }
        }
        let g = &self.errors.gyro;
        for (key, v) in [
            ("errors.gyro.bias_sigma_deg_s", g.bias_sigma_deg_s),
            ("errors.gyro.scale_sigma", g.scale_sigma),
            (
                "errors.gyro.misalignment_sigma_rad",
                g.misalignment_sigma_rad,
            ),
            ("errors.gyro.residual_bias_deg_s", g.residual_bias_deg_s),
            ("errors.gyro.residual_scale", g.residual_scale),
            (
                "errors.gyro.residual_misalignment_rad",
                g.residual_misalignment_rad,
            ),
            (
                "errors.gyro.noise_density_deg_s_sqrt_hz",
                g.noise_density_deg_s_sqrt_hz,
            ),
            (
                "errors.gyro.bias_random_walk_deg_s_sqrt_s",
                g.bias_random_walk_deg_s_sqrt_s,
            ),
            ("errors.gyro.warmup_bias_deg_s", g.warmup_bias_deg_s),
            (
                "errors.gyro.scale_random_walk_sqrt_s",
                g.scale_random_walk_sqrt_s,
            ),
            (
                "errors.gyro.rotation_scale_mismatch",
                g.rotation_scale_mismatch,
            ),
            ("errors.gyro.lsb_deg_s", g.lsb_deg_s),
        ] {
            non_negative(key, v)?;
        }
        // Scale and misalignment errors are fractions of the unit scale: a value near 1 can
        // cancel or invert an axis of the true or the calibrated matrix.
        let small_fraction = |key: &str, v: f64| {
            if v < MAX_MATRIX_ERROR {
                Ok(())
            } else {
                bad(
                    key,
                    &format!(
                        "must be below {MAX_MATRIX_ERROR} (a fraction of the unit scale; \
                         near 1 it cancels an axis of the sensor matrix)"
                    ),
                )
            }
        };
        for (key, v) in [
            ("errors.gyro.scale_sigma", g.scale_sigma),
            (
                "errors.gyro.misalignment_sigma_rad",
                g.misalignment_sigma_rad,
            ),
            ("errors.gyro.residual_scale", g.residual_scale),
            (
                "errors.gyro.residual_misalignment_rad",
                g.residual_misalignment_rad,
            ),
        ] {
            small_fraction(key, v)?;
        }
        finite("errors.gyro.rotation_scale_z", g.rotation_scale_z)?;
        positive(
            "errors.gyro.warmup_time_constant_s",
            g.warmup_time_constant_s,
        )?;
        positive("errors.gyro.full_scale_deg_s", g.full_scale_deg_s)?;
        let a = &self.errors.accel;
        for (key, v) in [
            ("errors.accel.bias_sigma_mg", a.bias_sigma_mg),
            ("errors.accel.scale_sigma", a.scale_sigma),
            (
                "errors.accel.misalignment_sigma_rad",
                a.misalignment_sigma_rad,
            ),
            ("errors.accel.residual_bias_mg", a.residual_bias_mg),
            ("errors.accel.residual_scale", a.residual_scale),
            (
                "errors.accel.residual_misalignment_rad",
                a.residual_misalignment_rad,
            ),
            (
                "errors.accel.noise_density_ug_sqrt_hz",
                a.noise_density_ug_sqrt_hz,
            ),
            (
                "errors.accel.bias_random_walk_ug_sqrt_s",
                a.bias_random_walk_ug_sqrt_s,
            ),
            ("errors.accel.warmup_bias_mg", a.warmup_bias_mg),
            (
                "errors.accel.scale_random_walk_sqrt_s",
                a.scale_random_walk_sqrt_s,
            ),
            ("errors.accel.lsb_mg", a.lsb_mg),
        ] {
            non_negative(key, v)?;
        }
        for (key, v) in [
            ("errors.accel.scale_sigma", a.scale_sigma),
            (
                "errors.accel.misalignment_sigma_rad",
                a.misalignment_sigma_rad,
            ),
            ("errors.accel.residual_scale", a.residual_scale),
            (
                "errors.accel.residual_misalignment_rad",
                a.residual_misalignment_rad,
            ),
        ] {
            small_fraction(key, v)?;
        }
        positive(
            "errors.accel.warmup_time_constant_s",
            a.warmup_time_constant_s,
        )?;
        positive("errors.accel.full_scale_g", a.full_scale_g)?;
        Ok(())
    }
}

fn format_toml_error(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().to_string();
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before
                .rfind('\n')
                .map_or(before.len(), |p| before.len() - p - 1)
                + 1;
            format!("line {line}, column {col}: {msg}")
        }
        None => msg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_text_is_the_default() {
        assert_eq!(Scenario::from_toml_str("").unwrap(), Scenario::default());
    }

    #[test]
    fn shipped_scenarios_parse_and_paper_is_the_default() {
        let paper = include_str!("../../../scenarios/paper.toml");
        assert_eq!(Scenario::from_toml_str(paper).unwrap(), Scenario::default());
        let ideal = Scenario::from_toml_str(include_str!("../../../scenarios/ideal.toml")).unwrap();
        assert!(ideal.ideal);
        let rc =
            Scenario::from_toml_str(include_str!("../../../scenarios/rate-change.toml")).unwrap();
        let f: Vec<f64> = rc
            .platforms
            .rate_changes
            .iter()
            .map(|c| c.f_rot_hz)
            .collect();
        assert_eq!(f, [1.35, 0.65, 1.35, 1.0]);
        let wp =
            Scenario::from_toml_str(include_str!("../../../scenarios/waypoints.toml")).unwrap();
        assert_eq!(wp.course.kind, CourseKind::Waypoints);
    }

    #[test]
    fn round_trips() {
        let s = Scenario::default();
        assert_eq!(Scenario::from_toml_str(&s.to_toml_string()).unwrap(), s);
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let err = Scenario::from_toml_str("[platforms]\nf_rot_hzz = 2.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("f_rot_hzz"), "{err}");
        assert!(err.contains("line 2"), "{err}");
        let err = Scenario::from_toml_str("[errors.gyro]\nnoise = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("noise"), "{err}");
    }

    #[test]
    fn bad_values_are_named() {
        let err = Scenario::from_toml_str("[sampling]\nimu_rate_hz = -3.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("sampling.imu_rate_hz"), "{err}");
        let err = Scenario::from_toml_str("[course]\ncorner_radius_m = 4.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("course.corner_radius_m"), "{err}");
        let err = Scenario::from_toml_str("[course]\nkind = \"circle\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("circle"), "{err}");
    }
}
