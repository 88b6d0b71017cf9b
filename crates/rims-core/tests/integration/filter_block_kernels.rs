//! The chunked block kernels (`process_block`, `process_block_retuned`) against the
//! frame-by-frame reference (`retune` + `process`), bit for bit, over every channel-group
//! shape, chunk boundaries, section counts that do and do not fill a pass, rates that are
//! clamped, non-finite or above fs/4 (where the `tan` approximation hands over to the
//! library), and a spec whose coefficients need one division per section.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rims_core::filter::{RotationFilter, RotationFilterSpec};

fn specs() -> Vec<(&'static str, RotationFilterSpec)> {
    vec![
        ("order 1", RotationFilterSpec::bandstop(1, [0.8, 1.25])),
        ("order 4", RotationFilterSpec::bandstop(4, [0.8, 1.25])),
        ("order 5", RotationFilterSpec::bandstop(5, [0.7, 1.4])),
        ("order 8", RotationFilterSpec::bandstop(8, [0.8, 1.25])),
        (
            "order 3 + harmonic 2 + lowpass 3",
            RotationFilterSpec::bandstop(3, [0.8, 1.25])
                .with_second_harmonic(2, [0.9, 1.1])
                .with_lowpass(3, 0.5),
        ),
        (
            "order 8 + harmonic 8 + lowpass 8 (20 sections)",
            RotationFilterSpec::bandstop(8, [0.8, 1.25])
                .with_second_harmonic(8, [0.9, 1.1])
                .with_lowpass(8, 0.4),
        ),
        (
            "lowpass far above the band (one division per section)",
            RotationFilterSpec::bandstop(2, [0.8, 1.25]).with_lowpass(5, 1e80),
        ),
    ]
}

/// Rates over the whole usable range and beyond, with non-finite entries.
fn rates(rng: &mut ChaCha8Rng, frames: usize, fs: f64) -> Vec<f64> {
    (0..frames)
        .map(|_| match rng.random_range(0..20) {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => -3.0,
            3 => 0.0,
            4 => fs, // clamped to the top of the range
            5..=7 => rng.random_range(0.25 * fs..0.5 * fs), // tan above π/4
            _ => rng.random_range(0.01..0.1 * fs),
        })
        .collect()
}

fn check(
    name: &str,
    spec: &RotationFilterSpec,
    nch: usize,
    frames: usize,
    rng: &mut ChaCha8Rng,
) -> Result<(), String> {
    let fs = 200.0;
    let data: Vec<f64> = (0..frames * nch)
        .map(|_| rng.random_range(-5.0..5.0))
        .collect();
    let r = rates(rng, frames, fs);
    let first: Vec<f64> = (0..nch).map(|c| c as f64 - 1.5).collect();

    let mut block = RotationFilter::new(spec, fs, 1.0).unwrap();
    let mut frame = block.clone();
    let (mut sb, mut sf) = (block.new_state(nch), frame.new_state(nch));
    sb.init_steady(&first);
    sf.init_steady(&first);
    let (mut yb, mut yf) = (data.clone(), data.clone());

    block.process_block_retuned(&mut sb, &mut yb, &r);
    for (fr, &rate) in yf.chunks_exact_mut(nch).zip(&r) {
        frame.retune(rate);
        frame.process(&mut sf, fr);
    }
    let ctx = format!("{name}, {nch} channels, {frames} frames");
    if yb
        .iter()
        .map(|x| x.to_bits())
        .ne(yf.iter().map(|x| x.to_bits()))
    {
        return Err(format!("retuned outputs differ: {ctx}"));
    }
    if sb != sf {
        return Err(format!("retuned states differ: {ctx}"));
    }
    if block.f_rot_hz().to_bits() != frame.f_rot_hz().to_bits() {
        return Err(format!("tuning after the block differs: {ctx}"));
    }

    // Fixed coefficients, continuing from there.
    block.process_block(&mut sb, &mut yb);
    for fr in yf.chunks_exact_mut(nch) {
        frame.process(&mut sf, fr);
    }
    if yb
        .iter()
        .map(|x| x.to_bits())
        .ne(yf.iter().map(|x| x.to_bits()))
    {
        return Err(format!("fixed outputs differ: {ctx}"));
    }
    if sb != sf {
        return Err(format!("fixed states differ: {ctx}"));
    }
    Ok(())
}

#[test]
fn block_kernels_equal_frame_by_frame_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut cases = 0;
    for (name, spec) in specs() {
        // Every group shape: 1..=8 lanes (widths 4 and 8), several groups, a full 24.
        for nch in (1..=17).chain([24]) {
            // Around the block threshold (8 frames) and the chunk length (128 frames).
            for frames in [0, 1, 7, 8, 9, 127, 128, 129, 260] {
                if let Err(e) = check(name, &spec, nch, frames, &mut rng) {
                    panic!("{e}");
                }
                cases += 1;
            }
        }
    }
    assert_eq!(cases, 7 * 18 * 9);
}

#[test]
fn constant_passes_exactly_through_the_retuned_block() {
    // The 9.81 requirement on the block path: retuned every sample over a sweep 0.2 → 5 Hz.
    for fs in [100.0, 1000.0] {
        for (name, spec) in specs() {
            let mut f = RotationFilter::new(&spec, fs, 0.2).unwrap();
            let nch = 6;
            let mut st = f.new_state(nch);
            let level = [9.81, 0.0, -9.81, 1e-3, 9.81, 123.0];
            st.init_steady(&level);
            let n = (20.0 * fs) as usize;
            let rates: Vec<f64> = (0..n)
                .map(|i| 0.2 * 25f64.powf(i as f64 / (n - 1) as f64))
                .collect();
            let mut data: Vec<f64> = (0..n).flat_map(|_| level).collect();
            f.process_block_retuned(&mut st, &mut data, &rates);
            for (i, fr) in data.chunks_exact(nch).enumerate() {
                assert_eq!(fr, level, "{name} fs {fs}: frame {i}");
            }
        }
    }
}
