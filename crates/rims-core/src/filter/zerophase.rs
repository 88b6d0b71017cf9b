//! Zero-phase (forward–backward) rotation filtering for offline reprocessing, with the
//! rotation frequency given per sample.
//!
//! The data run forward through a [`RotationFilter`] retuned every sample, then backward
//! through the same filter retuned along the reversed rate track. The magnitude response is
//! squared (a band stop of prototype order N acts like order 2N in attenuation) and the
//! phase cancels, so features of the trajectory are not delayed.
//!
//! Edges: each end is extended by repeating the rotation period next to it (the rate track
//! likewise) over [`EDGE_PAD_PERIODS`] periods. A disturbance locked to the platform angle
//! continues without a jump across the edge (an odd reflection, scipy's `filtfilt` default,
//! would flip it and shift the mean by twice its value at the edge); the repeated period rides
//! on the linear trend measured from the two periods at that end, so slow signals continue
//! too. Each pass starts at rest on the mean of the period it
//! repeats, so the start-up transient decays inside the padding, not in the data.

use super::retune::{RotationFilter, RotationFilterSpec};
use super::FilterError;

/// Length of the padding at each end, in rotation periods at that end's rate.
pub const EDGE_PAD_PERIODS: f64 = 16.0;

/// Forward–backward filter `data` (interleaved frames of `n_channels` values, one frame per
/// entry of `f_rot_hz`) in place with the rotation filter `spec` at `fs_hz`.
///
/// Errors: an invalid spec or sample rate, or `data.len() != f_rot_hz.len()·n_channels`.
/// Non-finite rates keep the previous tuning (see [`RotationFilter::retune`]). Allocates
/// working buffers (offline use).
pub fn zero_phase(
    spec: &RotationFilterSpec,
    fs_hz: f64,
    f_rot_hz: &[f64],
    n_channels: usize,
    data: &mut [f64],
) -> Result<(), FilterError> {
    let n = f_rot_hz.len();
    if n_channels == 0 || data.len() != n * n_channels {
        return Err(FilterError::Shape {
            frames: n,
            n_channels,
            len: data.len(),
        });
    }
    let first_rate = f_rot_hz
        .iter()
        .copied()
        .find(|f| f.is_finite())
        .unwrap_or(1.0);
    let mut filter = RotationFilter::new(spec, fs_hz, first_rate)?;
    if n < 2 {
        return Ok(());
    }
    let nch = n_channels;
    let period_for = |f: f64| -> usize {
        let f = if f.is_finite() { f } else { first_rate };
        let f = f.clamp(spec.min_f_rot_hz, 0.45 * fs_hz);
        ((fs_hz / f).round() as usize).clamp(1, n)
    };
    let (per_s, per_e) = (period_for(f_rot_hz[0]), period_for(f_rot_hz[n - 1]));
    let pad_s = (EDGE_PAD_PERIODS * per_s as f64).ceil() as usize;
    let pad_e = (EDGE_PAD_PERIODS * per_e as f64).ceil() as usize;
    let total = pad_s + n + pad_e;
    let mut ext = vec![0.0; total * nch];
    let mut rate = vec![0.0; total];
    // Trend per channel from the means of the two periods at each end (zero if the data
    // hold fewer than two periods).
    let mut slope_s = vec![0.0; nch];
    let mut slope_e = vec![0.0; nch];
    end_slope(data, nch, 0, per_s, &mut slope_s);
    end_slope(data, nch, n.saturating_sub(2 * per_e), per_e, &mut slope_e);
    // Before the start: ext[pad_s - j] = data[src] − slope·(j + src), src = (per − j mod per)
    // mod per: the first period repeated, riding on the extrapolated trend.
    for j in 1..=pad_s {
        let src = (per_s - j % per_s) % per_s;
        let dst = pad_s - j;
        for ch in 0..nch {
            ext[dst * nch + ch] = data[src * nch + ch] - slope_s[ch] * (j + src) as f64;
        }
        rate[dst] = f_rot_hz[src];
    }
    ext[pad_s * nch..(pad_s + n) * nch].copy_from_slice(data);
    rate[pad_s..pad_s + n].copy_from_slice(f_rot_hz);
    // After the end: ext[pad_s + n − 1 + j] = data[src] + slope·(n − 1 + j − src),
    // src = n − per + (j − 1) mod per.
    for j in 1..=pad_e {
        let src = n - per_e + (j - 1) % per_e;
        let dst = pad_s + n - 1 + j;
        for ch in 0..nch {
            ext[dst * nch + ch] = data[src * nch + ch] + slope_e[ch] * (n - 1 + j - src) as f64;
        }
        rate[dst] = f_rot_hz[src];
    }
    let mut state = filter.new_state(nch);
    // Forward.
    let mut rest = vec![0.0; nch];
    period_mean(&ext[..per_s * nch], nch, &mut rest);
    state.init_steady(&rest);
    filter.process_block_retuned(&mut state, &mut ext, &rate);
    // Backward: reverse the frames and the rate track, filter, reverse back.
    reverse_frames(&mut ext, nch);
    rate.reverse();
    period_mean(&ext[..per_e * nch], nch, &mut rest);
    state.init_steady(&rest);
    filter.process_block_retuned(&mut state, &mut ext, &rate);
    reverse_frames(&mut ext, nch);
    data.copy_from_slice(&ext[pad_s * nch..(pad_s + n) * nch]);
    Ok(())
}

/// Per-channel slope (per sample) between the means of `[start, start+per)` and
/// `[start+per, start+2per)`; zero when the data hold fewer than two periods.
fn end_slope(data: &[f64], nch: usize, start: usize, per: usize, out: &mut [f64]) {
    let n = data.len() / nch;
    out.iter_mut().for_each(|m| *m = 0.0);
    if start + 2 * per > n {
        return;
    }
    let mut a = vec![0.0; nch];
    let mut b = vec![0.0; nch];
    period_mean(&data[start * nch..(start + per) * nch], nch, &mut a);
    period_mean(
        &data[(start + per) * nch..(start + 2 * per) * nch],
        nch,
        &mut b,
    );
    for ch in 0..nch {
        out[ch] = (b[ch] - a[ch]) / per as f64;
    }
}

fn period_mean(frames: &[f64], nch: usize, out: &mut [f64]) {
    out.iter_mut().for_each(|m| *m = 0.0);
    for frame in frames.chunks_exact(nch) {
        for (m, &x) in out.iter_mut().zip(frame) {
            *m += x;
        }
    }
    let count = (frames.len() / nch) as f64;
    out.iter_mut().for_each(|m| *m /= count);
}

fn reverse_frames(data: &mut [f64], nch: usize) {
    let frames = data.len() / nch;
    for i in 0..frames / 2 {
        let j = frames - 1 - i;
        for ch in 0..nch {
            data.swap(i * nch + ch, j * nch + ch);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn removes_a_rotation_locked_tone_without_delay() {
        let fs = 100.0;
        let n = 6000;
        let mut phase = 0.0_f64;
        let mut rates = Vec::with_capacity(n);
        let mut data = Vec::with_capacity(n * 2);
        let mut slow = Vec::with_capacity(n);
        for i in 0..n {
            let t = i as f64 / fs;
            let f = 1.0 + 0.5 * (2.0 * PI * t / 60.0).sin();
            rates.push(f);
            let s = 0.3 * (2.0 * PI * 0.05 * t).sin();
            slow.push(s);
            data.push(9.81 + s + 0.5 * phase.cos());
            data.push(-s + 0.5 * phase.sin());
            phase += 2.0 * PI * f / fs;
        }
        let spec = RotationFilterSpec::bandstop(4, [0.8, 1.25]);
        zero_phase(&spec, fs, &rates, 2, &mut data).unwrap();
        // Interior (10 periods from either end): the tone is gone and the slow signal
        // is undelayed. Edges: the chirp (5 % rate change per period) makes the repeated
        // period imperfect, a residual below 10 % of the tone remains there.
        let (mut interior, mut edge): (f64, f64) = (0.0, 0.0);
        for i in 0..n {
            let e = (data[2 * i] - 9.81 - slow[i])
                .abs()
                .max((data[2 * i + 1] + slow[i]).abs());
            if (1000..n - 1000).contains(&i) {
                interior = interior.max(e);
            } else {
                edge = edge.max(e);
            }
        }
        assert!(interior < 1e-3, "interior residual {interior}");
        assert!(edge < 0.05, "edge residual {edge}");
    }

    #[test]
    fn shape_errors() {
        let spec = RotationFilterSpec::bandstop(2, [0.8, 1.25]);
        let mut d = vec![0.0; 5];
        assert!(zero_phase(&spec, 100.0, &[1.0, 1.0], 2, &mut d).is_err());
        assert!(zero_phase(&spec, 100.0, &[1.0, 1.0], 0, &mut d).is_err());
        let mut one = vec![3.0, 4.0];
        zero_phase(&spec, 100.0, &[1.0], 2, &mut one).unwrap();
        assert_eq!(one, vec![3.0, 4.0]);
    }
}
