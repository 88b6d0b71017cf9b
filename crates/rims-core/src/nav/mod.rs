//! Navigation: from raw samples to trajectories and metrics (the method of the paper,
//! section 3 and Fig. 4, plus a Kalman filter and smoother).
//!
//! Stages, each its own module and tested unit (sign conventions: [`crate::frames`]):
//!
//! 1. [`time_align`] — time alignment onto IMU1's instants with fixed-capacity buffers;
//! 2. [`spse`] — calibrated error models, `true = matrix⁻¹ · (raw − bias)`;
//! 3. [`platform`] — platform angle from steps (or integrated `ω_rot`), `trolley_from_body = Rz(θ)`;
//! 4. [`rotation_removal`] — the retuned Butterworth band stop on the trolley-frame
//!    horizontal accelerations of both IMUs (causal live, zero-phase offline);
//! 5. [`fusion`] — `ω_rot = (ω₁ − ω₂)/2`, `ω_motion = ω₁ − ω_rot`, the pair mean that cancels
//!    the turning terms at `±baseline/2`;
//! 6. [`static_align`] — initial static alignment (gyro bias and platform-rate sensitivity,
//!    levelling) and zero angular-rate updates at stops;
//! 7. [`mechanize`] — planar mechanisation from CP1 and `initial_heading_deg`;
//! 8. [`zupt`] — stop detection and the paper's linear velocity-error correction;
//! 9. encoder dead reckoning with the pair's heading, gaps in `/encoder` bridged ([`encoder`]);
//! 10. [`kalman`] — error-state Kalman filter and RTS smoother (`fused`).
//!
//! [`metrics`] computes `δ` per control point, distance errors and heading drift.
//!
//! # Two ways to run the same code
//!
//! * **Live** ([`LivePipeline`], the daemon): push samples as they arrive, poll
//!   [`LiveEstimate`]s (one per IMU1 epoch, delayed by the stop detector's look-ahead,
//!   ≈0.35 s by default). The rotation filter is causal and retuned every sample; ZUPT
//!   corrects the current position in closed form at each stop; the Kalman filter runs
//!   forward. No allocation per sample.
//! * **Offline** ([`Pipeline`], `rims-cli analyze`): push everything, then
//!   [`Pipeline::finish`] returns a [`NavOutput`] with per-method trajectories, stage
//!   signals and [`metrics`]. By default it reprocesses: zero-phase (forward–backward)
//!   filtering along the measured rate track, bias and level tracks smoothed over all stops,
//!   exact ZUPT re-integration of each segment, and the RTS smoother for `fused`. With
//!   [`NavConfig::causal`] it returns exactly what the live pipeline produced (same code,
//!   bit for bit).
//!
//! Methods degrade gracefully: without an encoder `encoder` is skipped (with the reason in
//! [`MethodResult::skipped`]) and `fused` runs without encoder updates; without platform
//! samples the platform angle is integrated from `ω_rot` and `rims_single` is skipped;
//! without control points the metrics carry a note saying why they are empty.
//!
//! # Example
//!
//! ```
//! use nalgebra::Vector3;
//! use rims_core::nav::{Method, NavConfig, Pipeline};
//! use rims_core::sample::{ImuId, ImuSample, PlatformSample};
//! use rims_core::setup::{ImuSetup, PlatformsSetup, Setup, TrolleySetup};
//! use rims_core::time::TimestampNs;
//!
//! let setup = Setup {
//!     trolley: TrolleySetup {
//!         encoder_counts_per_metre: 6366.2,
//!         platform_positions_m: [[0.0, 0.25], [0.0, -0.25]],
//!     },
//!     platforms: PlatformsSetup { steps_per_revolution: 3200 },
//!     imu1: ImuSetup::ideal([0.0; 3]),
//!     imu2: ImuSetup::ideal([0.0; 3]),
//!     course: None,
//! };
//! let mut nav = Pipeline::new(&setup, &NavConfig::default())?;
//! let w = std::f64::consts::TAU; // platforms at 1 Hz, trolley standing still
//! for k in 0..2000u64 {
//!     let t = TimestampNs(1_000_000_000 + k * 10_000_000);
//!     let steps = (k as f64 * 0.01 * 3200.0) as i64;
//!     nav.push_platforms(&PlatformSample { t, commanded_rate_rad_s: [w, -w], steps: [steps, -steps] });
//!     for (id, rate) in [(ImuId::Imu1, w), (ImuId::Imu2, -w)] {
//!         let s = ImuSample {
//!             t,
//!             gyro_body_rad_s: Vector3::new(0.0, 0.0, rate),
//!             accel_body_m_s2: Vector3::new(0.0, 0.0, 9.81),
//!         };
//!         nav.push_imu(id, &s);
//!     }
//! }
//! let out = nav.finish()?;
//! let pair = out.method(Method::RimsPair);
//! let last = pair.trajectory.last().unwrap().pose;
//! assert!(last.x_m.abs() < 1e-6 && last.y_m.abs() < 1e-6);
//! assert!(out.method(Method::Encoder).skipped.is_some()); // no encoder in this input
//! # Ok::<(), rims_core::nav::NavError>(())
//! ```

pub mod config;
pub mod encoder;
pub mod frontend;
pub mod fusion;
pub mod inertial;
pub mod kalman;
pub mod live;
pub mod mechanize;
pub mod metrics;
pub mod offline;
pub mod platform;
pub mod rotation_removal;
pub mod spse;
pub mod static_align;
pub mod time_align;
pub mod zupt;

pub use config::{Method, NavConfig, NavError};
pub use frontend::{FrontEpoch, NavInput};
pub use live::bank::LiveEstimate;
pub use live::LivePipeline;
pub use mechanize::Pose;
pub use offline::{MethodResult, NavOutput, Pipeline, Signals, TrajectoryPoint};
pub use rotation_removal::{FilterTracking, RotationFilterConfig};
pub use static_align::AlignmentProgress;
pub use zupt::ZuptCorrection;
