//! Required behaviour of the retunable rotation filter (issue 2), each as a test.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rims_core::filter::{RotationFilter, RotationFilterSpec};
use std::f64::consts::PI;

fn specs() -> Vec<(&'static str, RotationFilterSpec)> {
    vec![
        ("order 4", RotationFilterSpec::bandstop(4, [0.8, 1.25])),
        ("order 8", RotationFilterSpec::bandstop(8, [0.8, 1.25])),
        (
            "order 3 + 2·f_rot + lowpass",
            RotationFilterSpec::bandstop(3, [0.7, 1.4])
                .with_second_harmonic(2, [0.8, 1.25])
                .with_lowpass(3, 0.5),
        ),
    ]
}

#[test]
fn constant_input_is_preserved_while_retuned_every_sample() {
    for fs in [100.0, 1000.0] {
        for (name, spec) in specs() {
            let n = (30.0 * fs) as usize;
            let mut f = RotationFilter::new(&spec, fs, 0.2).unwrap();
            let mut st = f.new_state(2);
            st.init_steady(&[9.81, 0.0]);
            let mut worst: f64 = 0.0;
            for i in 0..n {
                // 0.2 → 5 Hz, exponential sweep
                f.retune(0.2 * 25f64.powf(i as f64 / (n - 1) as f64));
                let mut fr = [9.81, 0.0];
                f.process(&mut st, &mut fr);
                worst = worst.max((fr[0] - 9.81).abs() / 9.81).max(fr[1].abs());
            }
            assert!((f.f_rot_hz() - 5.0).abs() < 1e-9);
            assert!(worst <= 1e-9, "{name} fs {fs}: relative error {worst:e}");
        }
    }
}

/// Rotation phase and the rotation-locked disturbance (a body-frame bias rotated into the
/// trolley frame): the tone the filter exists for.
struct Rotation {
    phase: f64,
    fs: f64,
}

impl Rotation {
    fn step(&mut self, f_rot: f64) -> f64 {
        let p = self.phase;
        self.phase += 2.0 * PI * f_rot / self.fs;
        p
    }
}

/// Sweep 0.5 → 2 Hz over 20 s, then hold 2 Hz for 20 s, on a constant + rotation-locked tone +
/// slow signal. Returns the per-period maximum |retuned − fixed| after the hold starts, and the
/// largest pole radius of the fixed design.
fn sweep_then_hold(spec: &RotationFilterSpec, fs: f64) -> (Vec<f64>, f64, usize) {
    let f_end = 2.0;
    let mut f = RotationFilter::new(spec, fs, 0.5).unwrap();
    let mut fixed = f.clone();
    fixed.retune(f_end);
    let fixed_sos = fixed.equivalent_sos().unwrap();
    let mut pole_radius: f64 = 0.0;
    for (kind, order, edges) in fixed.equivalent_designs() {
        let zpk = rims_core::filter::butter_zpk(order, kind, &edges, fs).unwrap();
        for p in zpk.poles {
            pole_radius = pole_radius.max(p.norm());
        }
    }
    let mut rot = Rotation { phase: 0.0, fs };
    let sweep = (20.0 * fs) as usize;
    let hold = (20.0 * fs) as usize;
    let x0 = 9.81 + TONE;
    let mut st = f.new_state(1);
    st.init_steady(&[x0]);
    let mut fst = fixed_sos.steady_state(x0);
    let per = (fs / f_end) as usize;
    let mut per_period = vec![0.0_f64; hold / per];
    for i in 0..sweep + hold {
        let r = if i < sweep {
            0.5 + (f_end - 0.5) * i as f64 / sweep as f64
        } else {
            f_end
        };
        let ph = rot.step(r);
        let x = 9.81 + TONE * ph.cos() + 0.2 * (2.0 * PI * 0.07 * i as f64 / fs).sin();
        f.retune(r);
        let mut fr = [x];
        f.process(&mut st, &mut fr);
        let yf = fixed_sos.process(&mut fst, x);
        if i >= sweep && (i - sweep) / per < per_period.len() {
            let k = (i - sweep) / per;
            per_period[k] = per_period[k].max((fr[0] - yf).abs());
        }
    }
    (per_period, pole_radius, per)
}

const TONE: f64 = 0.3;

#[test]
fn converges_to_the_fixed_filter_at_the_final_rate() {
    // Bands whose own memory fades within 10 periods: the difference must be below 1e-6 of
    // the amplitude of the varying input (tone + slow signal) by then.
    let wide = [
        RotationFilterSpec::bandstop(2, [0.5, 2.0]),
        RotationFilterSpec::bandstop(2, [0.5, 2.0])
            .with_second_harmonic(2, [0.5, 2.0])
            .with_lowpass(2, 0.5),
        RotationFilterSpec::bandstop(3, [0.4, 2.5]),
    ];
    for fs in [100.0, 1000.0] {
        for spec in &wide {
            let (d, _, _) = sweep_then_hold(spec, fs);
            assert!(
                d[10] < 1e-6 * (TONE + 0.2),
                "{spec:?} fs {fs}: difference {:e} after 10 periods",
                d[10]
            );
        }
    }
}

#[test]
fn narrow_bands_converge_at_the_rate_of_their_own_poles() {
    // A narrow high-order band stop remembers longer than 10 periods whatever the topology
    // (the fixed reference itself rings from the sweep). The retuned filter must add no
    // slower mode: after the hold starts the difference decays at least as fast as the
    // slowest pole of the fixed design.
    for fs in [100.0, 1000.0] {
        for order in [4, 8] {
            let spec = RotationFilterSpec::bandstop(order, [0.8, 1.25]);
            let (d, r, per) = sweep_then_hold(&spec, fs);
            for k in 5..d.len() {
                let bound = 4.0 * d[0] * r.powi(((k - 1) * per) as i32);
                assert!(
                    d[k] <= bound.max(1e-12),
                    "order {order} fs {fs}: period {k}: {:e} > {:e}",
                    d[k],
                    bound
                );
            }
            assert!(d[d.len() - 1] < 0.02 * d[0]);
        }
    }
}

#[test]
fn rate_step_leaves_the_new_tone_30_db_down_within_3_periods() {
    for fs in [100.0, 1000.0] {
        for (name, spec) in specs() {
            let mut f = RotationFilter::new(&spec, fs, 1.0).unwrap();
            let mut st = f.new_state(1);
            let mut rot = Rotation { phase: 0.0, fs };
            st.init_steady(&[9.81 + TONE]);
            let before = (40.0 * fs) as usize; // 40 periods at 1 Hz
            let after = (6.0 / 1.5 * fs) as usize; // 6 periods at 1.5 Hz
            let settle = (3.0 / 1.5 * fs) as usize;
            let mut worst: f64 = 0.0;
            for i in 0..before + after {
                let r = if i < before { 1.0 } else { 1.5 };
                let x = 9.81 + TONE * rot.step(r).cos();
                f.retune(r);
                let mut fr = [x];
                f.process(&mut st, &mut fr);
                if i >= before + settle {
                    worst = worst.max((fr[0] - 9.81).abs());
                }
            }
            let db = 20.0 * (worst / TONE).log10();
            assert!(db <= -30.0, "{name} fs {fs}: tone only {db:.1} dB down");
        }
    }
}

#[test]
fn random_rates_every_sample_stay_bounded() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (name, spec) in specs() {
        let fs = 200.0;
        let mut f = RotationFilter::new(&spec, fs, 1.0).unwrap();
        let mut st = f.new_state(1);
        st.init_steady(&[9.81]);
        let n = 1_000_000;
        let mut max_in: f64 = 0.0;
        let (mut rms_first, mut rms_last) = (0.0, 0.0);
        let mut max_out: f64 = 0.0;
        for i in 0..n {
            let r: f64 = rng.random_range(0.25..4.0);
            let x = 9.81 + rng.random_range(-1.0_f64..1.0);
            max_in = max_in.max((x - 9.81).abs());
            f.retune(r);
            let mut fr = [x];
            f.process(&mut st, &mut fr);
            let e = fr[0] - 9.81;
            assert!(e.is_finite(), "{name}: non-finite output at {i}");
            max_out = max_out.max(e.abs());
            if i < n / 10 {
                rms_first += e * e;
            } else if i >= n - n / 10 {
                rms_last += e * e;
            }
        }
        assert!(max_out < 10.0 * max_in, "{name}: output peak {max_out}");
        let ratio = (rms_last / rms_first).sqrt();
        assert!(
            (0.8..1.25).contains(&ratio),
            "{name}: output RMS grew by {ratio} over 1e6 samples"
        );
    }
}

#[test]
fn fixed_tuning_equals_the_scipy_design_it_names() {
    // The state-variable cascade at a fixed rate is the same LTI filter as
    // butter(...) at the prewarped edges it reports (DF2T, scipy's sosfilt recursion).
    for fs in [50.0, 100.0, 1000.0] {
        for (name, spec) in specs() {
            for f_rot in [0.25, 1.0, 4.0] {
                let f = RotationFilter::new(&spec, fs, f_rot).unwrap();
                let sos = f.equivalent_sos().unwrap();
                let mut st = f.new_state(1);
                let mut zs = sos.zero_state();
                let mut worst: f64 = 0.0;
                for i in 0..(20.0 * fs) as usize {
                    let x = if i == 0 { 1.0 } else { 0.0 };
                    let mut fr = [x];
                    f.process(&mut st, &mut fr);
                    worst = worst.max((fr[0] - sos.process(&mut zs, x)).abs());
                }
                assert!(worst < 1e-11, "{name} fs {fs} f_rot {f_rot}: {worst:e}");
            }
        }
    }
}
