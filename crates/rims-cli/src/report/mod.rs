//! What `rims-cli analyze` hands to its outputs: the terminal table ([`table`]), the JSON
//! document ([`json`], documented in `docs/analysis-json.md`), the trajectory CSV ([`csv`]) and
//! the self-contained HTML report ([`html`], documented in `docs/report.md`).
//!
//! The types here are the report layer's own input: the analyze command adapts the navigation
//! pipeline's output into them, so the outputs do not depend on how the pipeline is organised.
//! Every output is a pure function of an [`Analysis`]; the same analysis always renders to the
//! same bytes.

pub mod adapt;
pub mod calibration;
pub mod collect;
pub mod csv;
pub mod html;
pub mod input;
pub mod json;
pub mod plot;
pub mod psd;
pub mod series;
pub mod table;

use rims_core::setup::ControlPoint;

/// Names of the navigation methods, in the order the outputs list them.
pub const METHOD_ORDER: [&str; 5] = ["zupt", "rims_single", "rims_pair", "encoder", "fused"];

/// Everything one analysis produced.
#[derive(Clone, Debug, Default)]
pub struct Analysis {
    /// What was read.
    pub recording: RecordingSummary,
    /// The surveyed control points used for the metrics (empty when there are none).
    pub control_points: Vec<ControlPoint>,
    /// Methods that ran, in [`METHOD_ORDER`].
    pub methods: Vec<MethodResult>,
    /// Methods that were asked for but could not run, with the reason.
    pub skipped: Vec<SkippedMethod>,
    /// Signals behind figures 3–6 of the report.
    pub diagnostics: Diagnostics,
    /// Warnings, in the order they arose (reader, setup, pipeline, metrics).
    pub warnings: Vec<String>,
}

/// A summary of the input.
#[derive(Clone, Debug, Default)]
pub struct RecordingSummary {
    /// The input files, in the order they were joined (time order).
    pub files: Vec<String>,
    /// First and last message time on the recording's clock, ns.
    pub start_ns: u64,
    /// Last message time, ns.
    pub end_ns: u64,
    /// IMU1 and IMU2 message counts.
    pub imu_messages: [u64; 2],
    /// Encoder message count.
    pub encoder_messages: u64,
    /// Platform-state message count.
    pub platform_messages: u64,
    /// Control-point marks in the recording.
    pub control_point_marks: u64,
    /// Messages on channels the analysis does not use.
    pub other_messages: u64,
    /// IMU1 sample rate estimated from its timestamps (median interval), Hz.
    pub imu_rate_hz: f64,
    /// `"zero-phase+smoother"` (default) or `"causal"`.
    pub processing: String,
    /// Where the setup came from: `"recording"` or the `--setup` path.
    pub setup_source: String,
    /// Where the control points came from: `"setup"`, the `--control-points` path, or `"none"`.
    pub control_points_source: String,
}

impl RecordingSummary {
    /// Duration between first and last message, seconds.
    pub fn duration_s(&self) -> f64 {
        self.end_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }
}

/// One estimated pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryPoint {
    /// Time on the recording's clock, ns.
    pub t_ns: u64,
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from east (see `rims_core::frames`).
    pub heading_rad: f64,
}

/// The errors of one method at one control-point mark.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlPointResult {
    /// Control point id.
    pub id: u32,
    /// Time of the mark, ns.
    pub t_ns: u64,
    /// Estimated position at the mark, east, m.
    pub estimated_x_m: f64,
    /// Estimated position at the mark, north, m.
    pub estimated_y_m: f64,
    /// Position error Δp against the surveyed coordinates, m.
    pub error_m: f64,
    /// Travelled length d_TT from the start to this mark, m.
    pub travelled_m: f64,
    /// δ = Δp / d_TT (paper eq. 6); `None` at the start point (d_TT = 0).
    pub relative_position_difference: Option<f64>,
    /// Estimated minus surveyed distance from the previous control point, m.
    pub distance_error_m: Option<f64>,
}

/// Heading errors of one method along the straight parts of the course.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HeadingErrors {
    /// `(seconds since the start of motion, estimated minus surveyed heading in degrees)` per
    /// straight part, decimated for plotting.
    pub parts: Vec<Vec<(f64, f64)>>,
}

/// Everything about one method that ran.
#[derive(Clone, Debug, Default)]
pub struct MethodResult {
    /// Method name (see [`METHOD_ORDER`]).
    pub name: String,
    /// Estimated trajectory at the output rate.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Per control-point errors, in mark order (empty without control points).
    pub control_points: Vec<ControlPointResult>,
    /// Mean δ over CP2…CPn.
    pub mean_relative_position_difference: Option<f64>,
    /// Heading drift, °/s (absolute slope over the straight parts).
    pub heading_drift_deg_per_s: Option<f64>,
    /// Largest control-point position error, m.
    pub max_position_error_m: Option<f64>,
    /// Heading error along the straight parts (figure 3).
    pub heading_errors: HeadingErrors,
    /// Why some metrics are missing (e.g. "no control points").
    pub notes: Vec<String>,
}

/// A method that was requested but did not run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkippedMethod {
    /// Method name.
    pub name: String,
    /// Why it did not run (e.g. "no encoder messages in the recording").
    pub reason: String,
}

/// A uniformly or irregularly sampled set of named curves on one time axis.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TimeSeries {
    /// Seconds since the start of the recording.
    pub t_s: Vec<f64>,
    /// `(name, values)`; each values vector has the length of `t_s`.
    pub curves: Vec<(String, Vec<f64>)>,
}

/// Power spectral densities before and after the rotation filter (figure 4).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PsdData {
    /// What was analysed, e.g. "IMU1 trolley-frame x acceleration".
    pub signal: String,
    /// Frequencies, Hz.
    pub freq_hz: Vec<f64>,
    /// PSD before the filter, (m/s²)²/Hz.
    pub before: Vec<f64>,
    /// PSD after the filter, (m/s²)²/Hz.
    pub after: Vec<f64>,
    /// Median rotation frequency, Hz.
    pub f_rot_median_hz: f64,
    /// Frequencies of the filter response, Hz.
    pub response_freq_hz: Vec<f64>,
    /// Filter magnitude response at the median rotation frequency, dB.
    pub response_db: Vec<f64>,
}

/// Velocity of the ZUPT method with its corrections (figure 5).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ZuptData {
    /// Uncorrected and corrected along-track velocity, m/s.
    pub velocity: TimeSeries,
    /// Detected stops, `(start, end)` in seconds since the start.
    pub stops: Vec<(f64, f64)>,
}

/// Signals behind figures 3–6; each is `None` with a reason when it could not be formed.
#[derive(Clone, Debug, Default)]
pub struct Diagnostics {
    /// z rates of both IMUs and their split into rotation and motion, °/s (figure 3b).
    pub rates: Option<TimeSeries>,
    /// PSD before/after the filter (figure 4).
    pub psd: Option<PsdData>,
    /// ZUPT velocity (figure 5).
    pub zupt: Option<ZuptData>,
    /// Rotation frequency measured by the gyro pair and the filter's tuning, Hz (figure 6).
    pub rotation: Option<TimeSeries>,
    /// Rotation frequency commanded and from the step counts, Hz (figure 6).
    pub platform_rates: Option<TimeSeries>,
    /// Why a diagnostic is missing: `(figure number, reason)`.
    pub missing: Vec<(u8, String)>,
}

impl Analysis {
    /// The result of method `name`, if it ran.
    pub fn method(&self, name: &str) -> Option<&MethodResult> {
        self.methods.iter().find(|m| m.name == name)
    }
}
