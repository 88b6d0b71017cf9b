#![doc = include_str!("../README.md")]

pub mod calibration;
pub mod course;
pub mod kinematics;
pub mod platform;
pub mod reorient;
pub mod scenario;
pub mod sensor;
pub mod simulator;

pub use course::{Course, TrolleyState};
pub use kinematics::{body_truth, BodyTruth, Environment, SensorMount};
pub use platform::{steps_from_angle, PlatformKinematics, PlatformState};
pub use reorient::Reorientation;
pub use scenario::Scenario;
pub use sensor::{ImuErrorModel, TriadDynamics, TriadModel};
pub use simulator::{SimEvent, Simulator, TruthSample};

/// Errors of the simulator: a bad scenario or a misused control.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario TOML does not parse, has an unknown key or a wrong type; the message
    /// names the key, with line and column.
    #[error("scenario: {0}")]
    Scenario(String),
    /// A value is not usable.
    #[error("scenario: {key}: {reason}")]
    Invalid {
        /// The offending key, dotted (`course.corner_radius_m`).
        key: String,
        /// Why it is not usable.
        reason: String,
    },
    /// [`Simulator::set_platform_rate_command`] without `platforms.external_control`.
    #[error("platform rate commands need `platforms.external_control = true` in the scenario")]
    NotExternal,
}
