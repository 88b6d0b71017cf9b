//! Signal-processing building blocks shared by the stages: two-lane arithmetic (`lanes`,
//! the crate's one user of `core::arch`), `sin`/`cos` ([`trig`]), a fixed-capacity ring
//! ([`ring`]), the platform-rate smoothers ([`smooth`]) and a cached reciprocal
//! ([`Recip`]), and the switch of the run-time kernel dispatch ([`SimdMode`]). Nothing here
//! knows about navigation.

pub(crate) mod lanes;
pub use lanes::{SimdMode, SimdModeError};
pub mod ring;
pub mod smooth;
pub mod trig;

/// `1/dt` for a sample interval that rarely changes: one division per new interval, then a
/// multiplication per use.
#[derive(Clone, Copy, Debug)]
pub struct Recip {
    bits: u64,
    inv: f64,
}

impl Default for Recip {
    fn default() -> Self {
        Self::new()
    }
}

impl Recip {
    /// No interval seen yet.
    pub fn new() -> Self {
        Self {
            bits: 0,
            inv: f64::INFINITY,
        }
    }

    /// `1/x` (∞ for 0, as the division gives).
    #[inline]
    pub fn of(&mut self, x: f64) -> f64 {
        if x.to_bits() != self.bits {
            self.bits = x.to_bits();
            self.inv = 1.0 / x;
        }
        self.inv
    }
}
