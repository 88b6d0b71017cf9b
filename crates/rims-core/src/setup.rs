//! The rig description (`setup.toml`, embedded in every recording as the `rims.setup`
//! metadata) and the sensor error models.
//!
//! Parsing is pure: it takes the TOML text and returns the [`Setup`] plus warnings for keys it
//! does not know. Missing required keys are errors that name the key, with line and column.

use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Errors from reading a setup.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The TOML did not parse or a required key is missing or has the wrong type.
    /// The message carries the key and, where known, line and column.
    #[error("setup: {0}")]
    Toml(String),
    /// The values parsed but are not usable.
    #[error("setup: {key}: {reason}")]
    Invalid {
        /// The offending key, dotted (`imu1.accel_matrix`).
        key: String,
        /// Why it is not usable.
        reason: String,
    },
}

/// Trolley geometry and odometry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrolleySetup {
    /// Encoder ticks per metre travelled.
    pub encoder_counts_per_metre: f64,
    /// Platform axes in the trolley frame (x forward, y left), metres: `[IMU1, IMU2]`.
    pub platform_positions_m: [[f64; 2]; 2],
}

/// Stepper platforms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlatformsSetup {
    /// Motor steps (microsteps) per platform revolution.
    pub steps_per_revolution: u32,
}

/// One IMU: lever arm and calibrated error model (`raw = matrix · true + bias`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImuSetup {
    /// Sensor origin from the platform axis, body frame, metres.
    pub lever_arm_m: [f64; 3],
    /// Gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Gyro scale (diagonal) and misalignment (off-diagonal), rows.
    pub gyro_matrix: [[f64; 3]; 3],
    /// Accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Accelerometer scale and misalignment, rows.
    pub accel_matrix: [[f64; 3]; 3],
    /// Optional gyro white-noise density, rad/s/√Hz (angle random walk).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro_noise_density_rad_s_sqrt_hz: Option<f64>,
    /// Optional accelerometer white-noise density, m/s²/√Hz (velocity random walk).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_noise_density_m_s2_sqrt_hz: Option<f64>,
    /// Optional gyro bias instability, rad/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro_bias_instability_rad_s: Option<f64>,
    /// Optional accelerometer bias instability, m/s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_bias_instability_m_s2: Option<f64>,
}

/// A surveyed control point in the local level frame (x east, y north), metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlPoint {
    /// Control point id, as marked in `/control_point`.
    pub id: u32,
    /// East, m.
    pub x: f64,
    /// North, m.
    pub y: f64,
}

/// The surveyed course (optional).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct CourseSetup {
    /// Trolley x axis at the start, degrees counter-clockwise from east.
    #[serde(default)]
    pub initial_heading_deg: f64,
    /// Surveyed control points.
    #[serde(default)]
    pub control_points: Vec<ControlPoint>,
}

/// The whole rig description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    /// Trolley geometry and odometry.
    pub trolley: TrolleySetup,
    /// Stepper platforms.
    pub platforms: PlatformsSetup,
    /// IMU1 (turning at `+ω_r`).
    pub imu1: ImuSetup,
    /// IMU2 (turning at `−ω_r`).
    pub imu2: ImuSetup,
    /// Surveyed course, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub course: Option<CourseSetup>,
}

/// A parsed setup and the warnings the parse produced (unknown keys).
#[derive(Clone, Debug)]
pub struct ParsedSetup {
    /// The setup.
    pub setup: Setup,
    /// Human-readable warnings, one per unknown key.
    pub warnings: Vec<String>,
}

impl Setup {
    /// Parse a `setup.toml` text. Unknown keys become warnings; missing or mistyped required
    /// keys are errors naming the key with line and column.
    pub fn from_toml_str(text: &str) -> Result<ParsedSetup, SetupError> {
        let mut warnings = Vec::new();
        let de = toml::Deserializer::parse(text)
            .map_err(|e| SetupError::Toml(format_toml_error(&e, text)))?;
        let setup: Setup = serde_ignored::deserialize(de, |path| {
            warnings.push(format!("setup: unknown key `{path}` ignored"));
        })
        .map_err(|e: toml::de::Error| SetupError::Toml(format_toml_error(&e, text)))?;
        setup.validate()?;
        Ok(ParsedSetup { setup, warnings })
    }

    /// Serialise to TOML (what the writer embeds as `rims.setup`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a Setup always serialises to TOML")
    }

    /// The IMU setup by index (0 = IMU1, 1 = IMU2).
    pub fn imu(&self, index: usize) -> &ImuSetup {
        if index == 0 {
            &self.imu1
        } else {
            &self.imu2
        }
    }

    /// Platform axis of IMU `index` in the trolley frame, metres.
    pub fn platform_position_m(&self, index: usize) -> Vector2<f64> {
        let p = self.trolley.platform_positions_m[index];
        Vector2::new(p[0], p[1])
    }

    /// Check the values (finite numbers, invertible matrices, positive scales).
    pub fn validate(&self) -> Result<(), SetupError> {
        let invalid = |key: &str, reason: &str| SetupError::Invalid {
            key: key.into(),
            reason: reason.into(),
        };
        if !(self.trolley.encoder_counts_per_metre.is_finite()
            && self.trolley.encoder_counts_per_metre > 0.0)
        {
            return Err(invalid(
                "trolley.encoder_counts_per_metre",
                "must be a positive number",
            ));
        }
        if self
            .trolley
            .platform_positions_m
            .iter()
            .flatten()
            .any(|v| !v.is_finite())
        {
            return Err(invalid(
                "trolley.platform_positions_m",
                "must be finite numbers",
            ));
        }
        if self.platforms.steps_per_revolution == 0 {
            return Err(invalid(
                "platforms.steps_per_revolution",
                "must be positive",
            ));
        }
        for (name, imu) in [("imu1", &self.imu1), ("imu2", &self.imu2)] {
            imu.gyro_model()
                .map_err(|r| invalid(&format!("{name}.gyro_matrix"), &r))?;
            imu.accel_model()
                .map_err(|r| invalid(&format!("{name}.accel_matrix"), &r))?;
            let finite = imu
                .lever_arm_m
                .iter()
                .chain(&imu.gyro_bias_rad_s)
                .chain(&imu.accel_bias_m_s2)
                .all(|v| v.is_finite());
            if !finite {
                return Err(invalid(name, "lever arm and biases must be finite numbers"));
            }
        }
        if let Some(course) = &self.course {
            let mut ids: Vec<u32> = course.control_points.iter().map(|c| c.id).collect();
            ids.sort_unstable();
            if ids.windows(2).any(|w| w[0] == w[1]) {
                return Err(invalid("course.control_points", "ids must be unique"));
            }
        }
        Ok(())
    }
}

impl ImuSetup {
    /// An ideal IMU at `lever_arm_m`: zero biases, identity matrices.
    pub fn ideal(lever_arm_m: [f64; 3]) -> Self {
        let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        Self {
            lever_arm_m,
            gyro_bias_rad_s: [0.0; 3],
            gyro_matrix: identity,
            accel_bias_m_s2: [0.0; 3],
            accel_matrix: identity,
            gyro_noise_density_rad_s_sqrt_hz: None,
            accel_noise_density_m_s2_sqrt_hz: None,
            gyro_bias_instability_rad_s: None,
            accel_bias_instability_m_s2: None,
        }
    }

    /// Lever arm as a vector, body frame, metres.
    pub fn lever_arm(&self) -> Vector3<f64> {
        Vector3::from(self.lever_arm_m)
    }

    /// The gyro error model, or why the matrix is unusable.
    pub fn gyro_model(&self) -> Result<ErrorModel, String> {
        ErrorModel::new(
            matrix_from_rows(&self.gyro_matrix),
            Vector3::from(self.gyro_bias_rad_s),
        )
    }

    /// The accelerometer error model, or why the matrix is unusable.
    pub fn accel_model(&self) -> Result<ErrorModel, String> {
        ErrorModel::new(
            matrix_from_rows(&self.accel_matrix),
            Vector3::from(self.accel_bias_m_s2),
        )
    }
}

/// Build a matrix from row arrays.
pub fn matrix_from_rows(rows: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_row_slice(&[
        rows[0][0], rows[0][1], rows[0][2], rows[1][0], rows[1][1], rows[1][2], rows[2][0],
        rows[2][1], rows[2][2],
    ])
}

/// Row arrays from a matrix (the setup's layout).
pub fn rows_from_matrix(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

/// The static part of a sensor's systematic error (SPSE): `raw = matrix · true + bias`.
/// The inverse is precomputed, so [`ErrorModel::correct`] is a multiply-add per sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorModel {
    /// Scale (diagonal) and misalignment (off-diagonal).
    pub matrix: Matrix3<f64>,
    /// Bias, in the sensor's units.
    pub bias: Vector3<f64>,
    matrix_inv: Matrix3<f64>,
}

impl ErrorModel {
    /// A model from its matrix and bias; errors if the matrix is not finite or not invertible.
    pub fn new(matrix: Matrix3<f64>, bias: Vector3<f64>) -> Result<Self, String> {
        if matrix.iter().any(|v| !v.is_finite()) || bias.iter().any(|v| !v.is_finite()) {
            return Err("must be finite numbers".into());
        }
        let det = matrix.determinant();
        if det.abs() < 1e-6 {
            return Err(format!(
                "matrix is singular or nearly so (determinant {det:.3e})"
            ));
        }
        let matrix_inv = matrix
            .try_inverse()
            .ok_or_else(|| "matrix is not invertible".to_string())?;
        Ok(Self {
            matrix,
            bias,
            matrix_inv,
        })
    }

    /// The identity model (no error).
    pub fn identity() -> Self {
        Self {
            matrix: Matrix3::identity(),
            bias: Vector3::zeros(),
            matrix_inv: Matrix3::identity(),
        }
    }

    /// `true = matrix⁻¹ · (raw − bias)`.
    #[inline]
    pub fn correct(&self, raw: &Vector3<f64>) -> Vector3<f64> {
        self.matrix_inv * (raw - self.bias)
    }

    /// `raw = matrix · true + bias` (what a sensor with this error reports).
    #[inline]
    pub fn distort(&self, truth: &Vector3<f64>) -> Vector3<f64> {
        self.matrix * truth + self.bias
    }
}

/// A complete example rig description without a course (the keys of
/// `docs/recording-format.md`, with small made-up calibration values): a starting point for
/// your own `setup.toml`, and the fixture of the format's tests.
pub const EXAMPLE_SETUP_TOML: &str = r#"[trolley]
encoder_counts_per_metre = 6366.2
platform_positions_m = [[0.0, 0.25], [0.0, -0.25]]
[platforms]
steps_per_revolution = 3200
[imu1]
lever_arm_m = [0.011, 0.004, 0.0]
gyro_bias_rad_s = [0.001, -0.002, 0.0005]
gyro_matrix = [[1.0001, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.9999]]
accel_bias_m_s2 = [0.05, -0.02, 0.01]
accel_matrix = [[1.0, 0.001, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
[imu2]
lever_arm_m = [-0.011, 0.004, 0.0]
gyro_bias_rad_s = [0.0, 0.0, 0.0]
gyro_matrix = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
accel_bias_m_s2 = [0.0, 0.0, 0.0]
accel_matrix = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
"#;

fn format_toml_error(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().to_string();
    match e.span() {
        Some(span) => {
            let (line, col) = line_col(text, span.start);
            format!("line {line}, column {col}: {msg}")
        }
        None => msg,
    }
}

/// One-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rfind('\n')
        .map_or(before.len(), |p| before.len() - p - 1)
        + 1;
    (line, col)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example rig with a two-point course.
    fn example() -> String {
        format!(
            "{EXAMPLE_SETUP_TOML}[course]\ninitial_heading_deg = 0.0\n\
             control_points = [ {{ id = 1, x = 1.0, y = 0.0 }}, {{ id = 2, x = 11.0, y = 0.0 }} ]\n"
        )
    }

    #[test]
    fn parses_example_and_round_trips() {
        let parsed = Setup::from_toml_str(&example()).unwrap();
        assert!(parsed.warnings.is_empty(), "{:?}", parsed.warnings);
        let s = parsed.setup;
        assert_eq!(s.platforms.steps_per_revolution, 3200);
        assert_eq!(s.course.as_ref().unwrap().control_points[1].id, 2);
        let again = Setup::from_toml_str(&s.to_toml_string()).unwrap().setup;
        assert_eq!(again, s);
    }

    #[test]
    fn unknown_key_warns() {
        let text = example().replace("[platforms]", "[platforms]\nmystery = 3");
        let parsed = Setup::from_toml_str(&text).unwrap();
        assert_eq!(parsed.warnings.len(), 1);
        assert!(
            parsed.warnings[0].contains("platforms.mystery"),
            "{:?}",
            parsed.warnings
        );
    }

    #[test]
    fn missing_key_is_named() {
        let text = example().replace("steps_per_revolution = 3200", "");
        let err = Setup::from_toml_str(&text).unwrap_err().to_string();
        assert!(err.contains("steps_per_revolution"), "{err}");
    }

    #[test]
    fn syntax_error_has_line_and_column() {
        let text = example().replace(
            "steps_per_revolution = 3200",
            "steps_per_revolution = = 3200",
        );
        let err = Setup::from_toml_str(&text).unwrap_err().to_string();
        assert!(err.contains("line 5, column 24"), "{err}");
        assert!(err.contains("column"), "{err}");
    }

    #[test]
    fn singular_matrix_rejected() {
        let text = example().replace(
            "[[1.0001, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.9999]]",
            "[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
        );
        let err = Setup::from_toml_str(&text).unwrap_err().to_string();
        assert!(err.contains("imu1.gyro_matrix"), "{err}");
    }

    #[test]
    fn error_model_inverts() {
        let m = ErrorModel::new(
            Matrix3::new(1.001, 0.002, 0.0, -0.001, 0.999, 0.003, 0.0, 0.0, 1.0),
            Vector3::new(0.1, -0.2, 0.3),
        )
        .unwrap();
        let truth = Vector3::new(0.3, -9.0, 2.0);
        assert!((m.correct(&m.distort(&truth)) - truth).norm() < 1e-12);
    }
}
