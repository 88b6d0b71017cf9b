//! What the navigation runs with: the configuration ([`NavConfig`]), the five methods
//! ([`Method`]) and why a pipeline cannot be built ([`NavError`]).

use crate::nav::kalman::KalmanConfig;
use crate::nav::rotation_removal::RotationFilterConfig;
use crate::nav::static_align::BiasModel;
use crate::nav::zupt::StopConfig;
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
