//! Butterworth filters: scipy-faithful design, frequency response, and the retunable
//! multi-channel rotation filter bank.
//!
//! * [`butter_sos`] designs lowpass, highpass, bandpass and bandstop filters of prototype
//!   order 1..=8 as second-order sections, matching `scipy.signal.butter(..., output='sos')`
//!   (fs = 2 normalisation, gain in section 0, scipy's section order) — see [`design`].
//! * [`Sos::response`] gives magnitude (dB) and phase at chosen frequencies (`sosfreqz`).
//! * [`Sos::process`] / [`Sos::process_block`] with [`Sos::steady_state`] mirror `sosfilt` /
//!   `sosfilt_zi` for fixed coefficients (transposed direct form II).
//! * [`RotationFilter`] + [`BankState`] remove the rotation-frequency component: a band stop
//!   (optionally a second one at `2·f_rot`, optionally a lowpass below `f_rot`) retuned from
//!   the measured rate as often as every sample, built from TPT state-variable sections that
//!   pass a constant exactly and do not ring when retuned — see [`retune`]. One filter
//!   (coefficients) drives any number of channel states; processing and retuning never
//!   allocate.
//! * [`zero_phase`] runs the rotation filter forward and backward over a recording with a
//!   per-sample rate track (offline reprocessing).
//!
//! # Example: the navigation bank
//!
//! ```
//! use rims_core::filter::{RotationFilter, RotationFilterSpec};
//!
//! // Trolley-frame x/y accelerations of both IMUs: one design, four channels.
//! let fs_hz = 200.0;
//! let spec = RotationFilterSpec::bandstop(4, [0.8, 1.25]); // 0.8…1.25 · f_rot
//! let mut filter = RotationFilter::new(&spec, fs_hz, 1.0)?;
//! let mut state = filter.new_state(4);
//!
//! // Start at rest on the first frame (like scipy's sosfilt_zi · x0).
//! let first = [0.1, -0.2, 0.1, -0.2];
//! state.init_steady(&first);
//!
//! let mut phase = 0.0_f64;
//! let mut worst: f64 = 0.0;
//! for n in 0..4000 {
//!     let omega_rot_rad_s = 2.0 * std::f64::consts::PI * (1.0 + 0.25 * (n as f64 / 4000.0));
//!     phase += omega_rot_rad_s / fs_hz;
//!     // A body-frame bias of 0.05 m/s² rotated into the trolley frame: a tone at f_rot.
//!     let tone = 0.05 * phase.cos();
//!     let mut frame = [0.1 + tone, -0.2 + tone, 0.1 - tone, -0.2 - tone];
//!     filter.retune_from_rate(omega_rot_rad_s); // f_rot = |ω_rot| / 2π
//!     filter.process(&mut state, &mut frame); // in place, no allocation
//!     if n > 2000 {
//!         worst = worst.max((frame[0] - 0.1).abs());
//!     }
//! }
//! assert!(worst < 0.05 * 0.01, "tone left: {worst}"); // > 40 dB down while the rate moves
//! # Ok::<(), rims_core::filter::FilterError>(())
//! ```
//!
//! Fixed design, as scipy would give it:
//!
//! ```
//! use rims_core::filter::{butter_sos, FilterKind};
//! let sos = butter_sos(4, FilterKind::Bandstop, &[0.8, 1.25], 100.0)?;
//! assert_eq!(sos.sections.len(), 4);
//! let r = sos.response_at(100.0, 10.0);
//! assert!(r.db.abs() < 0.01);
//! # Ok::<(), rims_core::filter::FilterError>(())
//! ```

pub mod design;
pub mod response;
pub mod retune;
pub mod sos;
pub mod zerophase;

pub use design::{butter_sos, butter_zpk, FilterKind, Section, Sos, Zpk, MAX_ORDER};
pub use response::ResponsePoint;
pub use retune::{
    tan_pade, BankState, RelativeBand, RelativeLowpass, RotationFilter, RotationFilterSpec,
};
pub use sos::SosState;
pub use zerophase::{zero_phase, EDGE_PAD_PERIODS};

/// Why a filter cannot be designed or applied.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// Order outside 1..=8.
    #[error("filter order must be between 1 and {max}, got {order}", max = MAX_ORDER)]
    Order {
        /// The order given.
        order: usize,
    },
    /// Sample rate not a positive finite number.
    #[error("sample rate must be a positive number of Hz, got {fs_hz}")]
    SampleRate {
        /// The rate given.
        fs_hz: f64,
    },
    /// Wrong number of band edges for the filter type.
    #[error("a {kind} filter takes {expected} band edge(s), got {got}")]
    EdgeCount {
        /// The filter type.
        kind: &'static str,
        /// Edges it takes.
        expected: usize,
        /// Edges given.
        got: usize,
    },
    /// An edge outside (0, Nyquist).
    #[error("band edge {edge_hz} Hz must lie strictly between 0 and the Nyquist frequency {nyquist_hz} Hz")]
    Edge {
        /// The edge given.
        edge_hz: f64,
        /// fs / 2.
        nyquist_hz: f64,
    },
    /// Low edge not below the high edge.
    #[error("low band edge {low_hz} must be below the high edge {high_hz}")]
    BandOrder {
        /// Low edge.
        low_hz: f64,
        /// High edge.
        high_hz: f64,
    },
    /// A relative edge or ratio not positive and finite.
    #[error("relative band edges and ratios must be positive numbers, got {value}")]
    RelativeEdge {
        /// The value given.
        value: f64,
    },
    /// A rotation frequency that cannot be used.
    #[error("rotation frequency {f_rot_hz} Hz cannot be used")]
    Rate {
        /// The rate given.
        f_rot_hz: f64,
    },
    /// Unknown filter type name.
    #[error("unknown filter type '{0}' (expected lowpass, highpass, bandpass or bandstop)")]
    UnknownKind(String),
    /// Data length does not match frames × channels.
    #[error("data has {len} values, expected {frames} frames × {n_channels} channels")]
    Shape {
        /// Frames (rates) given.
        frames: usize,
        /// Channels.
        n_channels: usize,
        /// Values given.
        len: usize,
    },
}
