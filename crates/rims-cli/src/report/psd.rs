//! Streaming Welch power spectral density (figure 4), the same estimate as
//! `scipy.signal.welch(x, fs, window="hann", nperseg=n, noverlap=n/2, detrend="constant",
//! scaling="density")`: Hann-windowed segments with 50 % overlap, each segment's mean removed,
//! one-sided density in units²/Hz. Memory is one segment, however long the signal.

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// A Welch PSD accumulator.
pub struct WelchPsd {
    nperseg: usize,
    fs_hz: f64,
    window: Vec<f64>,
    window_power: f64,
    buffer: Vec<f64>,
    fft: Arc<dyn Fft<f64>>,
    scratch: Vec<Complex<f64>>,
    accum: Vec<f64>,
    segments: u64,
}

impl WelchPsd {
    /// An accumulator with segments of `nperseg` samples (rounded up to even, at least 8) at
    /// `fs_hz`.
    pub fn new(nperseg: usize, fs_hz: f64) -> Self {
        let n = nperseg.max(8).next_multiple_of(2);
        // Periodic Hann, as scipy's get_window("hann", n) (fftbins=True).
        let window: Vec<f64> = (0..n)
            .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos())
            .collect();
        let window_power = window.iter().map(|w| w * w).sum();
        let fft = FftPlanner::new().plan_fft_forward(n);
        Self {
            nperseg: n,
            fs_hz,
            window,
            window_power,
            buffer: Vec::with_capacity(n),
            fft,
            scratch: vec![Complex::new(0.0, 0.0); n],
            accum: vec![0.0; n / 2 + 1],
            segments: 0,
        }
    }

    /// Add one sample (non-finite samples restart the current segment).
    pub fn push(&mut self, x: f64) {
        if !x.is_finite() {
            self.buffer.clear();
            return;
        }
        self.buffer.push(x);
        if self.buffer.len() == self.nperseg {
            self.segment();
            // 50 % overlap: keep the second half as the start of the next segment.
            self.buffer.drain(..self.nperseg / 2);
        }
    }

    fn segment(&mut self) {
        let n = self.nperseg;
        let mean = self.buffer.iter().sum::<f64>() / n as f64;
        for ((c, x), w) in self.scratch.iter_mut().zip(&self.buffer).zip(&self.window) {
            *c = Complex::new((x - mean) * w, 0.0);
        }
        self.fft.process(&mut self.scratch);
        let scale = 1.0 / (self.fs_hz * self.window_power);
        for (k, a) in self.accum.iter_mut().enumerate() {
            let mut p = self.scratch[k].norm_sqr() * scale;
            if k != 0 && k != n / 2 {
                p *= 2.0;
            }
            *a += p;
        }
        self.segments += 1;
    }

    /// `(frequencies in Hz, PSD)`, or `None` when not one full segment was seen.
    pub fn finish(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        if self.segments == 0 {
            return None;
        }
        let df = self.fs_hz / self.nperseg as f64;
        let freq = (0..self.accum.len()).map(|k| k as f64 * df).collect();
        let psd = self
            .accum
            .iter()
            .map(|a| a / self.segments as f64)
            .collect();
        Some((freq, psd))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_power_lands_at_its_frequency_and_integrates_to_its_variance() {
        let fs = 200.0;
        let f0 = 12.5;
        let amp = 3.0;
        let mut w = WelchPsd::new(256, fs);
        for i in 0..20_000 {
            let t = i as f64 / fs;
            w.push(amp * (std::f64::consts::TAU * f0 * t).sin() + 7.0);
        }
        let (f, p) = w.finish().unwrap();
        let (kmax, _) = p
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        assert!((f[kmax] - f0).abs() < 1e-9, "peak at {}", f[kmax]);
        // Parseval: the density integrates to the variance amp²/2 (the mean is removed).
        let df = f[1] - f[0];
        let var: f64 = p.iter().sum::<f64>() * df;
        assert!(
            (var - amp * amp / 2.0).abs() < 0.05 * amp * amp / 2.0,
            "{var}"
        );
    }

    #[test]
    fn white_noise_density_is_flat() {
        // Deterministic LCG uniform noise, variance 1/12, density 1/(12·fs/2) one-sided.
        let fs = 100.0;
        let mut s: u64 = 12345;
        let mut w = WelchPsd::new(128, fs);
        for _ in 0..200_000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            w.push((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        }
        let (_, p) = w.finish().unwrap();
        let expected = 1.0 / 12.0 / (fs / 2.0);
        let mid: f64 = p[10..50].iter().sum::<f64>() / 40.0;
        assert!((mid / expected - 1.0).abs() < 0.05, "{mid} vs {expected}");
    }

    #[test]
    fn too_short_gives_none() {
        let mut w = WelchPsd::new(64, 10.0);
        for _ in 0..63 {
            w.push(1.0);
        }
        assert!(w.finish().is_none());
    }
}
