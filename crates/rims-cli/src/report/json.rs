//! The `--json` document (schema in `docs/analysis-json.md`). Missing numbers are `null`,
//! never NaN; field order is fixed, so the same analysis serialises to the same bytes.

use super::Analysis;
use serde::Serialize;

/// Version of the JSON layout; bumped on incompatible changes.
pub const SCHEMA_VERSION: u32 = 1;

/// The whole document.
#[derive(Serialize, Debug)]
pub struct Document<'a> {
    /// [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// What was read.
    pub recording: Recording<'a>,
    /// Surveyed control points used for the metrics.
    pub control_points: Vec<SurveyedPoint>,
    /// Methods that ran.
    pub methods: Vec<Method<'a>>,
    /// Methods that were requested but could not run.
    pub skipped_methods: Vec<Skipped<'a>>,
    /// Warnings.
    pub warnings: &'a [String],
}

/// Message counts per IMU.
#[derive(Serialize, Debug)]
pub struct ImuCounts {
    /// IMU1 messages.
    pub imu1: u64,
    /// IMU2 messages.
    pub imu2: u64,
}

/// The `recording` object.
#[derive(Serialize, Debug)]
pub struct Recording<'a> {
    /// Input files in join order.
    pub files: &'a [String],
    /// First message time, ns on the recording clock.
    pub start_ns: u64,
    /// Last message time, ns.
    pub end_ns: u64,
    /// Duration, s.
    pub duration_s: f64,
    /// IMU message counts.
    pub imu_messages: ImuCounts,
    /// Encoder messages.
    pub encoder_messages: u64,
    /// Platform-state messages.
    pub platform_messages: u64,
    /// Control-point marks.
    pub control_point_marks: u64,
    /// Messages on other channels.
    pub other_messages: u64,
    /// IMU1 rate, Hz.
    pub imu_rate_hz: f64,
    /// `zero-phase+smoother` or `causal`.
    pub processing: &'a str,
    /// `recording` or the `--setup` path.
    pub setup_source: &'a str,
    /// `setup`, the `--control-points` path, or `none`.
    pub control_points_source: &'a str,
}

/// A surveyed point.
#[derive(Serialize, Debug)]
pub struct SurveyedPoint {
    /// Id.
    pub id: u32,
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
}

/// One method's results.
#[derive(Serialize, Debug)]
pub struct Method<'a> {
    /// Method name.
    pub name: &'a str,
    /// Mean δ over CP2…CPn.
    pub mean_relative_position_difference: Option<f64>,
    /// Heading drift, °/s.
    pub heading_drift_deg_per_s: Option<f64>,
    /// Largest control-point error, m.
    pub max_position_error_m: Option<f64>,
    /// Per control-point errors.
    pub control_points: Vec<ControlPointErr>,
    /// Why metrics are missing.
    pub notes: &'a [String],
}

/// Errors at one control-point mark.
#[derive(Serialize, Debug)]
pub struct ControlPointErr {
    /// Control point id.
    pub id: u32,
    /// Mark time, ns.
    pub t_ns: u64,
    /// Position error Δp, m.
    pub error_m: f64,
    /// Travelled length d_TT, m.
    pub travelled_m: f64,
    /// δ = Δp / d_TT.
    pub relative_position_difference: Option<f64>,
    /// Estimated minus surveyed distance from the previous control point, m.
    pub distance_error_m: Option<f64>,
    /// Estimated east, m.
    pub x_m: f64,
    /// Estimated north, m.
    pub y_m: f64,
}

/// A skipped method.
#[derive(Serialize, Debug)]
pub struct Skipped<'a> {
    /// Method name.
    pub name: &'a str,
    /// Why.
    pub reason: &'a str,
}

fn fin(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

/// Build the document from an analysis.
pub fn document(a: &Analysis) -> Document<'_> {
    let r = &a.recording;
    Document {
        schema_version: SCHEMA_VERSION,
        recording: Recording {
            files: &r.files,
            start_ns: r.start_ns,
            end_ns: r.end_ns,
            duration_s: r.duration_s(),
            imu_messages: ImuCounts {
                imu1: r.imu_messages[0],
                imu2: r.imu_messages[1],
            },
            encoder_messages: r.encoder_messages,
            platform_messages: r.platform_messages,
            control_point_marks: r.control_point_marks,
            other_messages: r.other_messages,
            imu_rate_hz: if r.imu_rate_hz.is_finite() {
                r.imu_rate_hz
            } else {
                0.0
            },
            processing: &r.processing,
            setup_source: &r.setup_source,
            control_points_source: &r.control_points_source,
        },
        control_points: a
            .control_points
            .iter()
            .map(|c| SurveyedPoint {
                id: c.id,
                x_m: c.x,
                y_m: c.y,
            })
            .collect(),
        methods: a
            .methods
            .iter()
            .map(|m| Method {
                name: &m.name,
                mean_relative_position_difference: fin(m.mean_relative_position_difference),
                heading_drift_deg_per_s: fin(m.heading_drift_deg_per_s),
                max_position_error_m: fin(m.max_position_error_m),
                control_points: m
                    .control_points
                    .iter()
                    .map(|p| ControlPointErr {
                        id: p.id,
                        t_ns: p.t_ns,
                        error_m: p.error_m,
                        travelled_m: p.travelled_m,
                        relative_position_difference: fin(p.relative_position_difference),
                        distance_error_m: fin(p.distance_error_m),
                        x_m: p.estimated_x_m,
                        y_m: p.estimated_y_m,
                    })
                    .collect(),
                notes: &m.notes,
            })
            .collect(),
        skipped_methods: a
            .skipped
            .iter()
            .map(|s| Skipped {
                name: &s.name,
                reason: &s.reason,
            })
            .collect(),
        warnings: &a.warnings,
    }
}

/// The document as pretty-printed JSON with a trailing newline.
pub fn render(a: &Analysis) -> String {
    let mut s = serde_json::to_string_pretty(&document(a)).expect("the document serialises");
    s.push('\n');
    s
}
