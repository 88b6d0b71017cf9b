//! Frequency response of a second-order-section cascade, like `scipy.signal.sosfreqz`
//! evaluated at chosen frequencies.

use super::design::Sos;
use nalgebra::Complex;
use std::f64::consts::PI;

/// Response of a filter at one frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResponsePoint {
    /// Frequency in Hz.
    pub hz: f64,
    /// Complex response `H(e^{jω})`.
    pub h: Complex<f64>,
    /// Magnitude in dB, `20·log10|H|` (−∞ exactly on a zero).
    pub db: f64,
    /// Phase in degrees, `(−180, 180]` (numpy's `angle`).
    pub phase_deg: f64,
}

impl Sos {
    /// Complex response at `hz` for sample rate `fs_hz`:
    /// `Π (b0 + b1 e^{−jω} + b2 e^{−2jω}) / (a0 + a1 e^{−jω} + a2 e^{−2jω})`, `ω = 2π·hz/fs`.
    pub fn response_at(&self, fs_hz: f64, hz: f64) -> ResponsePoint {
        let w = 2.0 * PI * hz / fs_hz;
        let zm1 = Complex::new(0.0, -w).exp();
        let mut h = Complex::new(1.0, 0.0);
        for s in &self.sections {
            // Horner in e^{-jω}, as numpy's polyval in scipy's freqz.
            let num = (zm1 * s[2] + s[1]) * zm1 + s[0];
            let den = (zm1 * s[5] + s[4]) * zm1 + s[3];
            h *= num / den;
        }
        ResponsePoint {
            hz,
            h,
            db: 20.0 * h.norm().log10(),
            phase_deg: h.im.atan2(h.re).to_degrees(),
        }
    }

    /// Response at each frequency in `hz` (allocates the result).
    pub fn response(&self, fs_hz: f64, hz: &[f64]) -> Vec<ResponsePoint> {
        hz.iter().map(|&f| self.response_at(fs_hz, f)).collect()
    }
}

#[cfg(test)]
mod tests {
    use crate::filter::{butter_sos, FilterKind};

    #[test]
    fn butterworth_is_3db_at_the_edge_and_flat_at_dc() {
        let sos = butter_sos(4, FilterKind::Lowpass, &[10.0], 100.0).unwrap();
        let r = sos.response(100.0, &[0.0, 10.0]);
        assert!(r[0].db.abs() < 1e-12);
        assert!((r[1].db - 20.0 * 0.5f64.sqrt().log10()).abs() < 1e-9);
        let bs = butter_sos(2, FilterKind::Bandstop, &[0.8, 1.25], 100.0).unwrap();
        let centre = 100.0 / std::f64::consts::PI
            * ((std::f64::consts::PI * 0.8 / 100.0).tan()
                * (std::f64::consts::PI * 1.25 / 100.0).tan())
            .sqrt()
            .atan();
        assert!(bs.response_at(100.0, centre).db < -200.0);
    }
}
