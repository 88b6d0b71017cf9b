//! Fixed-coefficient cascade in transposed direct form II: the mirror of `scipy.signal.sosfilt`
//! (same recursion, same state layout as `sosfilt_zi`). Use it for fixed designs; for
//! coefficients that move while running use [`super::retune`].

use super::design::{Section, Sos};

/// State of one channel of a fixed [`Sos`] cascade: two delay values per section (scipy's
/// `zi[section] = [z0, z1]`). Allocated once; processing never allocates.
#[derive(Clone, Debug, PartialEq)]
pub struct SosState {
    /// `[section][0..2]`, exactly scipy's `zi` layout.
    pub zi: Vec<[f64; 2]>,
}

impl Sos {
    /// Number of sections.
    pub fn len(&self) -> usize {
        self.sections.len()
    }

    /// True when there are no sections.
    pub fn is_empty(&self) -> bool {
        self.sections.is_empty()
    }

    /// Zero state for one channel.
    pub fn zero_state(&self) -> SosState {
        SosState {
            zi: vec![[0.0; 2]; self.sections.len()],
        }
    }

    /// Steady-state response to a unit step, per section (scipy's `sosfilt_zi`). Multiply by
    /// the first sample to start without a transient.
    pub fn steady_state_zi(&self) -> SosState {
        let mut scale = 1.0;
        let mut zi = Vec::with_capacity(self.sections.len());
        for s in &self.sections {
            let [b0, b1, b2, a0, a1, a2] = normalised(s);
            // DF2T at rest under a constant input 1: y = G, z1 = b2 - a2 G, z0 = b1 - a1 G + z1.
            let _ = a0;
            let g = (b0 + b1 + b2) / (1.0 + a1 + a2);
            let z1 = b2 - a2 * g;
            let z0 = b1 - a1 * g + z1;
            zi.push([scale * z0, scale * z1]);
            scale *= g;
        }
        SosState { zi }
    }

    /// State for starting at rest on the constant value `x0` (scipy: `sosfilt_zi(sos) * x0`).
    pub fn steady_state(&self, x0: f64) -> SosState {
        let mut st = self.steady_state_zi();
        for z in &mut st.zi {
            z[0] *= x0;
            z[1] *= x0;
        }
        st
    }

    /// Filter one sample.
    #[inline]
    pub fn process(&self, state: &mut SosState, x: f64) -> f64 {
        let mut v = x;
        for (s, z) in self.sections.iter().zip(state.zi.iter_mut()) {
            let y = s[0] * v + z[0];
            z[0] = s[1] * v - s[4] * y + z[1];
            z[1] = s[2] * v - s[5] * y;
            v = y;
        }
        v
    }

    /// Filter a block in place (scipy's `sosfilt(sos, x, zi=...)` along one channel).
    pub fn process_block(&self, state: &mut SosState, data: &mut [f64]) {
        for x in data.iter_mut() {
            *x = self.process(state, *x);
        }
    }
}

fn normalised(s: &Section) -> Section {
    let a0 = s[3];
    [s[0] / a0, s[1] / a0, s[2] / a0, 1.0, s[4] / a0, s[5] / a0]
}

#[cfg(test)]
mod tests {
    use crate::filter::{butter_sos, FilterKind};

    #[test]
    fn steady_state_init_passes_a_constant() {
        let sos = butter_sos(4, FilterKind::Bandstop, &[0.8, 1.25], 100.0).unwrap();
        let mut st = sos.steady_state(9.81);
        for _ in 0..1000 {
            let y = sos.process(&mut st, 9.81);
            assert!((y - 9.81).abs() < 1e-9, "{y}");
        }
        let lp = butter_sos(3, FilterKind::Lowpass, &[2.0], 100.0).unwrap();
        let mut st = lp.steady_state(-3.0);
        let mut block = [-3.0; 64];
        lp.process_block(&mut st, &mut block);
        assert!(block.iter().all(|y| (y + 3.0).abs() < 1e-12));
    }
}
