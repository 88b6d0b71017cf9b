//! The input of the `filter_loop` benchmark, shared with `examples/pipeline_profile.rs`
//! (`filter` workload) so that the timed and the counted runs filter the same signal.

/// Sample rate of the workload, Hz.
pub const FS_HZ: f64 = 1000.0;
/// Frames (samples per channel) of one block.
pub const FRAMES: usize = 4096;

/// Interleaved input of `n_channels` channels and the rotation rate of every frame (Hz): a
/// gravity-like constant plus a rotation-locked tone, the rate wandering 0.5…1.5 Hz.
pub fn input(n_channels: usize) -> (Vec<f64>, Vec<f64>) {
    let mut data = Vec::with_capacity(FRAMES * n_channels);
    let mut rates = Vec::with_capacity(FRAMES);
    let mut phase = 0.0_f64;
    for i in 0..FRAMES {
        let f_rot = 1.0 + 0.5 * (i as f64 * 1e-3).sin() + 1e-3 * ((i * 7919) % 13) as f64;
        rates.push(f_rot);
        phase += 2.0 * std::f64::consts::PI * f_rot / FS_HZ;
        for ch in 0..n_channels {
            data.push(9.81 * (ch % 2) as f64 + 0.05 * (phase + ch as f64).cos());
        }
    }
    (data, rates)
}
